"""The world side of a run: the truth and the echoes it sends back to the arm.

The planner never sees the truth (docs/design.md section 2b). :class:`EchoSimulator`
holds it (a :class:`planner.world.truth.World`, or its obstacles) and turns the arm's
configuration into the readings its triplets would report
(:class:`planner.sensing.readings.TripletReading`), with the HC-SR04 model of
:mod:`planner.sensing.echo` (cone, noise, quantised echo time, time-outs). The scorer (:mod:`planner.evaluation.scoring`) uses the same truth
to measure true clearance afterwards. The floor is not echoed: the simulated sensors see the
obstacles only.

In time (the reactive controller, :mod:`planner.planning.controller`), a :class:`World`
holds static obstacles and moving ones (:class:`CrossingSphere`,
:class:`SwingingColumn`, :class:`SlidingBox`), each with its known
trajectory, and :class:`TimedEchoSimulator` fires the triplets as the
firmware does: three sensors in turn, each waiting for its echo or its
time-out, the reading delivered when its line is out
(:class:`FirmwareTiming`).

A cheap, exact pre-filter skips the echo model for a sensor whose cone sector
(apex, axis, half-angle, out to the sensor's span) cannot reach an obstacle's
bounding sphere, and, for a long obstacle (a rod, a column: its bounding sphere
is large), the balls of 1 cm pieces of its bounding capsule
(:func:`obstacle_bounds`, :func:`_capsule_outside_cone`); it changes no reading.
:class:`TimedEchoSimulator` also skips the world at a trigger's own time when
nothing the world holds over the poll's window can reach the cone
(:meth:`TimedEchoSimulator._window_bounds`): the same readings, but for an
obstacle present for less than one poll's window, inside it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from planner.core.jit import jit
from planner.model.obstacles import Scene
from planner.sensing.echo import EchoSensorModel, SensorTriplet, nearest_in_cone
from planner.sensing.readings import TripletReading
from planner.sensing.timing import FirmwareTiming
from planner.world.truth import World
from robots.arm import Arm


def bounding_sphere(obstacle) -> tuple[np.ndarray, float] | None:
    """A sphere (centre, radius; m) containing ``obstacle`` (None when unbounded, e.g. a wall): the first two
    of :func:`obstacle_bounds`."""
    b = obstacle_bounds(obstacle)
    return None if b is None else (b[0], b[1])


#: the capsule pre-filter's pieces: at most this long, m
PIECE = 0.01


def obstacle_bounds(obstacle):
    """``(centre, radius, A, B, r)``: :func:`bounding_sphere` and the bounding capsule ``(A, B, r)`` it comes from
    (m), or None when unbounded: what :func:`true_range`'s pre-filters read."""
    try:
        A, B, r = obstacle.capsule()
    except (NotImplementedError, AttributeError):
        return None
    A, B = np.asarray(A, float), np.asarray(B, float)
    return 0.5 * (A + B), 0.5 * float(np.linalg.norm(B - A)) + float(r), A, B, float(r)


@jit
def _capsule_outside_cone(A, B, r, apex, axis, half_angle, max_range, piece):  # pragma: no cover - numba
    """Is the capsule ``(A, B, r)`` (m) outside the cone sector (``apex``, unit ``axis``, ``half_angle`` rad, out to
    ``max_range`` m)? The segment is cut into ``k = ceil(|AB| / piece)`` pieces; the capsule lies in the union of
    the balls of radius ``r + |AB| / (2 k)`` about the pieces' midpoints, and each ball is tested as the bounding
    sphere is (farther than the span, or ``angle - asin(rho / d) > half_angle``): True only when every ball is
    outside (exact: never True for a capsule the sector reaches)."""
    dx, dy, dz = B[0] - A[0], B[1] - A[1], B[2] - A[2]
    length = math.sqrt(dx * dx + dy * dy + dz * dz)
    k = max(1, int(math.ceil(length / piece)))
    rho = r + 0.5 * length / k
    for i in range(k):
        w = (i + 0.5) / k
        vx = A[0] + w * dx - apex[0]
        vy = A[1] + w * dy - apex[1]
        vz = A[2] + w * dz - apex[2]
        dist = math.sqrt(vx * vx + vy * vy + vz * vz)
        if dist - rho > max_range:
            continue
        if dist <= rho:
            return False
        cosang = (vx * axis[0] + vy * axis[1] + vz * axis[2]) / dist
        ang = math.acos(max(-1.0, min(1.0, cosang)))
        if ang - math.asin(min(1.0, rho / dist)) <= half_angle:
            return False
    return True


