"""``trajopt``: whole-trajectory optimisation (CasADi + IPOPT), end effector on the task path: the entry.

:func:`smooth` is the one-call form with the common signature of the
smoothing methods: a :class:`~planner.smoothing.trajopt_solver.TrajectoryOptimizer`
of the waypoints' structure (built, or loaded from the cache directory), then
one solve. The method lives in three modules, one concept each:

* :mod:`planner.smoothing.trajopt_nlp`: the NLP (representation, constraints,
  objective, in SI units) and its CasADi graph, built once per structure;
* :mod:`planner.smoothing.trajopt_cache`: built solvers and compiled
  libraries kept across runs;
* :mod:`planner.smoothing.trajopt_solver`: the optimiser (build or load,
  solve with IPOPT, check the result) and :func:`compile_trajopt`.

A library call never starts a compiler process on its own: by default the
derivatives are evaluated by CasADi's virtual machine, or by a library
already compiled into the cache; compiling happens in the foreground, when
asked (``compiled=True`` or :func:`compile_trajopt`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from planner.core.errors import InvalidSetting
from planner.core.validation import integer
from planner.model.known import KnownGeometry
from planner.model.trajectory import Trajectory, Waypoints
from planner.smoothing.raw import check_inputs, reject_options
from planner.smoothing.trajopt_nlp import capsules, polynomial_data
from planner.smoothing.trajopt_solver import (ACCEPTED, DEFAULT_KNOTS, TrajectoryOptimizer, TrajoptError,
                                              check_arm_and_knots, check_problem, compile_trajopt, model_clearances,
                                              split_spheres)
from robots.arm import JointLimits

__all__ = ["ACCEPTED", "DEFAULT_KNOTS", "NEAREST_OBSTACLES", "NEAREST_SPHERES", "TrajectoryOptimizer", "TrajoptError", "compile_trajopt",
           "smooth"]

#: default bound on the spheres each link is held clear of at each constrained instant (those nearest it)
NEAREST_SPHERES = 4
#: default bound on the other obstacle capsules each constrained instant is held clear of
NEAREST_OBSTACLES = 4
#: when the margin is infeasible and the waypoints themselves keep less, the retry keeps their clearance less
#: this, m
REFERENCE_SLACK_M = 1e-3


def _relaxed_clearance(arm, q: np.ndarray, spheres, others, clearance: float, samples_per_link: int) -> float | None:
    """The clearance of a retry after the margin proved infeasible: what the waypoints ``q`` themselves keep from
    the obstacles given, less :data:`REFERENCE_SLACK_M` (m), when that is less than ``clearance``; else None."""
    ref = float(np.min(model_clearances(arm, q, spheres, others, samples_per_link), initial=np.inf))
    return ref - REFERENCE_SLACK_M if ref - REFERENCE_SLACK_M < clearance else None


def smooth(
    waypoints: Waypoints,
    limits: JointLimits,
    *,
    dt_sample: float = 1e-3,
    arm=None,
    path=None,
    obstacles: Sequence = (),
    nearest_obstacles: int = NEAREST_OBSTACLES,
    nearest_spheres: int = NEAREST_SPHERES,
    known: KnownGeometry | None = None,
    clearance: float = 0.0,
    polynomial_weight: float = 1e3,
    reference_weight: float = 1e-2,
    duration: float | None = None,
    n_knots: int | None = None,
    path_subsamples: int = 0,
    clearance_subsamples: int = 1,
    samples_per_link: int = 9,
    coefficients: Sequence | None = None,
    degrees: Sequence[int] | None = None,
    max_iter: int = 1000,
    solver_options: dict | None = None,
    compiled: bool | None = None,
    time_limit: float | None = None,
    **options,
) -> Trajectory:
    """Minimum-jerk whole-trajectory optimisation with the tip on ``path`` (see module docstring).

    The one-call form: a :class:`TrajectoryOptimizer` of the waypoints'
    structure (loaded from the cache directory when it was built before),
    then one solve. Code that solves the same structure repeatedly should
    keep the optimizer instead.

    Args:
        arm: the N-link planar arm (:func:`robots.nlink_arm`), required: its
            Pinocchio model gives the CasADi forward kinematics.
        path: the task path (``point(s)``, e.g. :class:`~planner.model.paths.SemicirclePath`), required.
        obstacles: obstacles with ``capsule()`` or ``(A, B, r)`` tuples (m), any number (e.g. every sphere
            sensed along the run).
        nearest_spheres: the bound on the spheres (capsules with ``A = B``, as the sensed model's): at each
            constrained instant every link is held clear of the ``nearest_spheres`` spheres nearest it in the
            arm's nominal pose there (the waypoints interpolated at its nominal time; later selection rounds
            add the solution's poses, :data:`~planner.smoothing.trajopt_solver.SELECTION_ROUNDS`), each by
            the exact sphere-to-link distance (default :data:`NEAREST_SPHERES`). When the selection rounds do
            not settle (the solution still comes too close to a sphere outside its selection), the solve is
            made once more with twice the bound (``info["spheres_per_link_bounds_tried"]``).
        nearest_obstacles: the same bound on the other capsules (columns, mapped obstacles), each held
            clear of every link at ``samples_per_link`` points (default :data:`NEAREST_OBSTACLES`). The
            NLP's size grows with the bounds, not with ``len(obstacles)``.
        known: the known geometry (:class:`planner.model.known.KnownGeometry`): its floor and the arm's
            base capsule are constrained at the same instants, with the same ``clearance``.
        clearance: minimum modelled link-obstacle (and floor, base) distance, m. When IPOPT finds it infeasible
            and the waypoints themselves keep less from the obstacles given (a reconfiguration keeps only the
            planner's transit margin; a sphere sensed later may lie closer to an earlier waypoint), the solve is
            made once more keeping what the waypoints keep less :data:`REFERENCE_SLACK_M`, from the obstacles
            and the floor and base alike (``info["clearance_kept_m"]`` beside ``info["clearance_requested_m"]``).
        polynomial_weight, reference_weight: weights of the soft terms (dimensionless).
        duration: ``T`` in s (default: :func:`default_duration`).
        n_knots: ``K`` (default 60, at least 4).
        path_subsamples: interior instants per interval where the tip is also held on the path
            (default 0: knots only; interior path equalities leave the optimiser about
            one degree of freedom per interval and make IPOPT converge very slowly).
        clearance_subsamples: interior instants per interval with clearance constraints.
        samples_per_link: points per link segment for the clearance constraints (>= 2).
        coefficients: optional per-waypoint IK polynomial coefficients (lowest order first).
        degrees: optional per-waypoint polynomial degree for the fitted polynomials.
        max_iter, solver_options: IPOPT settings (``solver_options`` are passed as ``ipopt.*``).
        compiled: see :class:`~planner.smoothing.trajopt_solver.TrajectoryOptimizer`: by default a
            compiled library of the structure from the cache when there is one (:func:`compile_trajopt`
            puts it there), else the interpreter; ``True`` compiles now, in the foreground.
        time_limit: the call's time budget, s (None: none): every IPOPT call stops after it (IPOPT's
            ``max_wall_time``), and no selection round or escalation starts once it has passed, so a call
            returns within about twice the budget; running out raises :class:`TrajoptError` (status
            ``Maximum_WallTime_Exceeded`` or ``time_limit``).

    ``info``: ``status``, ``iterations`` (of every IPOPT call), ``selection_rounds``, per IPOPT call
    ``call_iterations``, ``call_cpu_s`` (CPU time of the process during the call, s) and
    ``call_warm_started`` (the later rounds start from the last round's solution and multipliers,
    :data:`~planner.smoothing.trajopt_solver.WARM_START_OPTIONS`; a warm call IPOPT does not accept is
    followed by a cold one), ``objective``, ``objective_jerk``,
    ``objective_polynomial``, ``objective_reference``, ``n_knots``,
    ``duration_s``, ``nominal_duration_s``, ``build_time_s`` (this call's
    construction: build, or load from the cache directory), ``solve_time_s``,
    ``compiled``, ``solver_loaded``, ``solver_build_time_s``, ``solver_uses``,
    ``knot_path_deviation_max_m``, ``model_clearance_min_m`` (of the smooth
    model, at the constrained instants; inf without obstacles),
    ``peak_velocity_ratio``, ``peak_acceleration_ratio``, ``peak_jerk_ratio``.

    Raises:
        ValueError: missing ``arm``/``path``, malformed options, end waypoints off the path.
        TrajoptError: IPOPT failed, or the result fails the independent checks.
    """
    check_inputs(waypoints, limits, dt_sample)
    reject_options("trajopt", options)
    if arm is None or path is None:
        missing = [n for n, v in (("arm", arm), ("path", path)) if v is None]
        raise InvalidSetting(f"trajopt needs the keyword option(s) {', '.join(missing)} (forward kinematics and task path)")
    K = DEFAULT_KNOTS if n_knots is None else int(n_knots)
    check_arm_and_knots(arm, K)
    check_problem(arm, waypoints, polynomial_weight=polynomial_weight, reference_weight=reference_weight,
                  clearance=clearance)
    start = time.perf_counter()
    deg_wp, _ = polynomial_data(waypoints, coefficients, degrees)
    lo, hi = np.asarray(limits.lower, float), np.asarray(limits.upper, float)
    s_first, s_last = float(waypoints.s[0]), float(waypoints.s[-1])
    nearest = integer("nearest_obstacles", nearest_obstacles, minimum=1)
    per_link = integer("nearest_spheres", nearest_spheres, minimum=1)
    if time_limit is not None:
        if not (isinstance(time_limit, (int, float)) and np.isfinite(time_limit) and time_limit > 0):
            raise InvalidSetting(f"trajopt: time_limit must be a positive number of seconds or None, got {time_limit!r}")
        solver_options = {**(solver_options or {}), "max_wall_time": float(time_limit)}
    deadline = None if time_limit is None else start + float(time_limit)
    floor = known is not None and known.floor_z is not None
    base = known is not None and known.base_radius > 0
    spheres, others = split_spheres(capsules(obstacles))
    bounds = [min(len(spheres), per_link)]
    if 2 * bounds[0] <= len(spheres):
        bounds.append(2 * bounds[0])  # once more with twice the spheres per link when the selection did not settle
    kept = float(clearance)
    attempts = [(b, kept) for b in bounds]
    attempt = 0
    while attempt < len(attempts):
        bound, kept = attempts[attempt]
        opt = TrajectoryOptimizer(
            arm, path, n_knots=K, n_obstacles=min(len(others), nearest), spheres_per_link=bound,
            floor=floor, base=base, path_subsamples=path_subsamples,
            clearance_subsamples=clearance_subsamples, samples_per_link=samples_per_link,
            max_degree=int(np.max(deg_wp)), finite_joints=np.flatnonzero(np.isfinite(lo) & np.isfinite(hi)),
            max_iter=max_iter, solver_options=solver_options, compiled=compiled,
            check_at=(s_first, 0.5 * (s_first + s_last), s_last))
        try:
            tr = opt.solve(waypoints, limits, dt_sample=dt_sample, obstacles=obstacles, known=known,
                           clearance=kept, polynomial_weight=polynomial_weight,
                           reference_weight=reference_weight, duration=duration, coefficients=coefficients,
                           degrees=degrees, deadline=deadline)
            break
        except TrajoptError as e:
            late = deadline is not None and time.perf_counter() >= deadline
            relaxed = _relaxed_clearance(arm, waypoints.q, spheres, others, kept, samples_per_link) \
                if e.status == "Infeasible_Problem_Detected" and kept == clearance and not late else None
            if relaxed is not None:
                attempts = attempts[: attempt + 1] + [(bound, relaxed)]
            elif (attempt + 1 == len(attempts) or e.info.get("selection_settled", True) or late):
                raise
        attempt += 1
    tr.info["spheres_per_link_bounds_tried"] = [b for b, _ in attempts[: attempt + 1]]
    tr.info["clearance_requested_m"] = float(clearance)
    tr.info["clearance_kept_m"] = kept
    tr.info["build_time_s"] = opt.build_time_s
    tr.info["solver_reused"] = opt.loaded
    elapsed = time.perf_counter() - start
    return Trajectory(t=tr.t, q=tr.q, qd=tr.qd, qdd=tr.qdd, qddd=tr.qddd, method="trajopt",
                      compute_time_s=elapsed, info=tr.info, pp=tr.pp)
