"""Moving obstacles: where each obstacle of a moving world is at time ``t``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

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
class SlidingBox(_Translating):
    """An axis-aligned box sliding from ``start`` towards ``stop`` (centres, m) at ``speed`` (m/s) from
    ``t_start`` (s), at rest at ``stop`` once it gets there (after ``|stop - start| / speed`` s)."""

    start: tuple[float, float, float]
    stop: tuple[float, float, float]
    half_extents: tuple[float, float, float]
    speed: float
    name: str = field(default="sliding box", kw_only=True)

    def _motion(self) -> tuple[np.ndarray, float]:
        d = np.asarray(self.stop, float) - np.asarray(self.start, float)
        span = float(np.linalg.norm(d))
        if span == 0 or self.speed == 0:
            return np.zeros(3), 0.0
        return d * (self.speed / span), span / self.speed

    def at(self, t: float) -> Box:
        return Box(tuple(self.centre(t)), self.half_extents, self.name)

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
