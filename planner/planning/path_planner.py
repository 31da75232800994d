"""Scenarios and the sense -> sensed model -> critical points -> IK loop along a path, from the sensors alone.

**Who knows what** (docs/design.md section 2b). A :class:`Scenario` bundles the
arm with its sensor layout, the task path, the planner's settings, the
*known geometry* (the floor the base stands on, the base body, any mapped
obstacle) and the true scene. The scene belongs to the simulator
(:class:`planner.world.echoes.EchoSimulator`, which turns the arm's pose into echoes)
and to the scorer (:mod:`planner.evaluation.scoring`). :class:`PathPlanner`, the loop,
is built without the scene: it is handed a ``sense(q) -> readings`` callable
and knows only its readings and the known geometry.

**Loop** (:meth:`PathPlanner.run`), waypoints ``i = 0..M-1`` with targets
``p(s_i)`` (``s`` the base angle, rad):

1. *Sense* at the pose the arm holds, ``q_{i-1}``: every triplet's reading is
   interpreted (:func:`planner.sensing.readings.interpret`): proximity from every
   echo, ``P`` from trilateration or saturation.
2. *Sensed model* (:class:`planner.sensing.model.SensedModel`): a sphere
   around every echo within ``model_range``, forgotten only when seen free or
   passed. *Critical points* (:class:`planner.sensing.memory.CriticalPointMemory`):
   one per sensed obstacle (a cluster of located points), released only when
   the arm is past it; in ``paper`` mode by the paper's rule instead, when its
   triplet no longer senses the obstacle within ``release_above``
   (:data:`RELEASE_BY_MODE`).
3. *Freeze on saturation*: a saturated triplet whose range is below
   ``danger_distance`` (a large obstacle close ahead, the paper's wall case)
   freezes the arm in every sensing mode. A saturated triplet farther away
   only feeds the model.
4. *IK* (one solver per ``(mode, k)``, built once):

   * ``free``: no sensing, the parabola everywhere (degree 2);
   * ``paper``: the curve passes through every critical point, degree ``2 + k``
     (paper eqs. 1-2); the answer is ``ok`` when the IK holds and the known
     geometry is not crossed;
   * ``clearance``: the curve through the critical points with one more
     coefficient, and hard constraints: every link at least ``margin`` from
     every sensed sphere (the ``n_slots`` nearest the arm enter the NLP; the
     answer is checked against *all* of them, and re-solved with the nearest
     of the answer when one is violated), the known geometry cleared by the
     margin, and a trust region ``|q - q_{i-1}| <= max_step`` per joint. Where
     no such curve exists the curve is freed (``relaxed``'s problem); where
     the trust region admits none, the step is solved without it and becomes
     a *reconfiguration* (below). Free of sensed obstacles nearby, the paper's
     parabola is used as long as it keeps the margin;
   * ``relaxed``: as ``clearance`` but the curve never has to pass through the
     critical points.

5. *Continuity*. ``max_step`` (rad) is the largest joint step the arm executes
   in one waypoint interval at the nominal speed: ``v_max * dt`` with ``dt``
   the nominal time per waypoint (``seconds_per_degree`` times the base-angle
   step in degrees); 0.1 rad for 2 rad/s and 0.05 s per degree. Any larger
   step is a **jump**, and every jump is reported (:class:`Jump`). In
   ``clearance`` and ``relaxed`` a jump is executed only as a reconfiguration:
   the joint-space segment between the two configurations is checked densely
   (steps of ``max_step / 4``) against the sensed model and the known
   geometry; if it keeps ``transit_margin`` (0.015 m; its end points keep the
   full margin) the arm stops, moves along it and resumes
   (the smoothers are given the segment, :func:`planner.runs.reproduction.waypoints_of`),
   otherwise the arm freezes.
6. *Status* per waypoint: ``ok`` (reached, every constraint the planner knows
   of holds), ``frozen`` (the arm holds its last safe configuration; finite)
   or ``failed`` (no safe configuration yet: NaN), a :class:`WaypointStatus`. The reason is recorded: a
   message for people, whose ``code`` (:class:`FreezeReason`) says which kind it is
   (:attr:`PlannedPath.reason_codes`).
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Sequence
import dataclasses
from dataclasses import dataclass, field

import numpy as np
from tqdm.auto import tqdm

from planner.ik.polynomial import initial_guess
from planner.ik.result import IKReason, IKResult, failure
from planner.ik.tracking import IKSummary
from planner.model import regions as reg
from planner.model.known import KnownGeometry
from planner.planning.recovery import resample, search_motion
from planner.planning.rules import SEGMENT_TOL, DangerWatch, PoseClearance, Rules
from planner.planning.settings import DEFAULT_MODE, Mode, PlannerSettings, check_mode, nominal_dt
from planner.planning.solvers import SolverCache
from planner.planning.status import FreezeReason, Reason, WaypointStatus, reason_code
from planner.sensing.echo import EchoSensorModel
from planner.sensing.memory import ActivePoint
from planner.sensing.model import SensedModel
from planner.sensing.pipeline import SensingPipeline
from planner.sensing.readings import TripletReading
from robots.arm import Arm
from planner.core.errors import InvalidSetting


#: the critical points' release rule per mode (:data:`planner.sensing.memory.RELEASE_RULES`): ``paper`` mode
#: reproduces the paper (a critical point while its triplet senses the obstacle within ``release_above``); the
#: clearance modes keep a point until the arm is past its obstacle (the safe rule)
RELEASE_BY_MODE = {"paper": "paper", "clearance": "past", "relaxed": "past"}
#: while frozen, the reconfiguration search is retried every this many waypoints (default)
RETRY_EVERY = 5

#: the freezes the global recovery answers: the method's own search found no safe, clear answer (not a danger: a
#: saturated surface that close is not located, and a search would move the arm blind towards it)
RECOVERABLE = (FreezeReason.NO_SAFE_IK, FreezeReason.NO_CLEAR_RECONFIGURATION, FreezeReason.STEP_NOT_CLEAR,
               FreezeReason.SEARCH_BUDGET)
#: the waypoints ahead (counted from the frozen one) whose safe configurations are the recovery's goals (the
#: motion moves no link point more than ``max_sweep`` per waypoint, so a far goal leaves room for a long motion)
RECOVERY_AHEAD = (3, 6, 12, 24)
#: the share of ``recovery_seconds`` of each stage of the search: goals up to 3 waypoints ahead, then 6, 12, 24
RECOVERY_SHARES = (0.125, 0.125, 0.25, 0.5)
#: with the recovery on, a danger freeze (a saturated surface nearer than ``danger_distance``) is answered by a
#: retreat: back through the last RETREAT_ROWS poses held, one waypoint each, sensing on the way, at most
#: MAX_RETREATS times a run; from there the method (and its recovery) plans again, the surface now in the model
RETREAT_ROWS, MAX_RETREATS = 4, 3
#: the IK solves spent on the goals of one waypoint ahead
RECOVERY_GOAL_SOLVES = 10
#: poses along a recovery edge at which the links' travel is measured
TRAVEL_SAMPLES = 21

#: what :meth:`PathPlanner.run` records per waypoint, in :meth:`PathPlanner._record`'s order
_RECORD = ("results", "q", "status", "reason", "k", "deg", "cps", "own", "sat", "part", "msize", "sclear")


@dataclass(frozen=True)
class Jump:
    """A joint step between consecutive waypoints larger than ``max_step``.

    Attributes:
        index: the waypoint reached by the step.
        max_abs: largest |dq| over the joints, rad.
        at_boundary: the number of critical points changed at this step (a region transition).
        reconfiguration: executed as a planned stop / joint-space move / resume (clearance modes).
        swept_clearance: smallest sensed-model and known-geometry clearance along the move, m (NaN: not checked).
    """

    index: int
    max_abs: float
    at_boundary: bool
    reconfiguration: bool
    swept_clearance: float


@dataclass(frozen=True)
class PlannedPath(IKSummary):
    """The outcome of a run (``solve_times`` from :class:`IKSummary`).

    Attributes:
        scenario_name, mode: what was run.
        s: base angles of the waypoints, (M,), rad.
        targets: end-effector targets, (M, 3), m.
        q: configurations, (M, nq), rad: the reached one (``ok``), the held one (``frozen``), NaN (``failed``), a
            pose of the global recovery's motion (``recovering``).
        status: ``ok`` / ``frozen`` / ``failed`` / ``recovering`` per waypoint (:class:`WaypointStatus`).
        reasons: why a waypoint is not ``ok`` ("" when it is): :class:`Reason` messages, whose kinds are
            :attr:`reason_codes`.
        n_critical: active critical points per waypoint, (M,).
        degrees: polynomial degree per waypoint, (M,).
        critical_points: per waypoint, the (k, 3) world critical points used, m.
        sensed_obstacles: per waypoint, the cluster ids of the active critical points.
        results: per waypoint, the last IK result.
        n_saturated: per waypoint, saturated triplets.
        n_partial: per waypoint, triplets with one or two echoes (proximity only).
        model_size: per waypoint, spheres in the sensed model.
        sensed_clearance: per waypoint, the smallest link clearance to the sensed model, m.
        jumps: every step larger than ``max_step``.
        max_step: the continuity bound, rad.
        sensed_spheres: the sensed model at the end of the run, (S, 4) rows ``(c, rho)``, m (the spheres
            the arm passed are in :attr:`passed_spheres`, not here).
        passed_spheres: the spheres the model forgot as passed during the run (its ``passed`` archive),
            (P, 4) rows ``(c, rho)``, m: with :attr:`sensed_spheres`, everything sensed along the run.
    """

    scenario_name: str
    mode: str
    s: np.ndarray
    targets: np.ndarray
    q: np.ndarray
    status: tuple[WaypointStatus, ...]
    reasons: tuple[str, ...]
    n_critical: np.ndarray
    degrees: np.ndarray
    critical_points: tuple[np.ndarray, ...]
    sensed_obstacles: tuple[tuple[int, ...], ...]
    results: tuple[IKResult, ...]
    n_saturated: np.ndarray
    n_partial: np.ndarray
    model_size: np.ndarray
    sensed_clearance: np.ndarray
    jumps: tuple[Jump, ...]
    max_step: float
    sensed_spheres: np.ndarray
    passed_spheres: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))

    @property
    def all_sensed_spheres(self) -> np.ndarray:
        """Every sphere sensed along the run, (S + P, 4) rows ``(c, rho)``, m: the final model and the passed."""
        return np.vstack([np.asarray(self.sensed_spheres, float).reshape(-1, 4),
                          np.asarray(self.passed_spheres, float).reshape(-1, 4)])

    @property
    def success(self) -> np.ndarray:
        """Waypoints reached with every known constraint held (status ``ok``)."""
        return np.array([s == WaypointStatus.OK for s in self.status])

    @property
    def frozen(self) -> np.ndarray:
        return np.array([s == WaypointStatus.FROZEN for s in self.status])

    @property
    def reason_codes(self) -> tuple[FreezeReason, ...]:
        """The kind of every waypoint's reason (:class:`FreezeReason`; ``NONE`` for an ``ok`` waypoint)."""
        return tuple(reason_code(r) for r in self.reasons)

    @property
    def completed_fraction(self) -> float:
        return float(np.mean(self.success))

    @property
    def freezes(self) -> int:
        """Number of maximal runs of frozen waypoints."""
        f = self.frozen.astype(int)
        return int(np.sum(np.diff(np.concatenate([[0], f])) == 1))

    @property
    def regions(self) -> list[reg.Region]:
        return reg.find_regions(self.s, self.n_critical)

    @property
    def transitions(self) -> list[reg.Transition]:
        return reg.transitions(self.s, self.n_critical, self.q)

    def on_off_deg(self) -> list[tuple[float, float | None]]:
        return [(np.rad2deg(a), None if b is None else np.rad2deg(b)) for a, b in reg.on_off(self.s, self.n_critical)]

    def jump_report(self) -> list[dict]:
        return [{"base_angle_deg": float(np.rad2deg(self.s[j.index])), "index": j.index,
                 "max_abs_rad": j.max_abs, "at_boundary": j.at_boundary, "reconfiguration": j.reconfiguration,
                 "swept_clearance_m": j.swept_clearance} for j in self.jumps]


