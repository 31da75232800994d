"""Structured O(N) Newton solver for the square polynomial-shape IK system.

The square system of :mod:`planner.ik.polynomial` (``extra_degree = 0``, no
clearance obstacles) has a structure a generic rootfinder does not see. In
the arm plane of azimuth ``q0 = atan2(y*, x*)`` (rad) the curves through the
shoulder ``(0, 0)``, the target ``(X*, Z*)`` (m) and the ``k`` projected
critical points ``(X_ci, Z_ci)`` (m) form the one-parameter family
(:class:`planner.model.shape.PolynomialFamily`)::

    P_s(X) = I(X) + s N(X),     N(X) = X (X - X*) prod_i (X - X_ci),

with ``I`` the degree ``k + 1`` interpolant of those nodes and ``s``
(m^-(k+1)) the leading coefficient of the degree ``m = k + 2`` polynomial.
Put joint ``j`` at ``(X_j, P_s(X_j))``, ``X_0 = 0`` (shoulder) and
``X_N = X*`` (tip). Every equality of the NLP (tip on the target, shoulder
and joints and tip on the curve, curve through every critical point) then
holds by construction except the link lengths ``L_j`` (m)::

    c_j(X_{j-1}, X_j, s) = hypot(X_j - X_{j-1}, P_s(X_j) - P_s(X_{j-1})) - L_j = 0,   j = 1..N

``N`` equations in the ``N`` unknowns ``(X_1 .. X_{N-1}, s)``. Equation
``j`` involves only ``X_{j-1}``, ``X_j`` and ``s``, so the Jacobian is a
lower bidiagonal ``N x (N-1)`` block plus one dense column. With the unit
link direction ``u_j = (dX_j, dZ_j) / |.|``::

    a_j = dc_j/dX_j     =  u_j . (1, P_s'(X_j))
    b_j = dc_j/dX_{j-1} = -u_j . (1, P_s'(X_{j-1}))
    g_j = dc_j/ds       =  u_jz (N(X_j) - N(X_{j-1}))

A Newton step ``J (dX, ds) = -c`` is one forward sweep writing
``dX_j = alpha_j + beta_j ds``::

    alpha_j = (-c_j - b_j alpha_{j-1}) / a_j,   beta_j = (-g_j - b_j beta_{j-1}) / a_j,   j = 1..N-1
    ds = (-c_N - b_N alpha_{N-1}) / (g_N + b_N beta_{N-1})

(``alpha_0 = beta_0 = 0``): O(N) operations and memory. The step is damped
by halving until ``max_j |c_j|`` decreases. The joint angles follow from the
link elevations ``phi_j = atan2(dZ_j, dX_j)``: ``q_j = -(phi_j - phi_{j-1})``
(``phi_0 = 0``; pitch joints turn about +Y so a positive angle lowers the
link) and ``q0 = atan2(y*, x*)``.

The start is a chain (warm: the previous solution or ``q_init``; cold: the
arc of :func:`planner.ik.polynomial.initial_guess`): its in-plane joints
``(X_j, Z_j)`` with ``X`` rescaled so that ``X_N = X*``, and the least-squares
``s = sum N_j (Z_j - I_j) / sum N_j^2`` over the interior joints.

Newton converges to the root its start lies in the basin of; nothing here
minimises the NLP's continuity objective, and the inequalities (``X_j - X_{j-1}
>= delta`` m, joint limits) are only checked. The caller falls back to the
interior-point NLP whenever the sweep breaks down (a vanishing pivot: a link
circle tangent to the curve), the iteration does not converge, an
inequality fails, or the Pinocchio check rejects the answer.

The kernels are compiled with numba when it is importable (set
``POLYSHAPE_NO_NUMBA=1`` to force the interpreted path), and the machine
code is cached in :func:`planner.core.cache.cache_dir` ``/numba``; otherwise the
same functions run as plain Python (identical results, slower).
"""

from __future__ import annotations

import math
import os

import numpy as np
import pinocchio as pin

from robots.arm import Arm
from planner.core.errors import InvalidSetting

try:  # pragma: no cover - exercised by whichever path the environment has
    if os.environ.get("POLYSHAPE_NO_NUMBA"):
        raise ImportError("disabled by POLYSHAPE_NO_NUMBA")
    import numba

    from planner.core.cache import cache_dir

    _NUMBA_CACHE = cache_dir("numba")
    if _NUMBA_CACHE is not None and not os.environ.get("NUMBA_CACHE_DIR"):
        numba.config.CACHE_DIR = str(_NUMBA_CACHE)  # compiled kernels persist across runs

    def _jit(f):
        return numba.njit(cache=_NUMBA_CACHE is not None, nogil=True, error_model="numpy")(f)

    COMPILED = True
