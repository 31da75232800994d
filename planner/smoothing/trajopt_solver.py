"""The ``trajopt`` optimiser: build (or load) the NLP once per structure, then solve it with IPOPT many times.

:class:`TrajectoryOptimizer` builds the NLP of :mod:`planner.smoothing.trajopt_nlp`
for one :class:`~planner.smoothing.trajopt_nlp.TrajoptStructure` (or reads it
back from the cache of :mod:`planner.smoothing.trajopt_cache`) and solves it
for new waypoints, limits, obstacles and weights (parameters and bounds, no
rebuild). The solve is by IPOPT. Anything but ``Solve_Succeeded`` or
``Solved_To_Acceptable_Level`` raises :class:`TrajoptError`; after a success
the limits are re-checked on the ``dt_sample`` grid (relative
:data:`LIMIT_RTOL`) and the knot deviation from the path is measured with
Pinocchio (at most :data:`KNOT_DEVIATION_TOL` m), and a violation also raises.

Compiled derivatives. The NLP's functions and derivatives are evaluated by
CasADi's virtual machine, or by a shared library the system C compiler made
of their generated C code (faster solves; either way the Hessian of the Lagrangian is the structured one of
:func:`~planner.smoothing.trajopt_nlp.build_nlp`, ``hess_lag``; building it takes a minute or two
and several GB of compiler memory for the comparison's problem). A library
call never starts a compiler on its own: with ``compiled=None`` (the
default) an optimiser uses a compiled library already in the cache, else the
interpreter; it compiles, in the foreground and waiting for the compiler,
only when asked: ``compiled=True`` or :func:`compile_trajopt`, whose library
later default constructions of the structure load.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict

import casadi as ca
import numpy as np
import pinocchio as pin
from scipy.interpolate import PPoly

from planner.core.cache import cache_dir
from planner.core.errors import InvalidSetting, SolverError
from planner.ik.polynomial import fit_coefficients
from planner.model.geometry import segment_distances
from planner.model.kinematics import SymbolicKinematics, chain_points_function
from planner.model.known import KnownGeometry
from planner.model.trajectory import Trajectory, Waypoints
from planner.smoothing.raw import check_inputs
from planner.smoothing.trajopt_cache import (FORMAT_VERSION, CacheEntry, cache_key, c_compiler, compile_library,
                                             compiler_id)
from planner.smoothing.trajopt_nlp import (CONSTRAINTS, TrajoptStructure, build_nlp, capsules, default_duration,
                                           polynomial_data, symbolic_path_point)
from robots.arm import JointLimits

#: relative tolerance of the limit check on the sampled result
LIMIT_RTOL = 1e-6
#: the first/last waypoint's tip must lie this close to the path (m)
ENDPOINT_TOL = 1e-6
#: knot deviation from the path above which a "successful" solve is rejected (m)
KNOT_DEVIATION_TOL = 1e-6
#: IPOPT statuses accepted as a solution
ACCEPTED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
#: the status of a solve stopped by its time limit (:meth:`TrajectoryOptimizer.solve` ``deadline``)
TIME_LIMIT = "time_limit"
DEFAULT_KNOTS = 60
#: selection rounds at most per trajopt call (an IPOPT solve each; a warm-started one IPOPT does not accept is
#: made again cold): the first with each instant's nearest obstacles in its nominal pose, each
#: later one with those nearest the previous solution's pose (:func:`select_spheres` keeps the binding ones),
#: until the solution clears every obstacle given
SELECTION_ROUNDS = 4
#: IPOPT options of the later selection rounds (:meth:`TrajectoryOptimizer.solve` with ``warm_start``), which
#: start from the last round's solution and multipliers (:func:`carry_multipliers`): IPOPT's warm start with
#: small pushes off the bounds, so that a start near the new solution is not first pushed back into the
#: interior, and the adaptive barrier-parameter update, which starts from the start's own complementarity
#: instead of the monotone update's 0.1. A warm round that IPOPT does not accept is made again as before (cold,
#: from the last solution, the first round's options).
WARM_START_OPTIONS = {"ipopt.warm_start_init_point": "yes", "ipopt.mu_strategy": "adaptive",
                      "ipopt.warm_start_bound_push": 1e-6, "ipopt.warm_start_bound_frac": 1e-6,
                      "ipopt.warm_start_slack_bound_push": 1e-6, "ipopt.warm_start_slack_bound_frac": 1e-6,
                      "ipopt.warm_start_mult_bound_push": 1e-6}
#: a sphere of the last selection is kept while it is within this much of binding (its surface distance at most
#: ``clearance + r_link + BINDING_M``), m
BINDING_M = 0.01
#: how far (m) below ``clearance`` the solution may come to a sphere outside its selection (at a constrained
#: instant) and still be accepted; the selected ones hold to IPOPT's tolerance
SELECTION_TOL_M = 1e-4
#: the spheres one link is held clear of are taken this many link radii apart where the model allows it
SPREAD_LINK_RADII = 1.0


class TrajoptError(SolverError):
    """The optimisation did not produce a feasible trajectory.

    Attributes:
        status: IPOPT's return status (or ``"check_failed"``).
        info: solver facts (iterations, objective, ...).
    """

    def __init__(self, message: str, status: str, info: dict | None = None):
        super().__init__(message)
        self.status = status
        self.info = dict(info or {})


def check_problem(arm, waypoints: Waypoints, *, polynomial_weight: float, reference_weight: float,
                  clearance: float) -> None:
    """The checks every solve makes before any work: the arm's joints match the waypoints', weights >= 0,
    a finite clearance (m).

    Raises:
        ValueError: one of them fails.
    """
    if arm.nq != waypoints.nq:
        raise InvalidSetting(f"arm has {arm.nq} joints, the waypoints {waypoints.nq}")
    if polynomial_weight < 0 or reference_weight < 0:
        raise InvalidSetting("weights must be >= 0")
    if not np.isfinite(clearance):
        raise InvalidSetting("clearance must be finite")


def check_arm_and_knots(arm, n_knots: int) -> None:
    """An N-link planar arm (:func:`robots.nlink_arm`) and at least 4 knots, or ValueError."""
    if not getattr(arm, "is_planar_chain", False):
        raise InvalidSetting("trajopt needs an N-link planar arm (robots.nlink_arm)")
    if int(n_knots) < 4:
        raise InvalidSetting(f"n_knots must be >= 4, got {n_knots}")


class TrajectoryOptimizer:
    """Build once per problem structure, solve many times: the whole-trajectory NLP of :mod:`planner.smoothing.trajopt_nlp`.

    Args:
        arm: the N-link planar arm (:func:`robots.nlink_arm`); its Pinocchio
            model gives the CasADi forward kinematics.
        path: the task path (``point(s)``, see :func:`~planner.smoothing.trajopt_nlp.symbolic_path_point`).
        n_knots: ``K`` (at least 4).
        n_obstacles: obstacle capsules per constrained instant (the bound): a solve given more gives every
            instant the ``n_obstacles`` nearest its nominal pose (:func:`nearest_capsules`).
        spheres_per_link: spheres each link is held clear of at each constrained instant (the bound; 0: spheres
            are capsules like any other), each by the exact sphere-to-link distance: a solve gives every link
            the spheres nearest it (:func:`select_spheres`).
        floor, base: constrain the known floor and the arm's base capsule (a solve then needs ``known``).
        path_subsamples, clearance_subsamples, samples_per_link: as for :func:`planner.smoothing.trajopt.smooth`.
        max_degree: highest configuration-polynomial degree of the waypoints (3: one critical point).
        finite_joints: joints with finite position limits (default: those of ``arm.limits``).
        max_iter, solver_options: IPOPT settings (``solver_options`` are passed as ``ipopt.*``).
        compiled: None (default): the compiled library of this structure from
            the cache directory when there is one, else CasADi's virtual
            machine; never starts a compiler. True: compile the NLP's
            functions and derivatives with the C compiler now, in the
            foreground (a minute or two of ``cc -O1``; the library is kept in
            the cache when ``persist``), falling back to the virtual machine
            when there is no compiler or compiling fails (``compile_error``
            says why). False: the virtual machine.
        persist: read and write built solvers in :func:`planner.core.cache.cache_dir` ``/trajopt``.
        check_at: path parameters where the CasADi path must reproduce ``path.point``.
        warm_start: start the second and later selection rounds of a solve from the last round's solution
            *and* its multipliers, with IPOPT's warm start (:data:`WARM_START_OPTIONS`; a second solver of
            the same NLP, made on first use); False: from the last solution only, with the first round's options.

    Attributes:
        structure: the :class:`~planner.smoothing.trajopt_nlp.TrajoptStructure`.
        compiled: whether IPOPT calls compiled code.
        compile_error: why a requested compile did not happen, or None.
        loaded: whether the solver came from the cache directory.
        key: the cache key of the solver in use.
        build_time_s: wall time of the construction (build or load), s.
        uses: solves so far.
    """

    def __init__(self, arm, path, *, n_knots: int = DEFAULT_KNOTS, n_obstacles: int = 0, path_subsamples: int = 0,
                 clearance_subsamples: int = 1, samples_per_link: int = 9, max_degree: int = 3,
                 spheres_per_link: int = 0, floor: bool = False, base: bool = False,
                 finite_joints: Sequence[int] | None = None, max_iter: int = 1000, solver_options: dict | None = None,
                 compiled: bool | None = None, persist: bool = True, check_at: Sequence[float] = (0.0,),
                 warm_start: bool = True):
        start = time.perf_counter()
        self.warm_start = bool(warm_start)
        if arm is None or path is None:
            raise InvalidSetting("TrajectoryOptimizer needs the arm (forward kinematics) and the task path")
        check_arm_and_knots(arm, n_knots)
        if int(path_subsamples) < 0 or int(clearance_subsamples) < 0:
            raise InvalidSetting("path_subsamples and clearance_subsamples must be >= 0")
        if int(samples_per_link) < 2:
            raise InvalidSetting("samples_per_link must be >= 2")
        lo, hi = np.asarray(arm.limits.lower, float), np.asarray(arm.limits.upper, float)
        if finite_joints is None:
            finite_joints = np.flatnonzero(np.isfinite(lo) & np.isfinite(hi))
        self.arm, self.path = arm, path
        self.structure = TrajoptStructure(
            n_knots=int(n_knots), nq=int(arm.nq), n_obstacles=int(n_obstacles), path_subsamples=int(path_subsamples),
            clearance_subsamples=int(clearance_subsamples), samples_per_link=int(samples_per_link),
            max_degree=int(max_degree), finite_joints=tuple(int(j) for j in finite_joints), floor=bool(floor),
            base=bool(base), spheres_per_link=int(spheres_per_link))
        self.options = {
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.sb": "yes",
            "ipopt.max_iter": int(max_iter),
            "ipopt.tol": 1e-6,
            "ipopt.constr_viol_tol": 1e-9,
            "ipopt.acceptable_tol": 1e-4,
            "ipopt.acceptable_constr_viol_tol": 1e-8,
            "ipopt.acceptable_iter": 10,
            "error_on_fail": False,
        }
        self.options.update({(k if k.startswith("ipopt.") else f"ipopt.{k}"): v
                             for k, v in (solver_options or {}).items()})
        self.point_of = symbolic_path_point(path, check_at)
        self._chain = chain_points_function(SymbolicKinematics(arm.model), arm.tip_frame)
        cc = c_compiler()
        self.compile_error: str | None = None
        if compiled and cc is None:
            self.compile_error = "no C compiler ($CC, cc, gcc) found"
        folder = cache_dir("trajopt") if persist else None
        key_c = self._key(compiler_id(cc)) if cc is not None else None
        key_i = self._key(None)
        self.loaded = False
        self.compiled = False
        self._nlp = self._library = self._warm_solver = None
        if (compiled is not False and key_c is not None and folder is not None
                and self._load(CacheEntry(folder, key_c, True))):
            self.key, self.loaded = key_c, True
        elif compiled and cc is not None:
            self.key = key_c
            self._build(folder, key_c, cc)
        else:
            self.key = key_i
            self.loaded = folder is not None and self._load(CacheEntry(folder, key_i, False))
            if not self.loaded:
                self._build(folder, key_i, None)
        self.uses = 0
        self.build_time_s = time.perf_counter() - start

    # ------------------------------------------------------------------ build / load
    def _key(self, compiler: str | None) -> str:
        return cache_key(self.structure, self._chain, self.point_of, self.options, compiler)

    def _load(self, entry: CacheEntry) -> bool:
        got = entry.load(self.options)
        if got is None:
            return False
        self._set(got.solver, got.aux, got.meta["n_variables"], got.meta["n_constraints"], entry.compiled)
        self._library = entry.files["solver"] if entry.compiled else None
        self.original_build_time_s = float(got.meta.get("build_time_s", float("nan")))
        return True

    def _build(self, folder, key: str, cc: str | None) -> None:
        """Build the NLP; with a compiler ``cc``, compile it in the foreground (interpreted if that fails)."""
        start = time.perf_counter()
        nlp, aux = build_nlp(self._chain, self.point_of, self.structure)
        # the structured Hessian of the Lagrangian (trajopt_nlp, aux "hess_lag"), also compiled into a library
        solver = ca.nlpsol("trajopt", "ipopt", nlp, {**self.options, "hess_lag": aux["hess_lag"]})
        n_x, n_g = int(nlp["x"].numel()), int(nlp["g"].numel())
        compiled = cc is not None
        self._nlp, self._library = (nlp, aux["hess_lag"]), None
        if compiled:
            try:
                library = compile_library(solver, cc, folder, key, extra=(aux["hess_lag"],))
                solver = ca.nlpsol("trajopt", "ipopt", str(library), self.options)
                self._library = library
            except Exception as e:  # noqa: BLE001 - any compiler trouble: interpreted fallback
                self.compile_error = f"{type(e).__name__}: {e}"[:500]
                compiled = False
        self._set(solver, aux, n_x, n_g, compiled)
        self.original_build_time_s = time.perf_counter() - start
        if folder is not None:
            meta = {"structure": asdict(self.structure), "n_variables": n_x, "n_constraints": n_g,
                    "build_time_s": self.original_build_time_s, "compiled": compiled,
                    "casadi": ca.__version__, "pinocchio": pin.__version__, "format": FORMAT_VERSION}
            CacheEntry(folder, key, compiled).save(solver, aux, meta)

    def _warm(self) -> ca.Function:
        """The solver of the later selection rounds: the same NLP (the compiled library when there is one) with
        IPOPT's warm start (:data:`WARM_START_OPTIONS`), made on first use (the NLP rebuilt when it was loaded)."""
        if self._warm_solver is None:
            options = {**self.options, **WARM_START_OPTIONS}
            if self._library is not None:
                self._warm_solver = ca.nlpsol("trajopt_warm", "ipopt", str(self._library), options)
            else:
                if self._nlp is None:
                    nlp, aux = build_nlp(self._chain, self.point_of, self.structure)
                    self._nlp = (nlp, aux["hess_lag"])
                self._warm_solver = ca.nlpsol("trajopt_warm", "ipopt", self._nlp[0],
                                              {**options, "hess_lag": self._nlp[1]})
        return self._warm_solver

    def _set(self, solver, aux, n_x, n_g, compiled) -> None:
        self.solver, self.n_variables, self.n_constraints, self.compiled = solver, n_x, n_g, compiled
        self._pack_x, self._unpack_x, self._pack_p = aux["pack_x"], aux["unpack_x"], aux["pack_p"]
        self._pack_g, self._g_blocks, self._parts = aux["pack_g"], aux["g_blocks"], aux["parts"]
        self._g_sizes = {n: self._pack_g.size1_in(i) for i, n in enumerate(CONSTRAINTS)}

    # ------------------------------------------------------------------ solve
    def _instant_poses(self, xs, h: float, vmax, amax, jmax) -> np.ndarray:
        """The configurations (I, nq) of solution ``xs`` at the constrained instants, in the NLP's order."""
        var = {k: np.asarray(v) for k, v in self._unpack_x(x=xs).items()}
        q, qd, qdd, j = var["q"].T, var["v"].T * vmax, var["a"].T * amax, var["j"].T * jmax
        out = [q[1:-1]]
        for i in range(self.structure.clearance_subsamples):
            u = h * (i + 1) / (self.structure.clearance_subsamples + 1)
            out.append(q[:-1] + qd[:-1] * u + qdd[:-1] * u**2 / 2 + j * u**3 / 6)
        return np.vstack(out)

    def solve(self, waypoints: Waypoints, limits: JointLimits, *, dt_sample: float = 1e-3, obstacles: Sequence = (),
              clearance: float = 0.0, polynomial_weight: float = 1e3, reference_weight: float = 1e-2,
              duration: float | None = None, coefficients: Sequence | None = None,
              degrees: Sequence[int] | None = None, known: KnownGeometry | None = None,
              deadline: float | None = None) -> Trajectory:
        """Solve for ``waypoints`` within ``limits`` (see :func:`planner.smoothing.trajopt.smooth` for the arguments and ``info``).

        ``obstacles``: capsules ``(A, B, r)``; in a structure with ``spheres_per_link``, the spheres among them
        (``A = B``) give each link at each constrained instant the ``spheres_per_link`` nearest it
        (:func:`select_spheres`: in the arm's nominal pose there, the waypoints interpolated at the instant's
        nominal time; in later selection rounds, in the last solution's pose, keeping the constraints that
        bind), and the other capsules (all of them otherwise) the ``n_obstacles`` nearest the nominal pose
        (:func:`nearest_capsules`).
        ``known``: the floor and base of a structure built with them.
        ``deadline``: a :func:`time.perf_counter` time after which no further selection round starts (the
        round that runs past it raises :class:`TrajoptError` with status ``"time_limit"``; each IPOPT call is
        bounded by the optimizer's own ``max_wall_time`` option, if it has one).

        Raises:
            ValueError: inputs that do not fit the built structure, end waypoints off the path.
            TrajoptError: IPOPT failed, or the result fails the independent checks.
        """
        check_inputs(waypoints, limits, dt_sample)
        st, arm, path = self.structure, self.arm, self.path
        check_problem(arm, waypoints, polynomial_weight=polynomial_weight, reference_weight=reference_weight,
                      clearance=clearance)
        start = time.perf_counter()
        K, nq, S = st.n_knots, st.nq, st.path_subsamples
        vmax = np.asarray(limits.velocity, float)
        amax = np.asarray(limits.acceleration, float)
        jmax = np.asarray(limits.jerk, float)
        lo = np.asarray(limits.lower, float)
        hi = np.asarray(limits.upper, float)
        finite = np.flatnonzero(np.isfinite(lo) & np.isfinite(hi))
        if tuple(int(j) for j in finite) != st.finite_joints:
            raise InvalidSetting(f"trajopt: joints with finite limits {finite.tolist()} differ from the built "
                             f"structure's {list(st.finite_joints)}")
        given = capsules(obstacles)
        spheres, caps = split_spheres(given) if st.spheres_per_link else ([], given)
        if len(caps) < st.n_obstacles or (len(caps) and not st.n_obstacles):
            raise InvalidSetting(f"trajopt: built for {st.n_obstacles} capsule(s) per instant, got {len(caps)}")
        if len(spheres) < st.spheres_per_link:
            raise InvalidSetting(f"trajopt: built for {st.spheres_per_link} sphere(s) per link, got {len(spheres)}")
        floor_z, base_cap = _known_parameters(st, known, arm)
        nominal = float(waypoints.t[-1] - waypoints.t[0])
        T = default_duration(waypoints, vmax) if duration is None else float(duration)
        if not (np.isfinite(T) and T > 0):
            raise InvalidSetting(f"duration must be positive, got {duration}")
        h = T / (K - 1)
        if dt_sample > h:
            raise InvalidSetting(f"dt_sample ({dt_sample} s) must not exceed the knot step ({h} s)")
        s_first, s_last = float(waypoints.s[0]), float(waypoints.s[-1])
        for label, q_end, s_end in (("first", waypoints.q[0], s_first), ("last", waypoints.q[-1], s_last)):
            gap = float(np.linalg.norm(arm.tip_position(q_end) - np.asarray(path.point(s_end), float)))
            if gap > ENDPOINT_TOL:
                raise InvalidSetting(f"trajopt: the {label} waypoint's tip is {gap:.3g} m from path.point(s) "
                                 f"(> {ENDPOINT_TOL} m)")
        direction = 1.0 if s_last >= s_first else -1.0
        s_lo, s_hi = min(s_first, s_last), max(s_first, s_last)

        # references at the knots (nominal time of each knot)
        tau = np.arange(K) * h
        t_nom = waypoints.t[0] + tau * (nominal / T)
        q_ref = np.column_stack([np.interp(t_nom, waypoints.t, waypoints.q[:, j]) for j in range(nq)])
        nearest = np.clip(np.rint((t_nom - waypoints.t[0]) / waypoints.dt).astype(int), 0, waypoints.n - 1)
        deg_wp, fixed_coef = polynomial_data(waypoints, coefficients, degrees)
        deg_k = deg_wp[nearest]
        m_deg = st.max_degree
        if int(np.max(deg_wp)) != m_deg:
            raise InvalidSetting(f"trajopt: the waypoints' highest polynomial degree {int(np.max(deg_wp))} differs "
                             f"from the built structure's {m_deg}")
        a0_k = fixed_coef[nearest, 0] if fixed_coef is not None else np.zeros(K)
        # the constrained instants' nominal poses, in the NLP's order (interior knots, then each sub-sample)
        Sc = st.clearance_subsamples
        tau_i = np.concatenate([tau[1:-1]] + [tau[:-1] + h * (i + 1) / (Sc + 1) for i in range(Sc)])
        t_i = waypoints.t[0] + tau_i * (nominal / T)
        q_i = np.column_stack([np.interp(t_i, waypoints.t, waypoints.q[:, j]) for j in range(nq)])
        all_caps = np.array([np.concatenate([A, B, [r]]) for A, B, r in caps]).reshape(-1, 7)

        all_spheres = np.array([np.concatenate([c, [r]]) for c, _, r in spheres]).reshape(-1, 4)
        def parameters(picked: np.ndarray, chosen: np.ndarray):
            """The parameter vector with the spheres ``picked`` (I, L, per_link) for every instant's links and the
            capsules ``chosen`` (I, n_obstacles)."""
            cap_values = all_caps[chosen.ravel()].T  # (7, I * n_obs), instant-major
            pair_values = all_spheres[picked.reshape(-1)].T if picked.size else np.zeros((4, 0))  # (4, I L k)
            return self._pack_p(
                h=h, T=T, vmax=vmax, amax=amax, jmax=jmax, r_link=float(arm.link_radius),
                z_sh=float(arm.shoulder_height), reach=float(arm.reach), direction=direction,
                w_poly=float(polynomial_weight), w_ref=float(reference_weight), q_ref=q_ref.ravel(), a0=a0_k,
                capsules=cap_values.ravel(order="F"), pairs=pair_values.ravel(order="F"), floor_z=floor_z,
                base=base_cap)["p"]

        # constraint bounds by block
        zeros = {n: np.zeros(self._g_sizes[n]) for n in CONSTRAINTS}
        lb_pos, ub_pos = np.tile(lo[finite], K - 1), np.tile(hi[finite], K - 1)
        lbg = self._pack_g(**{**zeros, "v_mid": -1.0 + zeros["v_mid"], "pos_b1": lb_pos, "pos_b2": lb_pos,
                              **{n: float(clearance) + zeros[n] for n in ("clearance", "spheres", "floor", "base")}})["g"]
        ubg = self._pack_g(**{**zeros, "v_mid": 1.0 + zeros["v_mid"], "pos_b1": ub_pos, "pos_b2": ub_pos,
                              **{n: np.inf + zeros[n] for n in ("monotone", "clearance", "spheres", "floor",
                                                                "base")}})["g"]
        # variable bounds by block (columns = knots)
        q_lo = np.tile(np.where(np.isfinite(lo), lo, -np.inf)[:, None], (1, K))
        q_hi = np.tile(np.where(np.isfinite(hi), hi, np.inf)[:, None], (1, K))
        q_lo[:, 0] = q_hi[:, 0] = waypoints.q[0]
        q_lo[:, -1] = q_hi[:, -1] = waypoints.q[-1]
        rest_lo, rest_hi = -np.ones((nq, K)), np.ones((nq, K))
        rest_lo[:, [0, -1]] = rest_hi[:, [0, -1]] = 0.0
        sig_lo, sig_hi = np.full((1, K), s_lo), np.full((1, K), s_hi)
        sig_lo[0, 0] = sig_hi[0, 0] = s_first
        sig_lo[0, -1] = sig_hi[0, -1] = s_last
        # polynomial coefficients: free up to each knot's degree (zero above it), or fixed to the given ones
        if fixed_coef is not None:
            width = fixed_coef.shape[1]
            c_fix = np.zeros((m_deg, K))
            c_fix[: width - 1, :] = fixed_coef[nearest, 1:].T
            c_lo = c_hi = c_ws = c_fix
        else:
            free = np.arange(m_deg)[:, None] < deg_k[None, :]  # (m, K)
            c_lo, c_hi = np.where(free, -np.inf, 0.0), np.where(free, np.inf, 0.0)
            c_ws = np.zeros((m_deg, K))
            for k in range(K):
                c_ws[: deg_k[k], k] = fit_coefficients(arm, q_ref[k], int(deg_k[k]))[1:]
        lbx = self._pack_x(q=q_lo, v=rest_lo, a=rest_lo, j=-np.ones((nq, K - 1)), sig=sig_lo,
                           sub=np.full((S, K - 1), s_lo), coef=c_lo)["x"]
        ubx = self._pack_x(q=q_hi, v=rest_hi, a=rest_hi, j=np.ones((nq, K - 1)), sig=sig_hi,
                           sub=np.full((S, K - 1), s_hi), coef=c_hi)["x"]

        # warm start: waypoints at the knots, finite differences clipped to the limits
        qd_ws = np.clip(np.gradient(q_ref, h, axis=0) / vmax, -1, 1)
        qd_ws[[0, -1]] = 0.0
        qdd_ws = np.clip(np.gradient(qd_ws * vmax, h, axis=0) / amax, -1, 1)
        qdd_ws[[0, -1]] = 0.0
        j_ws = np.clip(np.diff(qdd_ws * amax, axis=0) / h / jmax, -1, 1)
        s_knots = np.interp(t_nom, waypoints.t, waypoints.s)
        t_sub = waypoints.t[0] + (tau[:-1, None] + h * np.arange(1, S + 1)[None, :] / (S + 1)) * (nominal / T)
        s_sub = np.interp(t_sub, waypoints.t, waypoints.s).T  # (S, K-1)
        x0 = self._pack_x(q=q_ref.T, v=qd_ws.T, a=qdd_ws.T, j=j_ws.T, sig=s_knots[None, :], sub=s_sub,
                          coef=c_ws)["x"]
        x0 = np.clip(np.asarray(x0).ravel(), np.asarray(lbx).ravel(), np.asarray(ubx).ravel())

        # ---------------------------------------------------------------- solve
        # selection rounds: the nearest obstacles of each instant at the nominal poses, then also at each
        # solution's, until the solution keeps the clearance from every obstacle given (or SELECTION_ROUNDS);
        # a later round starts from the last solution (with warm_start also from its multipliers)
        t_solve = time.perf_counter()
        spread = SPREAD_LINK_RADII * float(arm.link_radius)
        picked = select_spheres(arm, q_i, spheres, st.spheres_per_link, spread=spread)
        chosen = nearest_capsules(arm, q_i, caps, st.n_obstacles, st.samples_per_link)
        x_start, iterations, worst, solves = x0, 0, [], 0
        call_iterations, call_cpu, call_warm = [], [], []
        g_offsets = dict(zip(CONSTRAINTS, np.cumsum([0] + [self._g_sizes[n] for n in CONSTRAINTS]).tolist()))
        n_links = len(arm.chain_points(q_i[0])) - 1
        warm = None  # (lam_x, lam_g) of the last accepted round, its multipliers carried to the new selection
        for _ in range(SELECTION_ROUNDS):
            solves += 1
            p_val = parameters(picked, chosen)
            # a warm round IPOPT does not accept is made again cold (unless the time budget has run out)
            attempts = [warm, None] if warm is not None else [None]
            for start_duals in attempts:
                solver = self.solver if start_duals is None else self._warm()
                duals = {} if start_duals is None else {"lam_x0": start_duals[0], "lam_g0": start_duals[1]}
                cpu0 = time.process_time()
                sol = solver(x0=x_start, p=p_val, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, **duals)
                call_cpu.append(time.process_time() - cpu0)
                self.uses += 1
                stats = solver.stats()
                status = str(stats.get("return_status", "unknown"))
                call_iterations.append(int(stats.get("iter_count", 0)))
                call_warm.append(start_duals is not None)
                iterations += call_iterations[-1]
                if status in ACCEPTED or status == "Maximum_WallTime_Exceeded" or (
                        deadline is not None and time.perf_counter() >= deadline):
                    break
            xs = sol["x"]
            if status not in ACCEPTED:
                break
            q_sol = self._instant_poses(xs, h, vmax, amax, jmax)
            worst.append(float(np.min(model_clearances(arm, q_sol, spheres, caps, st.samples_per_link),
                                      initial=np.inf)))
            if worst[-1] >= clearance - SELECTION_TOL_M:
                break
            if deadline is not None and time.perf_counter() >= deadline:
                status = TIME_LIMIT
                break
            new_picked = select_spheres(arm, q_sol, spheres, st.spheres_per_link, previous=picked,
                                        binding=clearance + float(arm.link_radius) + BINDING_M, spread=spread)
            new_chosen = nearest_capsules(arm, np.stack([q_i, q_sol]), caps, st.n_obstacles, st.samples_per_link)
            if self.warm_start:
                # the sphere constraints by (instant, link), the capsules' by instant (their rows per capsule:
                # every link sample); the other blocks keep their places
                lam_g = np.array(sol["lam_g"], float).ravel()
                blocks = [("clearance", chosen, new_chosen, n_links * st.samples_per_link)]
                if st.spheres_per_link:
                    blocks.append(("spheres", picked.reshape(-1, st.spheres_per_link),
                                   new_picked.reshape(-1, st.spheres_per_link), 1))
                for name, old, new, rows in blocks:
                    a, b = g_offsets[name], g_offsets[name] + self._g_sizes[name]
                    if b > a:
                        lam_g[a:b] = carry_multipliers(lam_g[a:b], old, new, rows)
                warm = (np.array(sol["lam_x"], float).ravel(), lam_g)
            picked, chosen = new_picked, new_chosen
            x_start = xs
        solve_time = time.perf_counter() - t_solve
        info = {
            "status": status,
            "iterations": iterations,
            "selection_rounds": solves,
            "call_iterations": call_iterations,
            "call_cpu_s": call_cpu,
            "call_warm_started": call_warm,
            "all_obstacles_clearance_min_m": worst[-1] if worst else float("nan"),
            "objective": float(sol["f"]),
            "n_knots": K,
            "path_subsamples": S,
            "clearance_subsamples": st.clearance_subsamples,
            "duration_s": T,
            "nominal_duration_s": nominal,
            "solve_time_s": solve_time,
            "compiled": self.compiled,
            "solver_loaded": self.loaded,
            "solver_build_time_s": self.build_time_s,
            "solver_uses": self.uses,
            "n_variables": self.n_variables,
            "n_constraints": self.n_constraints,
        }
        if self.compile_error:
            info["compile_error"] = self.compile_error
        parts = self._parts(x=xs, p=p_val)
        info.update(objective_jerk=float(parts["jerk"]),
                    objective_polynomial=float(polynomial_weight) * float(parts["polynomial"]),
                    objective_reference=float(reference_weight) * float(parts["reference"]))
        if status == TIME_LIMIT:
            raise TrajoptError(f"trajopt: time limit reached after {solves} selection round(s) "
                               f"({info['iterations']} iterations, {solve_time:.1f} s) without a selection that "
                               "settles", status, {**info, "x": np.asarray(xs).ravel()})
        if status not in ACCEPTED:
            hint = ("it ran out of its time limit (time_limit)" if status == "Maximum_WallTime_Exceeded"
                    else "try a longer duration, more knots or a smaller clearance")
            raise TrajoptError(f"trajopt: IPOPT did not converge ({status}, {info['iterations']} iterations); "
                               f"{hint}", status,
                               {**info, "x": np.asarray(xs).ravel()})

        # ---------------------------------------------------------------- result
        var = {k: np.asarray(v) for k, v in self._unpack_x(x=xs).items()}  # (rows, knots) each
        q_k = var["q"].T.copy()
        qd_k = var["v"].T * vmax
        qdd_k = var["a"].T * amax
        j_k = var["j"].T * jmax
        sig_k = var["sig"].ravel()
        # the knot values come from the solver; the polynomial pieces are rebuilt from
        # (q_k, qd_k, qdd_k, j_k) so that the samples are continuous to rounding
        q_k[0], q_k[-1] = waypoints.q[0], waypoints.q[-1]
        c = np.stack([j_k / 6, qdd_k[:-1] / 2, qd_k[:-1], q_k[:-1]])  # (4, K-1, nq), descending powers
        breaks = waypoints.t[0] + tau
        breaks[-1] = waypoints.t[0] + T
        pp = PPoly(c, breaks, extrapolate=False)
        traj = Trajectory.from_ppoly(pp, dt_sample, method="trajopt")
        gb = {k: np.asarray(v).ravel() for k, v in self._g_blocks(x=xs, p=p_val).items()}
        knot_dev = max(float(np.linalg.norm(arm.tip_position(q_k[k]) - np.asarray(path.point(sig_k[k]), float)))
                       for k in range(K))
        ratios = {
            "peak_velocity_ratio": float(np.max(np.abs(traj.qd) / vmax)),
            "peak_acceleration_ratio": float(np.max(np.abs(traj.qdd) / amax)),
            "peak_jerk_ratio": float(np.max(np.abs(traj.qddd) / jmax)),
        }
        info.update(ratios)
        info["knot_path_deviation_max_m"] = knot_dev
        model = np.concatenate([gb["clearance"], gb["spheres"]])
        info["model_clearance_min_m"] = float(np.min(model)) if model.size else float("inf")
        info["known_clearance_min_m"] = float(min((np.min(gb[n]) for n in ("floor", "base") if gb[n].size),
                                                  default=float("inf")))
        info["obstacles_given"] = len(given)
        info["capsules_per_instant"] = st.n_obstacles
        info["spheres_per_link"] = st.spheres_per_link
        info["path_residual_max_m"] = float(np.max(np.abs(gb["path"]))) if gb["path"].size else 0.0
        # landing: the pieces integrate to the next knot up to the equality tolerance
        end_gap = float(np.max(np.abs(pp(breaks[-1]) - waypoints.q[-1])))
        info["end_gap_rad"] = end_gap
        problems = [f"{k} {v:.9g} > 1" for k, v in ratios.items() if v > 1 + LIMIT_RTOL]
        qs = traj.q
        fin = np.isfinite(lo) & np.isfinite(hi)
        if np.any(qs[:, fin] < lo[fin] - LIMIT_RTOL) or np.any(qs[:, fin] > hi[fin] + LIMIT_RTOL):
            problems.append("position limits")
        if knot_dev > KNOT_DEVIATION_TOL:
            problems.append(f"knot path deviation {knot_dev:.3g} m > {KNOT_DEVIATION_TOL} m")
        if model.size and info["model_clearance_min_m"] < clearance - 1e-7:
            problems.append(f"model clearance {info['model_clearance_min_m']:.6g} m < {clearance} m")
        if info["known_clearance_min_m"] < clearance - 1e-7:
            problems.append(f"floor/base clearance {info['known_clearance_min_m']:.6g} m < {clearance} m")
        if end_gap > 1e-7:
            problems.append(f"end gap {end_gap:.3g} rad")
        info["selection_settled"] = worst[-1] >= clearance - SELECTION_TOL_M
        if not info["selection_settled"]:
            problems.append(f"clearance {worst[-1]:.6g} m < {clearance} m from the obstacles given (at the constrained "
                            f"instants, after {len(worst)} selection rounds; a larger nearest_spheres bound may help)")
        if problems:
            raise TrajoptError(f"trajopt: IPOPT reported {status} but the result fails its checks: "
                               f"{'; '.join(problems)}", "check_failed", info)
        info["compute_s"] = time.perf_counter() - start
        return Trajectory(t=traj.t, q=traj.q, qd=traj.qd, qdd=traj.qdd, qddd=traj.qddd, method="trajopt",
                          compute_time_s=info["compute_s"], info=info, pp=pp)


