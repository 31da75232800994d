"""Newton on the chain-on-curve form of the square polynomial-shape IK system: the kernels.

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
``s = sum N_j (Z_j - I_j) / sum N_j^2`` over the interior joints
(:func:`fit_start`).

Newton converges to the root its start lies in the basin of; nothing here
minimises the NLP's continuity objective. The kernels work in caller-given
arrays (no allocation) and are compiled by :func:`planner.core.jit.jit`.
"""

from __future__ import annotations

import math

import numpy as np

from planner.core.jit import jit

#: Status codes of :func:`newton_chain` (and ``NOT_ADMITTED`` of :func:`planner.ik.structured.admit_and_solve`).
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


@jit
def horner(c, x):
    """``sum_i c_i x^i`` and its derivative (Horner), ``c`` lowest order first."""
    v = 0.0
    d = 0.0
    for i in range(c.shape[0] - 1, -1, -1):
        d = d * x + v
        v = v * x + c[i]
    return v, d


@jit
def critical_residual(coef, crit, c0, s0, h):
    """``max_i |z_i - h - P(X_i)|`` (m) over the critical points ``crit`` (k, 3), world, with ``X_i = c0 x_i +
    s0 y_i`` in the arm plane of azimuth ``(c0, s0) = (cos q0, sin q0)`` and ``P`` of ``coef`` (lowest first);
    0 without points."""
    r = 0.0
    for i in range(crit.shape[0]):
        v, _ = horner(coef, c0 * crit[i, 0] + s0 * crit[i, 1])
        r = max(r, abs(crit[i, 2] - h - v))
    return r


@jit
def interpolation_family(xn, zn, I, Nc, work):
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


@jit
def link_residuals(L, I, Nc, s, X, P, dP, Nv, c):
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


@jit
def pivot_sweep(X, P, dP, Nv, r, alpha, beta):
    """Solve ``J (dX_1..dX_{N-1}, ds) = -r`` for the Jacobian ``J`` of the link equations ``c(X, s)`` (module
    docstring) at the chain ``X`` (N+1,) m on the curve (``P, dP, Nv`` at the joints, from
    :func:`link_residuals`), ``r`` (N,) m, in one O(N) forward sweep.

    With ``u_j`` the unit vector of link ``j``, row ``j`` reads ``a_j dX_j + b_j dX_{j-1} + g_j ds = -r_j``
    (``a_j = u_jx + u_jz P'(X_j)``, ``b_j = -(u_jx + u_jz P'(X_{j-1}))``, ``g_j = u_jz (N(X_j) - N(X_{j-1}))``);
    eliminating forwards gives ``dX_j = alpha_j + beta_j ds`` (written into ``alpha, beta``) and the last row
    ``ds``. Returns ``ds``, or NaN when a pivot vanishes (the chain is singular there).
    """
    n = X.shape[0] - 1
    ap = 0.0
    bp = 0.0
    for j in range(1, n + 1):
        dx = X[j] - X[j - 1]
        dz = P[j] - P[j - 1]
        d = math.sqrt(dx * dx + dz * dz)
        ux = dx / d
        uz = dz / d
        b = -(ux + uz * dP[j - 1]) if j > 1 else 0.0
        g = uz * (Nv[j] - Nv[j - 1])
        if j < n:
            a = ux + uz * dP[j]
            if abs(a) < 1e-12:
                return math.nan
            ap = (-r[j - 1] - b * ap) / a
            bp = (-g - b * bp) / a
            alpha[j] = ap
            beta[j] = bp
        else:
            den = g + b * bp
            if abs(den) < 1e-14:
                return math.nan
            return (-r[j - 1] - b * ap) / den
    return math.nan


@jit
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
    if not interpolation_family(xn, zn, I, Nc, work):
        return BAD_NODES, 0, s0, math.inf
    return newton_core(L, xstar, X, s0, tol, max_iter, I, Nc, P, dP, Nv, c, alpha, beta, Xt, out)


@jit
def newton_core(L, xstar, X, s0, tol, max_iter, I, Nc, P, dP, Nv, c, alpha, beta, Xt, out):
    """The damped Newton iteration of :func:`newton_chain` on the family ``P_s = I + s Nc`` given as coefficient
    arrays ``I, Nc`` (lowest order first, equal lengths; any ``I`` whose curve passes through the shoulder and
    the target, ``Nc`` vanishing at both): the chain of ``X`` (N+1,) m, updated in place, and ``s`` from
    ``s0``. Returns ``(status, iterations, s, residual)``; ``out`` (len(I),) receives ``I + s Nc``."""
    n = L.shape[0]
    s = s0
    res = link_residuals(L, I, Nc, s, X, P, dP, Nv, c)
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
        ds = pivot_sweep(X, P, dP, Nv, c, alpha, beta)  # the Newton step: J (dX, ds) = -c
        if not (ds == ds):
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
            rt = link_residuals(L, I, Nc, st, Xt, P, dP, Nv, c)
            if rt < res or rt <= tol:
                accepted = True
                break
            t *= 0.5
        if not accepted:
            # restore P, dP, Nv, c at the current iterate before leaving
            res = link_residuals(L, I, Nc, s, X, P, dP, Nv, c)
            status = LINE_SEARCH if res > tol else CONVERGED
            break
        for j in range(1, n):
            X[j] = Xt[j]
        s = st
        res = rt
    for i in range(out.shape[0]):
        out[i] = I[i] + s * Nc[i]
    return status, it, s, res


@jit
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
    return fit_start(xstar, xn, zn, X, Z, I, Nc, work)


@jit
def fit_start(xstar, xn, zn, X, Z, I, Nc, work):
    """Rescale the chain ``(X, Z)`` (N+1,) (m) in place so that ``X_N = X*``; returns the start ``s`` (m^-(k+1)).

    ``X_j <- X_j X* / X_N`` (unscaled when ``X_N <= 1e-12`` m), then the
    least-squares member of the family through the interior joints,
    ``s = sum_j N(X_j) (Z_j - I(X_j)) / sum_j N(X_j)^2``, j = 1..N-1 (0 when
    there is no interior joint or two nodes coincide). Fills ``I, Nc``.
    """
    n = X.shape[0] - 1
    f = xstar / X[n] if X[n] > 1e-12 else 1.0
    for j in range(1, n + 1):
        X[j] *= f
    X[n] = xstar
    if not interpolation_family(xn, zn, I, Nc, work):
        return 0.0
    num = 0.0
    den = 0.0
    for j in range(1, n):
        iv, _ = horner(I, X[j])
        nv, _ = horner(Nc, X[j])
        num += nv * (Z[j] - iv)
        den += nv * nv
    return num / den if den > 0.0 else 0.0


@jit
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



def nodes_coincide(target: np.ndarray, crit: np.ndarray, shoulder_height: float) -> bool:
    """Whether two interpolation nodes of the family share their X (to the pivot threshold of :func:`interpolation_family`).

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
    return not interpolation_family(xn, zn, np.zeros(K + 1), np.zeros(K + 1), np.zeros((K, K + 1)))

