"""Polynomial-shape IK as a CasADi nonlinear program (docs/design.md section 2).

Unknowns: the joint angles ``q`` (rad, ``N + 1``) and the coefficients
``a = (a0, ..., am)`` of the configuration polynomial, ``m = 2 + k`` for
``k`` critical points. With ``p_j(q)`` the world positions of the shoulder,
the pitch joints and the tip (forward kinematics from Pinocchio, see
:mod:`planner.model.kinematics`) and ``(X_j, Z_j)`` their in-plane coordinates at
azimuth ``q0``::

    minimise    sum_i w_i (q_i - q_ref,i)^2                    (continuity)
    subject to  p_tip(q) = p*                                   (3 equations)
                a0 = 0                                          (through the shoulder)
                Z_j - P_a(X_j) = 0,   j = 1..N                  (joints and tip on the curve)
                Z_ci - P_a(X_ci) = 0, i = 1..k                  (through every critical point)
                X_{j+1} - X_j >= delta                          (the curve is a graph over X)
                q_lower <= q <= q_upper                         (joint limits)
                d(link_l, obstacle_o) >= margin                 (clearance mode only)
                |c_s - link_l| - rho_s - r_link >= margin       (sensed spheres, exact)
                z_j >= floor + r_link + margin, base cleared    (known geometry)

The equalities are square (``N + k + 3`` unknowns once ``a0`` is fixed), so
solutions are isolated and the objective picks the one nearest ``q_ref``.
A square system leaves a clearance constraint nothing to act on, so in
clearance mode the polynomial gets ``extra_degree`` (default 1) more
coefficients: the curves through the same points then form a
``1 + extra_degree`` parameter family, the tip landing fixes one parameter
and the clearance constraints and the objective choose among the rest.
The NLP is built once per ``(N, k, n_obstacles)`` and solved many times
with new parameters ``(p*, critical points, q_ref, obstacles)``,
warm-started from the previous solution (primal and dual).

Solvers:

* ``"structured"`` (the default for the square system: ``extra_degree = 0``
  and no clearance obstacles): the O(N) Newton iteration of
  :mod:`planner.ik.structured` on the chain-on-curve form of the square
  system, compiled with numba, warm-started from the previous solution,
  then checked with one Pinocchio pass;
* ``"newton"``: CasADi's generic Newton rootfinder on the square equality
  system in ``(q, a)`` (skipped when interpolation nodes coincide: the
  system is then singular everywhere, :func:`planner.ik.chain_newton.nodes_coincide`);
* ``"ipopt"``: the interior-point NLP above (the default in clearance mode).

``structured`` and ``newton`` only check the inequalities; whenever their
candidate is rejected (no convergence, an inequality, or the Pinocchio
check: :func:`planner.ik.result.check_solution`, or for ``structured`` its
one-pass equivalent :meth:`planner.ik.structured.StructuredNewton.check`),
the NLP is solved with IPOPT from the same start before the solve reports
failure.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence

import casadi as ca
import numpy as np

from planner.ik.result import (OFF_PLANE_TOLERANCE_REACHES, IKReason, IKResult, check_solution, failure, reachability,
                               validate_inputs)
from planner.ik.chain_newton import BAD_NODES, STATUS_TEXT, nodes_coincide
from planner.ik.clearance import SQP_CONVERGED, SQP_FEASIBLE, StructuredClearance
from planner.ik.structured import StructuredNewton
from planner.model.geometry import segment_distances
from planner.model.kinematics import SymbolicKinematics, chain_points_function
from planner.model.obstacles import capsule_parameters, check_extent, link_clearances, segment_point_distance
from planner.model.shape import degree_for, to_plane
from planner.core.validation import integer, non_negative_real, positive_int, positive_real
from robots.arm import Arm
from planner.core.errors import InvalidSetting


def initial_guess(arm: Arm, target: np.ndarray, bulge: float = 1.0) -> np.ndarray:
    """A configuration whose chain follows a circular arc of the chain's length from the shoulder towards ``target``.

    ``bulge = +1`` arches the arc upwards, ``-1`` downwards. The arc's
    chord is the shoulder-target segment; its angle ``theta`` solves
    ``sin(theta/2) / (theta/2) = |chord| / L``. Used as the cold start.
    """
    q0 = float(np.arctan2(target[1], target[0]))
    X, Z = to_plane(target, q0, arm.shoulder_height)
    chord = float(np.hypot(X, Z))
    L = arm.reach
    ratio = min(chord / L, 1.0 - 1e-9)
    lo, hi = 1e-9, 2 * np.pi - 1e-9  # sin(x/2)/(x/2) decreasing on (0, 2 pi)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if np.sin(mid / 2) / (mid / 2) > ratio:
            lo = mid
        else:
            hi = mid
    theta = min(0.5 * (lo + hi), np.deg2rad(150))
    alpha = np.arctan2(Z, X)
    s = np.concatenate([[0.0], np.cumsum(arm.link_lengths)]) / L  # arc-length fractions
    # tangent direction along the arc rotates by theta from start to end
    start_dir = alpha + bulge * theta / 2
    phis = start_dir - bulge * theta * (0.5 * (s[:-1] + s[1:]))
    q = np.zeros(arm.nq)
    q[0] = q0
    q[1:] = -np.diff(np.concatenate([[0.0], phis]))
    return np.clip(q, arm.limits.lower, arm.limits.upper)


def neutral_starts(arm: Arm, target: np.ndarray) -> list[np.ndarray]:
    """The starts of a retry (rad): the arcs of :func:`initial_guess` bulging up and down (the free
    parabola's cold starts), and the straight arm on the target's azimuth."""
    straight = np.zeros(arm.nq)
    straight[0] = float(np.arctan2(target[1], target[0]))
    return [initial_guess(arm, target, 1.0), initial_guess(arm, target, -1.0),
            np.clip(straight, arm.limits.lower, arm.limits.upper)]


#: starts drawn in the joint box by :meth:`PolynomialIK.solve`'s last retry (a solver warm from its own answer)
RESTARTS = 4


def restart_starts(arm: Arm, target: np.ndarray, count: int) -> list[np.ndarray]:
    """``count`` configurations (rad) drawn uniformly in the joint box (the pitch joints within +-pi/2 as
    well), the base on the target's azimuth; the draw is seeded by the target's bytes, so a solve is
    deterministic in its inputs."""
    target = np.asarray(target, dtype=float)
    rng = np.random.default_rng(np.frombuffer(target.tobytes(), dtype=np.uint32))
    lo = np.maximum(arm.limits.lower, -np.pi / 2)
    hi = np.minimum(arm.limits.upper, np.pi / 2)
    out = []
    for _ in range(int(count)):
        q = rng.uniform(lo, hi)
        q[0] = np.clip(np.arctan2(target[1], target[0]), arm.limits.lower[0], arm.limits.upper[0])
        out.append(q)
    return out


def fit_coefficients(arm: Arm, q: np.ndarray, degree: int) -> np.ndarray:
    """Least-squares polynomial through the chain of ``q`` with ``a0 = 0`` (a warm start for ``a``)."""
    xz = to_plane(arm.chain_points(q), float(q[0]), arm.shoulder_height)
    V = np.vander(xz[1:, 0], degree + 1, increasing=True)[:, 1:]
    a = np.linalg.lstsq(V, xz[1:, 1], rcond=None)[0]
    return np.concatenate([[0.0], a])


class PolynomialIK:
    """Build once, solve many: the polynomial-shape IK NLP of the module docstring.

    Args:
        arm: an N-link planar arm from :func:`robots.nlink_arm`.
        n_critical: number ``k`` of critical points the curve must pass through.
        solver: ``"structured"``, ``"newton"`` or ``"ipopt"``; default
            (None): ``"structured"`` for the square system (``extra_degree = 0``,
            no obstacles) when the arm has the chain structure it needs,
            ``"ipopt"`` otherwise.
        n_obstacles: number of capsule obstacles for clearance constraints (0: paper mode).
        n_spheres: number of sensed-sphere slots ``(c, rho)`` (:class:`planner.sensing.model.SensedModel`),
            each imposing the exact link-sphere clearance ``|c - link| - rho - r_link >= clearance``
            (an unused slot is a sphere of radius 0 far away).
        known: :class:`planner.model.known.KnownGeometry` (floor, base, mapped obstacles) imposed as hard
            constraints with the same ``clearance`` (None: none).
        clearance: minimum link-obstacle distance in clearance mode, m.
        extra_degree: coefficients added beyond ``2 + k``; default 1 in
            clearance mode, 0 otherwise (see the module docstring).
        samples_per_link: points per link where clearance is imposed.
        weights: objective weights per joint (default 1).
        min_radius: targets closer to the base axis than this (m) are refused;
            default 10 % of the reach.
        ee_tolerance, shape_tolerance: success thresholds of the independent check, m.
        delta: minimum X step between consecutive joints, m.
        solver_options: extra IPOPT options.
        neutral_retry: before reporting a failure, solve again from the neutral starts
            (:meth:`solve`); the planner, which has starts of its own, turns it off.
        ipopt_fallback: where a structured solver (Newton, the clearance SQP) fails, solve the NLP with IPOPT
            (the last resort); False reports the structured solver's failure instead. The planner turns it off
            for the clearance problem, whose failure it answers with the wider relaxed problem.
    """

    def __init__(
        self,
        arm: Arm,
        n_critical: int = 0,
        solver: str | None = None,
        *,
        n_obstacles: int = 0,
        n_spheres: int = 0,
        known=None,
        clearance: float = 0.0,
        extra_degree: int | None = None,
        samples_per_link: int = 9,
        weights: Sequence[float] | None = None,
        min_radius: float | None = None,
        ee_tolerance: float = 1e-6,
        shape_tolerance: float = 1e-6,
        delta: float | None = None,
        solver_options: dict | None = None,
        neutral_retry: bool = True,
        ipopt_fallback: bool = True,
    ):
        if not arm.is_planar_chain:
            raise InvalidSetting(f"PolynomialIK needs an N-link planar arm, got {arm.name}")
        if solver not in (None, "structured", "ipopt", "newton"):
            raise InvalidSetting(f"solver must be 'structured', 'ipopt' or 'newton', got {solver!r}")
        n_critical = integer("n_critical", n_critical, minimum=0)
        n_obstacles = integer("n_obstacles", n_obstacles, minimum=0)
        clearance = non_negative_real("clearance", clearance, unit="m")
        extra_degree = None if extra_degree is None else integer("extra_degree", extra_degree, minimum=0)
        samples_per_link = positive_int("samples_per_link", samples_per_link)
        min_radius = None if min_radius is None else non_negative_real("min_radius", min_radius, unit="m")
        ee_tolerance = positive_real("ee_tolerance", ee_tolerance, unit="m")
        shape_tolerance = positive_real("shape_tolerance", shape_tolerance, unit="m")
        delta = None if delta is None else positive_real("delta", delta, unit="m")
        self.arm = arm
        self.neutral_retry = bool(neutral_retry)
        self.ipopt_fallback = bool(ipopt_fallback)
        self.n_critical = int(n_critical)
        self.n_obstacles = int(n_obstacles)
        if n_spheres < 0 or int(n_spheres) != n_spheres:
            raise InvalidSetting(f"n_spheres must be a non-negative integer, got {n_spheres!r}")
        self.n_spheres = int(n_spheres)
        self.known = known
        self.clearance = float(clearance)
        self.samples_per_link = int(samples_per_link)
        self.extra_degree = (1 if (self.n_obstacles or self.n_spheres) else 0) if extra_degree is None else int(extra_degree)
        if self.extra_degree < 0:
            raise InvalidSetting("extra_degree must be >= 0")
        square = self.extra_degree == 0 and self.n_obstacles == 0 and self.n_spheres == 0 and known is None
        if solver in ("newton", "structured") and self.extra_degree:
            raise InvalidSetting(f"the {solver} solver needs the square system: use extra_degree=0 or solver='ipopt'")
        if solver == "structured" and (self.n_obstacles or self.n_spheres or known is not None):
            raise InvalidSetting("the structured solver has no clearance constraints: use solver='ipopt'")
        self.degree = degree_for(self.n_critical) + self.extra_degree
        self.min_radius = 0.1 * arm.reach if min_radius is None else float(min_radius)
        self.ee_tolerance = ee_tolerance
        self.shape_tolerance = shape_tolerance
        self.delta = 1e-3 * float(np.min(arm.link_lengths)) if delta is None else float(delta)
        self._reach = arm.reach
        self._off_plane_limit = OFF_PLANE_TOLERANCE_REACHES * arm.reach
        self._no_critical = np.zeros((0, 3))
        self._structured: StructuredNewton | None = None
        if solver == "structured" or (solver is None and square):
            try:
                self._structured = StructuredNewton(arm, self.n_critical, delta=self.delta,
                                                    ee_tolerance=ee_tolerance, shape_tolerance=shape_tolerance)
            except ValueError:
                if solver == "structured":
                    raise
        self._sqp: StructuredClearance | None = None
        if solver is None and not self.n_obstacles and self.extra_degree and (self.n_spheres or known is not None):
            try:
                self._sqp = StructuredClearance(
                    arm, self.n_critical, self.extra_degree, n_spheres=self.n_spheres, known=known,
                    clearance=self.clearance, delta=self.delta, samples_per_link=self.samples_per_link,
                    weights=np.ones(arm.nq) if weights is None else np.asarray(weights, dtype=float))
            except ValueError:
                pass
        self.solver_name = solver or ("structured" if self._structured is not None else
                                      "structured SQP" if self._sqp is not None else "ipopt")
        nq, m = arm.nq, self.degree
        self.weights = np.ones(nq) if weights is None else np.asarray(weights, dtype=float)
        if self.weights.shape != (nq,) or np.any(self.weights < 0):
            raise InvalidSetting(f"weights must be {nq} non-negative numbers")
        self.kinematics = SymbolicKinematics(arm.model)
        self._chain = chain_points_function(self.kinematics, arm.tip_frame)
        self._build(nq, m, samples_per_link, solver_options or {})
        self._last: dict | None = None  # warm start: x, lam_x, lam_g

    # ------------------------------------------------------------------ build
    def _build(self, nq: int, m: int, samples_per_link: int, extra: dict) -> None:
        arm, k, n_obs = self.arm, self.n_critical, self.n_obstacles
        q = ca.SX.sym("q", nq)
        a = ca.SX.sym("a", m + 1)
        target = ca.SX.sym("target", 3)
        crit = ca.SX.sym("crit", 3, k) if k else ca.SX(3, 0)
        qref = ca.SX.sym("qref", nq)
        w = ca.SX.sym("w", nq)
        obs = ca.SX.sym("obs", 7, n_obs) if n_obs else ca.SX(7, 0)
        n_sph = self.n_spheres
        sph = ca.SX.sym("sph", 4, n_sph) if n_sph else ca.SX(4, 0)
        h = arm.shoulder_height
        pts = self._chain(q)  # 3 x (N+1)
        c0, s0 = ca.cos(q[0]), ca.sin(q[0])
        X = c0 * pts[0, :] + s0 * pts[1, :]
        Z = pts[2, :] - h

        def P(x):
            return sum(a[i] * x**i for i in range(m + 1))

        eq = [pts[:, -1] - target]
        eq += [ca.vec(Z[1:] - ca.horzcat(*[P(X[j]) for j in range(1, X.shape[1])]))]
        for i in range(k):
            Xc = c0 * crit[0, i] + s0 * crit[1, i]
            eq.append(crit[2, i] - h - P(Xc))
        g_eq = ca.vertcat(*eq)
        n_eq = g_eq.shape[0]
        ineq = [ca.vec(X[1:] - X[:-1])]
        lb_in = [np.full(X.shape[1] - 1, self.delta)]
        if n_obs:
            dists = link_clearances(pts, obs, arm.link_radius, samples_per_link)
            ineq.append(dists)
            lb_in.append(np.full(dists.shape[0], self.clearance))
        if n_sph:
            sd = [segment_point_distance(sph[0:3, i], pts[:, j], pts[:, j + 1]) - sph[3, i] - arm.link_radius
                  for i in range(n_sph) for j in range(pts.shape[1] - 1)]
            ineq.append(ca.vertcat(*sd))
            lb_in.append(np.full(len(sd), self.clearance))
        if self.known is not None:
            kn = self._known_constraints(pts, samples_per_link)
            if kn.shape[0]:
                ineq.append(kn)
                lb_in.append(np.full(kn.shape[0], self.clearance))
        g_in = ca.vertcat(*ineq)
        x = ca.vertcat(q, a)
        p_all = ca.vertcat(target, ca.vec(crit), qref, w, ca.vec(obs), ca.vec(sph))
        f = ca.sum1(w * (q - qref) ** 2)
        self._n_eq = n_eq
        self._lbg = np.concatenate([np.zeros(n_eq)] + lb_in)
        self._ubg = np.concatenate([np.zeros(n_eq), np.full(g_in.shape[0], np.inf)])
        lbx = np.concatenate([arm.limits.lower, [0.0], np.full(m, -np.inf)])
        ubx = np.concatenate([arm.limits.upper, [0.0], np.full(m, np.inf)])
        self._lbx, self._ubx = lbx, ubx
        opts = {
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.sb": "yes",
            "ipopt.tol": 1e-12,
            "ipopt.constr_viol_tol": 1e-11,
            "ipopt.acceptable_tol": 1e-9,
            "ipopt.acceptable_constr_viol_tol": 1e-10,
            "ipopt.max_iter": 300,
            "error_on_fail": False,
        }
        opts.update(extra)
        nlp = {"x": x, "p": p_all, "f": f, "g": ca.vertcat(g_eq, g_in)}
        self._nlp_solver = ca.nlpsol("polyshape_ik", "ipopt", nlp, opts)
        if self.solver_name == "newton":
            # square system in (q, a1..am): equalities with a0 = 0 substituted
            y = ca.SX.sym("y", nq + m)
            residual = ca.substitute(g_eq, x, ca.vertcat(y[:nq], 0, y[nq:]))
            p_root = ca.vertcat(target, ca.vec(crit))
            resid_fun = ca.Function("resid", [y, p_root], [residual])
            self._root = ca.rootfinder(
                "polyshape_newton", "newton", resid_fun,
                {"abstol": 1e-13, "max_iter": 30, "error_on_fail": False},
            )
            self._ineq_fun = ca.Function("ineq", [x, p_all], [g_in])
        self._p_size = p_all.shape[0]

    def _known_constraints(self, pts, samples_per_link: int):
        """Known-geometry clearances (m) of the chain ``pts`` (3, N+1): floor, base, mapped capsules."""
        arm, kn = self.arm, self.known
        out = []
        if kn.floor_z is not None:
            out.append(ca.vec(pts[2, 1:]) - kn.floor_z - arm.link_radius)
        seg = kn.base_segment(arm.shoulder_height)
        if seg is not None:
            base = np.concatenate([seg[0], seg[1], [kn.base_radius]]).reshape(7, 1)
            # the far joint of link 1 and links 2..N (link 1 itself is attached on top of the base)
            out.append(link_clearances(pts[:, 1:], base, arm.link_radius, samples_per_link))
        caps = kn.mapped_capsules()
        if caps.shape[1]:
            out.append(link_clearances(pts, caps, arm.link_radius, samples_per_link))
        return ca.vertcat(*out) if out else ca.DM(0, 1)

    # ------------------------------------------------------------------ solve
    def _params(self, target, crit, qref, obs: np.ndarray, spheres=None) -> np.ndarray:
        """The NLP's parameter vector; ``obs`` the (7, n_obstacles) :func:`capsule_parameters`."""
        sph = np.zeros((4, 0)) if spheres is None else np.asarray(spheres, dtype=float).reshape(4, -1)
        return np.concatenate([target, crit.ravel(), qref, self.weights, obs.T.ravel(), sph.T.ravel()])

    def reset(self) -> None:
        """Forget the warm start."""
        self._last = None
        if self._sqp is not None:
            self._sqp.reset()

    def solve(self, target, critical_points=(), q_init=None, *, obstacles=(), spheres=None,
              q_bounds: tuple[np.ndarray, np.ndarray] | None = None, ipopt: bool = True) -> IKResult:
        """Solve for ``target`` (world, m) through ``critical_points`` ((k, 3), world, m); see :meth:`_solve_once`
        for the arguments.

        **No failure that a restart solves** (issue 19). A start is a basin: a warm start left by an unrelated
        answer can lead every solver (Newton, the SQP, IPOPT) astray where the same problem from a neutral
        start is easy. When the solve from ``q_init`` (or the warm start) fails and ``neutral_retry`` is set,
        it is solved again from each neutral start (:func:`neutral_starts`: the arcs bulging up and down, the
        free parabola's cold starts) with the continuity reference unchanged, before the failure is reported;
        the first success is returned (its message says it was a retry). When no ``q_init`` was given (the start
        and the reference were this solver's previous answer), it is last solved as a freshly built solver would
        (from the arc guess, which is then the reference), then from :data:`RESTARTS` starts drawn in the joint
        box (:func:`restart_starts`); else the first failure is returned.

        ``ipopt=False`` leaves the IPOPT fallback out of this call whatever :attr:`ipopt_fallback` says (a solve
        with a deadline: IPOPT cannot be stopped, and takes 10-1400 ms where the structured solvers take 1).
        """
        tried: set[bytes] = set()  # the SQP's (start, reference) pairs of this call: a deterministic solve that
        # failed from one fails again from it, so a retry does not repeat it
        first = self._solve_once(target, critical_points, q_init, obstacles=obstacles, spheres=spheres,
                                 q_bounds=q_bounds, tried=tried, ipopt=ipopt)
        if first.success or not self.neutral_retry or first.reason not in (IKReason.SOLVER_FAILED,
                                                                           IKReason.CONSTRAINT_VIOLATION):
            return first
        ref = None if q_init is None else np.asarray(q_init, dtype=float)
        if ref is None and self._last is not None:
            ref = self._last["x"][: self.arm.nq].copy()
        for q_n in neutral_starts(self.arm, np.asarray(target, dtype=float)):
            if ref is not None and np.array_equal(q_n, ref):
                continue
            r = self._solve_once(target, critical_points, q_n, obstacles=obstacles, spheres=spheres,
                                 q_bounds=q_bounds, reference=ref, tried=tried, ipopt=ipopt)
            if r.success:
                return dataclasses.replace(r, message=f"{r.message} (retried from a neutral start)",
                                           solve_time=r.solve_time + first.solve_time)
        if q_init is None and self._last is not None:
            # the warm start was this solver's own previous answer, an unrelated configuration: its continuity
            # reference too; last, the solve a freshly built solver would make (the arc guess as start and
            # reference, no multipliers), as IPOPT cold does
            last, self._last = self._last, None
            r = self._solve_once(target, critical_points, None, obstacles=obstacles, spheres=spheres,
                                 q_bounds=q_bounds, tried=tried, ipopt=ipopt)
            if r.success:
                return dataclasses.replace(r, message=f"{r.message} (solved cold: the previous answer left out as "
                                                      "start and continuity reference)",
                                           solve_time=r.solve_time + first.solve_time)
            # then a few starts drawn in the joint box (deterministic in the target), the arc guess the reference
            arc = initial_guess(self.arm, np.asarray(target, dtype=float))
            for q_r in restart_starts(self.arm, np.asarray(target, dtype=float), RESTARTS):
                self._last = None
                r = self._solve_once(target, critical_points, q_r, obstacles=obstacles, spheres=spheres,
                                     q_bounds=q_bounds, reference=arc, tried=tried, ipopt=ipopt)
                if r.success:
                    return dataclasses.replace(r, message=f"{r.message} (solved from a start drawn in the joint "
                                                          "box)", solve_time=r.solve_time + first.solve_time)
            self._last = last
        return first

    def _solve_once(self, target, critical_points=(), q_init=None, *, obstacles=(), spheres=None,
                    q_bounds: tuple[np.ndarray, np.ndarray] | None = None, reference=None,
                    tried: set[bytes] | None = None, ipopt: bool = True) -> IKResult:
        """Solve for ``target`` (world, m) through ``critical_points`` ((k, 3), world, m).

        ``q_init`` is both the initial guess and the continuity reference
        ``q_ref``; without it the previous solution is used, or the arc
        guess of :func:`initial_guess` on the first call. ``obstacles`` are
        ``n_obstacles`` capsules ``(A, B, radius)`` or objects with a
        ``capsule()`` method (clearance mode). ``spheres`` is the (4, n_spheres) array of sensed
        spheres ``(c, rho)`` (see :meth:`planner.sensing.model.SensedModel.nearest`). ``q_bounds``
        ``(lo, hi)`` narrows the joint box for this solve (a trust region around the previous
        configuration: the continuity bound of the planner), within the joint limits. ``reference``
        (rad), when given, is the continuity reference instead of ``q_init`` (which is then the start only).
        ``tried`` (of :meth:`solve`, the same target, points, spheres and bounds): the clearance SQP's
        ``(start, reference)`` pairs that already failed; they are skipped, and this call's failures are added.
        ``ipopt``: False leaves the IPOPT fallback out (:meth:`solve`).

        Raises:
            ValueError: malformed arguments (shapes, NaN, wrong counts), obstacle or sphere data beyond
                :data:`planner.model.obstacles.MAX_EXTENT`.
        """
        arm = self.arm
        t_start = time.perf_counter()
        st = self._structured
        if st is not None and q_bounds is None and reference is None and type(obstacles) is tuple and not obstacles:
            # the fast path: admission checks, Newton and the Pinocchio check in compiled code; anything it
            # does not accept (bad input, unreachable, rejected candidate) falls through to the path below
            qs = q_init if q_init is not None else (self._last["x"][: arm.nq] if self._last is not None else None)
            crit_in = self._no_critical if (type(critical_points) is tuple and not critical_points) else critical_points
            fast = None if qs is None else st.solve_admitted(target, crit_in, qs, self._reach, self.min_radius,
                                                              self._off_plane_limit)
            if fast is not None:
                x, ee, shape_res, crit_res, iterations = fast
                self._remember(x)
                return IKResult.success_of(x[: arm.nq], x[arm.nq:], self.degree, "structured Newton: converged",
                                           ee, shape_res, crit_res, time.perf_counter() - t_start, iterations)
        target, crit, qi = validate_inputs(arm, target, critical_points, q_init, self.n_critical)
        obstacles = list(obstacles)
        if len(obstacles) != self.n_obstacles:
            raise InvalidSetting(f"this solver was built for {self.n_obstacles} obstacle(s), got {len(obstacles)}")
        capsules = capsule_parameters(obstacles)  # non-finite or overflowing obstacle data never reaches IPOPT
        if self.n_spheres:
            spheres = np.asarray(spheres, dtype=float) if spheres is not None else None
            if spheres is None or spheres.shape != (4, self.n_spheres) or not np.all(np.isfinite(spheres)):
                raise InvalidSetting(f"this solver needs spheres of shape (4, {self.n_spheres}), finite")
            check_extent(spheres, "sensed spheres")
        lbx, ubx = self._lbx, self._ubx
        if q_bounds is not None:
            lo, hi = (np.asarray(b, dtype=float) for b in q_bounds)
            if lo.shape != (arm.nq,) or hi.shape != (arm.nq,) or np.any(~(lo <= hi)):
                raise InvalidSetting(f"q_bounds must be two ({arm.nq},) arrays with lo <= hi")
            lbx, ubx = lbx.copy(), ubx.copy()
            lbx[: arm.nq] = np.maximum(lbx[: arm.nq], lo)
            ubx[: arm.nq] = np.minimum(ubx[: arm.nq], hi)
            ubx[: arm.nq] = np.maximum(ubx[: arm.nq], lbx[: arm.nq])
        bad = reachability(arm, target, self.min_radius, self._reach)
        if bad is not None:
            return failure(arm, self.degree, bad[0], bad[1], solve_time=time.perf_counter() - t_start)
        use_warm = qi is None and self._last is not None
        if qi is None:
            qi = self._last["x"][: arm.nq] if use_warm else initial_guess(arm, target)
        iterations = 0
        notes: list[str] = []
        if self._structured is not None and q_bounds is None:
            cand = self._structured.solve(target, crit, qi)
            iterations = cand.iterations
            if cand.ok:
                self._remember(cand.x.copy())
                return IKResult.success_of(
                    cand.q, cand.coefficients, self.degree, "structured Newton: converged", cand.ee_error,
                    cand.shape_residual, cand.critical_residual, time.perf_counter() - t_start, iterations)
            notes.append("; ".join(cand.problems))
        if self._sqp is not None:
            # the structured clearance SQP (planner.ik.clearance) from the same start; IPOPT is the last resort
            # from the start, then (a local solver stuck at a point of least violation) from the neutral starts
            sph = np.zeros((0, 4)) if not self.n_spheres else spheres.T
            ref = qi if reference is None else np.asarray(reference, dtype=float)
            ans = None
            for i_s in range(3):
                # the start, then (lazily: most solves end at the first) the two arcs of the neutral starts
                q_s = qi if i_s == 0 else neutral_starts(arm, target)[i_s - 1]
                key = q_s.tobytes() + ref.tobytes()
                if tried is not None and key in tried:
                    continue
                ans = self._sqp.solve(target, crit, q_s, sph, lbx[: arm.nq], ubx[: arm.nq], q_ref=ref)
                iterations += ans.iterations
                if ans.ok:
                    break
                if tried is not None:
                    tried.add(key)
            if ans is None:
                notes.append("structured SQP: every start already failed")
            elif ans.ok:
                result = self._finish(ans.x, target, crit, obstacles, ans.message, iterations, t_start, spheres,
                                      (lbx, ubx))
                if result.success:
                    self._remember(ans.x.copy())
                    return result
                notes.append("structured SQP: " + result.message)
            else:
                notes.append("structured SQP: " + ans.message)
            if not (self.ipopt_fallback and ipopt):
                return failure(arm, self.degree, IKReason.SOLVER_FAILED, "; ".join(notes) + " (no IPOPT fallback)",
                               solve_time=time.perf_counter() - t_start)
        # keep the base angle on the target's azimuth branch nearest the guess
        az = float(np.arctan2(target[1], target[0]))
        q_guess = qi.copy()
        q_guess[0] = az
        q_ref = qi if reference is None else np.asarray(reference, dtype=float)
        p = self._params(target, crit, q_ref, capsules, spheres)
        x0 = np.concatenate([q_guess, fit_coefficients(arm, q_guess, self.degree)])
        if q_bounds is not None:
            x0[: arm.nq] = np.clip(x0[: arm.nq], lbx[: arm.nq], ubx[: arm.nq])
        if use_warm:
            x0[arm.nq:] = self._last["x"][arm.nq:]
        if self.solver_name == "newton" and nodes_coincide(target, crit, arm.shoulder_height):
            # a singular system everywhere: the rootfinder would only step to NaN (and print it)
            notes.append(f"newton: {STATUS_TEXT[BAD_NODES]}")
        elif self.solver_name == "newton":
            y0 = np.concatenate([x0[: arm.nq], x0[arm.nq + 1:]])
            y = np.asarray(self._root(y0, np.concatenate([target, crit.ravel()]))).ravel()
            cand = np.concatenate([y[: arm.nq], [0.0], y[arm.nq:]])
            stats = self._root.stats()
            iterations = int(stats.get("iter_count", 0) or 0)
            g_in = np.asarray(self._ineq_fun(cand, p)).ravel()
            ok = (
                stats.get("success", False)
                and np.all(np.isfinite(cand))
                and np.all(g_in >= self._lbg[self._n_eq:] - 1e-12)
                and np.all(cand[: arm.nq] >= lbx[: arm.nq])
                and np.all(cand[: arm.nq] <= ubx[: arm.nq])
            )
            if ok:
                # the candidate must also pass the Pinocchio check, else IPOPT gets its turn
                result = self._finish(cand, target, crit, obstacles, "newton: converged", iterations, t_start,
                                      spheres, (lbx, ubx))
                if result.success:
                    self._remember(cand)
                    return result
                notes.append("newton: " + result.message)
            else:
                notes.append("newton: " + ("rootfinder failed" if not stats.get("success", False)
                                           else "root violates an inequality"))
        if not ipopt and self.solver_name != "ipopt":
            return failure(arm, self.degree, IKReason.SOLVER_FAILED, "; ".join(notes) + " (IPOPT left out: a solve "
                           "with a deadline)", solve_time=time.perf_counter() - t_start)
        kw = dict(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=self._lbg, ubg=self._ubg)
        if use_warm:
            kw.update(lam_x0=self._last["lam_x"], lam_g0=self._last["lam_g"])
        sol = self._nlp_solver(**kw)
        st = self._nlp_solver.stats()
        iterations += int(st.get("iter_count", 0))
        status = st.get("return_status", "unknown")
        x_sol = np.asarray(sol["x"]).ravel()
        solver_ok = bool(st.get("success", False)) or status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
        if solver_ok:
            self._last = {"x": x_sol, "lam_x": np.asarray(sol["lam_x"]).ravel(),
                          "lam_g": np.asarray(sol["lam_g"]).ravel()}
        result = self._finish(x_sol, target, crit, obstacles, status, iterations, t_start, spheres, (lbx, ubx))
        if notes:  # say which fast path was rejected and why
            result = dataclasses.replace(result, message=f"{result.message} (IPOPT fallback after {'; '.join(notes)})")
        return result

    def _remember(self, x_sol: np.ndarray) -> None:
        """Keep an accepted root as the next warm start (IPOPT's multipliers stay those of its last solve)."""
        if self._last is not None:
            self._last["x"] = x_sol  # the dict is this solver's own
        else:
            self._last = {"x": x_sol, "lam_x": np.zeros(len(x_sol)), "lam_g": np.zeros(len(self._lbg))}

    def _finish(self, x_sol, target, crit, obstacles, status, iterations, t_start, spheres=None,
                bounds=None) -> IKResult:
        arm = self.arm
        q = x_sol[: arm.nq].copy()
        a = x_sol[arm.nq:].copy()
        pts = arm.chain_points(q)  # Pinocchio's, shared by every check below
        ee, shape_res, crit_res, violations = check_solution(
            arm, q, a, target, crit, ee_tolerance=self.ee_tolerance, shape_tolerance=self.shape_tolerance, pts=pts
        )
        if self.n_obstacles:
            # re-evaluate the clearance constraints at the answer
            g_in = self._clearance_values(q, obstacles)
            worst = float(np.min(g_in)) if g_in.size else np.inf
            if worst < self.clearance - 1e-7:
                violations = violations + (f"clearance {worst:.4f} m < required {self.clearance:.4f} m",)
        if self.n_spheres or self.known is not None:
            if self.n_spheres:
                d = segment_distances(pts[:-1], pts[1:], spheres[:3].T) - spheres[3][None, :] - arm.link_radius
                if d.size and float(d.min()) < self.clearance - 1e-7:
                    violations = violations + (f"sensed clearance {float(d.min()):.4f} m < required "
                                               f"{self.clearance:.4f} m",)
            if self.known is not None:
                kc = self.known.chain_clearance(pts, arm.link_radius, arm.shoulder_height)
                # the NLP samples the base and mapped capsules at discrete link points: allow the sampling error
                for name, v in kc.items():
                    if v < self.clearance - (1e-7 if name == "floor" else 2e-3):
                        violations = violations + (f"known geometry ({name}) clearance {v:.4f} m < required "
                                                   f"{self.clearance:.4f} m",)
        if bounds is not None:
            lo, hi = bounds[0][: arm.nq], bounds[1][: arm.nq]
            if np.any(q < lo - 1e-7) or np.any(q > hi + 1e-7):
                violations = violations + ("outside the requested joint box (continuity bound)",)
        solver_ok = status in ("Solve_Succeeded", "Solved_To_Acceptable_Level", "newton: converged", SQP_CONVERGED,
                               SQP_FEASIBLE)
        if not solver_ok:
            violations = (f"solver: {status}",) + violations
        success = not violations
        reason = (IKReason.OK if success else
                  IKReason.SOLVER_FAILED if not solver_ok else IKReason.CONSTRAINT_VIOLATION)
        message = f"{status}" if success else "; ".join(violations)
        return IKResult(
            q=q, coefficients=a, degree=self.degree, success=success, message=message, reason=reason,
            ee_error=ee, shape_residual=shape_res, critical_residual=crit_res,
            solve_time=time.perf_counter() - t_start, iterations=iterations, violations=violations,
        )

    def _clearance_values(self, q: np.ndarray, obstacles) -> np.ndarray:
        """Sampled link-obstacle distances (m) at ``q``, the quantities the NLP bounds."""
        return link_clearances(self.arm.chain_points(q).T, capsule_parameters(obstacles), self.arm.link_radius,
                               self.samples_per_link)
