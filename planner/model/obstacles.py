"""Obstacles, scenes and exact arm-obstacle distances (coal).

Every obstacle is an :class:`Obstacle` (the protocol a new shape implements):

* ``coal_geometry()``: a coal shape and its world placement (``pin.SE3``),
  for exact distances (:class:`Scene`, the scorer :mod:`planner.evaluation.scoring`),
  for the echo-sensor model (:func:`planner.sensing.echo.nearest_in_cone`,
  which accepts the primitives of
  :data:`SUPPORTED_GEOMETRIES`) and for the 3D replay
  (:mod:`planner.viz.replay`);
* ``capsule()``: a capsule ``(A, B, radius)`` (segment end points in m,
  radius in m) that *contains* the obstacle, for the smooth clearance
  constraints of :class:`planner.ik.PolynomialIK` (the NLP needs a
  differentiable distance; the reported clearance is always coal's exact one)
  and the simulator's pre-filter (:func:`planner.world.echoes.bounding_sphere`);
  ``NotImplementedError`` for an unbounded obstacle (a wall);
* ``name``: a label for figures and the replay.

Figures draw obstacles with :func:`planner.viz.plotting.draw_top` and
:func:`planner.viz.plotting.draw_side` (one drawing per class, registered there);
the obstacle classes hold no drawing code. A moving obstacle is a
:class:`MovingObstacle` (``at(t)``, ``max_speed``; :class:`planner.world.truth.World`).

:func:`link_clearances` is the smooth clearance the NLPs bound (IK and
trajectory optimisation): for sample points ``p`` on every link segment and
every capsule ``(A, B, r)``,

    d(p) = | p - (A + t* (B - A)) | - r - r_link,   t* = clip((p - A).(B - A) / |B - A|^2, 0, 1),

in m, written with CasADi operations so that it accepts symbolic and
numeric points alike (the root regularised, :func:`segment_point_distance`;
capsule data finite and within :data:`MAX_EXTENT`, :func:`capsule_parameters`).

:meth:`Scene.min_distance` is the minimum signed distance (m, negative when
penetrating) between the arm's collision capsules and every obstacle.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import casadi as ca
import coal
import numpy as np
import pinocchio as pin


from robots.arm import Arm
from planner.core.errors import InvalidSetting


#: the coal primitives the echo model computes exact ranges for (placed anywhere, in any orientation)
SUPPORTED_GEOMETRIES: tuple[type, ...] = (coal.Sphere, coal.Cylinder, coal.Box, coal.Halfspace, coal.Capsule)


@runtime_checkable
class HasCoalGeometry(Protocol):
    """What the echo model needs from an obstacle: its coal shape (one of :data:`SUPPORTED_GEOMETRIES`)
    and the world placement of the shape's frame."""

    def coal_geometry(self) -> tuple[coal.CollisionGeometry, pin.SE3]: ...


@runtime_checkable
class Obstacle(HasCoalGeometry, Protocol):
    """What the planner needs from an obstacle shape (module docstring).

    * ``coal_geometry() -> (coal.CollisionGeometry, pin.SE3)``: the shape in its own frame and the frame's
      world placement. The scorer takes any coal geometry; the echo model one of
      :data:`SUPPORTED_GEOMETRIES` (sphere, cylinder, box, capsule, half-space).
    * ``capsule() -> (A, B, r)``: a capsule containing the shape (m), or ``NotImplementedError`` when it
      is unbounded.
    * ``name``: a label.

    Figures draw a registered class with its own drawing and any other from its capsule
    (:func:`planner.viz.plotting.draw_top`).
    """

    name: str

    def capsule(self) -> tuple[np.ndarray, np.ndarray, float]: ...


@runtime_checkable
class MovingObstacle(Protocol):
    """An obstacle in time (:class:`planner.world.truth.World`): where it is at ``t`` (s; None when absent) and the
    fastest speed of any of its points, m/s."""

    @property
    def max_speed(self) -> float: ...

    def at(self, t: float) -> Obstacle | None: ...