def true_range(obstacles: Sequence, apex: np.ndarray, axis: np.ndarray, sensor: EchoSensorModel,
               bounds: Sequence | None = None) -> float:
    """The noise-free range (m) sensor ``sensor`` at ``apex`` looking along the unit ``axis`` measures: the
    nearest point of any of ``obstacles`` inside its cone (inf when none; any value above
    ``sensor.max_range`` means no echo). ``bounds``: the obstacles' :func:`obstacle_bounds` or
    :func:`bounding_sphere` (computed when None), for the exact pre-filters of the module docstring (the capsule's
    with :func:`obstacle_bounds` only)."""
    if bounds is None:
        bounds = [obstacle_bounds(o) for o in obstacles]
    apex = np.asarray(apex, float)
    axis = np.asarray(axis, float)
    best = math.inf
    for ob, bs in zip(obstacles, bounds):
        if bs is not None and not _may_reach(bs, apex, axis, sensor, best):
            continue
        best = min(best, nearest_in_cone(ob, apex, axis, sensor.half_angle, max_range=sensor.max_range))
    return best


def _may_reach(bs, apex: np.ndarray, axis: np.ndarray, sensor: EchoSensorModel, best: float = math.inf) -> bool:
    """The pre-filters of :func:`true_range`: may the cone (``apex``, unit ``axis``; out to the span, or ``best``
    m when nearer) reach an obstacle bounded by ``bs`` (:func:`obstacle_bounds` or :func:`bounding_sphere`)?
    False only when it cannot."""
    ax, ay, az = float(apex[0]), float(apex[1]), float(apex[2])  # scalar arithmetic: this runs for every sensor
    (cx, cy, cz), rb = bs[0].tolist(), bs[1]
    vx, vy, vz = cx - ax, cy - ay, cz - az
    dist = math.sqrt(vx * vx + vy * vy + vz * vz)
    if dist - rb > min(sensor.max_range, best):
        return False
    if dist > rb:
        cosang = (vx * float(axis[0]) + vy * float(axis[1]) + vz * float(axis[2])) / dist
        if math.acos(max(-1.0, min(1.0, cosang))) - math.asin(min(1.0, rb / dist)) > sensor.half_angle:
            return False
    if len(bs) > 2 and rb - bs[4] > PIECE and _capsule_outside_cone(
            bs[2], bs[3], bs[4], apex, axis, float(sensor.half_angle), min(sensor.max_range, best), PIECE):
        return False
    return True


class EchoSimulator:
    """Fires an arm's triplets against a scene.

    Args:
        scene: the truth: a :class:`planner.world.truth.World` (its static obstacles: this simulator has no
            clock), a :class:`planner.model.obstacles.Scene` or a sequence of obstacles.
        arm: the arm carrying the triplet frames.
        frames: names of the triplet frames to fire (default: all of the arm's).
        sensor: the sensor model of every sensor.
        rng: noise source (None: noise-free, ranges rounded to the tick).
    """

    def __init__(self, scene, arm: Arm, frames: Sequence[str] | None = None, sensor: EchoSensorModel | None = None,
                 rng: np.random.Generator | None = None):
        if isinstance(scene, World):
            scene = scene.static
        self.obstacles = list(scene.obstacles if isinstance(scene, Scene) else scene)
        self.arm = arm
        self.sensor = sensor or EchoSensorModel()
        self.frames = tuple(frames if frames is not None else arm.sensor_frames)
        self.rng = rng
        self.triplets = [SensorTriplet.from_arm(arm, f, self.sensor) for f in self.frames]
        self._bounds = [obstacle_bounds(o) for o in self.obstacles]
        self.n_fired = 0

    def _range(self, apex: np.ndarray, axis: np.ndarray) -> float:
        return true_range(self.obstacles, apex, axis, self.sensor, self._bounds)

    def fire(self, q: np.ndarray, t: float = 0.0) -> list[TripletReading]:
        """The readings of every triplet with the arm at ``q`` (each sensor fired in turn, no cross-talk)."""
        out = []
        placements = self.arm.frame_placements(q, self.frames)
        for tri in self.triplets:
            pl = placements[tri.frame]
            axis = pl.rotation[:, 0]
            echo = tuple(self.sensor.echo_time_us(self._range(apex, axis), self.rng)
                         for apex in tri.positions_world(pl))
            out.append(TripletReading(tri.frame, echo, t))  # type: ignore[arg-type]
            self.n_fired += 3
        return out


