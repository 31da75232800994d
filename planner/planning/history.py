"""The fast loop's memory of its measured configurations: a time-indexed buffer, looked up by bisection.

:class:`PoseHistory` keeps the last ``capacity`` measurements ``(t_i, q_i)`` (s, rad; ``t_i`` strictly
increasing) in two preallocated arrays of twice that length: an append writes one row, and when the arrays are
full the newest ``capacity - 1`` rows move to the front (once every ``capacity`` appends: the amortised cost of
an append is one row copy). The pose at a time ``t`` is the linear interpolation between the two measurements
around it,

    i = min{i : t_i >= t},    f = (t - t_{i-1}) / (t_i - t_{i-1}),    q(t) = (1 - f) q_{i-1} + f q_i,

clamped to the first (``t <= t_0``) and the last (``t > t_last``) measurement; :meth:`PoseHistory.at` does it
for many times at once in one compiled pass (a bisection and the interpolation per time: the fast loop asks
for a few every period), with the same floating-point operations as the scalar formula and NumPy's
``searchsorted`` order (a NaN time after every measurement).
"""

from __future__ import annotations

import math

import numpy as np

from planner.core.errors import InvalidSetting
from planner.core.jit import jit


@jit
def _at_kernel(ts, qs, x, out):  # pragma: no cover - numba
    """``out[r]``: the pose at ``x[r]`` (s) from the measurements ``ts`` (n,) s, ``qs`` (n, nq) rad (module
    docstring), ``i`` as ``np.searchsorted(ts, x[r], side="left")``."""
    n = ts.shape[0]
    for r in range(x.shape[0]):
        xr = x[r]
        if math.isnan(xr):
            i = n
        else:
            lo, hi = 0, n
            while lo < hi:
                mid = (lo + hi) // 2
                if ts[mid] < xr:
                    lo = mid + 1
                else:
                    hi = mid
            i = lo
        if i <= 0:
            out[r, :] = qs[0]
        elif i >= n:
            out[r, :] = qs[n - 1]
        else:
            ta, tb = ts[i - 1], ts[i]
            f = 0.0 if tb <= ta else (xr - ta) / (tb - ta)
            for j in range(qs.shape[1]):
                out[r, j] = (1 - f) * qs[i - 1, j] + f * qs[i, j]


_COMPILED: list[bool] = []


class PoseHistory:
    """The last ``capacity`` measured configurations of an arm with ``nq`` joints (module docstring)."""

    __slots__ = ("capacity", "_t", "_q", "_lo", "_hi")

    def __init__(self, nq: int, capacity: int = 400):
        if int(capacity) != capacity or capacity < 1:
            raise InvalidSetting(f"PoseHistory capacity must be a positive integer, got {capacity!r}")
        self.capacity = int(capacity)
        self._t = np.empty(2 * self.capacity)
        self._q = np.empty((2 * self.capacity, int(nq)))
        self._lo = self._hi = 0
        if not _COMPILED:  # compiled (or loaded from the disk cache) here, not in a control step
            _at_kernel(np.zeros(1), np.zeros((1, 1)), np.zeros(1), np.zeros((1, 1)))
            _COMPILED.append(True)

    def __len__(self) -> int:
        return self._hi - self._lo

    def clear(self) -> None:
        self._lo = self._hi = 0

    @property
    def oldest(self) -> float | None:
        """Time of the oldest measurement kept, s (None: empty)."""
        return float(self._t[self._lo]) if self._hi > self._lo else None

    @property
    def newest(self) -> float | None:
        """Time of the newest measurement, s (None: empty)."""
        return float(self._t[self._hi - 1]) if self._hi > self._lo else None

    def append(self, t: float, q: np.ndarray) -> None:
        """Add the measurement ``q`` (rad) at ``t`` (s, later than every one kept; the caller checks)."""
        if self._hi == len(self._t):
            keep = self.capacity - 1
            self._t[:keep] = self._t[self._hi - keep:self._hi]
            self._q[:keep] = self._q[self._hi - keep:self._hi]
            self._lo, self._hi = 0, keep
        self._t[self._hi] = t
        self._q[self._hi] = q
        self._hi += 1
        if self._hi - self._lo > self.capacity:
            self._lo += 1

    def at(self, times: np.ndarray) -> np.ndarray:
        """The interpolated configurations (len(times), nq), rad, at ``times`` (s; module docstring)."""
        n = self._hi - self._lo
        if n == 0:
            raise InvalidSetting("the pose history is empty")
        x = np.ascontiguousarray(times, dtype=float).reshape(-1)
        out = np.empty((len(x), self._q.shape[1]))
        _at_kernel(self._t[self._lo:self._hi], self._q[self._lo:self._hi], x, out)
        return out


__all__ = ["PoseHistory"]