#: Largest magnitude (m) of a coordinate or radius of an obstacle capsule or sensed sphere that the
#: smooth clearance (:func:`segment_point_distance`) is given. It squares coordinate differences:
#: beyond about 1e154 m the square overflows to inf, its derivative is inf / inf = NaN, and CasADi
#: printed "Inf detected" / "NaN detected" at every evaluation of the solve (a sphere "parked" at
#: 1e200 m, a column up to 1e200 m). 1e6 m keeps every square below 1e13 m^2 and is far beyond
#: anything that matters to an arm of at most ``robots.nlink.MAX_REACH`` (100 m): leave such
#: obstacles out, or park an unused slot at :data:`planner.sensing.model.FAR_AWAY`.
MAX_EXTENT = 1e6


def check_extent(values, what: str) -> np.ndarray:
    """``values`` (m) as a float array, every entry finite and within ``MAX_EXTENT`` in magnitude.

    Raises:
        planner.core.validation.InvalidSetting: (a ``ValueError``) naming ``what`` and the values given.
    """
    v = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(v)) or np.any(np.abs(v) > MAX_EXTENT):
        raise InvalidSetting(f"{what}: coordinates and radii must be finite and within {MAX_EXTENT:g} m "
                             f"(planner.model.obstacles.MAX_EXTENT), got {np.round(v, 6).tolist()}")
    return v


def capsule_parameters(obstacles: Sequence) -> np.ndarray:
    """Capsules of ``obstacles`` (objects with ``capsule()``, or ``(A, B, r)`` tuples) as columns ``(A, B, r)``, (7, n).

    Raises:
        planner.core.validation.InvalidSetting: (a ``ValueError``) a coordinate or radius that is not finite or
            beyond :data:`MAX_EXTENT`, or a negative radius.
    """
    cols = []
    for i, ob in enumerate(obstacles):
        A, B, r = ob.capsule() if hasattr(ob, "capsule") else ob
        col = np.concatenate([np.asarray(A, float).ravel(), np.asarray(B, float).ravel(), [float(r)]])
        what = f"obstacle {i} ({getattr(ob, 'name', 'capsule')})"
        check_extent(col, what)
        if col.shape != (7,) or col[6] < 0:
            raise InvalidSetting(f"{what}: a capsule is two 3D end points and a radius >= 0, got {col.tolist()}")
        cols.append(col)
    return np.array(cols).T.reshape(7, len(cols))


def segment_point_distance(p, a, b):
    """Distance (m) from point ``p`` to segment ``[a, b]``, a CasADi expression smooth everywhere.

    ``sqrt(|d|^2 + eps^2)`` with ``eps = 1e-6`` m (``1e-12`` m^2): the plain norm's derivative
    ``d / |d|`` is 0/0 = NaN where the point touches the segment (an obstacle on a link, a sphere at
    a joint); the regularised one is 0 there, and the distance is at most 1e-6 m too large. The
    same ``1e-12`` m^2 keeps the projection defined for a point-like capsule (``a = b``). Inputs
    beyond :data:`MAX_EXTENT` would overflow the squares: the callers refuse them.
    """
    ab = b - a
    t = ca.dot(p - a, ab) / (ca.dot(ab, ab) + 1e-12)
    t = ca.fmin(1.0, ca.fmax(0.0, t))
    d = p - (a + t * ab)
    return ca.sqrt(ca.dot(d, d) + 1e-12)