except ImportError:  # pragma: no cover
    def _jit(f):
        return f

    COMPILED = False


#: Status codes of :func:`newton_chain` (and ``NOT_ADMITTED`` of :func:`admit_and_solve`).
CONVERGED, SINGULAR, NO_CONVERGENCE, NOT_FINITE, BAD_NODES, LINE_SEARCH, NOT_ADMITTED = 0, 1, 2, 3, 4, 5, 6
STATUS_TEXT = {
    NOT_ADMITTED: "inputs not admitted by the fast path (non-finite, unreachable or off-plane)",
    CONVERGED: "converged",
    SINGULAR: "singular Newton step (a link circle tangent to the curve)",
    NO_CONVERGENCE: "no convergence within the iteration limit",
    NOT_FINITE: "non-finite iterate",
    BAD_NODES: "interpolation nodes coincide (degenerate family)",
    LINE_SEARCH: "line search failed to decrease the residual",
}


# --------------------------------------------------------------------- kernels
def _horner(c, x):
    """``sum_i c_i x^i`` and its derivative (Horner), ``c`` lowest order first."""
    v = 0.0
    d = 0.0
    for i in range(c.shape[0] - 1, -1, -1):
        d = d * x + v
        v = v * x + c[i]
    return v, d


def _family(xn, zn, I, Nc, work):
    """Fill ``I`` (degree len(xn)-1 interpolant, zero-padded to len(I)) and ``Nc = prod (X - xn_i)``.

    ``xn, zn``: nodes (K,), m. ``I, Nc``: (K+1,). ``work``: (K, K+1) scratch.
    Returns False when two nodes coincide (singular Vandermonde system).
    """
    K = xn.shape[0]
    scale = 0.0
    for i in range(K):
        scale = max(scale, abs(xn[i]))
    if scale == 0.0:
        return False
    for i in range(K):  # Vandermonde rows, scaled abscissae t = x / scale for conditioning
        t = xn[i] / scale
        p = 1.0
        for j in range(K):
            work[i, j] = p
            p *= t
        work[i, K] = zn[i]
    for col in range(K):  # Gaussian elimination with partial pivoting
        piv = col
        for r in range(col + 1, K):
            if abs(work[r, col]) > abs(work[piv, col]):
                piv = r
        if abs(work[piv, col]) < 1e-13:
            return False
        if piv != col:
            for j in range(K + 1):
                tmp = work[col, j]
                work[col, j] = work[piv, j]
                work[piv, j] = tmp
        for r in range(col + 1, K):
            f = work[r, col] / work[col, col]
            for j in range(col, K + 1):
                work[r, j] -= f * work[col, j]
    for i in range(K - 1, -1, -1):
        acc = work[i, K]
        for j in range(i + 1, K):
            acc -= work[i, j] * I[j]
        I[i] = acc / work[i, i]
    p = 1.0
    for i in range(K):  # undo the abscissa scaling
        I[i] /= p
        p *= scale
    I[K] = 0.0
    for i in range(K + 1):
        Nc[i] = 0.0
    Nc[0] = 1.0
    deg = 0
    for r in range(K):  # multiply by (X - xn_r)
        for i in range(deg + 1, 0, -1):
            Nc[i] = Nc[i - 1] - xn[r] * Nc[i]
        Nc[0] = -xn[r] * Nc[0]
        deg += 1
    return True


def _residual(L, I, Nc, s, X, P, dP, Nv, c):
    """Fill per-point ``P, dP, Nv`` at ``X`` and ``c_j``; returns ``max_j |c_j|`` (m), inf if degenerate."""
    n = L.shape[0]
    m1 = I.shape[0]
    for j in range(n + 1):
        x = X[j]
        v = 0.0
        d = 0.0
        w = 0.0
        for i in range(m1 - 1, -1, -1):
            ci = I[i] + s * Nc[i]
            d = d * x + v
            v = v * x + ci
            w = w * x + Nc[i]
        P[j] = v
        dP[j] = d
        Nv[j] = w
    worst = 0.0
    for j in range(1, n + 1):
        dx = X[j] - X[j - 1]
        dz = P[j] - P[j - 1]
        r = math.sqrt(dx * dx + dz * dz) - L[j - 1]
        c[j - 1] = r
        if not (abs(r) <= worst):  # also catches NaN
            worst = abs(r) if r == r else math.inf
    return worst


