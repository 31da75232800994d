"""The structured clearance SQP in one compiled call: its start, its iteration and its QPs.

:func:`sqp_kernel` carries out the method stated in :mod:`planner.ik.clearance` (the free coefficients ``t``,
m; the chain of every iterate placed by the O(N) Newton solve of :func:`planner.ik.clearance_kernels.family_chain`;
an l-infinity merit, a trust box in m of chain motion, an elastic slack) without returning to Python: the QP of
each iterate goes to :func:`planner.ik.dual_qp.dual_qp`. A solve is then a few tens of microseconds of
interpreter and one kernel, whatever the iteration count.

Outcome codes (:data:`OUTCOME_TEXT`): ``SQP_OK`` (a feasible KKT point of the linearisation), ``SQP_ACCEPTABLE`` (a
feasible iterate at the iteration limit: every constraint holds, the continuity objective is lower than at the
start but not shown minimal, as IPOPT's *acceptable level*), or how it failed.
"""

from __future__ import annotations

import math

import numpy as np

from planner.core.jit import jit
from planner.ik.chain_newton import CONVERGED, chain_start, horner
from planner.ik.clearance_kernels import _basis, clearance_rows, family_chain
from planner.ik.dual_qp import QP_OPTIMAL, dual_qp

#: rows within this distance of their bound enter the QP (m for clearances and X steps, rad for joints)
ACTIVATE = 0.15
#: a feasible iterate whose accepted step is below this (m of chain motion) is the answer
STEP_TOL = 1e-8
#: violation accepted as feasible inside the SQP (m or rad): half the 1e-7 of the caller's check of the answer
FEAS_TOL = 5e-8
#: penalty of the slack and of the merit (rad^2 per m)
RHO = 1e3
#: relative step of the forward differences of the objective's gradient (Hessian)
FD_STEP = 1e-6
#: bound on every step of a free coefficient, m (the QP stays bounded where the chain does not move)
BOX = 1e4
#: weight of the free coefficients in the least-squares start (m of fit per m of coefficient)
RIDGE = 0.05
#: accepted steps in a row shortened to at most CREEP_ALPHA of the QP's step make the trust box that step's size
CREEP_STEPS, CREEP_ALPHA = 2, 1.0 / 16.0
#: the first trust box, m of chain motion, and its largest
DELTA0, DELTA_MAX = 0.05, 0.5

(SQP_OK, SQP_ITER_LIMIT, SQP_QP_FAILED, SQP_LOCALLY_INFEASIBLE, SQP_NO_DESCENT, SQP_INFEASIBLE, SQP_START,
 SQP_ACCEPTABLE) = range(8)
#: what each outcome code means (``{v}`` the worst violation, ``{sigma}`` the QP's slack, ``{x}`` a detail)
OUTCOME_TEXT = {
    SQP_OK: "structured SQP: converged",
    SQP_ITER_LIMIT: "iteration limit",
    SQP_QP_FAILED: "QP failed (dual active-set exit {x})",
    SQP_LOCALLY_INFEASIBLE: "locally infeasible (violation {v:.3g}, slack {sigma:.3g})",
    SQP_NO_DESCENT: "no descent (violation {v:.3g})",
    SQP_INFEASIBLE: "infeasible (violation {v:.3g})",
    SQP_START: "chain Newton at the start: {x}",
    SQP_ACCEPTABLE: "structured SQP: feasible at the iteration limit",
}
#: the outcomes whose answer holds every constraint (within FEAS_TOL): a KKT point, or a feasible iterate the
#: merit descent reached by the iteration limit (the objective lower than at the start, not minimal)
SQP_ANSWERS = (SQP_OK, SQP_ACCEPTABLE)


