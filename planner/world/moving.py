"""Moving obstacles: where each obstacle of a moving world is at time ``t`` (m, s, m/s).

Each has ``at(t)`` (the obstacle at time ``t``, or None when absent) and ``max_speed``: the fastest motion of
any of its points (m/s), what a world's speed (:attr:`planner.world.truth.World.max_speed`) and the reaction
budget's in-spec test read. Bodies that translate (:class:`CrossingSphere`, :class:`SlidingBox`,
:class:`SlidingSphere`, :class:`FallingSphere`, :class:`FallingBox`) move every point at the centre's
velocity; the pendulum (:class:`SwingingColumn`) is fastest at the far end of its cap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner.core.errors import InvalidSetting
from planner.model.obstacles import Box, Capsule, Sphere


@dataclass(frozen=True, kw_only=True)
class _Translating:
    """A body at rest at ``start`` (m) until ``t_start`` (s), then translating at the constant velocity ``v``
    (m/s) for ``duration`` s (inf: for ever), then at rest again: its centre at time ``t`` is

        c(t) = start + v min(max(0, t - t_start), duration)                                  (m)
    """

    t_start: float = 0.0
    name: str = ""

    def _motion(self) -> tuple[np.ndarray, float]:
        """``(v, duration)``: m/s, s."""
        raise NotImplementedError

    def centre(self, t: float) -> np.ndarray:
        """Where the body's centre is at time ``t`` (s), m."""
        v, duration = self._motion()
        return np.asarray(self.start, float) + v * min(max(0.0, t - self.t_start), duration)


@dataclass(frozen=True)
class CrossingSphere(_Translating):
    """A sphere moving in a straight line: centre ``start + velocity (t - t_start)`` for ``t >= t_start``
    (m, m/s, s); at rest at ``start`` before."""

    start: tuple[float, float, float]
    velocity: tuple[float, float, float]
    radius: float
    name: str = field(default="crossing sphere", kw_only=True)

    def _motion(self) -> tuple[np.ndarray, float]:
        return np.asarray(self.velocity, float), math.inf

    def at(self, t: float) -> Sphere:
        return Sphere(tuple(self.centre(t)), self.radius, self.name)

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
class _Sliding(_Translating):
    """A translating body going from ``start`` towards ``stop`` (m) at ``speed`` (m/s), at rest at ``stop`` once
    there: ``v = speed (stop - start) / |stop - start|`` for ``|stop - start| / speed`` s (the subclasses declare
    ``start``, ``stop`` and ``speed``)."""

    def _motion(self) -> tuple[np.ndarray, float]:
        d = np.asarray(self.stop, float) - np.asarray(self.start, float)
        span = float(np.linalg.norm(d))
        if span == 0 or self.speed == 0:
            return np.zeros(3), 0.0
        return d * (self.speed / span), span / self.speed

    @property
    def max_speed(self) -> float:
        return float(self.speed)


@dataclass(frozen=True)
class SlidingBox(_Sliding):
    """An axis-aligned box sliding from ``start`` towards ``stop`` (centres, m) at ``speed`` (m/s) from
    ``t_start`` (s), at rest at ``stop`` once it gets there (after ``|stop - start| / speed`` s)."""

    start: tuple[float, float, float]
    stop: tuple[float, float, float]
    half_extents: tuple[float, float, float]
    speed: float
    name: str = field(default="sliding box", kw_only=True)

    def at(self, t: float) -> Box:
        return Box(tuple(self.centre(t)), self.half_extents, self.name)


@dataclass(frozen=True)
class SlidingSphere(_Sliding):
    """A sphere sliding in a straight line from ``start`` towards ``stop`` (centres, m) at ``speed`` (m/s) from
    ``t_start`` (s), at rest at ``stop`` once it gets there (after ``|stop - start| / speed`` s): the centre is

        c(t) = start + speed (stop - start) / |stop - start| min(max(0, t - t_start), |stop - start| / speed)   (m)
    """

    start: tuple[float, float, float]
    stop: tuple[float, float, float]
    radius: float
    speed: float
    name: str = field(default="sliding sphere", kw_only=True)

    def at(self, t: float) -> Sphere:
        return Sphere(tuple(self.centre(t)), self.radius, self.name)


