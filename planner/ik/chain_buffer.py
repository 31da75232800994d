"""The flat float64 buffer the structured solver's kernels share (one per solver, no allocation per solve).

Offsets from the start::

    0..4   cfg  = (h, tol, max_iter, delta, limit_tol)      shoulder height (m), Newton tolerance (m),
                                                            iterations, minimum X step (m), limit slack (rad)
    5..8   info = (status, iterations, residual, dx_min)     of the last solve (m for the last two)
    9..15  checks of the last :func:`planner.ik.chain_check.pinocchio_check`
    16     1.0 when the work area holds the chain of the last converged q
    17..18 (ee_tolerance, shape_tolerance) of the acceptance (m)
    19     1.0 when the last :func:`~planner.ik.chain_check.pinocchio_check` accepted the candidate
    then   L (N) | lower limits (N+1) | upper limits (N+1) | last q (N+1) | x = (q, a) (N+1+K+1)
           | xn, zn (K) | I, Nc (K+1) | work (K (K+1)) | X, Z, P, dP, Nv, Xt (N+1) | c, alpha, beta (N)

with ``N`` links and ``K = k + 2`` interpolation nodes (shoulder, target, ``k`` critical points).
"""

from __future__ import annotations

from planner.core.jit import jit

HEADER = 20


@jit
def offsets(n, k):
    """``(L, lower, upper, q_last, x, work_area, total)`` offsets of the buffer for N = n, k critical points."""
    K = k + 2
    o_L = HEADER
    o_lo = o_L + n
    o_hi = o_lo + n + 1
    o_ql = o_hi + n + 1
    o_x = o_ql + n + 1
    o_w = o_x + n + 1 + K + 1
    total = o_w + 2 * K + 2 * (K + 1) + K * (K + 1) + 6 * (n + 1) + 3 * n
    return o_L, o_lo, o_hi, o_ql, o_x, o_w, total
