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
                lo - q <= Jq d + sigma (and the upper side),
                |(dX_j/dt) d| <= Delta,  |(dZ_j/dt) d| <= Delta   (interior joints: the trust box, m),
                |d_i| <= BOX

with ``H`` the objective's Hessian (forward differences of its exact gradient, made positive definite:
the Gauss-Newton term alone oscillates when the chain cannot follow ``q_ref`` closely); only rows within ``ACTIVATE`` (m or rad) of their bound enter it (every row is evaluated at every
iterate, so a row that a step brings near enters the next QP). The slack keeps the QP feasible from an
infeasible start. It goes to the dual active-set method of :mod:`planner.ik.dual_qp` (Goldfarb-Idnani),
and the whole iteration, its start included, is one compiled call (:func:`planner.ik.clearance_sqp.sqp_kernel`).
A step is taken with the largest
``alpha in {1, 1/2, ..}`` that lowers the merit ``f + rho v`` (``v`` the worst violation, m or rad; the Newton
solve must converge at the trial point); ``Delta`` doubles after a full step (to at most 0.5 m), falls to a
quarter of the step after a rejected one, and to twice the step taken after ``CREEP_STEPS`` steps in a row
shortened to at most ``CREEP_ALPHA`` (the quadratic model holding over a sliver of the box: without it such
solves crept for the whole iteration limit). It stops at a feasible point whose step is below ``STEP_TOL`` m
(a KKT point of the linearisation); a feasible iterate at the iteration limit is an answer too
(:data:`SQP_FEASIBLE`: every constraint holds, the objective lower than at the start, not shown minimal).
Otherwise it reports failure: the iteration limit while infeasible, a trust box below ``STEP_TOL``, or a QP
whose slack stays positive (locally infeasible). The caller (:meth:`planner.ik.polynomial.PolynomialIK.solve`) checks the answer with
Pinocchio and the same margins as IPOPT's, and falls back to IPOPT whenever this solver fails.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.ik.chain_check import chain_lengths
from planner.ik.chain_newton import STATUS_TEXT, interpolation_family
from planner.ik.clearance_kernels import row_count
from planner.ik.clearance_sqp import (ACTIVATE, BOX, FD_STEP, FEAS_TOL, OUTCOME_TEXT, RHO, RIDGE, SQP_ACCEPTABLE,
                                      SQP_ANSWERS, SQP_OK, SQP_START, STEP_TOL, sqp_kernel)
from robots.arm import Arm

__all__ = ["ACTIVATE", "BOX", "FD_STEP", "FEAS_TOL", "RHO", "RIDGE", "STEP_TOL", "SQP_CONVERGED", "SQP_FEASIBLE",
           "ClearanceAnswer", "StructuredClearance"]

#: the message of a converged solve
SQP_CONVERGED = OUTCOME_TEXT[SQP_OK]
#: the message of a feasible answer at the iteration limit (every constraint holds, the objective not minimal)
SQP_FEASIBLE = OUTCOME_TEXT[SQP_ACCEPTABLE]