def link_clearances(points, capsules, link_radius: float, samples_per_link: int):
    """Sampled link-capsule clearances (m) of a chain, see the module docstring.

    Args:
        points: chain points, (3, N+1): link ``j`` is ``[points[:, j], points[:, j+1]]``
            (numpy array or CasADi expression).
        capsules: (7, n) capsule columns ``(A, B, r)`` (numpy or CasADi), e.g. from
            :func:`capsule_parameters`.
        link_radius: capsule radius of the links, m.
        samples_per_link: points per link, end points included.

    Returns:
        ``n * N * samples_per_link`` clearances: a CasADi column for symbolic
        input, a numpy array for numeric input.
    """
    numeric = isinstance(points, np.ndarray) and isinstance(capsules, np.ndarray)
    P = ca.DM(points) if numeric else points
    C = ca.DM(capsules) if numeric else capsules
    fr = np.linspace(0.0, 1.0, int(samples_per_link))
    out = []
    for o in range(C.shape[1]):
        A, B, r = C[0:3, o], C[3:6, o], C[6, o]
        for j in range(P.shape[1] - 1):
            for f in fr:
                out.append(segment_point_distance((1 - f) * P[:, j] + f * P[:, j + 1], A, B) - r - link_radius)
    if not out:
        return np.zeros(0) if numeric else ca.DM(0, 1)
    col = ca.vertcat(*out)
    return np.asarray(ca.evalf(col)).ravel() if numeric else col


def _se3(translation, rotation=None) -> pin.SE3:
    return pin.SE3(np.eye(3) if rotation is None else np.asarray(rotation, float), np.asarray(translation, float))


@dataclass(frozen=True)
class Sphere:
    center: tuple[float, float, float]
    radius: float
    name: str = "sphere"

    def coal_geometry(self):
        return coal.Sphere(float(self.radius)), _se3(self.center)

    def capsule(self):
        c = np.asarray(self.center, float)
        return c, c, float(self.radius)


@dataclass(frozen=True)
class Column:
    """A vertical cylinder hanging from a ceiling: axis at ``(x, y)``, from ``bottom_z`` up to ``top_z`` (m)."""

    x: float
    y: float
    radius: float
    bottom_z: float
    top_z: float
    name: str = "column"

    def __post_init__(self):
        if self.radius <= 0 or self.top_z <= self.bottom_z:
            raise InvalidSetting("column needs radius > 0 and top_z > bottom_z")

    def coal_geometry(self):
        half = 0.5 * (self.top_z - self.bottom_z)
        # coal's Cylinder(radius, lz) takes the full length
        return coal.Cylinder(float(self.radius), 2.0 * half), _se3([self.x, self.y, self.bottom_z + half])

    def capsule(self):
        """Segment from the bottom face centre to the top, radius ``radius``: contains the cylinder."""
        return (np.array([self.x, self.y, self.bottom_z]), np.array([self.x, self.y, self.top_z]), float(self.radius))

    @property
    def azimuth(self) -> float:
        return float(np.arctan2(self.y, self.x))


@dataclass(frozen=True)
class Box:
    """Axis-aligned box: the points ``w`` with ``|w_i - center_i| <= half_extents_i`` for i = x, y, z (m).

    Its capsule (:meth:`capsule`) runs along the longest axis with the radius of the cross-section's corners.
    """

    center: tuple[float, float, float]
    half_extents: tuple[float, float, float]
    name: str = "box"

    def __post_init__(self):
        c, h = np.asarray(self.center, float), np.asarray(self.half_extents, float)
        if c.shape != (3,) or h.shape != (3,) or not (np.all(np.isfinite(c)) and np.all(np.isfinite(h)) and
                                                      np.all(h > 0)):
            raise InvalidSetting(f"a box needs a finite centre and three positive half extents (m), got "
                                 f"{self.center!r}, {self.half_extents!r}")

    def coal_geometry(self):
        return coal.Box(*(2.0 * np.asarray(self.half_extents, float))), _se3(self.center)

    def capsule(self):
        """Capsule along the longest axis whose radius covers the cross-section's corners."""
        h = np.asarray(self.half_extents, float)
        c = np.asarray(self.center, float)
        ax = int(np.argmax(h))
        other = np.delete(h, ax)
        e = np.zeros(3)
        e[ax] = h[ax]
        return c - e, c + e, float(np.linalg.norm(other))