def carry_multipliers(lam: np.ndarray, old: np.ndarray, new: np.ndarray, rows: int) -> np.ndarray:
    """Multipliers of a constraint block for a new selection: ``lam`` holds ``rows`` multipliers per selected
    item, laid out as ``old`` (G, n) (item indices, ``n`` slots per group, group-major); the result is laid out
    as ``new`` (G, n), each item's multipliers where the same group selected it before (wherever its slot
    was), zero for an item new to its group."""
    old, new = np.asarray(old, int), np.asarray(new, int)
    lam = np.asarray(lam, float).reshape(old.shape[0], old.shape[1], rows)
    out = np.zeros_like(lam)
    match = old[:, None, :] == new[:, :, None]  # (G, n_new, n_old)
    g, j_new, j_old = np.nonzero(match)
    out[g, j_new] = lam[g, j_old]
    return out.ravel()


def _known_parameters(st: TrajoptStructure, known: KnownGeometry | None, arm) -> tuple[float, np.ndarray]:
    """``(floor_z, base capsule (7,))`` of ``known`` for a structure with a floor / base (zeros where it has none)."""
    floor_z, base = 0.0, np.zeros(7)
    if not (st.floor or st.base):
        return floor_z, base
    if known is None:
        raise InvalidSetting("trajopt: built with the floor or the base; the solve needs known=KnownGeometry(...)")
    if st.floor:
        if known.floor_z is None:
            raise InvalidSetting("trajopt: built with a floor, but the known geometry has none")
        floor_z = float(known.floor_z)
    if st.base:
        seg = known.base_segment(float(arm.shoulder_height))
        if seg is None:
            raise InvalidSetting("trajopt: built with the base, but the known geometry has no base body")
        base = np.concatenate([seg[0], seg[1], [known.base_radius]])
    return floor_z, base


