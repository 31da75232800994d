"""A small dense strictly convex QP, solved by the dual active-set method of Goldfarb and Idnani.

The structured clearance SQP (:mod:`planner.ik.clearance_sqp`) solves, at every iterate, a QP in a handful of
variables (the free coefficients and one slack) with up to a few hundred rows. This kernel solves

    minimise    1/2 x^T H x + f^T x
    subject to  lo_i <= c_i^T x <= hi_i,    i = 1..m    (lo_i < hi_i; +-inf, or beyond +-1e29, for none)

with ``H`` (n, n) symmetric positive definite, inside compiled code (no call back into Python per SQP
iteration). **Method.** With the Cholesky factor ``H = L L^T`` and ``y = L^T x`` the problem is the
least-distance problem ``min 1/2 |y|^2 + g^T y``, ``g = L^{-1} f``, over the rows ``a_i = L^{-1} c_i``; its
unconstrained minimiser is ``y0 = -g``. Each two-sided row is two one-sided constraints ``s a_i^T y >= b``.
From ``y0`` and an empty active set ``W`` (linearly independent normals ``N``), repeat: take the most
violated constraint ``p`` (slack over ``|a_p|``); if none is violated by more than ``TOL``, ``y`` is optimal.
Else step along ``z = (I - N (N^T N)^{-1} N^T) n_p`` (the primal direction, in the null space of ``W``) with
the multipliers of ``W`` moving by ``-t r``, ``r = (N^T N)^{-1} N^T n_p``: the full step
``t2 = -slack_p / (z^T n_p)`` makes ``p`` active and adds it; a multiplier reaching zero first (the partial
step ``t1 = min u_j / r_j`` over ``r_j > 0``) drops its constraint and the step goes on. ``z = 0`` with no
multiplier to drop proves the problem infeasible. Every addition raises the dual objective strictly, so the
method ends (Goldfarb and Idnani, Math. Programming 27, 1983); the active set never exceeds ``n`` rows, and
the projections are recomputed from the Gram matrix ``N^T N`` of at most ``n x n`` (n is a handful here).
"""

from __future__ import annotations

import math

import numpy as np

from planner.core.jit import jit

#: the answer is optimal (every constraint within TOL)
QP_OPTIMAL = 1
#: the constraints admit no point
QP_INFEASIBLE = -1
#: H is not positive definite (its Cholesky factorisation broke down)
QP_NOT_CONVEX = -2
#: the iteration limit (never reached on a well-posed problem)
QP_MAX_ITER = -3
#: a constraint violated by at most this (its slack over |a_i|, in the units of ``y``) counts as held
TOL = 1e-12
#: bounds beyond this magnitude are absent
INF = 1e29


