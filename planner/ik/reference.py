"""The authors' earlier polynomial-shape IK: circle-curve intersections and a root search.

Independent of CasADi; it cross-checks :class:`planner.ik.PolynomialIK` and
is its speed baseline. In the arm plane of azimuth ``q0 = atan2(y*, x*)``
the curves through the shoulder, the target and the critical points form
the one-parameter family ``Z_s(X) = I(X) + s N(X)`` (:mod:`planner.model.shape`).
For a value of ``s``:

1. start at the shoulder ``(X_0, Z_0) = (0, 0)``;
2. place joint ``j`` at the first intersection, beyond joint ``j - 1``, of
   the circle of radius ``L_j`` around joint ``j - 1`` with the curve: the
   smallest root ``X > X_{j-1}`` of
   ``g_j(X) = (X - X_{j-1})^2 + (Z_s(X) - Z_{j-1})^2 - L_j^2``.
   ``g_j(X_{j-1}) = -L_j^2 < 0`` and ``g_j(X_{j-1} + L_j) >= 0``, so the
   root exists in ``(X_{j-1}, X_{j-1} + L_j]``; it is bracketed on a grid
   and refined with Brent's method;
3. the tip lands at ``X_N(s)``, a continuous function of ``s``.

``X_N(s) = X*`` is solved by bracketing around the free coefficient of the
starting configuration (or of a gently arched curve) and Brent's method.
The joint angles follow from the link directions ``phi_j``:
``q_j = -(phi_j - phi_{j-1})`` with ``phi_0 = 0`` (pitch joints turn about
+Y, so a positive angle lowers the link).
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import brentq, minimize_scalar

from planner.ik.result import IKReason, IKResult, check_solution, failure, reachability, validate_inputs
from planner.model.shape import PolynomialFamily, degree_for, to_plane
from robots.arm import Arm
from planner.core.errors import InvalidSetting


class ReferenceIK:
    """Circle-curve intersection IK with a bracketing root search on the free coefficient.

    Args:
        arm: an N-link planar arm.
        grid: points per link used to bracket each circle-curve intersection.
        xtol: absolute tolerance of the root searches, m (and 1/m^(k+1) for ``s``).
        min_radius, ee_tolerance, shape_tolerance: as for :class:`PolynomialIK`.
    """

    def __init__(self, arm: Arm, *, grid: int = 48, xtol: float = 1e-14, min_radius: float | None = None,
                 ee_tolerance: float = 1e-6, shape_tolerance: float = 1e-6):
        if not arm.is_planar_chain:
            raise InvalidSetting(f"ReferenceIK needs an N-link planar arm, got {arm.name}")
        self.arm = arm
        self.grid = int(grid)
        self.xtol = float(xtol)
        self.min_radius = 0.1 * arm.reach if min_radius is None else float(min_radius)
        self.ee_tolerance = ee_tolerance
        self.shape_tolerance = shape_tolerance
        self._fractions = np.linspace(0.0, 1.0, self.grid + 1)[1:]
        self._evaluations = 0

    # ---------------------------------------------------------------- placing
    def place(self, coefficients: np.ndarray) -> np.ndarray | None:
        """In-plane joint positions (N+1, 2) on the curve; None when a link cannot be placed."""
        c = np.asarray(coefficients, dtype=float)
        pv = np.polynomial.polynomial.polyval
        pts = np.zeros((self.arm.n_links + 1, 2))
        x, z = 0.0, float(pv(0.0, c))
        pts[0] = (x, z)
        for j, L in enumerate(self.arm.link_lengths, start=1):
            xs = x + L * self._fractions
            g = (xs - x) ** 2 + (pv(xs, c) - z) ** 2 - L * L
            idx = int(np.argmax(g >= 0.0))
            if g[idx] < 0.0:  # numerically impossible, see module docstring
                return None
            lo = x if idx == 0 else xs[idx - 1]
            hi = xs[idx]
            if g[idx] == 0.0:
                xn = hi
            else:
                xn = brentq(lambda X, x=x, z=z, L=L: (X - x) ** 2 + (pv(X, c) - z) ** 2 - L * L,
                            lo, hi, xtol=self.xtol, rtol=4 * np.finfo(float).eps)
            x, z = xn, float(pv(xn, c))
            pts[j] = (x, z)
        self._evaluations += 1
        return pts

    def _landing(self, family: PolynomialFamily, s: float) -> float:
        pts = self.place(family.member(s).coefficients)
        return np.nan if pts is None else float(pts[-1, 0] - family.target[0])

    def configuration(self, pts: np.ndarray, q0: float) -> np.ndarray:
        """Joint angles (rad) of a chain with in-plane joint positions ``pts`` at azimuth ``q0``."""
        d = np.diff(pts, axis=0)
        phi = np.arctan2(d[:, 1], d[:, 0])
        q = np.empty(self.arm.nq)
        q[0] = q0
        q[1:] = -np.diff(np.concatenate([[0.0], phi]))
        return q

    # ------------------------------------------------------------------ solve
    def _start_coefficient(self, family: PolynomialFamily, q_init: np.ndarray | None) -> float:
        """The family member closest (least squares) to the chain of ``q_init``; a gentle arch without one."""
        X = np.linspace(0.0, family.target[0], 9)[1:-1]
        N = np.polynomial.polynomial.polyval(X, family.null())
        if q_init is None:
            # the member whose mid-span bulge is 10 % of the reach, arched upwards
            k = int(np.argmax(np.abs(N)))
            return float(0.1 * self.arm.reach / N[k]) if N[k] != 0 else 0.0
        xz = to_plane(self.arm.chain_points(q_init), float(q_init[0]), self.arm.shoulder_height)[1:-1]
        Nj = np.polynomial.polynomial.polyval(xz[:, 0], family.null())
        Ij = np.polynomial.polynomial.polyval(xz[:, 0], family.interpolant())
        den = float(np.dot(Nj, Nj))
        return float(np.dot(Nj, xz[:, 1] - Ij) / den) if den > 0 else 0.0

    def solve(self, target, critical_points=(), q_init=None) -> IKResult:
        """Same contract as :meth:`PolynomialIK.solve` (``q_init`` selects the root nearest it)."""
        arm = self.arm
        t_start = time.perf_counter()
        target, crit, qi = validate_inputs(arm, target, critical_points, q_init)
        degree = degree_for(len(crit))
        bad = reachability(arm, target, self.min_radius)
        if bad is not None:
            return failure(arm, degree, bad[0], bad[1], solve_time=time.perf_counter() - t_start)
        q0 = float(np.arctan2(target[1], target[0]))
        h = arm.shoulder_height
        crit_xz = to_plane(crit, q0, h) if len(crit) else np.zeros((0, 2))
        family = PolynomialFamily.through(to_plane(target, q0, h), crit_xz)
        try:
            family.interpolant()
        except (ValueError, np.linalg.LinAlgError) as exc:
            return failure(arm, degree, IKReason.NO_ROOT, f"interpolation nodes are degenerate: {exc}",
                           solve_time=time.perf_counter() - t_start)
        self._evaluations = 0
        s0 = self._start_coefficient(family, qi)
        scale = 1.0 / max(float(np.max(np.abs(np.polynomial.polynomial.polyval(
            np.linspace(0, family.target[0], 17), family.null())))), 1e-12)
        roots = self._roots(family, s0, scale)
        if not roots:
            return failure(arm, degree, IKReason.NO_ROOT,
                           "no free coefficient lands the tip on the target (root search found no bracket)",
                           solve_time=time.perf_counter() - t_start)
        candidates = []
        for s in roots:
            pts = self.place(family.member(s).coefficients)
            candidates.append((s, pts, self.configuration(pts, q0)))
        if qi is not None:  # the root whose configuration is nearest the start
            s, pts, q = min(candidates, key=lambda c: float(np.max(np.abs(c[2] - qi))))
        else:  # the root nearest the gentle arch
            s, pts, q = min(candidates, key=lambda c: abs(c[0] - s0))
        poly = family.member(s)
        ee, shape_res, crit_res, violations = check_solution(
            arm, q, poly.coefficients, target, crit,
            ee_tolerance=self.ee_tolerance, shape_tolerance=self.shape_tolerance)
        success = not violations
        return IKResult(
            q=q, coefficients=poly.coefficients, degree=degree, success=success,
            message="root found" if success else "; ".join(violations),
            reason=IKReason.OK if success else IKReason.CONSTRAINT_VIOLATION,
            ee_error=ee, shape_residual=shape_res, critical_residual=crit_res,
            solve_time=time.perf_counter() - t_start, iterations=self._evaluations, violations=violations,
        )

    def _roots(self, family: PolynomialFamily, s0: float, scale: float) -> list[float]:
        """The first root of the landing error on each side of ``s0``, searched outwards with growing steps.

        A sign change is accepted as a root only when Brent's method lands
        the tip on the target to 1e-9 m (a jump of the first intersection
        also changes the sign); otherwise the search goes on.
        """
        f0 = self._landing(family, s0)
        if f0 == 0.0:
            return [s0]
        found: list[float] = []
        for direction in (+1, -1):
            s_prev, f_prev = s0, f0
            step = 1e-5 * scale
            while step < 1e3 * scale:
                s_new = s0 + direction * step
                f_new = self._landing(family, s_new)
                if np.isfinite(f_new) and np.isfinite(f_prev) and np.sign(f_new) != np.sign(f_prev):
                    lo, hi = min(s_prev, s_new), max(s_prev, s_new)
                    root = brentq(lambda v: self._landing(family, v), lo, hi, xtol=1e-15 * scale,
                                  rtol=4 * np.finfo(float).eps, maxiter=200)
                    if abs(self._landing(family, root)) < 1e-9:
                        found.append(root)
                        break
                s_prev, f_prev = s_new, f_new
                step *= 1.5
        if not found:
            # a double root (the target at the family's farthest landing) shows no sign change:
            # take the extremum of the landing error near s0 when it touches zero
            res = minimize_scalar(lambda v: abs(self._landing(family, v)), bounds=(s0 - 0.5 * scale, s0 + 0.5 * scale),
                                  method="bounded", options={"xatol": 1e-14 * scale, "maxiter": 500})
            if res.success and abs(self._landing(family, res.x)) < 1e-9:
                found.append(float(res.x))
        return found