def _pose_sets(q: np.ndarray) -> np.ndarray:
    """Poses as (R, I, nq): R sets of one pose per instant (a single (I, nq) set or one pose (nq,) allowed)."""
    q = np.asarray(q, float)
    return q.reshape((1,) * (3 - q.ndim) + q.shape)


def _capsule_surface_distances(arm, q: np.ndarray, caps: Sequence, samples_per_link: int) -> np.ndarray:
    """``min over link samples p of dist(p, [A, B]) - r`` (m) per capsule of ``caps``, at pose ``q``: (M,)."""
    A = np.array([c[0] for c in caps], float).reshape(-1, 3)
    B = np.array([c[1] for c in caps], float).reshape(-1, 3)
    r = np.array([c[2] for c in caps], float)
    f = np.linspace(0.0, 1.0, int(samples_per_link))[None, :, None]
    P = arm.chain_points(q)
    pts = (P[:-1, None, :] + f * (P[1:] - P[:-1])[:, None, :]).reshape(-1, 3)  # (Lp, 3)
    ab = B - A  # (M, 3)
    ap = pts[:, None, :] - A[None, :, :]  # (Lp, M, 3)
    t = np.clip(np.einsum("lmj,mj->lm", ap, ab) / np.maximum(np.einsum("mj,mj->m", ab, ab), 1e-24), 0.0, 1.0)
    return np.linalg.norm(ap - t[..., None] * ab[None, :, :], axis=2).min(axis=0) - r