class PathPlanner:
    """The sensing-only planning loop of the module docstring. It is never given the scene.

    Args:
        arm: the arm (its triplet frames are the ones the readings name).
        path: the task path.
        mode: one of :data:`MODES`.
        settings: :class:`PlannerSettings`.
        known: the known geometry.
        sensor: the sensor model (to interpret echo times).
        solvers: a :class:`SolverCache` to share between runs.
        retry_every: while frozen, the reconfiguration search is retried every this many waypoints (the
            controller: IK periods).
    """

    def __init__(self, arm: Arm, path, mode: Mode | str = DEFAULT_MODE, *, settings: PlannerSettings | None = None,
                 known: KnownGeometry | None = None, sensor: EchoSensorModel | None = None,
                 solvers: SolverCache | None = None, retry_every: int = RETRY_EVERY):
        mode = check_mode(mode)
        if int(retry_every) != retry_every or retry_every < 1:
            raise InvalidSetting(f"retry_every must be an integer >= 1, got {retry_every!r}")
        self.arm, self.path, self.mode = arm, path, mode
        self.settings = settings or PlannerSettings()
        self.known = known if known is not None else KnownGeometry()
        self.sensor = sensor or EchoSensorModel()
        self.retry_every = int(retry_every)
        self.rules = Rules(arm, self.settings, self.known, self.sensor)
        self._frozen_for = 0
        #: the budget of the last reconfiguration search (what it spent; None before the first)
        self.last_search: SearchBudget | None = None
        #: the wall-clock instant (``time.perf_counter``) the planning in progress must end by (None: no limit;
        #: :meth:`time_limit`), and where a reconfiguration search cut by it goes on (:meth:`_step_clearance`)
        self._deadline: float | None = None
        self._search_resume: tuple[bytes, int] | None = None
        self._search_at = 0
        #: the global recovery searches of the last run (waypoint, found, time, checks, planner, reason, goal)
        self.recoveries: list[dict] = []
        st = self.settings
        self.solvers = solvers if solvers is not None else SolverCache(
            arm, st.margin + st.nlp_buffer, n_slots=st.n_slots, known=self.known)

    # ------------------------------------------------------------------ a deadline
    @contextlib.contextmanager
    def time_limit(self, seconds: float | None):
        """Plan with at most ``seconds`` of wall time from now (None: no limit), as a real-time planner worker
        does with a request whose answer is due at a set time (:meth:`planner.planning.worker.Planning.plan`).

        Within it, every IK solve leaves the IPOPT fallback out (``PolynomialIK.solve(ipopt=False)``: IPOPT
        cannot be stopped, and takes 10-1400 ms where the structured solvers take about 1), and a reconfiguration
        search stops when the time is up (at most ``settings.search_seconds`` as always), freezing with
        ``search_budget``; the next search for the same target under a deadline goes on from the start it stopped
        at (a search is not cut at the same place every time), round and round. The answers that come are checked
        as without a limit: a deadline makes the planner give up sooner, never accept more. Without a limit
        (offline plans, a controller whose clock waits) the planning is as deterministic as before.
        """
        prev = self._deadline
        self._deadline = None if seconds is None else time.perf_counter() + max(0.0, float(seconds))
        try:
            yield self
        finally:
            self._deadline = prev

    def prepare(self) -> None:
        """Build now every IK solver this planner's mode may ask for (the free parabola, and the problems of the mode
        for 0 to ``settings.max_critical`` critical points), so that no planning has to: a build takes 0.1-0.4 s
        (a real-time planner worker calls this before its clock starts: a forked worker inherits them)."""
        problems = {"free": (), "paper": ("paper",), "clearance": ("clearance", "relaxed"),
                    "relaxed": ("relaxed",)}[str(self.mode)]
        self.solvers.get("free", 0)
        for k in range(self.settings.max_critical + 1):
            for problem in problems:
                self.solvers.get(problem, k)

    @property
    def _ipopt(self) -> bool:
        """May this planning call IPOPT (no deadline)?"""
        return self._deadline is None

    def _search_seconds(self) -> float | None:
        """A search's wall-time limit: ``settings.search_seconds``, and no later than the deadline."""
        limit = self.settings.search_seconds
        if self._deadline is not None:
            left = max(0.0, self._deadline - time.perf_counter())
            limit = left if limit is None else min(limit, left)
        return limit

    # ------------------------------------------------------------------ helpers
    def _chain(self, q):
        return self.arm.chain_points(q)

    def _reconfiguration(self, qa, qb, model: SensedModel, max_step: float) -> tuple[bool, float]:
        """Is the joint-space segment ``qa -> qb`` a safe segment? Checked continuously
        (:meth:`Rules.safe_motion` against :meth:`Rules.segment_need`, at :data:`SEGMENT_TOL`). And its smallest
        checked clearance (m)."""
        rules = self.rules
        sw, least = rules.safe_motion(qa, qb, model, rules.segment_need(qa, model))
        return sw.holds, least.least

    def _step_clear(self, qa, qb, model: SensedModel) -> bool:
        """Does the ordinary step ``qa -> qb`` keep, at every pose, what a safe pose keeps (less
        :data:`SEGMENT_TOL`; :meth:`Rules.safe_motion` against :meth:`Rules.step_need`)?"""
        sw, _ = self.rules.safe_motion(qa, qb, model, self.rules.step_need())
        return sw.holds

    def start(self, target) -> IKResult | None:
        """A start configuration for the tip target ``target`` (m): the free parabola bulging up, else down,
        whose pose keeps the known geometry (by ``margin`` in the clearance modes, not crossed in ``free`` and
        ``paper``); None when neither does."""
        free = self.solvers.get("free", 0)
        need = 0.0 if self.mode in ("free", "paper") else self.settings.margin
        for bulge in (1.0, -1.0):
            r = free.solve(target, (), q_init=initial_guess(self.arm, target, bulge=bulge))
            if r.success and self.rules.known_clearance(r.q) >= need:
                return r
        return None

    def _clearance_solve(self, target, crit: np.ndarray, q_prev, model: SensedModel, box,
                         starts: Sequence[np.ndarray] = ()) -> IKResult | None:
        """Clearance/relaxed IK with the sensed-sphere slots, checked against the whole model.

        Solved from ``q_prev`` and then from every configuration in ``starts`` (the continuity reference
        stays ``q_prev`` only for the first); the first answer that keeps the margin from the whole model
        and the known geometry is returned.
        """
        for r in self._clearance_candidates(target, crit, q_prev, model, box, starts):
            return r
        return None

    def _clearance_candidates(self, target, crit, q_prev, model: SensedModel, box, starts=(),
                              budget: SearchBudget | None = None, first: int = 0):
        """Every answer of the clearance/relaxed problems (from ``q_prev``, then from each of ``starts``) that
        keeps the margin from the whole sensed model and the known geometry, lazily, in that order (from the
        ``first`` of those starts on, then round to the ones before it); with a ``budget``, until it is spent
        (every solve counts; ``_search_at`` then says at which start)."""
        st, k = self.settings, len(crit)
        problems = [("clearance", k)] if (self.mode == "clearance" and k) else []
        problems.append(("relaxed", k))
        seq = (q_prev, *starts)
        first = int(first) % len(seq)
        for i in (*range(first, len(seq)), *range(first)):
            q0 = seq[i]
            self._search_at = i
            for kind, kk in problems:
                solver = self.solvers.get(kind, kk)
                spheres = model.nearest(self._chain(q_prev), self.arm.link_radius, st.n_slots)
                for _ in range(3):
                    if budget is not None and not budget.take():
                        return
                    r = solver.solve(target, crit if kind == "clearance" else (), q_init=q0, spheres=spheres,
                                     q_bounds=box, ipopt=self._ipopt)
                    if not r.success:
                        break
                    if self.rules.safe_pose(r.q, model):
                        yield r
                        break
                    spheres = model.nearest(self._chain(r.q), self.arm.link_radius, st.n_slots)

    # ------------------------------------------------------------------ run
    def run(self, sense: Callable[[np.ndarray], Sequence[TripletReading]], n_waypoints: int = 181, *,
            progress: bool | str = False) -> PlannedPath:
        """Follow the path, sensing with ``sense(q)`` at the pose the arm holds before every waypoint."""
        arm, st, mode = self.arm, self.settings, self.mode
        s, targets = self.path.samples(n_waypoints)
        az = np.unwrap(np.arctan2(targets[:, 1], targets[:, 0]))
        if mode != "free" and len(az) > 1:
            sweep = arm.reach * float(np.max(np.abs(np.diff(az))))
            if sweep > st.max_sweep:
                need = int(np.ceil(arm.reach * abs(az[-1] - az[0]) / st.max_sweep)) + 1
                raise InvalidSetting(f"{n_waypoints} waypoints move the arm up to {sweep:.3f} m between two sensing "
                                 f"steps, more than max_sweep = {st.max_sweep:.3f} m that the sensors cover: use at "
                                 f"least {need} waypoints")
        sign = 1.0 if az[-1] >= az[0] else -1.0
        max_step = float(np.min(arm.limits.velocity)) * nominal_dt(self.path, n_waypoints, st.seconds_per_degree)
        pipeline = SensingPipeline.for_arm(arm, st, self.sensor, self.known, release=RELEASE_BY_MODE.get(mode, "past"))
        model = pipeline.model
        may_create = self.rules.creator(sign)
        danger = DangerWatch(self.rules)
        self._frozen_for = 0

        rec = {k: [] for k in _RECORD}
        jumps: list[Jump] = []
        q_prev = None
        k_prev = 0
        recovering = None  # the global recovery's motion being followed (rows, goal), module docstring
        retreating = None  # a retreat being followed (the poses held before, most recent first)
        retreats = 0
        self.recoveries = []

        def sense_at(q) -> str:  # sensing on the way of a recovery's piece: the danger it finds, or ""
            seen = pipeline.sense_arm(arm, q, sense(q), approach_sign=sign, may_create=may_create)
            return danger.update(seen.observations)
        it = range(len(s))
        if progress:
            it = tqdm(it, desc=progress if isinstance(progress, str) else f"{mode}", leave=False)
        for i in it:
            target = targets[i]
            if q_prev is None:
                r0 = self.start(target)
                if r0 is None:
                    why = Reason(FreezeReason.NO_SAFE_START, "no safe start configuration")
                    self._record(rec, failure(arm, 2, IKReason.UNREACHABLE, why),
                                 np.full(arm.nq, np.nan), WaypointStatus.FAILED, why, 0, 2,
                                 np.zeros((0, 3)), (), 0, 0, len(model), np.nan)
                    continue
                q_prev = r0.q
            active: list[ActivePoint] = []
            n_sat = n_part = 0
            freeze_reason = ""
            if mode != "free":
                per = pipeline.sense_arm(arm, q_prev, sense(q_prev), approach_sign=sign, may_create=may_create)
                active = list(per.active)
                n_sat, n_part = per.n_saturated, per.n_partial
                why = danger.update(per.observations)
                freeze_reason = Reason(FreezeReason.DANGER, why) if why else ""
            k = len(active)
            crit = np.array([a.critical_world for a in active]).reshape(k, 3)
            r = None
            reconfig = None
            if retreating and (not freeze_reason or getattr(freeze_reason, "code", None) == FreezeReason.DANGER):
                # a row of a retreat: back to the pose held a waypoint earlier, whatever the danger says here
                q_prev, retreating = self._retreat_row(rec, jumps, q_prev, retreating, k, crit, active, n_sat,
                                                       n_part, model, max_step, sense_at, danger)
                k_prev = k
                continue
            retreating = None
            if recovering and not freeze_reason:
                if i < recovering["goal"]:  # a row of the motion: go there, sensing on the way
                    q_prev, recovering = self._follow(rec, jumps, q_prev, recovering, i, k, crit, active, n_sat,
                                                      n_part, model, max_step, sense_at)
                    k_prev = k
                    continue
                r, reconfig, freeze_reason = self._recovery_goal(recovering, q_prev, model, sense_at)
                recovering = None
            elif recovering:
                recovering = None  # danger on the way: the recovery stops here, the arm holds
            if r is None and not freeze_reason:
                r, reconfig, freeze_reason = self.solve_waypoint(target, crit, q_prev, k_prev, model, max_step)
            if freeze_reason and self._may_retreat(freeze_reason, retreats):
                back = self._retreat_rows(rec["q"], q_prev)
                if back:  # its first row at this waypoint
                    retreats += 1
                    retreating = {"rows": back, "message": Reason(
                        FreezeReason.RECOVERING, f"retreating from a saturated surface ({freeze_reason}): back "
                        f"along the last {len(back)} poses held")}
                    q_prev, retreating = self._retreat_row(rec, jumps, q_prev, retreating, k, crit, active, n_sat,
                                                           n_part, model, max_step, sense_at, danger)
                    k_prev = k
                    continue
            if freeze_reason and self._may_recover(freeze_reason):
                found, why = self._recover(i, targets, crit, q_prev, model)
                if found is not None:  # its first row at this waypoint
                    q_prev, recovering = self._follow(rec, jumps, q_prev, found, i, k, crit, active, n_sat, n_part,
                                                      model, max_step, sense_at)
                    k_prev = k
                    continue
                freeze_reason = Reason(FreezeReason.NO_RECOVERY, f"{freeze_reason}; {why}")
            if freeze_reason:
                res = r if r is not None else failure(arm, 2 + k, IKReason.FROZEN, freeze_reason)
                self._record(rec, res, q_prev.copy(), WaypointStatus.FROZEN, freeze_reason, k, res.degree, crit,
                             tuple(a.obstacle for a in active), n_sat, n_part, len(model),
                             model.clearance(self._chain(q_prev), arm.link_radius))
                k_prev = k
                continue
            if reconfig is not None and np.isfinite(reconfig) and mode != "free":
                # a reconfiguration is followed as the arm would: sensing wherever the links have travelled
                # max_sweep, the rest of the motion checked against the model as sensed so far (_advance); a
                # recovery's goal (NaN) was followed so already
                q_at, stopped = self._advance(q_prev, r.q, model, self.rules.segment_need(q_prev, model), sense_at)
                if stopped:
                    why = Reason(FreezeReason.NO_CLEAR_RECONFIGURATION, f"the reconfiguration stopped short: {stopped}")
                    step = float(np.max(np.abs(q_at - q_prev)))
                    if step > max_step * (1 + 1e-6) + 1e-9:
                        jumps.append(Jump(len(rec["q"]), step, False, True, np.nan))
                    res = failure(arm, 2 + k, IKReason.FROZEN, why)
                    self._record(rec, res, q_at.copy(), WaypointStatus.FROZEN, why, k, res.degree, crit,
                                 tuple(a.obstacle for a in active), n_sat, n_part, len(model),
                                 model.clearance(self._chain(q_at), arm.link_radius))
                    q_prev, k_prev = q_at, k
                    self._frozen_for += 1
                    continue
            step = float(np.max(np.abs(r.q - q_prev)))
            if step > max_step * (1 + 1e-6) + 1e-9:
                jumps.append(Jump(len(rec["q"]), step, k != k_prev, reconfig is not None,
                                  np.nan if reconfig is None else reconfig))
            self._record(rec, r, r.q.copy(), WaypointStatus.OK, "", k, r.degree, crit, tuple(a.obstacle for a in active),
                         n_sat, n_part, len(model), model.clearance(self._chain(r.q), arm.link_radius))
            q_prev = r.q
            k_prev = k
        spheres = np.column_stack([model.centres, model.radii]) if len(model) else np.zeros((0, 4))
        return PlannedPath(
            scenario_name="", mode=mode, s=s, targets=targets, q=np.array(rec["q"]), status=tuple(rec["status"]),
            reasons=tuple(rec["reason"]), n_critical=np.array(rec["k"]), degrees=np.array(rec["deg"]),
            critical_points=tuple(rec["cps"]), sensed_obstacles=tuple(rec["own"]), results=tuple(rec["results"]),
            n_saturated=np.array(rec["sat"]), n_partial=np.array(rec["part"]), model_size=np.array(rec["msize"]),
            sensed_clearance=np.array(rec["sclear"], dtype=float), jumps=tuple(jumps), max_step=max_step,
            sensed_spheres=spheres, passed_spheres=np.asarray(model.passed, dtype=float).reshape(-1, 4).copy())

    def solve_waypoint(self, target, crit: np.ndarray, q_prev: np.ndarray, k_prev: int, model: SensedModel,
                       max_step: float) -> tuple[IKResult | None, float | None, str]:
        """The IK of one waypoint (module docstring, steps 4-5) from the held configuration ``q_prev``.

        Args:
            target: the tip target, m.
            crit: (k, 3) critical points in use, m.
            q_prev: the configuration the arm holds (the continuity reference), rad.
            k_prev: critical points used at the previous waypoint.
            model: the sensed model.
            max_step: the continuity bound, rad.

        Returns:
            ``(result, swept clearance of a reconfiguration or None, freeze reason or "")``; a freeze reason
            is a :class:`Reason` (its ``code`` a :class:`FreezeReason`).
        """
        arm, mode = self.arm, self.mode
        k = len(crit)
        freeze_reason = ""
        if mode in ("clearance", "relaxed"):
            return self._step_clearance(target, crit, q_prev, k, k_prev, model, max_step)
        solver = self.solvers.get(mode, k)
        r = solver.solve(target, crit if mode == "paper" else (), q_init=q_prev, ipopt=self._ipopt)
        if not r.success and mode == "paper":
            r2 = solver.solve(target, crit, q_init=initial_guess(arm, target, bulge=-1.0), ipopt=self._ipopt)
            r = r2 if r2.success else r
        if k == 0 and k_prev > 0:
            # leaving an obstacle region: back to the nominal branch (R3 mirrors R1, paper Fig. 6)
            rn = solver.solve(target, (), q_init=initial_guess(arm, target), ipopt=self._ipopt)
            r = rn if rn.success else r
        if not r.success:
            freeze_reason = Reason(FreezeReason.IK_FAILED, f"IK failed: {r.message}")
        elif mode == "paper" and not self.rules.known_clearance(r.q) >= 0.0:
            freeze_reason = Reason(FreezeReason.CROSSES_KNOWN_GEOMETRY,
                                   "the paper curve crosses the known geometry (floor or base)")
        return r, None, freeze_reason

    def _step_clearance(self, target, crit, q_prev, k, k_prev, model, max_step):
        """One clearance/relaxed waypoint: ``(result, reconfiguration swept clearance or None, freeze reason)``."""
        arm, st = self.arm, self.settings
        box = (q_prev - max_step, q_prev + max_step)
        if k == 0:
            # free of critical points: the paper's parabola while it keeps the margin
            free = self.solvers.get("free", 0)
            cands = [q_prev]
            if k_prev > 0:
                cands.insert(0, initial_guess(arm, target))  # leaving a region: try the nominal branch first
            for q0 in cands:
                r = free.solve(target, (), q_init=q0, ipopt=self._ipopt)
                if r.success and self.rules.safe_pose(r.q, model):
                    if np.max(np.abs(r.q - q_prev)) <= max_step and self._step_clear(q_prev, r.q, model):
                        self._frozen_for = 0
                        return r, None, ""
                    clear, sw = self._reconfiguration(q_prev, r.q, model, max_step)
                    if clear:
                        self._frozen_for = 0
                        return r, sw, ""
        # while frozen, the search is retried every retry_every waypoints only (a failing search is the
        # expensive part of a step; in between the arm holds)
        if self._frozen_for and self._frozen_for % self.retry_every:
            self._frozen_for += 1
            return None, None, Reason(FreezeReason.WAITING_TO_RETRY, "frozen: waiting to retry the IK")
        r = self._clearance_solve(target, crit, q_prev, model, box)
        step_refused = r is not None and not self._step_clear(q_prev, r.q, model)
        if r is not None and not step_refused:
            self._frozen_for = 0
            return r, None, ""
        # no configuration within the trust region: a reconfiguration, if its motion is safe
        self._frozen_for += 1
        # the safe answers from each start in turn: the first whose joint-space segment is clear
        found, best_sw = 0, -math.inf
        budget = SearchBudget(st.search_solves, self._search_seconds())
        self.last_search = budget
        # under a deadline, a search cut short before goes on where it stopped (time_limit)
        key = np.asarray(target, float).tobytes()
        resume, self._search_resume = self._search_resume, None
        first = resume[1] if (self._deadline is not None and resume is not None and resume[0] == key) else 0
        for r in self._clearance_candidates(target, crit, q_prev, model, None,
                                            starts=reconfiguration_starts(arm, target), budget=budget, first=first):
            found += 1
            clear, sw = self._reconfiguration(q_prev, r.q, model, max_step)
            if clear:
                self._frozen_for = 0
                return r, sw, ""
            best_sw = max(best_sw, sw)
        if budget.exhausted:
            if self._deadline is not None:
                self._search_resume = (key, self._search_at)
            return None, None, Reason(FreezeReason.SEARCH_BUDGET,
                                      f"the reconfiguration search ran out of its budget ({budget}) with "
                                      f"{found} safe answer(s), none clear")
        if step_refused and not found:
            return None, None, Reason(FreezeReason.STEP_NOT_CLEAR,
                                      "the step to the safe IK answer comes closer than the margin between the "
                                      "waypoints, and no reconfiguration was found")
        if not found:
            return None, None, Reason(FreezeReason.NO_SAFE_IK,
                                      "no IK keeps the margin from the sensed model and the known geometry")
        return None, None, Reason(FreezeReason.NO_CLEAR_RECONFIGURATION,
                                  f"no reconfiguration of the {found} found is clear (best {best_sw:.3f} m)")

    # ------------------------------------------------------------------ the global recovery
    def _may_recover(self, reason) -> bool:
        """Is the global recovery on, in a clearance mode, for a freeze of the method's own search?"""
        code = getattr(reason, "code", None)
        return (self.settings.recovery_seconds is not None and self.mode in ("clearance", "relaxed")
                and code in RECOVERABLE)

    def _may_retreat(self, reason, retreats: int) -> bool:
        """Retreat from a danger (the global recovery on, a clearance mode, a saturated triplet nearer than
        ``danger_distance``), at most :data:`MAX_RETREATS` times a run."""
        return (self.settings.recovery_seconds is not None and self.mode in ("clearance", "relaxed")
                and getattr(reason, "code", None) == FreezeReason.DANGER and retreats < MAX_RETREATS)

    def _retreat_row(self, rec, jumps, q_prev, retreating, k, crit, active, n_sat, n_part, model, max_step, sense_at,
                     danger: DangerWatch):
        """Waypoint's row of a retreat: back to its next pose (:meth:`_advance`, sensing on the way without stopping
        for the danger it retreats from), the row recorded; returns the pose reached and the retreat still followed
        (None once it ended or stopped short: then the danger is re-read where it ended)."""
        q_row, stopped = self._advance(q_prev, retreating["rows"].pop(0), model, self.rules.segment_need(q_prev, model),
                                       lambda q: sense_at(q) and "")
        self._record_recovery_row(rec, jumps, q_prev, q_row, retreating, k, crit, active, n_sat, n_part, model,
                                  max_step, stopped)
        if stopped or not retreating["rows"]:
            danger.reset()
            return q_row, None
        return q_row, retreating

    @staticmethod
    def _retreat_rows(held: Sequence[np.ndarray], q_now: np.ndarray) -> list[np.ndarray]:
        """The poses to retreat through: the last :data:`RETREAT_ROWS` distinct poses held before ``q_now``
        (rad), most recent first (the arm was at each of them, one waypoint apart, and the scene of an offline
        plan stands still)."""
        out, last = [], np.asarray(q_now, float)
        for q in reversed(held):
            q = np.asarray(q, float)
            if not np.all(np.isfinite(q)) or np.max(np.abs(q - last)) < 1e-9:
                continue
            out.append(q.copy())
            last = q
            if len(out) == RETREAT_ROWS:
                break
        return out

    def _recover(self, i, targets, crit, q_prev, model: SensedModel):
        """Search a joint-space motion (:func:`planner.planning.recovery.search_motion`) from the held ``q_prev``
        to a safe configuration of the family at a waypoint ahead (:data:`RECOVERY_AHEAD`; the nearest first, in
        stages of :data:`RECOVERY_SHARES` of the time), on the sensed model and the known geometry, keeping
        ``transit_margin``: ``(motion or None, why not)``. The motion's rows, one
        per waypoint up to the goal's, are pieces of its edges (:func:`planner.planning.recovery.resample`)."""
        st, rules, arm = self.settings, self.rules, self.arm
        goals, owners, results = [], [], []
        for m in RECOVERY_AHEAD:
            g = i + m
            if g >= len(targets):
                break
            budget = SearchBudget(RECOVERY_GOAL_SOLVES)
            for r in self._clearance_candidates(targets[g], crit, q_prev, model, None,
                                                starts=reconfiguration_starts(arm, targets[g]), budget=budget):
                goals.append(r.q)
                owners.append(g)
                results.append(r)
        if not goals:
            return None, "no safe configuration of the family at the waypoints ahead to recover to"
        need = PoseClearance(st.transit_margin, st.transit_margin)
        lo, hi = np.asarray(arm.limits.lower, float), np.asarray(arm.limits.upper, float)
        # the nearest goals first: a search per stage of RECOVERY_AHEAD, its share of the time (a stage that adds
        # no goal hands its share on), so that a motion leaves the path for as few waypoints as it can
        found, share, tried = None, 0.0, 0
        for m, part in zip(RECOVERY_AHEAD, RECOVERY_SHARES):
            share += part
            sel = [j for j, g in enumerate(owners) if g - i <= m]
            if len(sel) == tried:
                continue
            tried = len(sel)
            found = search_motion(rules.excess(model, need), rules.levers, lo, hi, q_prev, [goals[j] for j in sel],
                                  resolution=SEGMENT_TOL, time_limit=share * st.recovery_seconds,
                                  planner=st.recovery_planner)
            share = 0.0
            self.recoveries.append({"waypoint": i, "ahead": m, "found": found.found, "time_s": found.time_s,
                                    "checks": found.checks, "planner": found.planner, "reason": found.reason})
            if found.found:
                found = dataclasses.replace(found, goal=sel[found.goal])
                edges = len(found.path) - 1
                if owners[found.goal] - i + 1 >= edges:
                    break
                # more edges than waypoints to its goal: the next stage, with goals farther ahead
                found = dataclasses.replace(found, found=False, reason=f"a motion of {edges} edges does not fit the "
                                            f"{owners[found.goal] - i + 1} waypoints to its goal")
                self.recoveries[-1].update(found=False, reason=found.reason)
        if not found.found:
            spent = sum(r["time_s"] for r in self.recoveries if r["waypoint"] == i)
            return None, f"global recovery: {found.reason} (searches of {spent:.2f} s in all)"
        g = owners[found.goal]
        edges = len(found.path) - 1
        # the rows split the motion by the links' travel; between two rows the arm senses every max_sweep (_advance)
        rows = resample(found.path, g - i + 1, self._links_travel)
        self.recoveries[-1].update(goal=g, edges=edges)
        return {"first": i, "goal": g, "rows": rows, "path": found.path, "result": results[found.goal], "need": need,
                "message": Reason(FreezeReason.RECOVERING, f"recovering: a joint-space motion to waypoint {g} "
                                  f"({found.planner}, {found.time_s:.2f} s, {edges} edges)")}, ""

    def _links_travel(self, qa, qb, samples: int = TRAVEL_SAMPLES) -> float:
        """How far (m) the fastest chain point travels along the straight joint motion ``qa -> qb``: the length of
        its path through ``samples`` evenly spaced poses (the sensing step's measure, :data:`max_sweep`)."""
        f = np.linspace(0.0, 1.0, samples)[:, None]
        P = np.array([self._chain(q) for q in (1 - f) * qa + f * qb])  # (S, N+1, 3)
        return float(np.max(np.sum(np.linalg.norm(np.diff(P, axis=0), axis=2), axis=0)))

    def _advance(self, q_from, q_to, model: SensedModel, need: PoseClearance, sense_at) -> tuple[np.ndarray, str]:
        """Follow one piece ``q_from -> q_to`` of a recovery as the arm would: sensing at poses along it no
        farther apart than the links may travel between two sensing steps (``max_sweep``,
        :meth:`_links_travel`), and checking, from each, the rest of the piece against the model as sensed so
        far (:meth:`Rules.safe_motion`). Returns the pose reached and, when it stopped short, why."""
        n = max(1, int(np.ceil(self._links_travel(q_from, q_to) / self.settings.max_sweep - 1e-9)))
        q = q_from
        for j in range(1, n + 1):
            sw, least = self.rules.safe_motion(q, q_to, model, need)
            if not sw.holds:
                return q, (f"the recovery's motion is no longer clear of what was sensed on the way "
                           f"({least.least:.3f} m): the arm holds")
            q = q_from + (j / n) * (q_to - q_from)
            if j < n:
                why = sense_at(q)
                if why:
                    return q, why
        return q_to, ""

    def _follow(self, rec, jumps, q_prev, recovering, i, k, crit, active, n_sat, n_part, model, max_step, sense_at):
        """Waypoint ``i``'s row of a recovery: follow its piece (:meth:`_advance`), record the row; returns the pose
        reached and the recovery still followed (None once it stopped short)."""
        q_row, stopped = self._advance(q_prev, recovering["rows"][i - recovering["first"]], model, recovering["need"],
                                       sense_at)
        self._record_recovery_row(rec, jumps, q_prev, q_row, recovering, k, crit, active, n_sat, n_part, model,
                                  max_step, stopped)
        return q_row, (None if stopped else recovering)

    def _recovery_goal(self, recovering, q_prev, model: SensedModel, sense_at):
        """The goal waypoint of a recovery: its last piece followed (:meth:`_advance`), then the goal's IK
        result if it still keeps the margin, or a freeze."""
        q, stopped = self._advance(q_prev, recovering["result"].q, model, recovering["need"], sense_at)
        if stopped:
            return None, None, Reason(FreezeReason.NO_CLEAR_RECONFIGURATION, stopped)
        r = recovering["result"]
        if not self.rules.safe_pose(r.q, model):
            return None, None, Reason(FreezeReason.NO_SAFE_IK,
                                      "the recovery's goal no longer keeps the margin from what was sensed since")
        self._frozen_for = 0
        return r, np.nan, ""

    def _record_recovery_row(self, rec, jumps, q_prev, q_row, recovering, k, crit, active, n_sat, n_part, model,
                             max_step, stopped: str = ""):
        """Record one row of a recovery (status ``recovering``, the pose the arm reached on it; ``stopped``: why it
        stopped short there, the recovery given up): its step is a reconfiguration when larger than ``max_step``."""
        arm = self.arm
        step = float(np.max(np.abs(q_row - q_prev)))
        if step > max_step * (1 + 1e-6) + 1e-9:
            jumps.append(Jump(len(rec["q"]), step, False, True, np.nan))
        message = (Reason(FreezeReason.RECOVERING, f"{recovering['message']}; stopped: {stopped}") if stopped
                   else recovering["message"])
        res = failure(arm, 2 + k, IKReason.FROZEN, message)
        self._record(rec, res, q_row.copy(), WaypointStatus.RECOVERING, message, k, res.degree, crit,
                     tuple(a.obstacle for a in active), n_sat, n_part, len(model),
                     model.clearance(self._chain(q_row), arm.link_radius))

    @staticmethod
    def _record(rec, *values):
        """Append one waypoint's values to the record, in the order of :data:`_RECORD`."""
        for key, v in zip(_RECORD, values, strict=True):
            rec[key].append(v)