@jit
def _cholesky(H, L):
    """``H = L L^T`` into ``L`` (lower); False when ``H`` is not positive definite."""
    n = H.shape[0]
    for i in range(n):
        for j in range(i + 1):
            s = H[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if not (s > 0.0):
                    return False
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
        for j in range(i + 1, n):
            L[i, j] = 0.0
    return True


@jit
def _forward(L, b, out):
    """``out = L^{-1} b`` (``L`` lower triangular)."""
    n = L.shape[0]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * out[k]
        out[i] = s / L[i, i]


@jit
def dual_qp(H, f, C, lo, hi, x):
    """Solve the QP of the module docstring into ``x`` (n,); returns ``(status, iterations)`` (the ``QP_*``
    codes). ``H`` (n, n), ``f`` (n,), ``C`` (m, n), ``lo``, ``hi`` (m,)."""
    n = H.shape[0]
    m = C.shape[0]
    L = np.zeros((n, n))
    if not _cholesky(H, L):
        return QP_NOT_CONVEX, 0
    y = np.zeros(n)
    _forward(L, f, y)
    for i in range(n):
        y[i] = -y[i]
    A = np.zeros((m, n))
    norm = np.zeros(m)
    for i in range(m):
        _forward(L, C[i], A[i])
        s = 0.0
        for k in range(n):
            s += A[i, k] * A[i, k]
        norm[i] = math.sqrt(s)
    active = np.zeros(2 * m, np.bool_)
    W = np.zeros(n, np.int64)  # active constraints: k < m is row k from below, k >= m row k - m from above
    u = np.zeros(n)  # their multipliers
    q = 0
    npv = np.zeros(n)
    G = np.zeros((n, n))
    Lg = np.zeros((n, n))
    rhs = np.zeros(n)
    r = np.zeros(n)
    tmp = np.zeros(n)
    z = np.zeros(n)
    it = 0
    max_it = 10 * (2 * m + n) + 50
    optimal = False
    while it < max_it:
        it += 1
        # the most violated constraint
        p = -1
        worst = -TOL
        for k in range(2 * m):
            if active[k]:
                continue
            i = k if k < m else k - m
            if norm[i] == 0.0:
                continue
            if k < m:
                b = lo[i]
                if b < -INF:
                    continue
                sg = 1.0
            else:
                b = -hi[i]
                if b < -INF:
                    continue
                sg = -1.0
            ay = 0.0
            for j in range(n):
                ay += A[i, j] * y[j]
            sl = (sg * ay - b) / norm[i]
            if sl < worst:
                worst = sl
                p = k
        if p < 0:
            optimal = True
            break
        ip = p if p < m else p - m
        sg = 1.0 if p < m else -1.0
        bp = lo[ip] if p < m else -hi[ip]
        for j in range(n):
            npv[j] = sg * A[ip, j]
        up = 0.0
        added = False
        while it < max_it:
            it += 1
            # r = (N^T N)^{-1} N^T n_p and z = n_p - N r
            for a in range(q):
                ka = W[a]
                ia = ka if ka < m else ka - m
                sa = 1.0 if ka < m else -1.0
                s = 0.0
                for j in range(n):
                    s += sa * A[ia, j] * npv[j]
                rhs[a] = s
                for c in range(q):
                    kc = W[c]
                    ic = kc if kc < m else kc - m
                    sc = 1.0 if kc < m else -1.0
                    s = 0.0
                    for j in range(n):
                        s += A[ia, j] * A[ic, j]
                    G[a, c] = sa * sc * s
            if q > 0:
                if not _cholesky(G[:q, :q], Lg[:q, :q]):
                    return QP_INFEASIBLE, it  # dependent active normals: cannot happen in exact arithmetic
                _forward(Lg[:q, :q], rhs[:q], tmp[:q])
                for a in range(q - 1, -1, -1):  # back substitution with L^T
                    s = tmp[a]
                    for c in range(a + 1, q):
                        s -= Lg[c, a] * r[c]
                    r[a] = s / Lg[a, a]
            for j in range(n):
                z[j] = npv[j]
            for a in range(q):
                ka = W[a]
                ia = ka if ka < m else ka - m
                sa = 1.0 if ka < m else -1.0
                for j in range(n):
                    z[j] -= r[a] * sa * A[ia, j]
            zz = 0.0
            nn = 0.0
            for j in range(n):
                zz += z[j] * npv[j]
                nn += npv[j] * npv[j]
            t1 = math.inf
            drop = -1
            for a in range(q):
                if r[a] > 1e-14:
                    ratio = u[a] / r[a]
                    if ratio < t1:
                        t1 = ratio
                        drop = a
            t2 = math.inf
            if zz > 1e-12 * nn:
                ay = 0.0
                for j in range(n):
                    ay += npv[j] * y[j]
                t2 = max(0.0, -(ay - bp) / zz)
            t = min(t1, t2)
            if t == math.inf:
                return QP_INFEASIBLE, it
            for a in range(q):
                u[a] -= t * r[a]
            up += t
            if t2 < math.inf:
                for j in range(n):
                    y[j] += t * z[j]
            if t2 <= t1:
                W[q] = p
                u[q] = up
                active[p] = True
                q += 1
                added = True
                break
            # drop the constraint whose multiplier reached zero, and go on towards p
            active[W[drop]] = False
            for a in range(drop, q - 1):
                W[a] = W[a + 1]
                u[a] = u[a + 1]
            q -= 1
        if not added:
            return QP_MAX_ITER, it
    if not optimal:
        return QP_MAX_ITER, it
    # x = L^{-T} y
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]
    return QP_OPTIMAL, it