def newton_chain(L, xstar, xn, zn, X, s0, tol, max_iter, I, Nc, work, P, dP, Nv, c, alpha, beta, Xt, out):
    """Solve ``c(X, s) = 0`` (module docstring) from ``(X, s0)``; ``X`` (N+1,) is updated in place.

    Args (m unless noted): ``L`` link lengths (N,); ``xstar`` = X*; nodes
    ``xn, zn`` (k+2,) = shoulder, target, critical points; ``X`` start with
    ``X[0] = 0``, ``X[N] = X*``; ``s0`` start of ``s`` (m^-(k+1)); ``tol``
    convergence threshold on ``max |c_j|``; ``max_iter`` Newton iterations.
    Work arrays: ``I, Nc`` (k+3,), ``work`` (k+2, k+3), ``P, dP, Nv, Xt``
    (N+1,), ``c, alpha, beta`` (N,).

    Returns ``(status, iterations, s, residual)``; ``out`` (k+3,) receives the
    coefficients ``I + s Nc`` of the polynomial on success.
    """
    n = L.shape[0]
    if not _family(xn, zn, I, Nc, work):
        return BAD_NODES, 0, s0, math.inf
    s = s0
    res = _residual(L, I, Nc, s, X, P, dP, Nv, c)
    it = 0
    status = NO_CONVERGENCE
    while True:
        if not (res < math.inf):
            status = NOT_FINITE
            break
        if res <= tol:
            status = CONVERGED
            break
        if it >= max_iter:
            status = NO_CONVERGENCE
            break
        it += 1
        # forward sweep: dX_j = alpha_j + beta_j ds
        ap = 0.0
        bp = 0.0
        singular = False
        for j in range(1, n + 1):
            dx = X[j] - X[j - 1]
            dz = P[j] - P[j - 1]
            d = c[j - 1] + L[j - 1]  # the link's current length
            ux = dx / d
            uz = dz / d
            b = -(ux + uz * dP[j - 1]) if j > 1 else 0.0
            g = uz * (Nv[j] - Nv[j - 1])
            if j < n:
                a = ux + uz * dP[j]
                if abs(a) < 1e-12:
                    singular = True
                    break
                ap = (-c[j - 1] - b * ap) / a
                bp = (-g - b * bp) / a
                alpha[j] = ap
                beta[j] = bp
            else:
                den = g + b * bp
                if abs(den) < 1e-14:
                    singular = True
                    break
                ds = (-c[j - 1] - b * ap) / den
        if singular:
            status = SINGULAR
            break
        # damped step: halve until the residual decreases
        t = 1.0
        accepted = False
        for _ in range(30):
            Xt[0] = 0.0
            Xt[n] = xstar
            for j in range(1, n):
                Xt[j] = X[j] + t * (alpha[j] + beta[j] * ds)
            st = s + t * ds
            rt = _residual(L, I, Nc, st, Xt, P, dP, Nv, c)
            if rt < res or rt <= tol:
                accepted = True
                break
            t *= 0.5
        if not accepted:
            # restore P, dP, Nv, c at the current iterate before leaving
            res = _residual(L, I, Nc, s, X, P, dP, Nv, c)
            status = LINE_SEARCH if res > tol else CONVERGED
            break
        for j in range(1, n):
            X[j] = Xt[j]
        s = st
        res = rt
    for i in range(out.shape[0]):
        out[i] = I[i] + s * Nc[i]
    return status, it, s, res


def chain_start(q, L, xstar, xn, zn, X, Z, I, Nc, work):
    """Start of :func:`newton_chain` from a configuration ``q`` (rad): fills ``X`` and returns ``s``.

    The planar chain of ``q`` (elevations ``phi_j = -(q_1 + .. + q_j)``,
    ``X_j = sum L_i cos phi_i``, ``Z_j = sum L_i sin phi_i``, m) with ``X``
    rescaled to land on ``X*``; ``s`` is the least-squares family member
    through its interior joints (0 when there is none or the nodes are
    degenerate).
    """
    n = L.shape[0]
    phi = 0.0
    x = 0.0
    z = 0.0
    X[0] = 0.0
    Z[0] = 0.0
    for j in range(1, n + 1):
        phi -= q[j]
        x += L[j - 1] * math.cos(phi)
        z += L[j - 1] * math.sin(phi)
        X[j] = x
        Z[j] = z
    f = xstar / X[n] if X[n] > 1e-12 else 1.0
    for j in range(1, n + 1):
        X[j] *= f
    X[n] = xstar
    if not _family(xn, zn, I, Nc, work):
        return 0.0
    num = 0.0
    den = 0.0
    for j in range(1, n):
        iv, _ = _horner(I, X[j])
        nv, _ = _horner(Nc, X[j])
        num += nv * (Z[j] - iv)
        den += nv * nv
    return num / den if den > 0.0 else 0.0