def _sphere_surface_distances(arm, q: np.ndarray, spheres: Sequence) -> np.ndarray:
    """``dist(c, link) - rho`` (m) per (link, sphere) at pose ``q``: (L, S)."""
    C = np.array([c[0] for c in spheres], float).reshape(-1, 3)
    rho = np.array([c[2] for c in spheres], float)
    P = arm.chain_points(q)
    return segment_distances(P[:-1], P[1:], C) - rho[None, :]


def model_clearances(arm, q_instants: np.ndarray, spheres: Sequence, caps: Sequence,
                     samples_per_link: int) -> np.ndarray:
    """Per pose of ``q_instants`` (I, nq), the NLP's clearance model against *every* sphere (exact) and capsule
    (sampled links) given, link radius subtracted, m: (I,) (inf without obstacles)."""
    out = np.full(len(q_instants), np.inf)
    for i, q in enumerate(np.atleast_2d(q_instants)):
        if len(spheres):
            out[i] = float(np.min(_sphere_surface_distances(arm, q, spheres)))
        if len(caps):
            out[i] = min(out[i], float(np.min(_capsule_surface_distances(arm, q, caps, samples_per_link))))
    return out - float(arm.link_radius)


def nearest_capsules(arm, q_instants: np.ndarray, caps: Sequence, n: int, samples_per_link: int) -> np.ndarray:
    """Per instant of ``q_instants`` ((I, nq), or (R, I, nq): R candidate poses per instant), the indices (I, n)
    of the ``n`` capsules ``(A, B, r)`` of ``caps`` nearest its links (surface distance ``dist(p, [A, B]) - r``
    over ``samples_per_link`` points per link, the smallest over the candidate poses; nearest first)."""
    sets = _pose_sets(q_instants)
    if n == 0 or not len(caps):
        return np.zeros((sets.shape[1], 0), dtype=int)
    out = np.empty((sets.shape[1], n), dtype=int)
    for i in range(sets.shape[1]):
        d = np.min([_capsule_surface_distances(arm, qs[i], caps, samples_per_link) for qs in sets], axis=0)
        out[i] = np.argsort(d, kind="stable")[:n]
    return out


