"""The `Arm` type: a Pinocchio model with the facts a planner needs about it.

Every robot of the project, generated N-link arm or example-robot-data arm,
is handed around as an :class:`Arm`. Pinocchio is the single source of truth
for the kinematics and dynamics; the fields here only name things in it
(the tip frame, the sensor-triplet frames) and add what URDF cannot say
(acceleration and jerk limits).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from planner.core.errors import InvalidSetting, PlannerError, UnknownName


class NotAPlanarChain(PlannerError, AttributeError):
    """An N-link-chain fact (link lengths, reach, chain points) asked of an arm that is not one."""


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits, one entry per velocity coordinate (``model.nv``).

    Units: ``lower``/``upper`` in rad (or m for prismatic joints),
    ``velocity`` in rad/s, ``acceleration`` in rad/s^2, ``jerk`` in rad/s^3,
    ``effort`` in N m. Position limits are given per configuration
    coordinate only for joints with ``nq == nv``; unbounded (continuous)
    joints carry ``-inf``/``+inf``.
    """

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    effort: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.velocity)
        for name in ("lower", "upper", "acceleration", "jerk", "effort"):
            if len(getattr(self, name)) != n:
                raise InvalidSetting(f"JointLimits.{name} has length {len(getattr(self, name))}, expected {n}")
        if np.any(np.asarray(self.lower) > np.asarray(self.upper)):
            raise InvalidSetting("JointLimits: lower > upper for some joint")
        for name in ("velocity", "acceleration", "jerk", "effort"):
            if np.any(np.asarray(getattr(self, name)) <= 0):
                raise InvalidSetting(f"JointLimits.{name} must be positive")

    def contains(self, q: np.ndarray, tol: float = 1e-9) -> bool:
        """True when ``q`` (one coordinate per joint) lies inside the position limits."""
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))


#: Viewing directions of a sensor triplet, as unit vectors in the frame of the
#: link that carries it (link frame: +X along the link towards the next joint,
#: +Y the pitch axis, +Z completing the right-handed frame; +Z points up when
#: the arm is stretched horizontally).
TRIPLET_DIRECTIONS: dict[str, tuple[float, float, float]] = {
    "up": (0.0, 0.0, 1.0),
    "down": (0.0, 0.0, -1.0),
    "left": (0.0, 1.0, 0.0),
    "right": (0.0, -1.0, 0.0),
    "forward": (1.0, 0.0, 0.0),
    # the diagonals, 45 deg between up or down and left or right: with the four above, the all-round layout
    # (robots.layout.ALL_ROUND) looks every 45 deg about the link
    "up_left": (0.0, math.sqrt(0.5), math.sqrt(0.5)),
    "up_right": (0.0, -math.sqrt(0.5), math.sqrt(0.5)),
    "down_left": (0.0, math.sqrt(0.5), -math.sqrt(0.5)),
    "down_right": (0.0, -math.sqrt(0.5), -math.sqrt(0.5)),
    # past the tip, 45 deg between forward and a side: a layout's tip cap (robots.layout.TIP_CAP) looks ahead of
    # the tip, where neither the sideways cones nor the forward one reach
    "forward_left": (math.sqrt(0.5), math.sqrt(0.5), 0.0),
    "forward_right": (math.sqrt(0.5), -math.sqrt(0.5), 0.0),
    "forward_up": (math.sqrt(0.5), 0.0, math.sqrt(0.5)),
    "forward_down": (math.sqrt(0.5), 0.0, -math.sqrt(0.5)),
}


def triplet_name(link: int, offset: float, direction: str) -> str:
    """The frame name of the triplet on link ``link`` (1-based), ``offset`` m from its proximal joint, looking
    ``direction``: ``tri_<link>_<offset in mm, rounded>_<direction>``, e.g. ``tri_2_125_up`` (link 2, 0.125 m,
    looking up). Every layout of the project names its triplets this way (the CLI's ``--frame`` takes them).
    """
    return f"tri_{int(link)}_{int(round(float(offset) * 1000.0))}_{direction}"


@dataclass(frozen=True)
class SensorTripletFrame:
    """Where a triplet of echo sensors sits on the arm.

    The Pinocchio frame ``name`` has its origin at the triplet origin ``O``
    and its +X axis along the viewing direction (the paper's Fig. 9 frame:
    the sensors sit at A(0, d, -d), B(0, -d, -d), C(0, d, d) in it).

    Attributes:
        name: Pinocchio frame name (the project's layouts use :func:`triplet_name`; build them with
            :meth:`on_link`).
        link: 1-based index of the link carrying the triplet.
        offset: distance from the link's proximal joint along the link, m.
        direction: key of :data:`TRIPLET_DIRECTIONS`.
        spacing: the paper's ``d``, m.
    """

    name: str
    link: int
    offset: float
    direction: str = "up"
    spacing: float = 0.02

    @classmethod
    def on_link(cls, link: int, offset: float, direction: str = "up", spacing: float = 0.02) -> SensorTripletFrame:
        """The triplet at ``offset`` m along link ``link`` looking ``direction``, named by :func:`triplet_name`."""
        return cls(triplet_name(link, offset, direction), link, offset, direction, spacing)