def chain_angles(X, P, q0, q):
    """Joint angles (rad) of the chain ``(X_j, P_j)`` into ``q`` (N+1,); returns ``min_j (X_j - X_{j-1})`` (m).

    ``P_j = P(X_j)`` (m) as the last residual evaluation of :func:`newton_chain` left them (the same
    arithmetic as Horner on the returned coefficients, so bit for bit the curve's values).
    """
    n = X.shape[0] - 1
    q[0] = q0
    phi_prev = 0.0
    zp = P[0]
    dmin = math.inf
    for j in range(1, n + 1):
        z = P[j]
        dx = X[j] - X[j - 1]
        dmin = min(dmin, dx)
        phi = math.atan2(z - zp, dx)
        q[j] = -(phi - phi_prev)
        phi_prev = phi
        zp = z
    return dmin


# Layout of the flat buffer shared by the kernels (offsets from the start):
#   0..4   cfg = (h, tol, max_iter, delta, limit_tol)
#   5..8   info = (status, iterations, residual, dx_min) of the last solve
#   9..15  checks of the last pinocchio_check (see there)
#   16     1.0 when the work area holds the chain of the last converged q
#   then   L (N) | lower limits (N+1) | upper limits (N+1) | last q (N+1) | x = (q, a) (N+1+K+1)
#          | xn, zn (K) | I, Nc (K+1) | work (K (K+1)) | X, Z, P, dP, Nv, Xt (N+1) | c, alpha, beta (N)
HEADER = 17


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


def pinocchio_check(J, tip, target, crit, buf):
    """Residuals of the candidate ``x = (q, a)`` in ``buf`` from one Pinocchio pass.

    ``J`` (6, N+1) is Pinocchio's world-frame joint Jacobian ``data.J`` after
    ``computeJointJacobians`` at ``q``: column ``j`` of pitch joint ``j``
    (axis ``w``, origin ``p``) is ``(v, w) = (p x w, w)``. In the plane of
    ``q0 = q[0]``, with ``e_X = (cos q0, sin q0, 0)`` and ``w = (-sin q0,
    cos q0, 0)``, ``p x w = X e_z - z e_X``, so the joint origin is
    ``X = v_z``, ``Z = -v . e_X - h`` (m); the component of ``p`` along the
    axis is not visible in ``J`` (the model's structure, checked by
    :func:`chain_lengths`, has none), the axis directions are. ``tip`` is
    Pinocchio's tip-frame position (m).

    Fills the checks slot of ``buf`` with ``(ee_error, shape_residual,
    critical_residual, plane_error, axis_error, limit_violations, dx_min)``:
    tip error (m); max ``|Z - P(X)|`` over the shoulder, the joints and the
    tip (m); the same over the critical points projected into the plane (m);
    the tip's distance from the plane (m); the largest deviation of a pitch
    axis from the plane normal (1); the number of joints outside ``[lower -
    tol, upper + tol]`` (rad); the smallest ``X_j - X_{j-1}`` (m).
    """
    nq = J.shape[1]
    n = nq - 1
    o_L, o_lo, o_hi, o_ql, o_x, o_w, total = offsets(n, crit.shape[0])
    x = buf[o_x:o_w]
    coef = x[nq:]
    h = buf[0]
    limit_tol = buf[4]
    c0 = math.cos(x[0])
    s0 = math.sin(x[0])
    ee = math.sqrt((tip[0] - target[0]) ** 2 + (tip[1] - target[1]) ** 2 + (tip[2] - target[2]) ** 2)
    shape = 0.0
    axis = 0.0
    dxmin = math.inf
    xprev = 0.0
    for j in range(1, n + 1):
        xj = J[2, j]
        z = -(c0 * J[0, j] + s0 * J[1, j]) - h
        pv, _ = _horner(coef, xj)
        shape = max(shape, abs(z - pv))
        if j > 1:
            dxmin = min(dxmin, xj - xprev)
        xprev = xj
        axis = max(axis, abs(c0 * J[3, j] + s0 * J[4, j]), abs(J[5, j]), abs(-s0 * J[3, j] + c0 * J[4, j] - 1.0))
    xt = c0 * tip[0] + s0 * tip[1]
    zt = tip[2] - h
    pv, _ = _horner(coef, xt)
    shape = max(shape, abs(zt - pv))
    dxmin = min(dxmin, xt - xprev)
    plane = abs(-s0 * tip[0] + c0 * tip[1])
    crit_res = 0.0
    for i in range(crit.shape[0]):
        xc = c0 * crit[i, 0] + s0 * crit[i, 1]
        pv, _ = _horner(coef, xc)
        crit_res = max(crit_res, abs(crit[i, 2] - h - pv))
    bad = 0
    for j in range(nq):
        if x[j] < buf[o_lo + j] - limit_tol or x[j] > buf[o_hi + j] + limit_tol:
            bad += 1
    buf[9] = ee
    buf[10] = shape
    buf[11] = crit_res
    buf[12] = plane
    buf[13] = axis
    buf[14] = bad
    buf[15] = dxmin


