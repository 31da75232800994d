"""What a 3D replay shows, as typed dataclasses: the arm, its frames, the scene, and their checked, filled form.

A :class:`Replay` is an arm, its :class:`ReplayFrames` (what changes frame by
frame: configurations, statuses and reasons, critical points, configuration
polynomials, the sensed model, true clearances) and its :class:`ReplayScene`
(what is drawn once: obstacles, moving obstacles, the task path, the sensor
cones, the floor), with a status palette, a camera and a title.
:func:`prepare` checks a replay against its arm and fills what was left out
(statuses ``ok``, frame times ``t0 + i dt``, every sensor triplet), giving
the :class:`PreparedReplay` the writer and the HUD draw. Units: m, rad, s.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from planner.core.errors import InvalidSetting
from robots.arm import Arm

#: RGB in [0, 1] of the arm for each waypoint status
STATUS_COLORS = {"ok": (0.10, 0.65, 0.20), "frozen": (1.00, 0.55, 0.00), "failed": (0.85, 0.10, 0.10)}
#: the arm's colour while it follows the global recovery's motion (a copy drawn only when a frame has it)
RECOVERING_COLOR = (0.55, 0.25, 0.80)
#: RGB in [0, 1] of the arm for each status of the reactive controller (:data:`planner.planning.status.CONTROL_STATUSES`)
CLOSED_LOOP_COLORS = {"moving": (0.10, 0.65, 0.20), "avoiding": (0.15, 0.35, 0.90), "freezing": (0.80, 0.10, 0.35),
                      "frozen": (1.00, 0.55, 0.00), "resuming": (0.00, 0.65, 0.65), "done": (0.05, 0.40, 0.15)}
#: default camera position (world frame, m); the camera looks at the world origin
CAMERA_POSITION = (1.0, -0.85, 0.8)


@dataclass(frozen=True)
class ReplayFrames:
    """What changes from frame to frame.

    Attributes:
        q: configurations, (F, nq), rad, one per frame (NaN rows: held at the last finite one and drawn
            as ``failed``).
        dt: time between frames, s (> 0).
        t0: time of frame 0, s (frame ``i`` is at ``t0 + i dt``, or ``times[i]``).
        times: per frame, its time (s; HUD and moving obstacles; default ``t0 + i dt``).
        status, reasons: per frame, a status of the palette (default: its first) and why ("" by default).
        critical_points: per frame, the (k, 3) active critical points, m.
        coefficients: per frame, the configuration polynomial ``a0..am`` (planar N-link arms only).
        sensed: per frame, the (S_i, 4) sensed spheres ``(cx, cy, cz, rho)`` (m) of that moment.
        sensed_final: (S, 4) sensed spheres ``(cx, cy, cz, rho)`` in m, shown on the last frame.
        model_size: per frame, spheres in the sensed model (HUD).
        clearance: per frame, the true clearance (m; HUD).
        step_ms: per frame, the longest control step since the previous frame (ms; HUD; None: none ran).
        deadline_misses: per frame, the deadline misses so far (HUD); clock: the loop's clock (HUD).
    """

    q: np.ndarray
    dt: float
    t0: float = 0.0
    times: Sequence[float] | None = None
    status: Sequence[str] | None = None
    reasons: Sequence[str] | None = None
    critical_points: Sequence[np.ndarray] | None = None
    coefficients: Sequence[np.ndarray] | None = None
    sensed: Sequence[np.ndarray] | None = None
    sensed_final: np.ndarray | None = None
    model_size: Sequence[int] | None = None
    clearance: Sequence[float] | None = None
    step_ms: Sequence[float | None] | None = None
    deadline_misses: Sequence[int] | None = None
    clock: str = ""

    @classmethod
    def of_planned(cls, planned, dt: float) -> ReplayFrames:
        """The frames of a :class:`planner.planning.path_planner.PlannedPath` (one per waypoint, ``dt`` s apart):
        its configurations, and its statuses, reasons, critical points, IK polynomials and sensed-model sizes
        wherever it has one entry per waypoint; its final sensed model on the last frame."""
        n = len(planned.q)

        def per_frame(name: str):
            v = getattr(planned, name, None)
            return v if v is not None and len(v) == n else None

        results = per_frame("results")
        return cls(planned.q, dt, status=per_frame("status"), reasons=per_frame("reasons"),
                   critical_points=per_frame("critical_points"),
                   coefficients=[r.coefficients for r in results] if results is not None else None,
                   sensed_final=getattr(planned, "sensed_spheres", None), model_size=per_frame("model_size"))


@dataclass(frozen=True)
class ReplayScene:
    """What is drawn once (moving obstacles: once, then placed at every frame).

    Attributes:
        obstacles: objects with ``coal_geometry()`` (the planner's obstacle classes).
        moving: moving obstacles (:class:`planner.world.moving.CrossingSphere`,
            :class:`~planner.world.moving.SwingingColumn`, :class:`~planner.world.moving.SlidingBox`,
            :class:`~planner.world.moving.Present`: objects with ``at(t)`` giving an obstacle, or None while
            absent), drawn where they are at every frame's time; each is a rigid body (the shape of its first
            appearance, moved by the placement at each frame).
        targets: (K, 3) task path drawn as a line, m.
        triplets: names of the sensor-triplet frames whose cones are drawn (None: all of
            ``arm.sensor_frames``; ``()`` draws none).
        cone_length: drawn length of a sensor cone, m; cone_half_angle: its half-angle, rad.
        floor: draw the floor (z = 0).
    """

    obstacles: tuple = ()
    moving: tuple = ()
    targets: np.ndarray | None = None
    triplets: tuple[str, ...] | None = None
    cone_length: float = 0.25
    cone_half_angle: float = math.radians(7.5)
    floor: bool = True

    @classmethod
    def of_scenario(cls, scenario) -> ReplayScene:
        """A :class:`planner.world.scenario.Scenario`'s scene: its (true) obstacles, its triplets' cones
        (half-angle of its sensor model, length of its planner's sensed-model range), its path (181 points)."""
        path = scenario.path
        return cls(obstacles=tuple(scenario.obstacles), triplets=tuple(scenario.triplets),
                   cone_half_angle=float(scenario.sensor.half_angle), cone_length=float(scenario.settings.model_range),
                   targets=path.point(np.linspace(path.start, path.stop, 181)))


@dataclass(frozen=True)
class Replay:
    """What one replay shows: ``arm`` moving through ``frames`` in ``scene``.

    Attributes:
        arm: the robot (its Pinocchio model and collision model are drawn).
        frames: :class:`ReplayFrames`.
        scene: :class:`ReplayScene`.
        status_colors: the arm's colour (RGB in [0, 1]) for each status (None: :data:`STATUS_COLORS`;
            :data:`CLOSED_LOOP_COLORS` for the reactive controller); with a palette of its own, only the
            statuses that occur get an arm copy.
        camera: camera position, world frame, m (it looks at the origin).
        title: shown in the HUD and as the page title.
    """

    arm: Arm
    frames: ReplayFrames
    scene: ReplayScene = field(default_factory=ReplayScene)
    status_colors: Mapping[str, Sequence[float]] | None = None
    camera: Sequence[float] = CAMERA_POSITION
    title: str = ""


@dataclass(frozen=True)
class PreparedReplay:
    """A :class:`Replay` checked against its arm, with every default filled (see :func:`prepare`).

    ``q`` (F, nq) rad with failed rows held, ``finite`` (F,) the rows that were finite, ``status`` and
    ``reasons`` per frame, ``palette`` the status colours drawn, ``times`` (F,) s, ``triplets`` the cone
    frames, ``sensed`` per frame (S_i, 4) arrays or None, ``sensed_final`` (S, 4); the rest as given.
    """

    replay: Replay
    q: np.ndarray
    finite: np.ndarray
    status: list
    reasons: list
    palette: dict
    times: np.ndarray
    triplets: tuple[str, ...]
    critical_points: Sequence[np.ndarray] | None
    coefficients: Sequence[np.ndarray] | None
    sensed: list[np.ndarray] | None
    sensed_final: np.ndarray
    model_size: Sequence[int] | None
    clearance: Sequence[float] | None

    @property
    def n(self) -> int:
        """Number of frames."""
        return len(self.q)


def held_configurations(q_frames: np.ndarray) -> np.ndarray:
    """``q_frames`` (F, nq) with every non-finite row replaced by the last finite one before it (rad).

    Raises:
        ValueError: no finite row at all (nothing to draw).
    """
    q = np.array(q_frames, dtype=float)
    ok = np.all(np.isfinite(q), axis=1)
    if not np.any(ok):
        raise InvalidSetting("no finite configuration to draw")
    last = q[int(np.argmax(ok))]
    for i in range(len(q)):
        if ok[i]:
            last = q[i]
        else:
            q[i] = last
    return q


def prepare(replay: Replay) -> PreparedReplay:
    """Check ``replay`` against its arm and fill its defaults.

    Raises:
        ValueError: ``dt`` not positive, frames that do not match the arm or each other, a status outside
            the palette, no finite frame.
        KeyError: a triplet the arm does not have.
    """
    arm, fr = replay.arm, replay.frames
    if not (np.isfinite(fr.dt) and fr.dt > 0):
        raise InvalidSetting(f"dt must be a positive time step in s, got {fr.dt}")
    q_raw = np.asarray(fr.q, dtype=float)
    if q_raw.ndim != 2 or q_raw.shape[1] != arm.nq or len(q_raw) == 0:
        raise InvalidSetting(f"q_frames must have shape (F >= 1, {arm.nq}), got {q_raw.shape}")
    n = len(q_raw)
    q = held_configurations(q_raw)
    palette = dict(STATUS_COLORS if replay.status_colors is None else replay.status_colors)
    finite = np.all(np.isfinite(q_raw), axis=1)
    if not finite.all():
        palette.setdefault("failed", STATUS_COLORS["failed"])
    status = list(fr.status if fr.status is not None else [next(iter(palette))] * n)
    if "recovering" in status:
        palette.setdefault("recovering", RECOVERING_COLOR)
    status = [("failed" if not finite[i] else st) for i, st in enumerate(status)]
    if len(status) != n or any(st not in palette for st in status):
        raise InvalidSetting(f"status must be {n} entries of {sorted(palette)}")
    if replay.status_colors is not None:  # a palette of its own: an arm copy for the statuses that occur only
        palette = {st: rgb for st, rgb in palette.items() if st in set(status)}
    for name in ("sensed", "model_size", "clearance", "times", "step_ms", "deadline_misses"):
        v = getattr(fr, name)
        if v is not None and len(v) != n:
            raise InvalidSetting(f"{name} must have one entry per frame ({n}), got {len(v)}")
    triplets = tuple(arm.sensor_frames if replay.scene.triplets is None else replay.scene.triplets)
    for name in triplets:
        arm.frame_id(name)  # KeyError with the arm's name for an unknown triplet
    final = fr.sensed_final
    return PreparedReplay(
        replay=replay, q=q, finite=finite, status=status, reasons=list(fr.reasons if fr.reasons is not None else [""] * n),
        palette=palette, times=np.asarray(fr.times, float) if fr.times is not None else fr.t0 + fr.dt * np.arange(n),
        triplets=triplets, critical_points=fr.critical_points, coefficients=fr.coefficients,
        sensed=[np.asarray(x, float).reshape(-1, 4) for x in fr.sensed] if fr.sensed is not None else None,
        sensed_final=np.asarray(final, float).reshape(-1, 4) if final is not None else np.zeros((0, 4)),
        model_size=fr.model_size, clearance=fr.clearance)