@jit
def least_squares(A, b, x):
    """``x`` = argmin ``|A x - b|`` (A (m, p), m >= p) by Householder QR (``A`` and ``b`` overwritten); a
    column that is zero after the reflections before it gets ``x_k = 0``."""
    m, p = A.shape
    dead = np.zeros(p, np.bool_)
    for k in range(p):
        nrm = 0.0
        for i in range(k, m):
            nrm += A[i, k] * A[i, k]
        nrm = math.sqrt(nrm)
        if nrm <= 1e-300:
            dead[k] = True
            continue
        alpha = -nrm if A[k, k] >= 0.0 else nrm
        A[k, k] -= alpha  # v = A[k:, k] - alpha e_k, then H = I - 2 v v^T / v^T v
        vv = 0.0
        for i in range(k, m):
            vv += A[i, k] * A[i, k]
        for j in range(k + 1, p):
            sacc = 0.0
            for i in range(k, m):
                sacc += A[i, k] * A[i, j]
            f = 2.0 * sacc / vv
            for i in range(k, m):
                A[i, j] -= f * A[i, k]
        sacc = 0.0
        for i in range(k, m):
            sacc += A[i, k] * b[i]
        f = 2.0 * sacc / vv
        for i in range(k, m):
            b[i] -= f * A[i, k]
        A[k, k] = alpha
    for k in range(p - 1, -1, -1):
        if dead[k] or abs(A[k, k]) <= 1e-14 * abs(A[0, 0]):
            x[k] = 0.0
            continue
        sacc = b[k]
        for j in range(k + 1, p):
            sacc -= A[k, j] * x[j]
        x[k] = sacc / A[k, k]


@jit
def _evaluate(L, xstar, t, Xs, s, I, Nc, Bc, h, q0, lo, hi, Ip, Np, P, dP, Nv, c, alpha, beta, Xt,
              X, coef, q, pts, dX, dZ, Jq, Jp):
    """The chain of ``t`` from the Newton start ``(Xs, s)`` into the state ``(X, coef, q, pts, dX, dZ, Jq, Jp)``;
    returns ``(status, s)``."""
    for j in range(X.shape[0]):
        X[j] = Xs[j]
    status, s_new, _, _ = family_chain(L, xstar, X, s, 1e-13, 40, I, Nc, t, Bc, h, q0, lo, hi, Ip, Np, P, dP,
                                       Nv, c, alpha, beta, Xt, coef, q, pts, dX, dZ, Jq, Jp)
    return status, s_new


@jit
def _constraints(pts, Jp, X, dX, q, Jq, spheres, r_link, floor_z, has_floor, base, caps, samples, lo, hi,
                 clearance, delta, g, G, vals, grads):
    """Every inequality as ``value >= 0`` with its gradient in ``t``: clearances less ``clearance`` (m), X steps
    less ``delta`` (m), then the finite lower and the finite upper joint sides (rad); returns the row count."""
    m = clearance_rows(pts, Jp, spheres, r_link, floor_z, has_floor, base, caps, samples, g, G)
    e = dX.shape[0]
    n = X.shape[0] - 1
    row = 0
    for i in range(m):
        vals[row] = g[i] - clearance
        for a in range(e):
            grads[row, a] = G[i, a]
        row += 1
    for j in range(n):
        vals[row] = X[j + 1] - X[j] - delta
        for a in range(e):
            grads[row, a] = dX[a, j + 1] - dX[a, j]
        row += 1
    for j in range(1, n + 1):
        if math.isfinite(lo[j]):
            vals[row] = q[j] - lo[j]
            for a in range(e):
                grads[row, a] = Jq[a, j]
            row += 1
    for j in range(1, n + 1):
        if math.isfinite(hi[j]):
            vals[row] = hi[j] - q[j]
            for a in range(e):
                grads[row, a] = -Jq[a, j]
            row += 1
    return row


@jit
def _objective(q, q_ref, w):
    """``sum w (q - q_ref)^2`` (rad^2)."""
    f = 0.0
    for j in range(q.shape[0]):
        r = q[j] - q_ref[j]
        f += w[j] * r * r
    return f


@jit
def _violation(vals, nr):
    """The worst violated row (0 when every row holds)."""
    v = 0.0
    for i in range(nr):
        v = max(v, -vals[i])
    return v


@jit
def _gradient(Jq, q, q_ref, w, out):
    """The objective's gradient ``2 Jq^T W (q - q_ref)`` (rad^2/m) into ``out``."""
    for a in range(Jq.shape[0]):
        s = 0.0
        for j in range(q.shape[0]):
            s += Jq[a, j] * w[j] * (q[j] - q_ref[j])
        out[a] = 2.0 * s