@dataclass(frozen=True)
class ClearanceAnswer:
    """What :meth:`StructuredClearance.solve` found.

    Attributes:
        ok: a feasible KKT point of the linearised problem, or a feasible iterate at the iteration limit (the
            message says which: :data:`SQP_CONVERGED`, :data:`SQP_FEASIBLE`).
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
        K, e = self.K, self.e
        self._I, self._Nc = np.zeros(K + 1), np.zeros(K + 1)
        self._work = np.zeros((K, K + 1))
        self._xn, self._zn = np.zeros(K), np.zeros(K)
        self._t0, self._X0 = np.zeros(e), np.zeros(n + 1)  # the warm-state arguments of a cold solve
        # b_i(X) = Leg_i(2 X / R - 1) / R^(K - 1), i = 1..e, as monomial coefficients (e, e + 1)
        leg = np.polynomial.legendre.Legendre
        self._Bc = np.zeros((e, e + 1))
        for i in range(e):
            c = leg.basis(i + 1, domain=[0.0, self.R]).convert(kind=np.polynomial.Polynomial).coef
            self._Bc[i, : len(c)] = c / self.R ** (K - 1)
        self._last: tuple[np.ndarray, np.ndarray, np.ndarray, float] | None = None  # (q, t, X, s)
        # compile once on a stretched chain
        self.solve(np.array([0.7 * self.R, 0.0, self.h]), np.zeros((self.k, 3)), np.zeros(n + 1),
                   np.zeros((0, 4)), np.full(n + 1, -np.inf), np.full(n + 1, np.inf))
        self._last = None

    def reset(self) -> None:
        """Forget the warm start."""
        self._last = None

    def solve(self, target, crit, q_start, spheres, lo, hi, q_ref=None) -> ClearanceAnswer:
        """The SQP from the chain of ``q_start`` (rad), the continuity reference ``q_ref`` (default
        ``q_start``); ``target`` (3,) and ``crit`` (k, 3) world, m; ``spheres`` (S, 4) rows ``(c, rho)`` m;
        ``lo, hi`` (N+1,) the joint box, rad (limits and trust region). One compiled call
        (:func:`planner.ik.clearance_sqp.sqp_kernel`); warm from this solver's last answer when ``q_start`` is
        that answer's configuration on the same target distance."""
        n, e, K = self.n, self.e, self.K
        q_start = np.ascontiguousarray(q_start, dtype=float)
        q_ref = q_start if q_ref is None else np.ascontiguousarray(q_ref, dtype=float)
        spheres = np.ascontiguousarray(spheres, dtype=float).reshape(-1, 4)
        lo, hi = np.ascontiguousarray(lo, dtype=float), np.ascontiguousarray(hi, dtype=float)
        q0 = math.atan2(float(target[1]), float(target[0]))
        c0, s0 = math.cos(q0), math.sin(q0)
        xstar = c0 * target[0] + s0 * target[1]
        nan = np.full(n + 1 + K + 1 + e, np.nan)
        if not (lo[0] - 1e-9 <= q0 <= hi[0] + 1e-9):
            return ClearanceAnswer(False, nan, np.zeros(e), math.inf, math.inf, 0, "base angle outside the joint box")
        xn, zn = self._xn, self._zn
        xn[0], zn[0] = 0.0, 0.0
        xn[1], zn[1] = xstar, target[2] - self.h
        for i in range(self.k):
            xn[2 + i] = c0 * crit[i, 0] + s0 * crit[i, 1]
            zn[2 + i] = crit[i, 2] - self.h
        if not interpolation_family(xn, zn, self._I, self._Nc, self._work):
            return ClearanceAnswer(False, nan, np.zeros(e), math.inf, math.inf, 0, "interpolation nodes coincide")
        last = self._last
        warm = last is not None and np.array_equal(last[0], q_start) and last[2][-1] == xstar
        t_w, X_w, s_w = (last[1], last[2], last[3]) if warm else (self._t0, self._X0, 0.0)
        q_out, coef, t, X = np.empty(n + 1), np.empty(K + 1 + e), np.empty(e), np.empty(n + 1)
        code, s, f, v, it, sigma, detail = sqp_kernel(
            self.L, float(xstar), q0, self.h, xn, zn, self._I, self._Nc, self._Bc, spheres, self.r_link,
            self.floor_z, self.has_floor, self.base, self.caps, self.samples, lo, hi, q_ref, self.weights,
            self.clearance, self.delta, self.max_iter, q_start, warm, t_w, X_w, s_w, q_out, coef, t, X)
        ok = code in SQP_ANSWERS
        msg = OUTCOME_TEXT[code].format(v=v, sigma=sigma,
                                        x=STATUS_TEXT.get(int(detail), detail) if code == SQP_START else detail)
        if ok:
            self._last = (q_out.copy(), t.copy(), X.copy(), s)
        return ClearanceAnswer(ok, np.concatenate([q_out, coef]) if ok else nan, t, f, v, it, msg)