def solve_kernel(q_start, target, crit, buf):
    """One structured solve: start, Newton, angles, all in one call.

    ``q_start`` (N+1,) rad; ``target`` (3,) and ``crit`` (k, 3) world, m;
    ``buf`` the flat buffer (layout above). Writes ``x = (q, a)`` and
    ``info = (status, iterations, residual, dx_min)`` into ``buf``. When
    ``q_start`` equals the last converged ``q`` exactly, its chain (still in
    the work area) is reused instead of recomputed.
    """
    n = (q_start.shape[0] - 1)
    K = crit.shape[0] + 2
    o_L, o_lo, o_hi, o_ql, o_x, o_w, total = offsets(n, crit.shape[0])
    L = buf[o_L:o_lo]
    q_last = buf[o_ql:o_x]
    x = buf[o_x:o_w]
    h = buf[0]
    o = o_w
    xn = buf[o:o + K]
    o += K
    zn = buf[o:o + K]
    o += K
    I = buf[o:o + K + 1]
    o += K + 1
    Nc = buf[o:o + K + 1]
    o += K + 1
    work = buf[o:o + K * (K + 1)].reshape((K, K + 1))
    o += K * (K + 1)
    X = buf[o:o + n + 1]
    o += n + 1
    Z = buf[o:o + n + 1]
    o += n + 1
    P = buf[o:o + n + 1]
    o += n + 1
    dP = buf[o:o + n + 1]
    o += n + 1
    Nv = buf[o:o + n + 1]
    o += n + 1
    Xt = buf[o:o + n + 1]
    o += n + 1
    c = buf[o:o + n]
    o += n
    alpha = buf[o:o + n]
    o += n
    beta = buf[o:o + n]
    q0 = math.atan2(target[1], target[0])
    c0 = math.cos(q0)
    s0 = math.sin(q0)
    xstar = c0 * target[0] + s0 * target[1]
    xn[0] = 0.0
    zn[0] = 0.0
    xn[1] = xstar
    zn[1] = target[2] - h
    for i in range(crit.shape[0]):
        xn[2 + i] = c0 * crit[i, 0] + s0 * crit[i, 1]
        zn[2 + i] = crit[i, 2] - h
    same = buf[16] == 1.0
    if same:
        for j in range(1, n + 1):
            if q_start[j] != q_last[j]:
                same = False
                break
    if same:  # X, Z hold the chain of q_last (Z = P(X) of the last solve): rescale X only
        f = xstar / X[n] if X[n] > 1e-12 else 1.0
        for j in range(1, n + 1):
            X[j] *= f
        X[n] = xstar
        s = 0.0
        if _family(xn, zn, I, Nc, work):
            num = 0.0
            den = 0.0
            for j in range(1, n):
                iv, _ = _horner(I, X[j])
                nv, _ = _horner(Nc, X[j])
                num += nv * (Z[j] - iv)
                den += nv * nv
            s = num / den if den > 0.0 else 0.0
    else:
        s = chain_start(q_start, L, xstar, xn, zn, X, Z, I, Nc, work)
    coef = x[n + 1:]
    status, it, s, res = newton_chain(L, xstar, xn, zn, X, s, buf[1], int(buf[2]), I, Nc, work, P, dP, Nv, c,
                                      alpha, beta, Xt, coef)
    dxmin = -math.inf
    buf[16] = 0.0
    if status == CONVERGED:
        dxmin = chain_angles(X, P, q0, x[:n + 1])
        for j in range(n + 1):
            q_last[j] = x[j]
            Z[j] = P[j]
        buf[16] = 1.0
    buf[5] = status
    buf[6] = it
    buf[7] = res
    buf[8] = dxmin