@jit
def sqp_kernel(L, xstar, q0, h, xn, zn, I, Nc, Bc, spheres, r_link, floor_z, has_floor, base, caps, samples,
               lo, hi, q_ref, w, clearance, delta, max_iter, q_start, warm, t_w, X_w, s_w,
               q_out, coef_out, t_out, X_out):
    """The SQP of :mod:`planner.ik.clearance` from the chain of ``q_start`` (rad), or from the warm state
    ``(t_w, X_w, s_w)`` when ``warm``. ``I, Nc`` the interpolation family of the nodes ``(xn, zn)`` (filled by the
    caller); ``lo, hi`` (N+1,) the joint box, rad.

    Writes the answer's ``q`` (rad), polynomial coefficients, ``t`` (m) and ``X`` (m) into the ``*_out`` arrays
    and returns ``(code, s, objective rad^2, violation, iterations, sigma, detail)``: ``code`` of
    :data:`OUTCOME_TEXT`, ``detail`` the Newton status (``SQP_START``) or the QP's exit (``SQP_QP_FAILED``).
    """
    n = L.shape[0]
    e = t_w.shape[0]
    K = I.shape[0] - 1
    M = K + 1 + e
    nv = e + 1
    # work arrays of the Newton solve (shared by every evaluation)
    Ip, Np = np.zeros(M), np.zeros(M)
    P, dP, Nv, Xt = np.zeros(n + 1), np.zeros(n + 1), np.zeros(n + 1), np.zeros(n + 1)
    c, alpha, beta = np.zeros(n), np.zeros(n), np.zeros(n)
    # two states: the current iterate and a trial
    Xc, qc, ptsc = np.zeros(n + 1), np.zeros(n + 1), np.zeros((n + 1, 3))
    dXc, dZc, Jqc, Jpc, coefc = np.zeros((e, n + 1)), np.zeros((e, n + 1)), np.zeros((e, n + 1)), \
        np.zeros((e, n + 1, 3)), np.zeros(M)
    Xr, qr, ptsr = np.zeros(n + 1), np.zeros(n + 1), np.zeros((n + 1, 3))
    dXr, dZr, Jqr, Jpr, coefr = np.zeros((e, n + 1)), np.zeros((e, n + 1)), np.zeros((e, n + 1)), \
        np.zeros((e, n + 1, 3)), np.zeros(M)
    n_clear = spheres.shape[0] * n + (n if has_floor else 0) + base.shape[0] * (n - 1) + caps.shape[0] * n
    g, G = np.zeros(n_clear), np.zeros((n_clear, e))
    n_max = n_clear + 3 * n
    valsc, gradsc = np.zeros(n_max), np.zeros((n_max, e))
    valsr, gradsr = np.zeros(n_max), np.zeros((n_max, e))
    # the starts: the warm state, or the chain of q_start with (s, t) the least-squares members through its
    # joints (with a near-zero and with a real ridge on t), and t = 0
    n_starts = 1 if warm else 3
    T0 = np.zeros((n_starts, e))
    X0 = np.zeros((n_starts, n + 1))
    S0 = np.zeros(n_starts)
    if warm:
        for a in range(e):
            T0[0, a] = t_w[a]
        for j in range(n + 1):
            X0[0, j] = X_w[j]
        S0[0] = s_w
    else:
        Xs, Zs = np.zeros(n + 1), np.zeros(n + 1)
        work = np.zeros((K, K + 1))
        chain_start(q_start, L, xstar, xn, zn, Xs, Zs, I, Nc, work)
        rows = n - 1
        A = np.zeros((rows + e, e + 1))
        b = np.zeros(rows + e)
        for j in range(rows):
            x = Xs[j + 1]
            iv, _ = horner(I, x)
            nvv, _ = horner(Nc, x)
            A[j, 0] = nvv
            for a in range(e):
                A[j, a + 1] = nvv * _basis(Bc, a, x)
            b[j] = Zs[j + 1] - iv
        Aw, bw, sol = np.zeros((rows + e, e + 1)), np.zeros(rows + e), np.zeros(e + 1)
        for k in range(2):
            lam = 1e-6 if k == 0 else RIDGE
            for a in range(e):
                for col in range(e + 1):
                    A[rows + a, col] = lam if col == a + 1 else 0.0
            for i in range(rows + e):
                bw[i] = b[i]
                for col in range(e + 1):
                    Aw[i, col] = A[i, col]
            least_squares(Aw, bw, sol)
            for a in range(e):
                T0[k, a] = sol[a + 1]
            S0[k] = sol[0]
            for j in range(n + 1):
                X0[k, j] = Xs[j]
        for j in range(n + 1):
            X0[2, j] = Xs[j]
        S0[2] = S0[1]
    # the start of least merit whose chain Newton converges
    t = np.zeros(e)
    best = math.inf
    s = 0.0
    last_status = CONVERGED
    found = False
    for k in range(n_starts):
        status, s_new = _evaluate(L, xstar, T0[k], X0[k], S0[k], I, Nc, Bc, h, q0, lo, hi, Ip, Np, P, dP, Nv, c,
                                  alpha, beta, Xt, Xr, coefr, qr, ptsr, dXr, dZr, Jqr, Jpr)
        last_status = status
        if status == CONVERGED:
            nr = _constraints(ptsr, Jpr, Xr, dXr, qr, Jqr, spheres, r_link, floor_z, has_floor, base, caps,
                              samples, lo, hi, clearance, delta, g, G, valsr, gradsr)
            m0 = _objective(qr, q_ref, w) + RHO * _violation(valsr, nr)
            if not found or m0 < best:
                found = True
                best = m0
                for a in range(e):
                    t[a] = T0[k, a]
                s = s_new
                Xc, Xr = Xr, Xc
                qc, qr = qr, qc
                ptsc, ptsr = ptsr, ptsc
                dXc, dXr = dXr, dXc
                dZc, dZr = dZr, dZc
                Jqc, Jqr = Jqr, Jqc
                Jpc, Jpr = Jpr, Jpc
                coefc, coefr = coefr, coefc
    if not found:
        return SQP_START, 0.0, math.inf, math.inf, 0, 0.0, last_status
    nrc = _constraints(ptsc, Jpc, Xc, dXc, qc, Jqc, spheres, r_link, floor_z, has_floor, base, caps, samples,
                       lo, hi, clearance, delta, g, G, valsc, gradsc)
    f = _objective(qc, q_ref, w)
    v = _violation(valsc, nrc)
    # the QP's work arrays: variables (d, sigma); rows: the box on d, sigma >= 0, the active rows, the trust box
    n_trust = 2 * (n - 1)
    n_qp = nv + n_max + n_trust
    Cq = np.zeros((n_qp, nv))
    lq, uq = np.zeros(n_qp), np.zeros(n_qp)
    Hq = np.zeros((nv, nv))
    fq = np.zeros(nv)
    sol = np.zeros(nv)
    gf = np.zeros(e)
    gs = np.zeros(e)
    H = np.zeros((e, e))
    gn = np.zeros((e, e))
    tt = np.zeros(e)
    Delta = DELTA0
    creep = 0
    it = 0
    code = SQP_ITER_LIMIT
    sigma = 0.0
    detail = 0
    ok = False
    while it < max_iter:
        it += 1
        _gradient(Jqc, qc, q_ref, w, gf)
        # the Hessian: forward differences of the exact gradient (the Gauss-Newton term where a difference's
        # chain does not converge), symmetrised, its eigenvalues raised to 1e-6 of the Gauss-Newton term's largest
        for a in range(e):
            for b2 in range(e):
                sacc = 0.0
                for j in range(n + 1):
                    sacc += Jqc[a, j] * w[j] * Jqc[b2, j]
                gn[a, b2] = 2.0 * sacc
        fd_ok = True
        for i in range(e):
            for a in range(e):
                tt[a] = t[a]
            hstep = FD_STEP * max(1.0, abs(t[i]))
            tt[i] += hstep
            status, _ = _evaluate(L, xstar, tt, Xc, s, I, Nc, Bc, h, q0, lo, hi, Ip, Np, P, dP, Nv, c, alpha,
                                  beta, Xt, Xr, coefr, qr, ptsr, dXr, dZr, Jqr, Jpr)
            if status != CONVERGED:
                fd_ok = False
                break
            _gradient(Jqr, qr, q_ref, w, gs)
            for a in range(e):
                H[a, i] = (gs[a] - gf[a]) / hstep
        if not fd_ok:
            for a in range(e):
                for b2 in range(e):
                    H[a, b2] = gn[a, b2]
        for a in range(e):
            for b2 in range(a + 1, e):
                m_ = 0.5 * (H[a, b2] + H[b2, a])
                H[a, b2] = m_
                H[b2, a] = m_
        lam_gn = np.linalg.eigvalsh(gn)
        floor = 1e-6 * max(float(np.max(lam_gn)), 1e-12)
        lam_h, V = np.linalg.eigh(H)
        for a in range(e):
            for b2 in range(e):
                sacc = 0.0
                for k in range(e):
                    sacc += V[a, k] * max(lam_h[k], floor) * V[b2, k]
                Hq[a, b2] = sacc
            Hq[a, e] = 0.0
            Hq[e, a] = 0.0
            fq[a] = gf[a]
        Hq[e, e] = 1.0
        fq[e] = RHO
        # the QP's rows
        row = 0
        for a in range(nv):
            for b2 in range(nv):
                Cq[row, b2] = 1.0 if a == b2 else 0.0
            if a < e:
                lq[row], uq[row] = -BOX, BOX
            else:
                lq[row], uq[row] = 0.0, 1e30
            row += 1
        for i in range(nrc):
            if valsc[i] < ACTIVATE:
                for a in range(e):
                    Cq[row, a] = gradsc[i, a]
                Cq[row, e] = 1.0
                lq[row], uq[row] = -valsc[i], 1e30
                row += 1
        first_trust = row
        for kind in range(2):
            for j in range(1, n):
                for a in range(e):
                    Cq[row, a] = dXc[a, j] if kind == 0 else dZc[a, j]
                Cq[row, e] = 0.0
                lq[row], uq[row] = -Delta, Delta
                row += 1
        qp_status, _ = dual_qp(Hq, fq, Cq[:row], lq[:row], uq[:row], sol)
        if qp_status != QP_OPTIMAL:
            code, detail = SQP_QP_FAILED, qp_status
            break
        sigma = sol[e]
        step = 0.0
        for r_ in range(first_trust, row):
            sacc = 0.0
            for a in range(e):
                sacc += Cq[r_, a] * sol[a]
            step = max(step, abs(sacc))
        if step <= STEP_TOL:
            if v <= FEAS_TOL:
                ok, code = True, SQP_OK
            else:
                code = SQP_LOCALLY_INFEASIBLE
            break
        phi = f + RHO * v
        alph = 1.0
        accepted = False
        s_t = s
        f_t = 0.0
        v_t = 0.0
        nrr = 0
        for _ in range(12):
            for a in range(e):
                tt[a] = t[a] + alph * sol[a]
            status, s_t = _evaluate(L, xstar, tt, Xc, s, I, Nc, Bc, h, q0, lo, hi, Ip, Np, P, dP, Nv, c, alpha,
                                    beta, Xt, Xr, coefr, qr, ptsr, dXr, dZr, Jqr, Jpr)
            if status == CONVERGED:
                nrr = _constraints(ptsr, Jpr, Xr, dXr, qr, Jqr, spheres, r_link, floor_z, has_floor, base, caps,
                                   samples, lo, hi, clearance, delta, g, G, valsr, gradsr)
                f_t = _objective(qr, q_ref, w)
                v_t = _violation(valsr, nrr)
                if f_t + RHO * v_t < phi - 1e-14 * max(1.0, abs(phi)) or (
                        alph * step <= 1e-9 and v_t <= max(v, FEAS_TOL)):
                    accepted = True
                    break
            alph *= 0.5
        if not accepted:
            Delta = 0.25 * min(Delta, step)
            if Delta <= STEP_TOL:
                if v <= FEAS_TOL:
                    ok, code = True, SQP_OK
                else:
                    code = SQP_NO_DESCENT
                break
            continue
        for a in range(e):
            t[a] = tt[a]
        s = s_t
        Xc, Xr = Xr, Xc
        qc, qr = qr, qc
        ptsc, ptsr = ptsr, ptsc
        dXc, dXr = dXr, dXc
        dZc, dZr = dZr, dZc
        Jqc, Jqr = Jqr, Jqc
        Jpc, Jpr = Jpr, Jpc
        coefc, coefr = coefr, coefc
        valsc, valsr = valsr, valsc
        gradsc, gradsr = gradsr, gradsc
        nrc = nrr
        f, v = f_t, v_t
        if alph == 1.0:
            Delta = min(2.0 * Delta, DELTA_MAX)
        creep = creep + 1 if alph <= CREEP_ALPHA else 0
        if creep >= CREEP_STEPS:
            # the quadratic model held over a small fraction of the box, CREEP_STEPS steps in a row: the next box
            # is twice the step taken (else every QP steps to the box again and the line search creeps)
            Delta = max(2.0 * alph * step, 4.0 * STEP_TOL)
            creep = 0
        if alph * step <= STEP_TOL and v <= FEAS_TOL:
            ok, code = True, SQP_OK
            break
    if code == SQP_ITER_LIMIT and v <= FEAS_TOL:
        ok, code = True, SQP_ACCEPTABLE
    if ok and v > FEAS_TOL:
        ok, code = False, SQP_INFEASIBLE
    for j in range(n + 1):
        q_out[j] = qc[j]
        X_out[j] = Xc[j]
    for j in range(M):
        coef_out[j] = coefc[j]
    for a in range(e):
        t_out[a] = t[a]
    return code, s, f, v, it, sigma, detail