@dataclass(frozen=True)
class Capsule:
    """A capsule of any orientation: the points within ``radius`` (m) of the segment ``a``-``b`` (m)."""

    a: tuple[float, float, float]
    b: tuple[float, float, float]
    radius: float
    name: str = "capsule"

    def __post_init__(self):
        if not (self.radius > 0 and np.all(np.isfinite(self.a)) and np.all(np.isfinite(self.b))):
            raise InvalidSetting("a capsule needs finite end points and radius > 0")

    def coal_geometry(self):
        a, b = np.asarray(self.a, float), np.asarray(self.b, float)
        v = b - a
        length = float(np.linalg.norm(v))
        z = np.array([0.0, 0.0, 1.0])
        if length < 1e-12:
            R = np.eye(3)
        else:
            u = v / length
            k = np.cross(z, u)
            s, c = float(np.linalg.norm(k)), float(z @ u)
            if s < 1e-12:
                R = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
            else:
                K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]]) / s
                R = np.eye(3) + s * K + (1 - c) * K @ K
        # coal's Capsule(radius, lz): the segment along z, lz its full length
        return coal.Capsule(float(self.radius), length), _se3(0.5 * (a + b), R)

    def capsule(self):
        return np.asarray(self.a, float), np.asarray(self.b, float), float(self.radius)


@dataclass(frozen=True)
class Wall:
    """The half-space ``{w : n . (w - point) <= 0}`` (``normal`` points out of the wall, into free space)."""

    point: tuple[float, float, float]
    normal: tuple[float, float, float]
    name: str = "wall"

    def __post_init__(self):
        n = np.asarray(self.normal, float)
        if n.shape != (3,) or np.asarray(self.point, float).shape != (3,):
            raise InvalidSetting(f"a wall needs a point and a normal of 3 coordinates each, got {self.point!r}, "
                                 f"{self.normal!r}")
        if not (np.all(np.isfinite(n)) and np.all(np.isfinite(self.point)) and np.linalg.norm(n) > 1e-12):
            raise InvalidSetting(f"a wall needs a finite point and a finite, non-zero normal, got {self.point!r}, "
                                 f"{self.normal!r}")

    def coal_geometry(self):
        n = np.asarray(self.normal, float)
        n = n / np.linalg.norm(n)
        # coal.Halfspace(n, d) is the solid {x : n . x <= d}
        return coal.Halfspace(n, float(n @ np.asarray(self.point, float))), pin.SE3.Identity()

    def capsule(self):
        raise NotImplementedError("a wall has no bounding capsule: saturated sensors freeze the arm instead")


@dataclass
class Scene:
    """A set of obstacles with exact distances to an arm's collision capsules."""

    obstacles: Sequence = field(default_factory=list)

    def __post_init__(self):
        self.obstacles = list(self.obstacles)
        self._geoms = [ob.coal_geometry() for ob in self.obstacles]
        self._request = coal.DistanceRequest()
        self._request.enable_signed_distance = True

    def distances(self, arm: Arm, q: np.ndarray) -> np.ndarray:
        """Signed distances (m), shape (n_obstacles, n_collision_objects)."""
        arm.update_collision(q)
        out = np.empty((len(self.obstacles), len(arm.collision_model.geometryObjects)))
        for i, (g, M) in enumerate(self._geoms):
            tf_o = coal.Transform3s(M.rotation, M.translation)
            for j, go in enumerate(arm.collision_model.geometryObjects):
                oMg = arm.collision_data.oMg[j]
                res = coal.DistanceResult()
                out[i, j] = coal.distance(go.geometry, coal.Transform3s(oMg.rotation, oMg.translation),
                                          g, tf_o, self._request, res)
        return out

    def min_distance(self, arm: Arm, q: np.ndarray) -> float:
        """Minimum signed arm-obstacle distance (m); +inf for an empty scene."""
        if not self.obstacles:
            return float("inf")
        return float(np.min(self.distances(arm, q)))

    def min_distance_along(self, arm: Arm, qs: np.ndarray) -> np.ndarray:
        return np.array([self.min_distance(arm, q) for q in qs])
