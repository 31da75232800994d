"""Task paths for the end effector.

The paper's task (Figs. 4-5) is a horizontal semicircle centred on the base
axis, swept by the base angle ``theta_0`` from -90 to +90 degrees:

    p(theta) = (R cos(theta), R sin(theta), z)        R in m, z in m, theta in rad.

A path maps a scalar parameter ``s`` (here the base angle, rad) to a point
and measures how far arbitrary points lie from it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
            raise ValueError(f"radius must be positive, got {self.radius}")
        if not np.isfinite(self.height):
            raise ValueError("height must be finite")
        if not self.stop > self.start:
            raise ValueError("stop must be greater than start")

    def point(self, s: float | np.ndarray) -> np.ndarray:
        """Point(s) of the path at azimuth ``s`` (rad); shape (3,) or (K, 3)."""
        s = np.asarray(s, dtype=float)
        pts = np.stack([self.radius * np.cos(s), self.radius * np.sin(s), np.full_like(s, self.height)], axis=-1)
        return pts

    def samples(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``n`` equally spaced parameters from start to stop and their points."""
        if n < 2:
            raise ValueError("need at least 2 samples")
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