@dataclass
class Arm:
    """A robot arm: Pinocchio model and data, collision geometry and limits.

    Attributes:
        name: human-readable name.
        model, data: Pinocchio model and a data buffer for it.
        collision_model, collision_data: coal collision geometry.
        urdf: the URDF text the model was built from.
        limits: joint limits, see :class:`JointLimits`.
        tip_frame: name of the end-effector frame.
        sensor_frames: sensor-triplet frames keyed by frame name.
        link_lengths: link lengths in m (planar N-link arms only).
        shoulder_height: height of the first pitch joint above the world
            origin, m (planar N-link arms only).
        link_radius: capsule radius of the links, m (planar N-link arms only).
    """

    name: str
    model: pin.Model
    data: pin.Data
    collision_model: pin.GeometryModel
    collision_data: pin.GeometryData
    urdf: str
    limits: JointLimits
    tip_frame: str = "tip"
    sensor_frames: dict[str, SensorTripletFrame] = field(default_factory=dict)
    link_lengths: np.ndarray | None = None
    shoulder_height: float | None = None
    link_radius: float | None = None

    @property
    def nq(self) -> int:
        """Configuration coordinates (Pinocchio's ``model.nq``: N + 1 for the N-link arm)."""
        return self.model.nq

    @property
    def nv(self) -> int:
        """Velocity coordinates, one per joint degree of freedom (``model.nv``)."""
        return self.model.nv

    @property
    def is_planar_chain(self) -> bool:
        """True for the generated N-link arm (base yaw + pitch chain)."""
        return self.link_lengths is not None

    def _chain_lengths(self) -> np.ndarray:
        """The link lengths, m; :class:`NotAPlanarChain` for an arm that is not the N-link chain."""
        if self.link_lengths is None:
            raise NotAPlanarChain(f"{self.name} is not an N-link planar chain")
        return self.link_lengths

    @property
    def n_links(self) -> int:
        """Links N of the pitch chain."""
        return len(self._chain_lengths())

    @property
    def reach(self) -> float:
        """Total link length from the shoulder to the tip, m."""
        return float(np.sum(self._chain_lengths()))

    def frame_id(self, name: str) -> int:
        ids = self.__dict__.setdefault("_frame_ids", {})  # name -> id, filled on first use
        fid = ids.get(name)
        if fid is None:
            if not self.model.existFrame(name):
                raise UnknownName(f"{self.name} has no frame {name!r}")
            fid = ids[name] = self.model.getFrameId(name)
        return fid

    def neutral(self) -> np.ndarray:
        return pin.neutral(self.model)

    def frame_placement(self, q: np.ndarray, name: str) -> pin.SE3:
        """World placement of frame ``name`` at configuration ``q``."""
        return self.frame_placements(q, (name,))[name]

    def frame_placements(self, q: np.ndarray, names) -> dict[str, pin.SE3]:
        """World placements of the frames ``names`` at configuration ``q``, from one kinematics pass."""
        ids = [(n, self.frame_id(n)) for n in names]
        # the joint placements, then only the frames asked for (the same numbers as framesForwardKinematics)
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return {n: pin.updateFramePlacement(self.model, self.data, i).copy() for n, i in ids}

    def tip_position(self, q: np.ndarray) -> np.ndarray:
        return self.frame_placement(q, self.tip_frame).translation.copy()

    def chain_points(self, q: np.ndarray) -> np.ndarray:
        """World positions of the pitch-joint origins and the tip, shape (N+1, 3).

        Row 0 is the shoulder (first pitch joint), row N the tip. Planar
        N-link arms only.
        """
        self._chain_lengths()
        # the joint placements and the tip's alone (framesForwardKinematics would place every frame: the same
        # numbers, more work); one bulk copy of the placements (indexing data.oMi copies one at a time)
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        tip = pin.updateFramePlacement(self.model, self.data, self.frame_id(self.tip_frame))
        pts = [m.translation for m in self.data.oMi.tolist()[2:]]
        pts.append(tip.translation)
        return np.array(pts)

    def update_collision(self, q: np.ndarray) -> None:
        """Place the collision geometry at ``q`` (fills ``collision_data.oMg``)."""
        pin.updateGeometryPlacements(
            self.model, self.data, self.collision_model, self.collision_data, np.asarray(q, dtype=float)
        )
