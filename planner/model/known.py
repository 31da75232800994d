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

from planner.core.jit import jit
from planner.model.geometry import SEGMENT_SAMPLES, links_segment_min, point_segment, point_segment_distances
from planner.model.obstacles import capsule_parameters, check_extent
from planner.core.errors import InvalidSetting


_ORIGIN = np.zeros(3)


@jit
def _chain_clearance(P, r_link, has_floor, floor_z, has_base, a, b, base_r, caps, samples):  # pragma: no cover
    """``(floor, base, mapped)`` clearances (m) of :meth:`KnownGeometry.chain_clearance`; inf where absent."""
    n = P.shape[0]
    floor = math.inf
    if has_floor and n > 1:
        for j in range(1, n):
            floor = min(floor, P[j, 2] - floor_z - r_link)
    base = math.inf
    if has_base and n > 1:
        d = min(point_segment(P[1, 0], P[1, 1], P[1, 2], a[0], a[1], a[2], b[0], b[1], b[2]),
                links_segment_min(P, 1, a, b, samples))
        base = d - base_r - r_link
    mapped = math.inf
    for o in range(caps.shape[0]):
        mapped = min(mapped, links_segment_min(P, 0, caps[o, 0:3], caps[o, 3:6], samples) - caps[o, 6] - r_link)
    return floor, base, mapped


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
        object.__setattr__(self, "_caps_rows", np.ascontiguousarray(self.mapped_capsules().T))

    def base_segment(self, shoulder_height: float) -> tuple[np.ndarray, np.ndarray] | None:
        if self.base_radius <= 0:
            return None
        top = 0.6 * shoulder_height if self.base_top is None else float(self.base_top)
        bottom = 0.0 if self.floor_z is None else float(self.floor_z)
        return np.array([0.0, 0.0, bottom]), np.array([0.0, 0.0, max(top, bottom)])

    def mapped_capsules(self) -> np.ndarray:
        return capsule_parameters(list(self.mapped)) if self.mapped else np.zeros((7, 0))

    def chain_clearance(self, chain_points: np.ndarray, link_radius: float, shoulder_height: float) -> dict[str, float]:
        """Clearance (m) of the chain ``(N+1, 3)`` to the floor, the base and the mapped obstacles: the floor
        ``min_j z_j - floor_z - r_link`` over the joints after the shoulder; the base, the shoulder's far joint
        and links 2..N against the base segment; each mapped capsule against every link; links sampled at
        :data:`planner.model.geometry.SEGMENT_SAMPLES` points (one compiled pass, :func:`_chain_clearance`)."""
        P = np.ascontiguousarray(chain_points, dtype=float).reshape(-1, 3)
        seg = self.base_segment(shoulder_height)
        a, b = seg if seg is not None else (_ORIGIN, _ORIGIN)
        floor, base, mapped = _chain_clearance(P, float(link_radius), self.floor_z is not None,
                                               0.0 if self.floor_z is None else float(self.floor_z),
                                               seg is not None, a, b, float(self.base_radius),
                                               self._capsules(), SEGMENT_SAMPLES)
        return {"floor": floor, "base": base, "mapped": mapped}

    def _capsules(self) -> np.ndarray:
        """The mapped capsules as contiguous rows ``(A, B, r)`` (n, 7), built once (in ``__post_init__``, or here
        for an instance unpickled from before it kept them)."""
        caps = self.__dict__.get("_caps_rows")
        if caps is None:
            caps = np.ascontiguousarray(self.mapped_capsules().T)
            object.__setattr__(self, "_caps_rows", caps)
        return caps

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
            d = np.minimum(d, point_segment_distances(P, caps[0:3, o], caps[3:6, o]) - caps[6, o])
        return d

