"""The world side of a run: the true scene and the echoes it sends back to the arm.

The planner never sees the scene (DESIGN.md section 2b). :class:`EchoSimulator`
holds it and turns the arm's configuration into the readings its triplets
would report (:class:`planner.sensing.readings.TripletReading`), with the
HC-SR04 model of :mod:`planner.sensing.echo` (cone, noise, quantised echo
time, time-outs). The scorer (:mod:`planner.evaluation`) uses the same scene
to measure true clearance afterwards.

In time (the reactive controller, :mod:`planner.control`), a :class:`World`
holds static obstacles and moving ones (:class:`CrossingSphere`,
:class:`SwingingColumn`, :class:`SlidingBox`), each with its known
trajectory, and :class:`TimedEchoSimulator` fires the triplets as the
firmware does: three sensors in turn, each waiting for its echo or its
time-out, the reading delivered when its line is out
(:class:`FirmwareTiming`).

A cheap, exact pre-filter skips the echo model for a sensor whose cone sector
(apex, axis, half-angle, out to the sensor's span) cannot reach an obstacle's
bounding sphere; it changes no reading.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from dataclasses import dataclass

from planner.obstacles import Box, Capsule, Scene, Sphere
from planner.sensing.echo import EchoSensorModel, SensorTriplet, nearest_in_cone
from planner.sensing.readings import TripletReading
from robots.arm import Arm


def bounding_sphere(obstacle) -> tuple[np.ndarray, float] | None:
    """A sphere (centre, radius; m) containing ``obstacle`` (None when unbounded, e.g. a wall)."""
    try:
        A, B, r = obstacle.capsule()
    except (NotImplementedError, AttributeError):
        return None
    A, B = np.asarray(A, float), np.asarray(B, float)
    return 0.5 * (A + B), 0.5 * float(np.linalg.norm(B - A)) + float(r)


def true_range(obstacles: Sequence, apex: np.ndarray, axis: np.ndarray, sensor: EchoSensorModel,
               bounds: Sequence | None = None) -> float:
    """The noise-free range (m) sensor ``sensor`` at ``apex`` looking along the unit ``axis`` measures: the
    nearest point of any of ``obstacles`` inside its cone (inf when none; any value above
    ``sensor.max_range`` means no echo). ``bounds``: the obstacles' :func:`bounding_sphere` (computed when
    None), for the exact pre-filter of the module docstring."""
    if bounds is None:
        bounds = [bounding_sphere(o) for o in obstacles]
    apex = np.asarray(apex, float)
    axis = np.asarray(axis, float)
    ax, ay, az = apex.tolist()
    ux, uy, uz = axis.tolist()
    best = math.inf
    for ob, bs in zip(obstacles, bounds):
        if bs is not None:  # scalar arithmetic: this runs for every sensor and obstacle
            (cx, cy, cz), rb = bs[0].tolist(), bs[1]
            vx, vy, vz = cx - ax, cy - ay, cz - az
            dist = math.sqrt(vx * vx + vy * vy + vz * vz)
            if dist - rb > min(sensor.max_range, best):
                continue
            if dist > rb:
                ang = math.acos(max(-1.0, min(1.0, (vx * ux + vy * uy + vz * uz) / dist)))
                if ang - math.asin(min(1.0, rb / dist)) > sensor.half_angle:
                    continue
        best = min(best, nearest_in_cone(ob, apex, axis, sensor.half_angle, max_range=sensor.max_range))
    return best


class EchoSimulator:
    """Fires an arm's triplets against a scene.

    Args:
        scene: a :class:`planner.obstacles.Scene` or a sequence of obstacles.
        arm: the arm carrying the triplet frames.
        frames: names of the triplet frames to fire (default: all of the arm's).
        sensor: the sensor model of every sensor.
        rng: noise source (None: noise-free, ranges rounded to the tick).
    """

    def __init__(self, scene, arm: Arm, frames: Sequence[str] | None = None, sensor: EchoSensorModel | None = None,
                 rng: np.random.Generator | None = None):
        self.obstacles = list(scene.obstacles if isinstance(scene, Scene) else scene)
        self.arm = arm
        self.sensor = sensor or EchoSensorModel()
        self.frames = tuple(frames if frames is not None else arm.sensor_frames)
        self.rng = rng
        self.triplets = [SensorTriplet.from_arm(arm, f, self.sensor) for f in self.frames]
        self._bounds = [bounding_sphere(o) for o in self.obstacles]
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


# --------------------------------------------------------------------------- a moving world, in time
@dataclass(frozen=True)
class CrossingSphere:
    """A sphere moving in a straight line: centre ``start + velocity (t - t_start)`` for ``t >= t_start``
    (m, m/s, s); at rest at ``start`` before."""

    start: tuple[float, float, float]
    velocity: tuple[float, float, float]
    radius: float
    t_start: float = 0.0
    name: str = "crossing sphere"

    def at(self, t: float) -> Sphere:
        c = np.asarray(self.start, float) + np.asarray(self.velocity, float) * max(0.0, t - self.t_start)
        return Sphere(tuple(c), self.radius, self.name)

    @property
    def max_speed(self) -> float:
        """Fastest motion of any point of the obstacle, m/s."""
        return float(np.linalg.norm(self.velocity))


@dataclass(frozen=True)
class SwingingColumn:
    """A rod hanging from ``pivot`` (m), ``length`` long, swinging as a pendulum in the vertical plane that
    contains the horizontal direction ``swing`` (unit vector): angle from the vertical
    ``theta(t) = amplitude sin(2 pi t / period + phase)`` (rad, s)."""

    pivot: tuple[float, float, float]
    length: float
    radius: float
    amplitude: float
    period: float
    swing: tuple[float, float, float] = (0.0, 1.0, 0.0)
    phase: float = 0.0
    name: str = "swinging column"

    def angle(self, t: float) -> float:
        return self.amplitude * math.sin(2 * math.pi * t / self.period + self.phase)

    def at(self, t: float) -> Capsule:
        th = self.angle(t)
        e = np.asarray(self.swing, float)
        e = e / np.linalg.norm(e)
        d = -math.cos(th) * np.array([0.0, 0.0, 1.0]) + math.sin(th) * e
        p = np.asarray(self.pivot, float)
        return Capsule(tuple(p), tuple(p + self.length * d), self.radius, self.name)

    @property
    def max_speed(self) -> float:
        """The tip's (and the cap's) fastest speed, m/s: ``(length + radius) amplitude 2 pi / period``."""
        return float((self.length + self.radius) * abs(self.amplitude) * 2 * math.pi / self.period)


@dataclass(frozen=True)
class SlidingBox:
    """An axis-aligned box sliding from ``start`` towards ``stop`` (centres, m) at ``speed`` (m/s) from
    ``t_start`` (s), at rest at ``stop`` once it gets there."""

    start: tuple[float, float, float]
    stop: tuple[float, float, float]
    half_extents: tuple[float, float, float]
    speed: float
    t_start: float = 0.0
    name: str = "sliding box"

    def at(self, t: float) -> Box:
        a, b = np.asarray(self.start, float), np.asarray(self.stop, float)
        span = float(np.linalg.norm(b - a))
        f = 1.0 if span == 0 else min(1.0, self.speed * max(0.0, t - self.t_start) / span)
        return Box(tuple(a + f * (b - a)), self.half_extents, self.name)

    @property
    def max_speed(self) -> float:
        return float(self.speed)


@dataclass(frozen=True)
class Present:
    """A static obstacle that is there only from ``t_from`` until ``t_until`` (s): a wall put up, taken away."""

    obstacle: object
    t_from: float = -math.inf
    t_until: float = math.inf

    def at(self, t: float):
        return self.obstacle if self.t_from <= t < self.t_until else None

    @property
    def max_speed(self) -> float:
        return 0.0


MOVING_KINDS = {"sphere": CrossingSphere, "pendulum": SwingingColumn, "box": SlidingBox}


class World:
    """The truth of a run in time: static obstacles and moving ones, each with its known trajectory.

    Only the simulator (:class:`TimedEchoSimulator`) and the scorer read it; a controller never does.
    """

    def __init__(self, static: Sequence = (), moving: Sequence = (), floor_z: float | None = 0.0):
        self.static = list(static.obstacles if isinstance(static, Scene) else static)
        self.moving = list(moving)
        for m in self.moving:
            if not (hasattr(m, "at") and hasattr(m, "max_speed")):
                raise TypeError(f"a moving obstacle needs at(t) and max_speed, got {m!r}")
        self.floor_z = floor_z
        self._static_scene = Scene(self.static)

    @property
    def max_speed(self) -> float:
        """Fastest obstacle point of the world, m/s (0 for a static world)."""
        return max((m.max_speed for m in self.moving), default=0.0)

    def obstacles_at(self, t: float) -> list:
        """Where every obstacle is at time ``t`` (s); absent ones are left out."""
        return self.static + [o for o in (m.at(t) for m in self.moving) if o is not None]

    def clearance(self, arm: Arm, q: np.ndarray, t: float) -> float:
        """True clearance (m, negative when penetrating) of the arm at ``q`` at time ``t``: coal against every
        obstacle where it is at ``t``, and the floor plane."""
        d = self._static_scene.min_distance(arm, q)
        now = [o for o in (m.at(t) for m in self.moving) if o is not None]
        if now:
            d = min(d, Scene(now).min_distance(arm, q))
        if self.floor_z is not None:
            d = min(d, float(np.min(arm.chain_points(q)[1:, 2]) - self.floor_z - arm.link_radius))
        return float(d)


@dataclass(frozen=True)
class FirmwareTiming:
    """How long the board (``firmware/echo_triplet``) takes, in us: per sensor, the trigger pulse, the
    sensor's latency to raise the echo line, the echo pulse (``2 r / c``, or ``no_echo_us`` held high by an
    HC-SR04 that hears nothing), then ``guard_us`` of quiet; after the three, the line at ``baud``."""

    trigger_us: float = 12.0
    latency_us: float = 200.0
    guard_us: float = 10_000.0
    no_echo_us: float = 38_000.0
    baud: int = 115_200
    line_bytes: int = 48

    def sensor_us(self, echo_us: int) -> float:
        """Time one sensor takes, us, for the reported echo time ``echo_us`` (0: no echo)."""
        return self.trigger_us + self.latency_us + (self.no_echo_us if echo_us <= 0 else echo_us) + self.guard_us

    @property
    def line_us(self) -> float:
        return self.line_bytes * 10 / self.baud * 1e6

    @property
    def worst_cycle_s(self) -> float:
        """The longest triplet cycle (three time-outs and the line), s."""
        return (3 * self.sensor_us(0) + self.line_us) * 1e-6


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

    def _range(self, obstacles, bounds, apex, axis) -> float:
        return true_range(obstacles, apex, axis, self.sensor, bounds)

    def poll(self, t: float, q: np.ndarray) -> list[TripletReading]:
        """Advance the boards to time ``t`` (s) with the arm at ``q``; the readings whose line is complete."""
        tm = self.timing
        world_cache: dict[float, tuple[list, list]] = {}
        for f in self.frames:
            while self._next[f] <= t:
                tt = self._next[f]
                if tt not in world_cache:
                    obs = self.world.obstacles_at(tt)
                    world_cache[tt] = (obs, [bounding_sphere(o) for o in obs])
                obstacles, bounds = world_cache[tt]
                i = self._sensor[f]
                pl = self.arm.frame_placement(q, f)
                apex = self.triplets[f].positions_world(pl)[i]
                echo = self.sensor.echo_time_us(self._range(obstacles, bounds, apex, pl.rotation[:, 0]), self.rng)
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
