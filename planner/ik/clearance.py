"""Structured clearance solver: an SQP over the polynomial family's free coefficients (issue 19).

The problem is the clearance NLP of :mod:`planner.ik.polynomial` (``extra_degree = e >= 1``, sensed-sphere
slots, known geometry), written in the family's own coordinates (:mod:`planner.ik.clearance_kernels`): the
free coefficients ``t`` (e,), m, and for each ``t`` the chain on the curve placed by the O(N) Newton solve
(:func:`planner.ik.chain_newton.newton_core`), so that every equality of the NLP (tip on the target, joints
and tip on the curve, curve through the shoulder and every critical point, the link lengths) holds at
every iterate to the Newton tolerance (1e-13 m). What is left is

    minimise    f(t) = sum_j w_j (q_j(t) - q_ref,j)^2                              (rad^2)
    subject to  g_r(t) >= clearance            sphere, floor, base, mapped rows      (m)
                X_j(t) - X_{j-1}(t) >= delta                                        (m)
                lo_j <= q_j(t) <= hi_j         joint limits and the trust box        (rad)

**Iteration** (sequential quadratic programming with an l-infinity merit and a trust box). At ``t`` the
kernels give ``q``, the chain, ``dq/dt`` and every clearance with its exact gradient. The QP, in the step
``d`` (m) and one elastic slack ``sigma >= 0`` (m), is

    minimise    1/2 d^T H d + grad f^T d + rho sigma + 1/2 mu sigma^2
    subject to  g_r + G_r d + sigma >= clearance,   dX_j + (dX_j/dt) d + sigma >= delta,
                lo - q <= Jq d + sigma (and the upper side),     |d_i| <= Delta

with ``H`` the objective's Hessian (forward differences of its exact gradient, made positive definite:
the Gauss-Newton term alone oscillates when the chain cannot follow ``q_ref`` closely); only rows within ``ACTIVATE`` (m or rad) of their bound enter it (every row is evaluated at every
iterate, so a row that a step brings near enters the next QP). The slack keeps the QP feasible from an
infeasible start. It goes to DAQP (a dual active-set solver). A step is taken with the largest
``alpha in {1, 1/2, ..}`` that lowers the merit ``f + rho v`` (``v`` the worst violation, m or rad; the Newton
solve must converge at the trial point); ``Delta`` doubles after a full step and halves after a rejected one.
It stops at a feasible point whose step is below ``STEP_TOL`` m (a KKT point of the linearisation), or
reports failure: the iteration limit, a trust box below ``STEP_TOL``, or a QP whose slack stays positive
(locally infeasible). The caller (:meth:`planner.ik.polynomial.PolynomialIK.solve`) checks the answer with
Pinocchio and the same margins as IPOPT's, and falls back to IPOPT whenever this solver fails.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import daqp
import numpy as np

from planner.ik.chain_check import chain_lengths
from planner.ik.chain_newton import CONVERGED, STATUS_TEXT, chain_start, interpolation_family
from planner.ik.clearance_kernels import clearance_rows, family_chain, row_count
from robots.arm import Arm

#: rows within this distance of their bound enter the QP (m for clearances and X steps, rad for joints)
ACTIVATE = 0.15
#: a feasible iterate whose accepted step is below this (m, in t) is the answer
STEP_TOL = 1e-8
#: violation accepted as feasible inside the SQP (m or rad); the caller checks the answer again
FEAS_TOL = 1e-8
#: the message of a converged solve
SQP_CONVERGED = "structured SQP: converged"
#: penalty of the slack and of the merit (rad^2 per m)
RHO = 1e3
#: relative step of the forward differences of the objective's gradient (Hessian)
FD_STEP = 1e-6
#: bound on every step of a free coefficient, m (the QP stays bounded where the chain does not move)
BOX = 1e4
#: weight of the free coefficients in the least-squares start (m of fit per m of coefficient)
RIDGE = 0.05


def _stationary(violation: float, why: str) -> tuple[bool, str]:
    """The SQP can move no further: ``(True, SQP_CONVERGED)`` when its iterate is feasible (the worst constraint
    violation, m, within :data:`FEAS_TOL`), else ``(False, why)``."""
    return (True, SQP_CONVERGED) if violation <= FEAS_TOL else (False, why)


@dataclass(frozen=True)
class ClearanceAnswer:
    """What :meth:`StructuredClearance.solve` found.

    Attributes:
        ok: converged to a feasible KKT point of the linearised problem.
        x: ``(q, a)`` (rad, then the polynomial's coefficients lowest first; NaN when not ``ok``).
        t: the free coefficients, m.
        objective: ``sum w (q - q_ref)^2`` at ``x``, rad^2.
        violation: worst violated inequality at ``x`` (m or rad; 0 when feasible).
        iterations: SQP iterations.
        message: how it ended.
    """

    ok: bool
    x: np.ndarray
    t: np.ndarray
    objective: float
    violation: float
    iterations: int
    message: str


class StructuredClearance:
    """Build once per structure: the SQP of the module docstring.

    Args:
        arm: an N-link planar arm.
        n_critical: critical points the curve passes through (``k``).
        extra_degree: free coefficients ``e >= 1``.
        n_spheres: sensed-sphere slots.
        known: :class:`planner.model.known.KnownGeometry` or None.
        clearance: the clearance every row keeps, m.
        delta: minimum X step, m.
        samples_per_link: points per link for the base and mapped capsules.
        weights: objective weights per joint.
        max_iter: SQP iterations.
    """

    def __init__(self, arm: Arm, n_critical: int, extra_degree: int, *, n_spheres: int, known, clearance: float,
                 delta: float, samples_per_link: int, weights: np.ndarray, max_iter: int = 40):
        self.arm = arm
        self.L = chain_lengths(arm)
        n = len(self.L)
        self.n, self.k, self.e = n, int(n_critical), int(extra_degree)
        self.K = self.k + 2
        self.R = float(arm.reach)
        self.h = float(arm.shoulder_height)
        self.clearance, self.delta = float(clearance), float(delta)
        self.samples = int(samples_per_link)
        self.weights = np.asarray(weights, float)
        self.max_iter = int(max_iter)
        self.r_link = float(arm.link_radius)
        self.n_spheres = int(n_spheres)
        self.has_floor = known is not None and known.floor_z is not None
        self.floor_z = float(known.floor_z) if self.has_floor else 0.0
        base = np.zeros((0, 7))
        caps = np.zeros((0, 7))
        if known is not None:
            seg = known.base_segment(arm.shoulder_height)
            if seg is not None:
                base = np.concatenate([seg[0], seg[1], [known.base_radius]]).reshape(1, 7)
            caps = np.ascontiguousarray(known.mapped_capsules().T)
        self.base, self.caps = base, caps
        self.n_rows = row_count(n, self.n_spheres, self.has_floor, len(base), len(caps), self.samples)
        K, e, M = self.K, self.e, self.K + 1 + self.e
        self._I, self._Nc = np.zeros(K + 1), np.zeros(K + 1)
        self._work = np.zeros((K, K + 1))
        self._xn, self._zn = np.zeros(K), np.zeros(K)
        self._Ip, self._Np, self._coef = np.zeros(M), np.zeros(M), np.zeros(M)
        self._P, self._dP, self._Nv, self._Xt = (np.zeros(n + 1) for _ in range(4))
        self._c, self._alpha, self._beta = (np.zeros(n) for _ in range(3))
        self._Z = np.zeros(n + 1)
        # b_i(X) = Leg_i(2 X / R - 1) / R^(K - 1), i = 1..e, as monomial coefficients (e, e + 1)
        leg = np.polynomial.legendre.Legendre
        self._Bc = np.zeros((e, e + 1))
        for i in range(e):
            c = leg.basis(i + 1, domain=[0.0, self.R]).convert(kind=np.polynomial.Polynomial).coef
            self._Bc[i, : len(c)] = c / self.R ** (K - 1)
        self._g = np.zeros(self.n_rows)
        self._G = np.zeros((self.n_rows, e))
        self._last: tuple[np.ndarray, np.ndarray, np.ndarray, float] | None = None  # (q, t, X, s)
        # compile once on a stretched chain
        self.solve(np.array([0.7 * self.R, 0.0, self.h]), np.zeros((self.k, 3)), np.zeros(n + 1),
                   np.zeros((0, 4)), np.full(n + 1, -np.inf), np.full(n + 1, np.inf))
        self._last = None

    def reset(self) -> None:
        """Forget the warm start."""
        self._last = None

    # ------------------------------------------------------------------ pieces
    def _state(self):
        n, e = self.n, self.e
        return dict(X=np.zeros(n + 1), q=np.zeros(n + 1), pts=np.zeros((n + 1, 3)), dX=np.zeros((e, n + 1)),
                    dZ=np.zeros((e, n + 1)), Jq=np.zeros((e, n + 1)), Jp=np.zeros((e, n + 1, 3)))

    def _eval(self, t, X, s, q0, lo, hi, out):
        """The chain of ``t`` from the Newton start ``(X, s)`` into ``out``; ``(status, s, dxmin, excess)``."""
        out["X"][:] = X
        r = family_chain(self.L, float(X[-1]), out["X"], s, 1e-13, 40, self._I, self._Nc, t, self._Bc,
                         self.h, q0, lo, hi, self._Ip, self._Np, self._P, self._dP, self._Nv, self._c,
                         self._alpha, self._beta, self._Xt, self._coef, out["q"], out["pts"], out["dX"],
                         out["dZ"], out["Jq"], out["Jp"])
        out["coef"] = self._coef.copy()
        return r

    def _rows(self, st, spheres):
        """Every inequality as ``value - bound >= 0`` with its gradient: clearances, X steps, joint sides."""
        m = clearance_rows(st["pts"], st["Jp"], spheres, self.r_link, self.floor_z, self.has_floor, self.base,
                           self.caps, self.samples, self._g, self._G)
        X, dX = st["X"], st["dX"]
        return m, X, dX

    def _constraints(self, st, spheres, lo, hi):
        m, X, dX = self._rows(st, spheres)
        q, Jq = st["q"], st["Jq"]
        fin_lo, fin_hi = np.isfinite(lo[1:]), np.isfinite(hi[1:])
        vals = np.concatenate([self._g[:m] - self.clearance, np.diff(X) - self.delta,
                               (q[1:] - lo[1:])[fin_lo], (hi[1:] - q[1:])[fin_hi]])
        grads = np.concatenate([self._G[:m], np.diff(dX, axis=1).T, Jq[:, 1:].T[fin_lo], -Jq[:, 1:].T[fin_hi]])
        return vals, grads

    def _hessian(self, t, s, cur, gf, q0, lo, hi, q_ref, scratch) -> np.ndarray:
        """The objective's Hessian in ``t`` (rad^2/m^2): forward differences of its exact gradient
        ``2 Jq^T W (q - q_ref)`` (steps ``FD_STEP max(1, |t_i|)`` m), symmetrised, its eigenvalues raised to
        at least ``1e-6`` of the Gauss-Newton term's largest (positive definite for the QP). Where a
        difference's chain does not converge, the Gauss-Newton term ``2 Jq^T W Jq`` alone."""
        w, Jq, e = self.weights, cur["Jq"], self.e
        gn = 2.0 * (Jq * w) @ Jq.T
        H = np.empty((e, e))
        for i in range(e):
            tt = t.copy()
            hstep = FD_STEP * max(1.0, abs(t[i]))
            tt[i] += hstep
            st_, _, _, _ = self._eval(tt, cur["X"], s, q0, lo, hi, scratch)
            if st_ != CONVERGED:
                H = gn
                break
            H[:, i] = (2.0 * scratch["Jq"] @ (w * (scratch["q"] - q_ref)) - gf) / hstep
        H = 0.5 * (H + H.T)
        lam, V = np.linalg.eigh(H)
        floor = 1e-6 * max(float(np.max(np.linalg.eigvalsh(gn))), 1e-12)
        return (V * np.maximum(lam, floor)) @ V.T

    # ------------------------------------------------------------------ solve
    def solve(self, target, crit, q_start, spheres, lo, hi, q_ref=None) -> ClearanceAnswer:
        """The SQP from the chain of ``q_start`` (rad), the continuity reference ``q_ref`` (default
        ``q_start``); ``target`` (3,) and ``crit`` (k, 3) world, m; ``spheres`` (S, 4) rows ``(c, rho)`` m;
        ``lo, hi`` (N+1,) the joint box, rad (limits and trust region)."""
        n, e, K = self.n, self.e, self.K
        q_ref = np.asarray(q_start if q_ref is None else q_ref, float)
        spheres = np.ascontiguousarray(spheres, dtype=float).reshape(-1, 4)
        lo, hi = np.ascontiguousarray(lo, dtype=float), np.ascontiguousarray(hi, dtype=float)
        q0 = math.atan2(float(target[1]), float(target[0]))
        c0, s0 = math.cos(q0), math.sin(q0)
        xstar = c0 * target[0] + s0 * target[1]
        nan = np.full(n + 1 + K + 1 + e, np.nan)
        t = np.zeros(e)
        if not (lo[0] - 1e-9 <= q0 <= hi[0] + 1e-9):
            return ClearanceAnswer(False, nan, t, math.inf, math.inf, 0, "base angle outside the joint box")
        xn, zn = self._xn, self._zn
        xn[0], zn[0] = 0.0, 0.0
        xn[1], zn[1] = xstar, target[2] - self.h
        for i in range(self.k):
            xn[2 + i] = c0 * crit[i, 0] + s0 * crit[i, 1]
            zn[2 + i] = crit[i, 2] - self.h
        if not interpolation_family(xn, zn, self._I, self._Nc, self._work):
            return ClearanceAnswer(False, nan, t, math.inf, math.inf, 0, "interpolation nodes coincide")
        # the start: the chain of q_start, X rescaled to X*, (s, t) least-squares members through its joints
        # (nearly exact, and with a ridge on t); the one of least merit whose chain Newton converges
        X = np.zeros(n + 1)
        last = self._last
        starts = []
        if last is not None and np.array_equal(last[0], q_start) and last[2][-1] == xstar:
            starts.append((last[1].copy(), last[2].copy(), last[3]))
        else:
            chain_start(np.asarray(q_start, float), self.L, xstar, xn, zn, X, self._Z, self._I, self._Nc,
                        self._work)
            Xi = X[1:-1]
            Iv = np.polynomial.polynomial.polyval(Xi, self._I)
            Nv = np.polynomial.polynomial.polyval(Xi, self._Nc)
            A = np.column_stack([Nv] + [Nv * np.polynomial.polynomial.polyval(Xi, self._Bc[i]) for i in range(e)])
            for lam in (1e-6, RIDGE):
                # a ridge on t (m of fit per m of t): N - 1 joints may not determine e + 1 unknowns, and the
                # exact interpolant of a sharply bent chain may be far from any chain the objective wants
                ridge = np.zeros((e, e + 1))
                ridge[:, 1:] = lam * np.eye(e)
                sol = np.linalg.lstsq(np.vstack([A, ridge]), np.concatenate([self._Z[1:-1] - Iv, np.zeros(e)]),
                                      rcond=None)[0]
                starts.append((sol[1:].copy(), X.copy(), float(sol[0])))
            starts.append((np.zeros(e), X.copy(), starts[-1][2]))
        cur, trial = self._state(), self._state()
        best = None
        for t0, X0, s0_ in starts:
            status, s_new, _, _ = self._eval(t0, X0, s0_, q0, lo, hi, trial)
            if status == CONVERGED:
                vals, _ = self._constraints(trial, spheres, lo, hi)
                r0 = trial["q"] - q_ref
                m0 = float(np.sum(self.weights * r0 * r0)) + RHO * max(0.0, -float(vals.min(initial=0.0)))
                if best is None or m0 < best[0]:
                    best = (m0, t0, s_new)
                    cur, trial = trial, cur
        if best is None:
            return ClearanceAnswer(False, nan, t, math.inf, math.inf, 0,
                                   f"chain Newton at the start: {STATUS_TEXT[int(status)]}")
        _, t, s_new = best
        s = s_new
        w = self.weights

        def merit_parts(st):
            vals, grads = self._constraints(st, spheres, lo, hi)
            r = st["q"] - q_ref
            f = float(np.sum(w * r * r))
            v = max(0.0, -float(vals.min())) if vals.size else 0.0
            return f, v, vals, grads, r

        f, v, vals, grads, r = merit_parts(cur)
        Delta = 0.05
        it = 0
        msg = "iteration limit"
        ok = False
        while it < self.max_iter:
            it += 1
            Jq = cur["Jq"]  # (e, N+1)
            gf = 2.0 * Jq @ (w * r)
            H = self._hessian(t, s, cur, gf, q0, lo, hi, q_ref, trial)
            act = vals < ACTIVATE
            A = grads[act]
            b = -vals[act]  # A d + sigma >= b
            nv = e + 1
            Hq = np.zeros((nv, nv))
            Hq[:e, :e] = H
            Hq[e, e] = 1.0
            fq = np.concatenate([gf, [RHO]])
            # the trust region in m of chain motion: every interior joint moves at most Delta in X and in Z
            # (first-order); a loose box on d keeps the QP bounded where the chain does not move
            T = np.concatenate([cur["dX"][:, 1:-1].T, cur["dZ"][:, 1:-1].T])
            Aq = np.vstack([np.column_stack([A, np.ones(len(A))]), np.column_stack([T, np.zeros(len(T))])])
            bu = np.concatenate([np.full(e, BOX), [1e30], np.full(len(A), 1e30), np.full(len(T), Delta)])
            bl = np.concatenate([np.full(e, -BOX), [0.0], b, np.full(len(T), -Delta)])
            sol, _, flag, _ = daqp.solve(Hq, fq, np.ascontiguousarray(Aq), bu, bl)
            if flag < 1:
                msg = f"QP failed (DAQP exit {flag})"
                break
            d, sigma = sol[:e], float(sol[e])
            step = float(np.max(np.abs(T @ d), initial=0.0))  # m of chain motion
            if step <= STEP_TOL:
                ok, msg = _stationary(v, f"locally infeasible (violation {v:.3g}, slack {sigma:.3g})")
                break
            phi = f + RHO * v
            alpha = 1.0
            accepted = False
            for _ in range(12):
                tt = t + alpha * d
                st_, s_t, _, _ = self._eval(tt, cur["X"], s, q0, lo, hi, trial)
                if st_ == CONVERGED:
                    f_t, v_t, vals_t, grads_t, r_t = merit_parts(trial)
                    if f_t + RHO * v_t < phi - 1e-14 * max(1.0, abs(phi)) or (
                            alpha * step <= 1e-9 and v_t <= max(v, FEAS_TOL)):
                        accepted = True
                        break
                alpha *= 0.5
            if not accepted:
                Delta = 0.25 * min(Delta, step)
                if Delta <= STEP_TOL:
                    ok, msg = _stationary(v, f"no descent (violation {v:.3g})")
                    break
                continue
            t, s = tt, s_t
            cur, trial = trial, cur
            f, v, vals, grads, r = f_t, v_t, vals_t, grads_t, r_t
            if alpha == 1.0:
                Delta = min(2.0 * Delta, 0.5)
            if alpha * step <= STEP_TOL and v <= FEAS_TOL:
                ok, msg = True, SQP_CONVERGED
                break
        if ok and v > FEAS_TOL:
            ok, msg = False, f"infeasible (violation {v:.3g})"
        x = np.concatenate([cur["q"], cur["coef"]])
        if ok:
            self._last = (cur["q"].copy(), t.copy(), cur["X"].copy(), s)
        return ClearanceAnswer(ok, x if ok else nan, t, f, v, it, msg)