class TimedEchoSimulator:
    """Fires every triplet as its board does, in time, against a :class:`World`.

    Each triplet has a board of its own (started at a random phase of its cycle when ``rng`` is given):
    sensors A, B, C in turn, each taking :meth:`FirmwareTiming.sensor_us` for the echo it gets; the
    reading is delivered when its line has been sent, stamped with that time. A sensor's range is
    computed at its trigger time from the world at that time and the arm pose the caller gives for the
    poll in which the trigger falls (a control period: the pose is at most one period old).
    """

    def __init__(self, world: World, arm: Arm, frames: Sequence[str] | None = None,
                 sensor: EchoSensorModel | None = None, rng: np.random.Generator | None = None,
                 timing: FirmwareTiming | None = None, t0: float = 0.0):
        self.world, self.arm = world, arm
        self.sensor = sensor or EchoSensorModel()
        self.frames = tuple(frames if frames is not None else arm.sensor_frames)
        self.rng = rng
        self.timing = timing or FirmwareTiming()
        self.triplets = {f: SensorTriplet.from_arm(arm, f, self.sensor) for f in self.frames}
        cycle = self.timing.worst_cycle_s
        phase = (rng.uniform(0.0, cycle, len(self.frames)) if rng is not None else np.zeros(len(self.frames)))
        # per board: next trigger time (s), index of the next sensor, echo times so far
        self._next = {f: t0 + float(ph) for f, ph in zip(self.frames, phase)}
        self._sensor = dict.fromkeys(self.frames, 0)
        self._echo: dict[str, list[int]] = {f: [] for f in self.frames}
        self._pending: list[TripletReading] = []
        self.n_fired = 0

    #: skip the world at a trigger's own time when nothing the world holds over the poll's window can be in the
    #: cone (:meth:`_window_bounds`); False: every trigger reads the world at its time (the same readings)
    window_filter = True

    def _range(self, obstacles, bounds, apex, axis) -> float:
        return true_range(obstacles, apex, axis, self.sensor, bounds)

    def poll(self, t: float, q: np.ndarray) -> list[TripletReading]:
        """Advance the boards to time ``t`` (s) with the arm at ``q``; the readings whose line is complete."""
        tm = self.timing
        world_cache: dict[float, tuple[list, list]] = {}
        firing = [f for f in self.frames if self._next[f] <= t]
        # the placements of the triplets that fire in this poll, from one kinematics pass (the same numbers as
        # one frame_placement per trigger)
        placements = self.arm.frame_placements(q, firing) if firing else {}
        coarse = self._window_bounds(min(self._next[f] for f in firing), t) if firing and self.window_filter else None
        for f in firing:
            pl = placements[f]
            apexes, axis = self.triplets[f].positions_world(pl), pl.rotation[:, 0]
            while self._next[f] <= t:
                tt = self._next[f]
                i = self._sensor[f]
                if coarse is not None and not any(b is None or _may_reach(b, apexes[i], axis, self.sensor)
                                                  for b in coarse):
                    r = math.inf  # nothing the world holds in this poll's window can be in the cone
                else:
                    if tt not in world_cache:
                        obs = self.world.obstacles_at(tt)
                        world_cache[tt] = (obs, [obstacle_bounds(o) for o in obs])
                    obstacles, bounds = world_cache[tt]
                    r = self._range(obstacles, bounds, apexes[i], axis)
                echo = self.sensor.echo_time_us(r, self.rng)
                self.n_fired += 1
                self._echo[f].append(echo)
                done = tt + tm.sensor_us(echo) * 1e-6
                if i == 2:
                    done += tm.line_us * 1e-6
                    self._pending.append(TripletReading(f, tuple(self._echo[f]), done))  # type: ignore[arg-type]
                    self._echo[f] = []
                self._sensor[f] = (i + 1) % 3
                self._next[f] = done
        ready = [r for r in self._pending if r.t <= t]
        self._pending = [r for r in self._pending if r.t > t]
        return sorted(ready, key=lambda r: r.t)

    def _window_bounds(self, t0: float, t1: float) -> list | None:
        """Bounds (:func:`obstacle_bounds`) holding every obstacle of the world at every time of ``[t0, t1]`` (s):
        each one's at ``t1`` grown by the world's speed times ``t1 - t0``; None when the obstacles present at
        ``t0`` and ``t1`` are not the same count (one appeared or went: every trigger then reads the world at
        its own time). What a poll's triggers cannot reach is no echo, without the world at each trigger time
        (an obstacle present for less than the window, inside it, is missed)."""
        now, then = self.world.obstacles_at(t1), self.world.obstacles_at(t0)
        if len(now) != len(then):
            return None
        grow = float(self.world.max_speed) * max(0.0, t1 - t0)
        out = []
        for o in now:
            b = obstacle_bounds(o)
            out.append(None if b is None else (b[0], b[1] + grow, b[2], b[3], b[4] + grow))
        return out

    def skip(self, t: float) -> None:
        """Nobody read the boards until ``t`` (s; a loop that stalled): what they sent before ``t`` is lost, and
        each board that would have triggered before ``t`` starts a new cycle (sensor A) at ``t``."""
        t = float(t)
        self._pending = [r for r in self._pending if r.t > t]
        for f in self.frames:
            if self._next[f] < t:
                self._next[f] = t
                self._sensor[f] = 0
                self._echo[f] = []