def admit_and_solve(q_start, target, crit, buf, reach, min_radius, off_plane_limit):
    """:func:`solve_kernel` behind the admission checks of the validating path, in one compiled call.

    Admitted when every entry of ``q_start`` (rad), ``target`` and ``crit``
    (world, m) is finite, the target's horizontal distance is at least
    ``max(min_radius, 1e-9)`` (m), its distance from the shoulder at most
    ``reach (1 + 1e-12)`` (m), and every critical point within
    ``off_plane_limit`` (m) of the target's arm plane: exactly the inputs
    that :func:`planner.ik.result.validate_inputs` accepts and
    :func:`planner.ik.result.reachability` passes. Anything else sets the
    status ``NOT_ADMITTED`` and leaves the chain untouched, so that the
    caller takes the validating path, which raises or explains.
    """
    buf[5] = NOT_ADMITTED
    for j in range(q_start.shape[0]):
        if not math.isfinite(q_start[j]):
            return
    for i in range(3):
        if not math.isfinite(target[i]):
            return
    rho = math.hypot(target[0], target[1])
    if rho < 1e-9 or rho < min_radius:
        return
    dz = target[2] - buf[0]
    if math.sqrt(rho * rho + dz * dz) > reach * (1.0 + 1e-12):
        return
    c0 = target[0] / rho
    s0 = target[1] / rho
    for i in range(crit.shape[0]):
        for j in range(3):
            if not math.isfinite(crit[i, j]):
                return
        if abs(-s0 * crit[i, 0] + c0 * crit[i, 1]) > off_plane_limit:
            return
    solve_kernel(q_start, target, crit, buf)


_horner = _jit(_horner)
_family = _jit(_family)
_residual = _jit(_residual)
newton_chain = _jit(newton_chain)
chain_start = _jit(chain_start)
chain_angles = _jit(chain_angles)
offsets = _jit(offsets)
pinocchio_check = _jit(pinocchio_check)
solve_kernel = _jit(solve_kernel)
admit_and_solve = _jit(admit_and_solve)


def nodes_coincide(target: np.ndarray, crit: np.ndarray, shoulder_height: float) -> bool:
    """Whether two interpolation nodes of the family share their X (to the pivot threshold of :func:`_family`).

    The nodes are the shoulder, ``target`` (3,) and the critical points
    ``crit`` (k, 3) (world, m) in the arm plane of the target's azimuth. When
    two coincide (a critical point on the base axis, ``X = 0`` like the
    shoulder; two critical points, or one and the target, at the same ``X``)
    the square system's equations for them are dependent, so its Jacobian is
    singular at *every* configuration: no Newton step exists (CasADi's
    rootfinder stepped to NaN and printed "NaN detected"; the structured
    kernel reports ``BAD_NODES``).
    """
    crit = np.asarray(crit, dtype=float).reshape(-1, 3)
    K = crit.shape[0] + 2
    q0 = math.atan2(float(target[1]), float(target[0]))
    c0, s0 = math.cos(q0), math.sin(q0)
    xn = np.concatenate([[0.0, c0 * target[0] + s0 * target[1]], c0 * crit[:, 0] + s0 * crit[:, 1]])
    zn = np.concatenate([[0.0, target[2] - shoulder_height], crit[:, 2] - shoulder_height])
    return not _family(xn, zn, np.zeros(K + 1), np.zeros(K + 1), np.zeros((K, K + 1)))


# --------------------------------------------------------------------- model
def chain_lengths(arm: Arm) -> np.ndarray:
    """Link lengths (m) read from the Pinocchio model, after checking the structure the solver assumes.

    The structure: joint 1 revolute about world +Z at the origin; joints
    2..N+1 revolute about their local +Y, the first at ``(0, 0, h)`` with
    ``h = arm.shoulder_height``, each next one at ``(L_j, 0, 0)`` in the
    previous joint's frame without rotation; the tip frame at ``(L_N, 0, 0)``
    on the last joint.

    Raises:
        ValueError: the model is not such a chain.
    """
    model = arm.model
    if not arm.is_planar_chain or model.njoints < 3 or model.nq != model.nv:
        raise InvalidSetting(f"{arm.name} is not a planar N-link chain")
    kinds = [model.joints[i].shortname() for i in range(1, model.njoints)]
    if kinds[0] != "JointModelRZ" or any(k != "JointModelRY" for k in kinds[1:]):
        raise InvalidSetting(f"{arm.name}: joint types {kinds} are not RZ followed by RY")
    eye = np.eye(3)
    M = model.jointPlacements[1]
    if not (np.allclose(M.rotation, eye, atol=1e-14) and np.allclose(M.translation, 0.0, atol=1e-14)):
        raise InvalidSetting("base joint is not at the world origin")
    M = model.jointPlacements[2]
    if not (np.allclose(M.rotation, eye, atol=1e-14)
            and np.allclose(M.translation, [0.0, 0.0, arm.shoulder_height], atol=1e-14)):
        raise InvalidSetting("shoulder is not on the base axis at shoulder_height")
    lengths = []
    for i in range(3, model.njoints):
        if model.parents[i] != i - 1:
            raise InvalidSetting("joints are not a serial chain")
        M = model.jointPlacements[i]
        t = np.asarray(M.translation)
        if not (np.allclose(M.rotation, eye, atol=1e-14) and abs(t[1]) < 1e-14 and abs(t[2]) < 1e-14 and t[0] > 0):
            raise InvalidSetting(f"joint {i} is not placed along the previous link's +X")
        lengths.append(float(t[0]))
    f = model.frames[arm.frame_id(arm.tip_frame)]
    t = np.asarray(f.placement.translation)
    if (f.parentJoint != model.njoints - 1 or not np.allclose(f.placement.rotation, eye, atol=1e-14)
            or abs(t[1]) > 1e-14 or abs(t[2]) > 1e-14 or t[0] <= 0):
        raise InvalidSetting("tip frame is not on the last link's +X")
    lengths.append(float(t[0]))
    L = np.array(lengths)
    if arm.link_lengths is not None and not np.allclose(L, arm.link_lengths, rtol=0, atol=1e-12):
        raise InvalidSetting("arm.link_lengths disagree with the Pinocchio model")
    return L


