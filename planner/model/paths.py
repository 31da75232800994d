"""Task paths for the end effector.

The paper's task (Figs. 4-5) is a horizontal semicircle centred on the base
axis, swept by the base angle ``theta_0`` from -90 to +90 degrees:

    p(theta) = (R cos(theta), R sin(theta), z)        R in m, z in m, theta in rad.

A path maps a scalar parameter ``s`` (here the base angle, rad) to a point
and measures how far arbitrary points lie from it: :class:`TaskPath` is what
the planner, the controller, the smoothers and the metrics need from one;
:class:`ParametricPath` gives a new path its sampling and deviation from its
``point`` alone.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from planner.core.errors import InvalidSetting


@runtime_checkable
class TaskPath(Protocol):
    """A task path for the end effector: the protocol every user of a path relies on.

    * ``start``, ``stop``: the parameter's range; the path runs from ``point(start)`` to ``point(stop)``.
      The planner's nominal timing treats the parameter as the base angle in rad
      (:func:`planner.planning.settings.nominal_dt`: ``seconds_per_degree`` per degree of ``s``).
    * ``point(s)``: the point(s) at parameter(s) ``s``, m: shape (3,) for a scalar, (K, 3) for K values.
      :mod:`planner.smoothing.trajopt` also calls it on a CasADi symbol (a semicircle it builds itself).
    * ``samples(n)``: ``n`` parameters from ``start`` to ``stop`` and their points.
    * ``deviation(points)``: distance (m) from each point (K, 3) to the path, (K,).
    """

    start: float
    stop: float

    def point(self, s: float | np.ndarray) -> np.ndarray: ...

    def samples(self, n: int) -> tuple[np.ndarray, np.ndarray]: ...

    def deviation(self, points: np.ndarray) -> np.ndarray: ...


class ParametricPath(abc.ABC):
    """A :class:`TaskPath` from its ``point`` alone: a subclass defines ``start``, ``stop`` and ``point``.

    :meth:`samples` spaces the parameter evenly; :meth:`deviation` measures the distance to the polyline
    through ``resolution + 1`` evenly spaced points (exact up to the chord error of that polyline).
    """

    start: float
    stop: float
    #: segments of the polyline :meth:`deviation` measures against
    resolution: int = 1000

    @abc.abstractmethod
    def point(self, s: float | np.ndarray) -> np.ndarray:
        """Point(s) of the path at ``s``; shape (3,) or (K, 3), m."""

    def samples(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``n`` equally spaced parameters from start to stop and their points."""
        if n < 2:
            raise InvalidSetting("need at least 2 samples")
        s = np.linspace(self.start, self.stop, n)
        return s, np.asarray(self.point(s), dtype=float)

    def deviation(self, points: np.ndarray) -> np.ndarray:
        """Distance (m) from each point (K, 3) to the path's polyline (class docstring)."""
        return polyline_distance(points, np.asarray(self.point(np.linspace(self.start, self.stop,
                                                                            int(self.resolution) + 1)), float))


def polyline_distance(points: np.ndarray, vertices: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Distance (m) from each point (K, 3) to the polyline through ``vertices`` (V, 3), (K,)."""
    p = np.atleast_2d(np.asarray(points, dtype=float))
    a, b = vertices[:-1], vertices[1:]
    ab = b - a
    L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    out = np.empty(len(p))
    for i in range(0, len(p), chunk):
        ap = p[i:i + chunk, None, :] - a[None, :, :]  # (k, V-1, 3)
        t = np.clip(np.einsum("kij,ij->ki", ap, ab) / L2, 0.0, 1.0)
        d = ap - t[..., None] * ab[None, :, :]
        out[i:i + chunk] = np.sqrt(np.min(np.einsum("kij,kij->ki", d, d), axis=1))
    return out


@dataclass(frozen=True)
class SemicirclePath:
    """Horizontal arc of radius ``radius`` (m) at height ``height`` (m), centred on the base.

    The parameter is the azimuth ``s`` in rad, from ``start`` to ``stop``.
    """

    radius: float
    height: float
    start: float = -np.pi / 2
    stop: float = np.pi / 2

    def __post_init__(self) -> None:
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise InvalidSetting(f"radius must be positive, got {self.radius}")
        if not np.isfinite(self.height):
            raise InvalidSetting("height must be finite")
        if not self.stop > self.start:
            raise InvalidSetting("stop must be greater than start")

    def point(self, s: float | np.ndarray) -> np.ndarray:
        """Point(s) of the path at azimuth ``s`` (rad); shape (3,) or (K, 3)."""
        s = np.asarray(s, dtype=float)
        pts = np.stack([self.radius * np.cos(s), self.radius * np.sin(s), np.full_like(s, self.height)], axis=-1)
        return pts

    def samples(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``n`` equally spaced parameters from start to stop and their points."""
        if n < 2:
            raise InvalidSetting("need at least 2 samples")
        s = np.linspace(self.start, self.stop, n)
        return s, self.point(s)

    def deviation(self, points: np.ndarray) -> np.ndarray:
        """Euclidean distance (m) from each point (K, 3) to the arc.

        The nearest point of a full circle is the radial projection; points
        whose azimuth lies outside [start, stop] are measured to the nearer
        end point instead.
        """
        p = np.atleast_2d(np.asarray(points, dtype=float))
        az = np.arctan2(p[:, 1], p[:, 0])
        rho = np.hypot(p[:, 0], p[:, 1])
        on_arc = np.sqrt((rho - self.radius) ** 2 + (p[:, 2] - self.height) ** 2)
        ends = self.point(np.array([self.start, self.stop]))
        to_ends = np.min(np.linalg.norm(p[:, None, :] - ends[None, :, :], axis=2), axis=1)
        inside = (az >= self.start - 1e-12) & (az <= self.stop + 1e-12)
        return np.where(inside, on_arc, to_ends)