class SearchBudget:
    """What one search may spend: at most ``solves`` IK solves and (when not None) ``seconds`` of wall time
    from its creation. :meth:`take` asks for one more solve; ``exhausted`` says whether it was refused."""

    def __init__(self, solves: int, seconds: float | None = None):
        self.solves, self.seconds = int(solves), seconds
        self.used = 0
        self.exhausted = False
        self._t0 = time.perf_counter()

    @property
    def elapsed_s(self) -> float:
        return time.perf_counter() - self._t0

    def take(self) -> bool:
        """One more solve, if the budget has it (else it is ``exhausted`` from now on)."""
        if self.used >= self.solves or (self.seconds is not None and self.elapsed_s >= self.seconds):
            self.exhausted = True
            return False
        self.used += 1
        return True

    def __str__(self) -> str:
        limit = f"{self.solves} solves" + ("" if self.seconds is None else f", {self.seconds:g} s")
        return f"{self.used} solves in {self.elapsed_s:.3f} s of {limit}"


def reconfiguration_starts(arm: Arm, target: np.ndarray) -> list[np.ndarray]:
    """Cold starts for a reconfiguration: the arcs bulging up and down, and S-shapes rising near the base
    and falling towards the target (elevation ``phi(s) = phi_t + A cos(pi s)`` along the arc length ``s``
    in [0, 1], amplitudes ``A`` = 0.6 and 1.0 rad), clipped to the joint limits."""
    out = [initial_guess(arm, target, 1.0), initial_guess(arm, target, -1.0)]
    q0 = float(np.arctan2(target[1], target[0]))
    rho = float(np.hypot(target[0], target[1]))
    phi_t = float(np.arctan2(target[2] - arm.shoulder_height, rho))
    L = np.asarray(arm.link_lengths)
    mid = (np.cumsum(L) - 0.5 * L) / L.sum()
    for A in (0.6, 1.0):
        phis = phi_t + A * np.cos(np.pi * mid)
        q = np.zeros(arm.nq)
        q[0] = q0
        q[1:] = -np.diff(np.concatenate([[0.0], phis]))
        out.append(np.clip(q, arm.limits.lower, arm.limits.upper))
    return out
