"""The fast loop's memory of its measured configurations: a time-indexed buffer, looked up by bisection.

:class:`PoseHistory` keeps the last ``capacity`` measurements ``(t_i, q_i)`` (s, rad; ``t_i`` strictly
increasing) in two preallocated arrays of twice that length: an append writes one row, and when the arrays are
full the newest ``capacity - 1`` rows move to the front (once every ``capacity`` appends: the amortised cost of
an append is one row copy). The pose at a time ``t`` is the linear interpolation between the two measurements
around it,

    i = min{i : t_i >= t},    f = (t - t_{i-1}) / (t_i - t_{i-1}),    q(t) = (1 - f) q_{i-1} + f q_i,

clamped to the first (``t <= t_0``) and the last (``t > t_last``) measurement; :meth:`PoseHistory.at` does it
for many times at once (one ``searchsorted``, one vectorised interpolation), with the same floating-point
operations, row by row, as the scalar formula.
"""

from __future__ import annotations

import numpy as np

from planner.core.errors import InvalidSetting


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
        ts, qs = self._t[self._lo:self._hi], self._q[self._lo:self._hi]
        x = np.asarray(times, float).reshape(-1)
        i = np.searchsorted(ts, x, side="left")
        out = np.empty((len(x), qs.shape[1]))
        if len(x) <= 4:  # a few readings (the usual step): row by row is cheaper than the masks below
            for r, (xr, ir) in enumerate(zip(x.tolist(), i.tolist())):
                if ir <= 0:
                    out[r] = qs[0]
                elif ir >= n:
                    out[r] = qs[-1]
                else:
                    ta, tb = float(ts[ir - 1]), float(ts[ir])
                    f = 0.0 if tb <= ta else (xr - ta) / (tb - ta)
                    out[r] = (1 - f) * qs[ir - 1] + f * qs[ir]
            return out
        first, last = i <= 0, i >= n
        out[first] = qs[0]
        out[last] = qs[-1]
        mid = ~(first | last)
        if np.any(mid):
            j = i[mid]
            ta, tb = ts[j - 1], ts[j]
            dt = tb - ta
            f = np.divide(x[mid] - ta, dt, out=np.zeros_like(dt), where=dt > 0)
            out[mid] = (1 - f)[:, None] * qs[j - 1] + f[:, None] * qs[j]
        return out


__all__ = ["PoseHistory"]
