"""The step that raises the least of several clearances: a trust-region LP on their linearisations.

An arm held among several sensed spheres has a clearance ``c(q) = min_k c_k(q)`` (m; ``c_k`` the clearance of
one link capsule to one sphere) that is not smooth where two of them are equal: the gradient of the binding
``c_k`` alone may point into another, so every step along it makes ``c`` smaller (an arm engulfed by the grown
spheres of an obstacle that keeps coming was held so, its evasion finding no move, while the obstacle came on).
The usual answer for a max-min is to ascend all the nearly binding pieces at once:

    maximise   s - LENGTH_COST |d|_1
    over       d (rad), s (m)
    subject to c_k + g_k . d >= s          for every k within ``band`` of the least,
               c_o + g_o . d >= need_o     (another clearance that may not fall below its need, optional),
               max(-step, lower - q) <= d <= min(step, upper - q)

with ``g_k`` the gradient of ``c_k`` in q (m/rad). ``band`` is how far any piece can move in the box (the largest
``step |g_k|_1``, twice): a piece further above the least cannot become the least within the step. The LP
(HiGHS, :func:`scipy.optimize.linprog`) returns ``d``; a step is an ascent to first order when ``s > c_min``.
The caller checks the true clearance at ``q + f d`` (the pieces are curved): the linear model only chooses the
direction.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linprog

__all__ = ["LENGTH_COST", "MAX_PIECES", "ascent_directions", "max_min_step"]

def ascent_directions(g_b: np.ndarray, g_o: np.ndarray) -> list[np.ndarray]:
    """The directions an evasion tries (m/rad gradients in q): ``g_b``, the binding clearance's gradient, and,
    where the other clearance's gradient ``g_o`` pulls against it (``g_b . g_o < 0``), ``g_b`` less its component
    along ``g_o`` (to first order the other clearance does not fall along it)."""
    directions = [g_b]
    dot, oo = float(g_b @ g_o), float(g_o @ g_o)
    if np.all(np.isfinite(g_o)) and dot < 0.0 and oo > 1e-18:
        p = g_b - (dot / oo) * g_o
        if float(np.max(np.abs(p))) > 1e-9:
            directions.append(p)
    return directions


#: at most this many of the nearest pieces enter the LP (the rest are further from binding)
MAX_PIECES = 64
#: the cost of the step's length in the LP, m of clearance per rad (every joint): of the steps that raise the
#: least nearly as much, the shortest (a long step that gains little dips below the clearance on its way there
#: once the pieces curve)
LENGTH_COST = 1e-3


def max_min_step(c: np.ndarray, g: np.ndarray, step: float, lower: np.ndarray, upper: np.ndarray, *,
                 other: tuple[float, np.ndarray, float] | None = None,
                 max_pieces: int = MAX_PIECES) -> tuple[np.ndarray, float] | None:
    """The LP of the module docstring.

    Args:
        c: (K,) the pieces' clearances now, m.
        g: (K, n) their gradients, m/rad.
        step: the trust region, rad (every joint).
        lower, upper: (n,) how far each joint may move down and up (``limits - q``), rad.
        other: ``(c_o, g_o, need_o)``: a clearance (m), its gradient (m/rad) and the least it may fall to (m),
            or None.
        max_pieces: the nearest pieces kept.

    Returns:
        ``(d, s)``: the step (rad) and the least linearised clearance it reaches (m), or None when no step
        raises the least to first order (or the data are not finite, or the LP fails).
    """
    c = np.asarray(c, float).ravel()
    g = np.asarray(g, float).reshape(len(c), -1)
    n = g.shape[1]
    keep = np.isfinite(c) & np.all(np.isfinite(g), axis=1)
    if not np.any(keep) or not (step > 0):
        return None
    c, g = c[keep], g[keep]
    least = float(np.min(c))
    band = 2.0 * step * float(np.max(np.sum(np.abs(g), axis=1)))
    near = np.flatnonzero(c <= least + band)
    near = near[np.argsort(c[near], kind="stable")][:max_pieces]
    # variables (d, t, s): t_j >= |d_j| carries the step's length into the cost
    k = len(near)
    eye = np.eye(n)
    a_ub = np.vstack([np.hstack([-g[near], np.zeros((k, n)), np.ones((k, 1))]),
                      np.hstack([eye, -eye, np.zeros((n, 1))]),
                      np.hstack([-eye, -eye, np.zeros((n, 1))])])
    b_ub = np.r_[c[near], np.zeros(2 * n)]
    if other is not None:
        c_o, g_o, need_o = float(other[0]), np.asarray(other[1], float).ravel(), float(other[2])
        if np.isfinite(c_o) and np.all(np.isfinite(g_o)) and np.isfinite(need_o):
            a_ub = np.vstack([a_ub, np.r_[-g_o, np.zeros(n), 0.0]])
            b_ub = np.r_[b_ub, c_o - need_o]
    lo = np.maximum(-step, np.asarray(lower, float))
    hi = np.minimum(step, np.asarray(upper, float))
    if np.any(lo > hi):
        return None
    bounds = [(float(a), float(b)) for a, b in zip(lo, hi)] + [(0.0, None)] * n + [(None, None)]
    cost = np.r_[np.zeros(n), np.full(n, LENGTH_COST), -1.0]
    res = linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs")
    if res.status != 0 or res.x is None:
        return None
    d, s = np.asarray(res.x[:n], float), float(res.x[2 * n])
    if not (s > least + 1e-9) or float(np.max(np.abs(d))) < 1e-12:
        return None
    return d, s
