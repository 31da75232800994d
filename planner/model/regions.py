"""Regions of a tracked path: where critical points are active (paper Fig. 5).

Along a path sampled at parameters ``s_0 < s_1 < ... < s_{M-1}`` (the base
angle on the paper's semicircle, rad) every waypoint ``i`` carries the number
``k_i >= 0`` of critical points active when its IK was solved. The
configuration polynomial has degree ``2 + k_i`` there (paper eqs. 1-2), so
the path falls into maximal runs of constant ``k``:

* a **free region** (paper R1, R3): ``k = 0``, parabolic IK;
* an **obstacle region** (paper R2): ``k >= 1``.

Region ``r`` covers waypoints ``first..last`` (inclusive). A **transition** is
a waypoint ``i`` with ``k_i != k_{i-1}``; its **jump** is the joint-space step
``q_i - q_{i-1}`` (rad, one entry per joint), the discontinuity of paper Fig. 6.

The critical point *appears* at ``s_on``, the parameter of the first waypoint
of an obstacle region, and *disappears* at ``s_off``, the parameter of the
first waypoint after it (the first one solved without it). With waypoint
spacing ``h`` the true switching parameters lie within ``h`` before these.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from planner.core.errors import InvalidSetting


@dataclass(frozen=True)
class Region:
    """A maximal run of waypoints with the same number of active critical points.

    Attributes:
        name: ``"R1"``, ``"R2"``, ... in path order.
        first, last: inclusive waypoint indices.
        n_critical: active critical points ``k`` in the run (degree ``2 + k``).
        s_start, s_end: parameters of the first and last waypoint (rad).
    """

    name: str
    first: int
    last: int
    n_critical: int
    s_start: float
    s_end: float

    @property
    def is_free(self) -> bool:
        return self.n_critical == 0

    @property
    def indices(self) -> np.ndarray:
        return np.arange(self.first, self.last + 1)


@dataclass(frozen=True)
class Transition:
    """Waypoint ``index`` starts a region with ``k_after`` critical points after ``k_before``.

    Attributes:
        index: first waypoint of the new region.
        s_before, s_after: parameters of waypoints ``index - 1`` and ``index`` (rad).
        k_before, k_after: active critical points on either side.
        jump: ``q[index] - q[index - 1]``, rad, one entry per joint (NaN where an IK failed).
    """

    index: int
    s_before: float
    s_after: float
    k_before: int
    k_after: int
    jump: np.ndarray

    @property
    def max_abs_jump(self) -> float:
        """Largest |jump| over the joints, rad."""
        return float(np.nanmax(np.abs(self.jump))) if np.any(np.isfinite(self.jump)) else float("nan")


def _check(s: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s = np.asarray(s, dtype=float)
    k = np.asarray(k)
    if s.ndim != 1 or k.shape != s.shape or len(s) == 0:
        raise InvalidSetting(f"s and n_critical must be 1-D of equal non-zero length, got {s.shape} and {k.shape}")
    if k.dtype.kind == "f":
        if not np.all(np.isfinite(k)) or np.any(k != np.round(k)):
            raise InvalidSetting("n_critical must hold integers")
    k = k.astype(int)
    if np.any(k < 0):
        raise InvalidSetting("n_critical must be >= 0")
    if len(s) > 1 and not np.all(np.diff(s) > 0):
        raise InvalidSetting("s must be strictly increasing")
    return s, k


def find_regions(s: np.ndarray, n_critical: np.ndarray) -> list[Region]:
    """Split the path into maximal runs of constant ``n_critical`` (see the module docstring)."""
    s, k = _check(s, n_critical)
    starts = np.concatenate([[0], np.flatnonzero(k[1:] != k[:-1]) + 1])
    ends = np.concatenate([starts[1:] - 1, [len(k) - 1]])
    return [
        Region(name=f"R{r + 1}", first=int(a), last=int(b), n_critical=int(k[a]),
               s_start=float(s[a]), s_end=float(s[b]))
        for r, (a, b) in enumerate(zip(starts, ends))
    ]


def transitions(s: np.ndarray, n_critical: np.ndarray, q: np.ndarray) -> list[Transition]:
    """Every transition of the path and the joint jump across it."""
    s, k = _check(s, n_critical)
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[0] != len(s):
        raise InvalidSetting(f"q must have shape ({len(s)}, nq), got {q.shape}")
    return [
        Transition(index=int(i), s_before=float(s[i - 1]), s_after=float(s[i]),
                   k_before=int(k[i - 1]), k_after=int(k[i]), jump=q[i] - q[i - 1])
        for i in np.flatnonzero(k[1:] != k[:-1]) + 1
    ]


def on_off(s: np.ndarray, n_critical: np.ndarray) -> list[tuple[float, float | None]]:
    """``(s_on, s_off)`` of every obstacle run: first waypoint with, and first waypoint after it without, critical points.

    ``s_off`` is None when the run lasts to the end of the path. Adjacent
    obstacle runs with different ``k`` (e.g. one then two critical points)
    are merged: this is about critical points being present at all.
    """
    s, k = _check(s, n_critical)
    active = k > 0
    out: list[tuple[float, float | None]] = []
    i, n = 0, len(s)
    while i < n:
        if active[i]:
            j = i
            while j < n and active[j]:
                j += 1
            out.append((float(s[i]), float(s[j]) if j < n else None))
            i = j
        else:
            i += 1
    return out


def region_labels(n_critical: np.ndarray) -> np.ndarray:
    """Integer labels for :class:`planner.model.trajectory.Waypoints`: 0 where free, ``r`` for the r-th obstacle run (1-based)."""
    k = np.asarray(n_critical).astype(int)
    active = k > 0
    labels = np.zeros(len(k), dtype=int)
    run = 0
    for i in range(len(k)):
        if active[i]:
            if i == 0 or not active[i - 1]:
                run += 1
            labels[i] = run
    return labels


def constant_within(q: np.ndarray, region: Region, joints: list[int] | np.ndarray, atol: float) -> bool:
    """True when every joint in ``joints`` varies by at most ``atol`` (rad) over ``region``."""
    block = np.asarray(q, dtype=float)[region.first : region.last + 1][:, list(joints)]
    if not np.all(np.isfinite(block)):
        return False
    return bool(np.all(np.ptp(block, axis=0) <= atol))
