"""Known geometry: what the planner may know besides its echoes (docs/design.md section 2b).

Declared up front, never sensed:

* the **floor** (or table) plane ``z = floor_z`` the base stands on: no link
  may come closer to it than the margin, ``z_j >= floor_z + r_link + margin``
  at every joint and the tip (the links are straight segments, so the joints
  bound the whole chain);
* the arm's own **base**: a vertical capsule on the base axis from the floor
  up to ``base_top`` with radius ``base_radius`` (m). The first link is
  attached above it; its far joint and every later link must clear the base
  by the margin (``|p - seg| - base_radius - r_link >= margin``);
* **mapped obstacles** the user declares: capsules ``(A, B, r)`` (objects with
  ``capsule()`` or tuples), cleared by every link.

:meth:`KnownGeometry.chain_clearance` is the exact check (m) used to decide
whether a waypoint is ``ok``; :meth:`point_clearance` tells whether an echo
is explained by known geometry (the floor seen by a downward sensor).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.model.obstacles import capsule_parameters, check_extent
from planner.core.errors import InvalidSetting


def _point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances (m) from points p (n, 3) to one segment [a, b]."""
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-24), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def _segment_segment(a0, a1, b0, b1, samples: int = 17) -> float:
    """Distance (m) between two segments, by sampling the first densely and projecting on the second."""
    f = np.linspace(0.0, 1.0, samples)[:, None]
    return float(np.min(_point_segment(a0 + f * (a1 - a0), b0, b1)))


def _links_segment(P: np.ndarray, b0, b1, samples: int = 17) -> float:
    """:func:`_segment_segment` of every link ``P[j] -> P[j+1]`` against one segment at once (m)."""
    if len(P) < 2:
        return math.inf
    f = np.linspace(0.0, 1.0, samples)[None, :, None]
    pts = (P[:-1, None, :] + f * (P[1:] - P[:-1])[:, None, :]).reshape(-1, 3)
    return float(np.min(_point_segment(pts, b0, b1)))


@dataclass(frozen=True)
class KnownGeometry:
    """Floor, base and mapped obstacles (module docstring). Lengths in m.

    Attributes:
        floor_z: height of the floor plane (None: no floor).
        base_radius: radius of the base capsule (0: no base body).
        base_top: height of the top of the base capsule's axis (None: 0.6 x the shoulder height).
        mapped: capsules ``(A, B, r)`` of mapped obstacles.
    """

    floor_z: float | None = 0.0
    base_radius: float = 0.04
    base_top: float | None = None
    mapped: tuple = ()

    def __post_init__(self):
        if self.floor_z is not None and not math.isfinite(self.floor_z):
            raise InvalidSetting("floor_z must be finite or None")
        if not (math.isfinite(self.base_radius) and self.base_radius >= 0):
            raise InvalidSetting("base_radius must be a finite length >= 0")
        if self.base_top is not None and not math.isfinite(self.base_top):
            raise InvalidSetting("base_top must be finite or None")
        # the NLPs' smooth distances square these: refuse what would overflow (planner.model.obstacles.MAX_EXTENT)
        check_extent([v for v in (self.floor_z, self.base_radius, self.base_top) if v is not None], "known geometry")
        self.mapped_capsules()

    def base_segment(self, shoulder_height: float) -> tuple[np.ndarray, np.ndarray] | None:
        if self.base_radius <= 0:
            return None
        top = 0.6 * shoulder_height if self.base_top is None else float(self.base_top)
        bottom = 0.0 if self.floor_z is None else float(self.floor_z)
        return np.array([0.0, 0.0, bottom]), np.array([0.0, 0.0, max(top, bottom)])

    def mapped_capsules(self) -> np.ndarray:
        return capsule_parameters(list(self.mapped)) if self.mapped else np.zeros((7, 0))

    def chain_clearance(self, chain_points: np.ndarray, link_radius: float, shoulder_height: float) -> dict[str, float]:
        """Clearance (m) of the chain ``(N+1, 3)`` to the floor, the base and the mapped obstacles."""
        P = np.asarray(chain_points, float)
        out = {"floor": math.inf, "base": math.inf, "mapped": math.inf}
        if self.floor_z is not None:
            out["floor"] = float(np.min(P[1:, 2]) - self.floor_z - link_radius)
        seg = self.base_segment(shoulder_height)
        if seg is not None and len(P) > 1:
            d = min(float(_point_segment(P[1:2], *seg)[0]), _links_segment(P[1:], *seg))
            out["base"] = d - self.base_radius - link_radius
        caps = self.mapped_capsules()
        for o in range(caps.shape[1]):
            A, B, r = caps[0:3, o], caps[3:6, o], caps[6, o]
            d = _links_segment(P, A, B)
            out["mapped"] = min(out["mapped"], d - r - link_radius)
        return out

    def min_clearance(self, chain_points: np.ndarray, link_radius: float, shoulder_height: float) -> float:
        return min(self.chain_clearance(chain_points, link_radius, shoulder_height).values())

    def point_clearance(self, points: np.ndarray, shoulder_height: float | None = None) -> np.ndarray:
        """Distance (m) of world points (n, 3) to the known surfaces (floor and mapped obstacles)."""
        P = np.atleast_2d(np.asarray(points, float))
        d = np.full(len(P), np.inf)
        if self.floor_z is not None:
            d = np.minimum(d, P[:, 2] - self.floor_z)
        caps = self.mapped_capsules()
        for o in range(caps.shape[1]):
            d = np.minimum(d, _point_segment(P, caps[0:3, o], caps[3:6, o]) - caps[6, o])
        return d