class Candidate:
    """What a structured solve produced: configuration, coefficients and the Pinocchio check values.

    Attributes: ``x`` = ``(q, a)`` (rad, then the coefficients lowest first),
    ``q`` and ``coefficients`` views of it, ``status`` (a
    :data:`STATUS_TEXT` key), ``iterations`` (Newton steps), ``residual``
    (max link-length error, m), and from the Pinocchio check ``ee_error``,
    ``shape_residual``, ``critical_residual`` (m) and ``problems`` (empty when
    every check passes).
    """

    __slots__ = ("x", "q", "coefficients", "status", "iterations", "residual", "ee_error", "shape_residual",
                 "critical_residual", "problems")

    def __init__(self, x, nq, status, iterations, residual):
        self.x, self.q, self.coefficients = x, x[:nq], x[nq:]
        self.status, self.iterations, self.residual = status, iterations, residual
        self.ee_error = self.shape_residual = self.critical_residual = math.inf
        self.problems: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return self.status == CONVERGED and not self.problems


_NDARRAY, _F8, _S1, _S2 = np.ndarray, np.dtype(np.float64), (8,), (24, 8)


class StructuredNewton:
    """Build once per ``(arm, k)``: the O(N) Newton solve of the module docstring and its Pinocchio check.

    Args:
        arm: an N-link planar arm (:func:`robots.nlink_arm`); its structure is
            checked by :func:`chain_lengths`.
        n_critical: number ``k`` of critical points.
        delta: minimum ``X_j - X_{j-1}`` along the chain, m.
        ee_tolerance, shape_tolerance: thresholds of the Pinocchio check, m.
        tol: Newton convergence threshold on the link-length residual, m.
        max_iter: Newton iterations before giving up.
        limit_tolerance: slack on the joint limits in the check, rad.

    Raises:
        ValueError: the arm is not the chain the solver assumes.
    """

    def __init__(self, arm: Arm, n_critical: int, *, delta: float, ee_tolerance: float = 1e-6,
                 shape_tolerance: float = 1e-6, tol: float = 1e-13, max_iter: int = 40,
                 limit_tolerance: float = 1e-9):
        self.arm = arm
        self.L = chain_lengths(arm)
        self.n_critical = int(n_critical)
        self.delta, self.tol, self.max_iter = float(delta), float(tol), int(max_iter)
        self.ee_tolerance, self.shape_tolerance, self.limit_tolerance = ee_tolerance, shape_tolerance, limit_tolerance
        self.h = float(arm.shoulder_height)
        self.nq = len(self.L) + 1
        n = len(self.L)
        o_L, o_lo, o_hi, o_ql, o_x, o_w, total = offsets(n, self.n_critical)
        self._buf = buf = np.zeros(total)
        buf[:5] = (self.h, self.tol, self.max_iter, self.delta, self.limit_tolerance)
        buf[o_L:o_lo] = self.L
        buf[o_lo:o_hi] = arm.limits.lower
        buf[o_hi:o_ql] = arm.limits.upper
        self._x = buf[o_x:o_w]
        self._q_shape, self._crit_shape = (self.nq,), (self.n_critical, 3)
        self._model = arm.model
        self._data = arm.model.createData()
        self._tip_id = arm.frame_id(arm.tip_frame)
        # compile (numba) once, here, on a stretched chain
        self.solve(np.array([0.7 * self.L.sum(), 0.0, self.h]), np.zeros((self.n_critical, 3)), np.zeros(self.nq))

    def solve(self, target: np.ndarray, crit: np.ndarray, q_start: np.ndarray) -> Candidate:
        """Newton from the chain of ``q_start`` (rad) to ``target`` (3,) through ``crit`` (k, 3), world, m.

        Returns a :class:`Candidate`; ``candidate.ok`` only when Newton
        converged, the inequalities hold and the Pinocchio check passes.
        """
        solve_kernel(q_start, target, crit, self._buf)
        status, it, res, dxmin = self._buf[5:9].tolist()
        cand = Candidate(self._x.copy(), self.nq, int(status), int(it), res)
        if status != CONVERGED:
            cand.problems = (f"structured Newton: {STATUS_TEXT[int(status)]}",)
            return cand
        if dxmin < self.delta:
            cand.problems = (f"structured Newton: X step {dxmin:.3g} m < delta {self.delta:.3g} m",)
            return cand
        return self.check(cand, target, crit)

    def solve_admitted(self, target: np.ndarray, crit: np.ndarray, q_start: np.ndarray, reach: float,
                       min_radius: float, off_plane_limit: float) -> tuple[np.ndarray, float, float, float, int] | None:
        """The whole accepted solve in two compiled calls and one Pinocchio pass, or None.

        For a control loop: ``target`` (3,), ``crit`` (k, 3) and ``q_start``
        (N+1,) must be C-contiguous float64 arrays (else None, at once). The
        inputs go through the admission checks of :func:`admit_and_solve`,
        then the Newton solve and :func:`pinocchio_check`. Returns ``(x,
        ee_error, shape_residual, critical_residual, iterations)`` with ``x =
        (q, a)`` a fresh array, only when every check of :meth:`check` passes;
        None whenever anything is not admitted or rejected (the caller then
        takes the validating path, which solves again and explains).
        """
        # identity and tuple comparisons: a few hundred ns where dtype equality and flags cost microseconds
        if not (type(target) is _NDARRAY and type(crit) is _NDARRAY and type(q_start) is _NDARRAY
                and target.dtype is _F8 and crit.dtype is _F8 and q_start.dtype is _F8
                and target.strides == _S1 and q_start.strides == _S1 and q_start.shape == self._q_shape
                and crit.shape == self._crit_shape and (crit.strides == _S2 or not self.n_critical)):
            return None
        buf = self._buf
        admit_and_solve(q_start, target, crit, buf, reach, min_radius, off_plane_limit)
        if buf[5] != CONVERGED or buf[8] < self.delta:
            return None
        model, data, x = self._model, self._data, self._x
        pin.computeJointJacobians(model, data, x[:self.nq])
        pinocchio_check(data.J, pin.updateFramePlacement(model, data, self._tip_id).translation, target, crit, buf)
        it, _, _, ee, shape, crit_res, plane, axis, bad, dxmin = buf[6:16].tolist()
        tol = self.shape_tolerance
        if (ee <= self.ee_tolerance and shape <= tol and crit_res <= tol and plane <= tol and axis <= 1e-9
                and bad == 0 and dxmin >= self.delta - 1e-12):
            return x.copy(), ee, shape, crit_res, int(it)
        return None

    def check(self, cand: Candidate, target: np.ndarray, crit: np.ndarray) -> Candidate:
        """The honest check: one Pinocchio pass at ``cand.q``; fills the residuals and ``problems``."""
        model, data = self._model, self._data
        pin.computeJointJacobians(model, data, cand.q)
        tip = pin.updateFramePlacement(model, data, self._tip_id).translation
        self._x[:] = cand.x
        pinocchio_check(data.J, tip, target, crit, self._buf)
        ee, shape, crit_res, plane, axis, bad, dxmin = self._buf[9:16].tolist()
        cand.ee_error, cand.shape_residual, cand.critical_residual = ee, shape, crit_res
        if (ee <= self.ee_tolerance and shape <= self.shape_tolerance and crit_res <= self.shape_tolerance
                and plane <= self.shape_tolerance and axis <= 1e-9 and bad == 0 and dxmin >= self.delta - 1e-12):
            return cand
        v = []
        if ee > self.ee_tolerance:
            v.append(f"end-effector error {ee:.3g} m > {self.ee_tolerance:g} m")
        if shape > self.shape_tolerance:
            v.append(f"shape residual {shape:.3g} m > {self.shape_tolerance:g} m")
        if crit_res > self.shape_tolerance:
            v.append(f"critical-point residual {crit_res:.3g} m > {self.shape_tolerance:g} m")
        if plane > self.shape_tolerance or axis > 1e-9:
            v.append(f"chain leaves the arm plane (tip {plane:.3g} m, axes {axis:.3g})")
        if bad:
            v.append(f"{int(bad)} joint(s) outside their limits")
        if dxmin < self.delta - 1e-12:
            v.append(f"X step {dxmin:.3g} m < delta {self.delta:.3g} m")
        cand.problems = tuple(v)
        return cand