@dataclass(frozen=True, kw_only=True)
class _Falling:
    """A body hanging at ``start`` (its centre, m) until ``t_start`` (s), then falling straight down (-z) until its
    centre is at ``rest_z`` (m; it lands there and stays). Released from rest, it speeds up at ``gravity``
    (m/s^2) until it reaches ``speed`` (m/s) and keeps that speed (a drag-capped fall); ``gravity = inf`` falls
    at ``speed`` from the start. The distance fallen ``tau = t - t_start`` s after the release:

        d(tau) = gravity tau^2 / 2                                   for tau <= speed / gravity
        d(tau) = speed^2 / (2 gravity) + speed (tau - speed / gravity) after,
        capped at start_z - rest_z                                                           (m)

    so no point of the body is ever faster than ``speed``.
    """

    start: tuple[float, float, float]
    rest_z: float
    speed: float
    gravity: float = 9.81
    t_start: float = 0.0
    name: str = ""

    def __post_init__(self):
        if not (math.isfinite(self.speed) and self.speed > 0):
            raise InvalidSetting(f"a falling body needs a positive finite speed (m/s), got {self.speed!r}")
        if not self.gravity > 0:
            raise InvalidSetting(f"a falling body needs gravity > 0 m/s^2 (inf: constant speed), got {self.gravity!r}")
        if not (math.isfinite(self.rest_z) and self.rest_z <= float(self.start[2])):
            raise InvalidSetting(f"a falling body comes to rest below its start: rest_z {self.rest_z!r} m, "
                                 f"start z {self.start[2]!r} m")

    def _free_fall(self) -> tuple[float, float]:
        """``(t_c, d_c)``: the time (s) and the distance (m) of the speed-up phase."""
        if not math.isfinite(self.gravity):
            return 0.0, 0.0
        t_c = self.speed / self.gravity
        return t_c, 0.5 * self.gravity * t_c * t_c

    def fallen(self, t: float) -> float:
        """``d(t - t_start)``: how far (m) the body has fallen at time ``t`` (s)."""
        tau = max(0.0, t - self.t_start)
        t_c, d_c = self._free_fall()
        d = 0.5 * self.gravity * tau * tau if tau <= t_c else d_c + self.speed * (tau - t_c)
        return min(d, max(0.0, float(self.start[2]) - self.rest_z))

    def time_to_fall(self, height: float) -> float:
        """How long (s) after the release the body has fallen ``height`` m (before it lands): the inverse of
        ``d``."""
        t_c, d_c = self._free_fall()
        if height <= d_c:
            return math.sqrt(2.0 * height / self.gravity)
        return t_c + (height - d_c) / self.speed

    def centre(self, t: float) -> np.ndarray:
        """Where the body's centre is at time ``t`` (s), m."""
        c = np.asarray(self.start, float).copy()
        c[2] -= self.fallen(t)
        return c

    @property
    def max_speed(self) -> float:
        """Fastest motion of any point of the body, m/s (it translates): ``speed``."""
        return float(self.speed)


@dataclass(frozen=True, kw_only=True)
class FallingSphere(_Falling):
    """A sphere of ``radius`` (m) falling as :class:`_Falling` describes."""

    radius: float
    name: str = "falling sphere"

    def at(self, t: float) -> Sphere:
        return Sphere(tuple(self.centre(t)), self.radius, self.name)


@dataclass(frozen=True, kw_only=True)
class FallingBox(_Falling):
    """An axis-aligned box of ``half_extents`` (m) falling as :class:`_Falling` describes."""

    half_extents: tuple[float, float, float]
    name: str = "falling box"

    def at(self, t: float) -> Box:
        return Box(tuple(self.centre(t)), self.half_extents, self.name)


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