def split_spheres(caps: Sequence) -> tuple[list, list]:
    """``(spheres, other capsules)`` of capsules ``(A, B, r)``: a sphere has ``A = B`` (to 1e-12 m)."""
    spheres, others = [], []
    for c in caps:
        (spheres if float(np.linalg.norm(np.asarray(c[0]) - np.asarray(c[1]))) <= 1e-12 else others).append(c)
    return spheres, others


def _spread(order: np.ndarray, centres: np.ndarray, k: int, spread: float) -> np.ndarray:
    """The first ``k`` of ``order`` whose centres lie more than ``spread`` (m) from every one taken before them
    (a sensed model's spheres overlap: the next-nearest is mostly the nearest again), filled up in order with
    the ones passed over when fewer qualify."""
    taken: list[int] = []
    passed: list[int] = []
    for j in order:
        if len(taken) == k:
            break
        if all(np.sum((centres[j] - centres[t]) ** 2) > spread**2 for t in taken):
            taken.append(int(j))
        else:
            passed.append(int(j))
    taken += passed[: k - len(taken)]
    if len(taken) < k:
        taken += [int(j) for j in order if int(j) not in taken][: k - len(taken)]
    return np.array(taken, dtype=int)


def select_spheres(arm, q_instants: np.ndarray, spheres: Sequence, k: int, *, previous: np.ndarray | None = None,
                   binding: float = -np.inf, spread: float = 0.0) -> np.ndarray:
    """Per pose of ``q_instants`` (I, nq), the ``k`` spheres ``(c, c, rho)`` each link is held clear of:
    indices (I, L, k) into ``spheres``.

    Ranked per link by the surface distance ``dist(c, link) - rho`` (m) in that pose, nearest first; with
    ``previous`` (the last selection, (I, L, k)), the spheres of it still binding in this pose (surface
    distance <= ``binding``) keep their places first, unless spheres nearer than they are (those the last
    solution came too close to) need them, so that a solution does not trade the spheres that hold it for the
    spheres it met. Within a link, spheres whose centres lie within ``spread`` (m) of one taken are passed
    over while others remain (:func:`_spread`). The selection rounds of :meth:`TrajectoryOptimizer.solve` may
    still not settle; the solve's check then fails.
    """
    sets = _pose_sets(q_instants)
    L = len(arm.chain_points(sets[0, 0])) - 1
    out = np.zeros((sets.shape[1], L, k), dtype=int)
    if k == 0:
        return out
    centres = np.array([c[0] for c in spheres], float).reshape(-1, 3)
    for i in range(sets.shape[1]):
        d = np.min([_sphere_surface_distances(arm, qs[i], spheres) for qs in sets], axis=0)  # (L, S)
        group = np.zeros_like(d)
        if previous is not None:
            keep = np.zeros_like(d, dtype=bool)
            keep[np.arange(L)[:, None], previous[i]] = True
            keep &= d <= binding
            cut = np.where(keep, d, np.inf).min(axis=1, keepdims=True)  # the nearest kept sphere, per link
            # first the spheres nearer than every kept one, then the kept ones, then the rest; each by distance
            group = np.where(keep, 1.0, np.where(d < cut, 0.0, 2.0))
        order = np.lexsort((d, group), axis=1)
        for link in range(L):
            out[i, link] = _spread(order[link], centres, k, spread)
    return out


def compile_trajopt(arm, path, **structure) -> TrajectoryOptimizer:
    """Compile the ``trajopt`` NLP of one structure now, in the foreground, into the cache; returns its optimiser.

    ``structure``: the keyword arguments of :class:`TrajectoryOptimizer` (``n_knots``, ``n_obstacles``,
    ``max_degree``, ...; not ``compiled`` or ``persist``). Waits for the C compiler (a minute or two of
    ``cc -O1`` and several GB of compiler memory for the comparison's problem); afterwards every
    construction of the structure with ``compiled=None`` (the default, also of
    :func:`planner.smoothing.trajopt.smooth`) loads the library from the cache.

    Raises:
        SolverError: no C compiler, or compiling failed (the message says why).
    """
    for name in ("compiled", "persist"):
        if name in structure:
            raise InvalidSetting(f"compile_trajopt compiles into the cache: do not pass {name}")
    opt = TrajectoryOptimizer(arm, path, compiled=True, persist=True, **structure)
    if not opt.compiled:
        raise SolverError(f"trajopt: the NLP was not compiled: {opt.compile_error}")
    return opt