class ChasingSphere:
    """A sphere that chases the arm's tip: from ``start`` (m), at rest until ``t_start`` (s), then heading at
    ``speed`` (m/s) straight for where the tip is, for ``chase_distance`` m of travel, then at rest where it got.

    Its motion depends on the arm, so the world moves it as the arm moves: :meth:`follow` (called by the closed
    loop's world, :meth:`planner.world.truth.World.advance`, every period with the arm's chain points, m) moves
    the centre from its last time ``t_k`` to ``t`` by

        c(t) = c(t_k) + min(speed (t - t_k), |tip - c(t_k)|, what is left of chase_distance) (tip - c) / |tip - c|

    (time before ``t_start`` does not count, nor time before the first call: there was no tip to chase; with a
    floor at ``floor_z`` the centre stays ``radius`` above it, the step's vertical part cut off, so it rolls
    along the floor) and records it; :meth:`at` is the recorded motion,
    linear between the records (the scorer reads it after the run), at rest after the last. No point moves faster
    than ``speed``. It aims at the tip's point, not at a standoff: an arm that does not get away is reached.
    """

    def __init__(self, start, radius: float, speed: float, *, t_start: float = 0.0, chase_distance: float = 0.9,
                 floor_z: float | None = 0.0, name: str = "chasing sphere") -> None:
        c = np.asarray(start, float)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise InvalidSetting(f"ChasingSphere: start must be a finite point (x, y, z) in m, got {start!r}")
        for what, v in (("radius", radius), ("speed", speed), ("chase_distance", chase_distance)):
            if not (math.isfinite(v) and v > 0):
                raise InvalidSetting(f"ChasingSphere: {what} must be positive and finite, got {v!r}")
        if not math.isfinite(t_start):
            raise InvalidSetting(f"ChasingSphere: t_start must be a finite time in s, got {t_start!r}")
        self.start, self.radius, self.speed = tuple(float(x) for x in c), float(radius), float(speed)
        self.t_start, self.chase_distance, self.name = float(t_start), float(chase_distance), name
        self.floor_z = None if floor_z is None else float(floor_z)
        if self.floor_z is not None and self.start[2] < self.floor_z + self.radius:
            raise InvalidSetting(f"ChasingSphere: start {self.start} is below the floor (z = {self.floor_z} m) plus "
                                 f"its radius {self.radius} m")
        self.reset()

    def reset(self) -> None:
        """Forget the chase (back at ``start``, nothing recorded)."""
        self._t: list[float] = [-math.inf]
        self._c: list[np.ndarray] = [np.asarray(self.start, float)]
        self.travelled = 0.0

    reactive = True  # its motion depends on the arm (World.advance feeds it)

    def follow(self, t: float, chain_points: np.ndarray) -> None:
        """Move on to time ``t`` (s) towards the tip of ``chain_points`` ((N+1, 3), m; the tip is the last row).
        Times not after the last record are ignored (the motion is recorded once)."""
        t = float(t)
        if not t > self._t[-1]:
            return
        c = self._c[-1]
        if not math.isfinite(self._t[-1]):  # the first time the world is moved on: the chase starts here
            self._t.append(t)
            self._c.append(c)
            return
        active = max(0.0, t - max(self._t[-1], self.t_start))
        to_tip = np.asarray(chain_points, float)[-1] - c
        dist = float(np.linalg.norm(to_tip))
        step = min(self.speed * active, dist, self.chase_distance - self.travelled)
        if step > 0.0:
            move = step * to_tip / dist
            if self.floor_z is not None:  # no lower than its radius above the floor
                move[2] = max(move[2], self.floor_z + self.radius - c[2])
            c = c + move
            self.travelled += float(np.linalg.norm(move))
        self._t.append(t)
        self._c.append(c)

    def centre(self, t: float) -> np.ndarray:
        """The centre at ``t`` (s) as recorded, m (linear between records; the last one after them)."""
        ts = self._t
        if t >= ts[-1]:
            return self._c[-1].copy()
        k = int(np.searchsorted(ts, t, side="right"))  # ts[k-1] <= t < ts[k]
        if k == 0:
            return self._c[0].copy()
        t0, t1 = ts[k - 1], ts[k]
        w = 0.0 if not math.isfinite(t0) else (t - t0) / (t1 - t0)
        return (1.0 - w) * self._c[k - 1] + w * self._c[k]

    def at(self, t: float) -> Sphere:
        return Sphere(tuple(self.centre(t)), self.radius, self.name)

    @property
    def max_speed(self) -> float:
        """Fastest motion of any point, m/s: ``speed``."""
        return self.speed

    def __repr__(self) -> str:
        return (f"ChasingSphere(start={self.start}, radius={self.radius}, speed={self.speed}, t_start={self.t_start}, "
                f"chase_distance={self.chase_distance})")


#: the motion of each kind of :func:`planner.world.scenes.random_moving` (``pair``: two of the first three)
MOVING_KINDS = {"sphere": CrossingSphere, "pendulum": SwingingColumn, "box": SlidingBox, "between": SlidingSphere,
                "drop": (FallingSphere, FallingBox), "chase": ChasingSphere}
