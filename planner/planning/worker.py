"""The controller's planning half: what the fast loop asks for, what it gets back, and the object that answers.

The fast loop (:class:`planner.planning.controller.Controller`) never plans. Every ``ik_period`` it sends a
:class:`PlanRequest` (plain data: arrays, floats, a snapshot of the sensed model) and goes on following the
trajectory it has; :class:`Planning` answers it with a :class:`PlanAnswer`, in the same thread when the clock
stands still, or in a worker (:mod:`planner.planning.executors`) while the fast loop keeps its period.

A request is planned from the state the followed trajectory will have at its due time ``t_due`` (s): the
answer's trajectory starts there, from that state, so the fast loop can splice it in at ``t_due`` without a
jump. What :class:`Planning` does for a request (the controller's step 2-4 of its module docstring):

* ``replan``: the IK at the path target ``p(s)`` (the first target: a safe start configuration;
  :meth:`planner.planning.path_planner.PathPlanner.solve_waypoint` otherwise, with its IPOPT fallback and its
  reconfiguration search), then the Ruckig trajectory to it from the request's state with the feed-forward
  velocity ``(q_new - q_goal_prev) / ik_period`` (within 90 % of the limit; zero after a large step, while
  frozen or at the end), re-planned with scaled velocity limits while a chain point would be faster than
  ``max_point_speed`` or would approach a sensed sphere faster than the speed and separation bound allows
  (:meth:`Planning.point_limited`, :attr:`planner.planning.settings.ControlSettings.separation_reaction`;
  no trajectory keeps it: the motion is not clear), then the safe-segment check over the horizon
  ``max(2 ik_period, duration)`` (the duration counts after a large step, while frozen and for the first
  target). No safe target, or the motion to it not clear, and something within the margin: an evasion instead
  (below). Otherwise a hazard.
* ``evade``: a step up the binding clearance (its gradient, or the step that raises every nearly binding
  link-sphere clearance at once: :meth:`Planning.evade`), checked the same way.
* the global recovery (``PlannerSettings.recovery_seconds``): held at rest and stuck (no safe IK target, or the
  motion to it not clear, and nothing to evade), the offline planner's search
  (:meth:`planner.planning.path_planner.PathPlanner._recover`) to a configuration of the family up to 24 IK
  periods of path ahead; its moves come back one answer at a time (rest to rest to each vertex, the path held,
  each checked), the last with ``resume_s``: the path goes on from the goal's path parameter.

An answer carries what the fast loop needs to rebuild the very same trajectory with one Ruckig ``calculate``
(the goal, its feed-forward velocity and the velocity scale the point-speed search settled on), never a Ruckig
object, so it crosses a process boundary as plain data.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import ruckig

from planner.core.packing import pack, unpack
from planner.planning.ascent import ascent_directions, max_min_step
from planner.planning.path_planner import RECOVERY_AHEAD, PathPlanner
from planner.planning.rules import PoseClearance, segment_samples
from planner.planning.settings import ControlLimits, ControlSettings, Mode
from planner.planning.status import ControlStatus, FreezeReason, Reason
from planner.sensing.model import SensedModel
from robots.arm import Arm

#: the statuses in which the arm holds (brakes or stands)
HOLDING = (ControlStatus.FREEZING, ControlStatus.FROZEN)
#: the statuses in which the arm follows the path
FOLLOWING = (ControlStatus.MOVING, ControlStatus.AVOIDING)

#: kinds of request
REPLAN, EVADE = "replan", "evade"
#: a recovery's vertex is reached within this (rad, every joint) at rest (below this joint speed, rad/s)
ARRIVED, REST_SPEED = 1e-3, 1e-3
#: the smallest velocity scale the speed and separation bound plans with (:meth:`Planning.point_limited`)
MIN_SCALE = 0.02
#: the most samples a trajectory's point speed is measured at (every 20 ms; evenly, farther apart, past 1.26 s:
#: a long trajectory is a slow one, and its samples' cost is the planner's every IK period)
SPEED_SAMPLES = 64
#: after a recovery search that found nothing, the next waits at least this long (s of controller time)
RECOVERY_RETRY_S = 1.0


@dataclass(frozen=True)
class PlanRequest:
    """What the fast loop asks the planner (plain data: it crosses a process boundary).

    Attributes:
        id: the request's number (increasing).
        kind: :data:`REPLAN` or :data:`EVADE`.
        t_request: the controller time of the request, s; t_due: when the answer's trajectory starts, s.
        q, dq, ddq: the followed trajectory's state at ``t_due`` (rad, rad/s, rad/s^2).
        version: the followed trajectory's version the state was taken from (an answer for an older version is
            stale).
        s: the path parameter, rad; at_end: the path's end reached.
        status: the controller's status at the request.
        goal: the previous IK target (rad; None before the first).
        k_prev: critical points the previous IK target used.
        critical: the critical points in use, (k, 3), m.
        model: the sensed model (a snapshot at ``t_due`` when the request goes to a worker; None: no triplets).
        budget_s: the wall time the planning may take, s (None: no limit, a request the fast loop waits for):
            :meth:`Planning.plan` plans under :meth:`planner.planning.path_planner.PathPlanner.time_limit` of
            it, so that the answer comes before it is due.
    """

    id: int
    kind: str
    t_request: float
    t_due: float
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    version: int
    s: float
    at_end: bool
    status: ControlStatus
    goal: np.ndarray | None
    k_prev: int
    critical: np.ndarray
    model: SensedModel | None
    budget_s: float | None = None

    def __reduce__(self):
        """Pickled with its arrays in one byte string (:func:`planner.core.packing.pack`; the model packs its
        own): a request crosses to a process worker every IK period."""
        shapes, data = pack(self.q, self.dq, self.ddq, self.goal, self.critical)
        return _request_from_wire, (self.id, self.kind, self.t_request, self.t_due, self.version, self.s,
                                    self.at_end, str(self.status), self.k_prev, self.model, shapes, data,
                                    self.budget_s)


@dataclass(frozen=True)
class PlanAnswer:
    """The planner's answer to one :class:`PlanRequest`.

    Attributes:
        id, version, t_due: the request's.
        hazard: why there is no safe trajectory ("" when there is one).
        goal: the Ruckig target, rad; v_goal: its velocity, rad/s (already within ``0.9 scale`` of the limits);
        scale: the velocity limits' scale of the trajectory (0 < scale <= 1).
        horizon: the time from ``t_due`` over which the trajectory was checked, s.
        evasion: the trajectory is an evasive move (the path holds), not a move to a path target.
        reason: the evasion's reason ("" otherwise).
        status: the status a path target sets while following (moving or avoiding; None for an evasion).
        k: critical points the new target used.
        planner_s: wall time the planning took, s.
        skipped: the worker dropped the request for a newer one, unplanned.
        resume_s: the path parameter the arm resumes the path at once the trajectory is adopted (rad; None: the
            path parameter stays): the last move of a global recovery, to a configuration of the family there.
    """

    id: int
    version: int
    t_due: float
    hazard: str = ""
    goal: np.ndarray | None = None
    v_goal: np.ndarray | None = None
    scale: float = 1.0
    horizon: float = 0.0
    evasion: bool = False
    reason: str = ""
    status: ControlStatus | None = None
    k: int = 0
    planner_s: float = 0.0
    skipped: bool = False
    resume_s: float | None = None

    @property
    def has_trajectory(self) -> bool:
        return self.goal is not None and not self.hazard and not self.skipped

    def __reduce__(self):
        """Pickled with its arrays in one byte string (:func:`planner.core.packing.pack`)."""
        shapes, data = pack(self.goal, self.v_goal)
        return _answer_from_wire, (self.id, self.version, self.t_due, self.hazard, self.scale, self.horizon,
                                   self.evasion, self.reason, None if self.status is None else str(self.status),
                                   self.k, self.planner_s, self.skipped, self.resume_s, shapes, data)


def _request_from_wire(id, kind, t_request, t_due, version, s, at_end, status, k_prev, model, shapes,
                       data, budget_s) -> PlanRequest:
    """The request of :meth:`PlanRequest.__reduce__`."""
    q, dq, ddq, goal, critical = unpack(shapes, data)
    return PlanRequest(id, kind, t_request, t_due, q, dq, ddq, version, s, at_end, ControlStatus(status), goal,
                       k_prev, critical, model, budget_s)


def _answer_from_wire(id, version, t_due, hazard, scale, horizon, evasion, reason, status, k, planner_s, skipped,
                      resume_s, shapes, data) -> PlanAnswer:
    """The answer of :meth:`PlanAnswer.__reduce__`."""
    goal, v_goal = unpack(shapes, data)
    return PlanAnswer(id, version, t_due, hazard, goal, v_goal, scale, horizon, evasion, reason,
                      None if status is None else ControlStatus(status), k, planner_s, skipped, resume_s)


def snapshot(model: SensedModel | None, t: float) -> SensedModel | None:
    """:meth:`SensedModel.snapshot` of ``model`` at ``t`` (s), None without a model: what a request carries (the
    fast loop goes on updating its own)."""
    return None if model is None else model.snapshot(t)


@dataclass
class _State:
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray


def ruckig_to(otg: ruckig.Ruckig, inp: ruckig.InputParameter, st, goal: np.ndarray, v_goal: np.ndarray,
              scale: float, vmax: np.ndarray) -> ruckig.Trajectory | None:
    """One Ruckig ``calculate`` from the state ``st`` (``q, dq, ddq``) to ``goal`` (rad) arriving at ``v_goal``
    (rad/s, clipped to ``0.9 scale vmax``) under the velocity limits ``scale vmax`` (rad/s) and the input's
    acceleration and jerk limits; None when Ruckig finds no trajectory. Deterministic: the fast loop rebuilds
    the planner's trajectory with it. The input's velocity limits are restored to ``vmax`` afterwards."""
    inp.control_interface = ruckig.ControlInterface.Position
    inp.current_position, inp.current_velocity, inp.current_acceleration = st.q.tolist(), st.dq.tolist(), \
        st.ddq.tolist()
    inp.target_position = goal.tolist()
    inp.target_acceleration = [0.0] * len(goal)
    inp.max_velocity = (vmax * scale).tolist()
    inp.target_velocity = np.clip(v_goal, -0.9 * vmax * scale, 0.9 * vmax * scale).tolist()
    cand = ruckig.Trajectory(len(goal))
    try:
        res = otg.calculate(inp, cand)
    except (RuntimeError, ruckig.RuckigError):
        res = None
    inp.max_velocity = vmax.tolist()
    return cand if res in (ruckig.Result.Working, ruckig.Result.Finished) else None


def brake(otg: ruckig.Ruckig, inp: ruckig.InputParameter, st) -> ruckig.Trajectory:
    """The Ruckig stop from ``st``: velocity interface to zero velocity and acceleration within the limits."""
    inp.control_interface = ruckig.ControlInterface.Velocity
    inp.current_position, inp.current_velocity, inp.current_acceleration = st.q.tolist(), st.dq.tolist(), \
        st.ddq.tolist()
    inp.target_velocity = [0.0] * len(st.q)
    inp.target_acceleration = [0.0] * len(st.q)
    traj = ruckig.Trajectory(len(st.q))
    otg.calculate(inp, traj)
    inp.control_interface = ruckig.ControlInterface.Position
    return traj


def new_ruckig(limits: ControlLimits) -> tuple[ruckig.Ruckig, ruckig.InputParameter]:
    """A Ruckig instance (offline ``calculate``) and its input with ``limits``."""
    n = len(limits.velocity)
    otg, inp = ruckig.Ruckig(n), ruckig.InputParameter(n)
    inp.max_velocity = limits.velocity.tolist()
    inp.max_acceleration = limits.acceleration.tolist()
    inp.max_jerk = limits.jerk.tolist()
    return otg, inp


class Planning:
    """Answers :class:`PlanRequest` s (module docstring). It owns the :class:`PathPlanner` (and so its solvers and
    its own state, e.g. how long it has been frozen): one planning object per controller, used by one thread
    at a time.

    Args:
        planner: the path planner; limits: the Ruckig limits; control: the controller's settings;
        rate_sign: +1 when the base angle increases along the path.
    """

    def __init__(self, planner: PathPlanner, limits: ControlLimits, control: ControlSettings):
        self.planner, self.limits, self.control = planner, limits, control
        self.arm: Arm = planner.arm
        self.path, self.mode, self.settings = planner.path, planner.mode, planner.settings
        self.rules = planner.rules
        self.max_step = float(np.min(limits.velocity)) * control.ik_period
        #: how much of a trajectory the separation bound measures, s: until the answer to a request sent one IK
        #: period later is due (it replaces this one), and the brake from there (the fast loop brakes when that
        #: answer is overdue)
        self.separation_window = 2 * control.ik_period + limits.stopping(limits.velocity)[0]
        self.separation_failed = False
        self._otg, self._inp = new_ruckig(limits)
        self._empty = SensedModel(planner.sensor)
        span = float(self.path.stop) - float(self.path.start)
        rate = (control.path_rate if control.path_rate is not None
                else math.radians(1.0) / self.settings.seconds_per_degree)
        #: the path parameter of one IK period at the nominal rate (the offline planner's waypoint spacing), rad
        self.path_step = (1.0 if span >= 0 else -1.0) * rate * control.ik_period
        #: the global recovery being followed (None: none): its remaining vertices, the path parameter of its goal
        self.recovery: dict | None = None
        self._recovery_failed_t = -math.inf  # the request time of the last recovery search that found nothing, s

    # ------------------------------------------------------------------ trajectories
    def point_limited(self, st, goal: np.ndarray, v_goal: np.ndarray,
                      model: SensedModel | None = None) -> tuple[ruckig.Trajectory | None, float]:
        """Ruckig from ``st`` to ``goal`` (rad) arriving at ``v_goal`` (rad/s), every chain point kept below
        ``max_point_speed`` (m/s) and, given the sensed ``model``, its approach to every sensed sphere below the
        speed and separation bound (:meth:`approach_ratio`): planned under the joint limits, then, while a
        sampled chain point is faster, re-planned with the velocity limits scaled down (at most four times).
        Under ``max_point_speed`` alone the scale stays at or above the current speed (Ruckig starts from it);
        under the separation bound it may go below it (to :data:`MIN_SCALE`), and the approach is measured from
        when the arm can have slowed down (the braking time from its current joint speed). Returns the
        trajectory (None: none found, or, with ``model``, none that keeps the separation bound) and its velocity
        scale."""
        vmax = self.limits.velocity
        floor = float(np.max(np.abs(st.dq) / vmax))
        sep = model is not None and len(model) > 0 and self.control.separation_reaction is not None
        slowed = self.limits.stopping(st.dq)[0] if sep else 0.0
        scale, traj, used, ratio = 1.0, None, 1.0, 0.0
        for _ in range(5):
            cand = ruckig_to(self._otg, self._inp, st, goal, v_goal, scale, vmax)
            if cand is None:
                break
            traj, used = cand, scale
            fastest, ratio = self._speeds(cand, model if sep else None, slowed)
            over = max(fastest / self.control.max_point_speed, ratio)
            low = floor if ratio <= 1.0 else MIN_SCALE
            if over <= 1.02 or scale <= low + 1e-9:
                break
            scale = max(low, scale * 0.95 / over)
        #: the last :meth:`point_limited` found a trajectory, but none that keeps the separation bound
        self.separation_failed = bool(sep and traj is not None and ratio > 1.02)
        if self.separation_failed:
            return None, used
        return traj, used

    def approach_ratio(self, pts: np.ndarray, dt: float, model: SensedModel, joint_speed: float) -> float:
        """Speed and separation (:attr:`ControlSettings.separation_reaction`) over chain points sampled ``dt`` s
        apart, ``pts`` (S, M, 3), m: the largest ``a / v(c)`` over the samples, the chain points and the link
        midpoints, and the sensed spheres, where ``a`` is the point's speed toward the sphere's centre (m/s, 0
        when it moves away or along) and ``c`` its clearance to the sphere (m), with
        ``v(c) = max(0, (c - obstacle_speed T) / (separation_reaction + T_stop / 2))``,
        ``T = separation_reaction + T_stop`` and ``T_stop`` the braking time from ``joint_speed`` (rad/s). At
        most 1: every point approaching a sensed sphere can react and stop short of it (a point braking from
        speed ``a`` covers at most ``a T_stop / 2``), even if the obstacle comes on at the declared speed
        meanwhile (and what is beyond the sphere is not sensed yet). 0: no sphere, or nothing approaches."""
        c = self.control
        if len(model) == 0 or len(pts) < 2:
            return 0.0
        pts = np.concatenate([pts, 0.5 * (pts[:, 1:] + pts[:, :-1])], axis=1)
        vel = np.diff(pts, axis=0) / dt  # (S-1, M, 3), at the midpoint of each interval
        mid = 0.5 * (pts[1:] + pts[:-1])
        t_stop = self.limits.stopping(joint_speed)[0]
        t, t_arm = float(c.separation_reaction) + t_stop, float(c.separation_reaction) + 0.5 * t_stop
        # a sphere farther than fastest t_arm + obstacle_speed t from every point allows more than any point does
        reach = float(np.max(np.linalg.norm(vel, axis=2))) * t_arm + c.obstacle_speed * t
        radii = model.effective_radii()
        lo, hi = mid.min(axis=(0, 1)), mid.max(axis=(0, 1))
        box = np.linalg.norm(np.maximum(0.0, np.maximum(lo - model.centres, model.centres - hi)), axis=1)
        near = box - radii - self.arm.link_radius <= reach
        if not np.any(near):
            return 0.0
        rel = model.centres[near][None, None, :, :] - mid[:, :, None, :]  # (S-1, M, K, 3)
        dist = np.linalg.norm(rel, axis=3)
        toward = np.einsum("smkx,smx->smk", rel, vel) / np.maximum(dist, 1e-12)
        clear = dist - radii[near][None, None, :] - self.arm.link_radius
        allowed = np.maximum(0.0, (clear - c.obstacle_speed * t) / t_arm)
        a = np.maximum(toward, 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(a > 1e-6, a / allowed, 0.0)
        return float(np.max(r))

    def point_speed(self, traj: ruckig.Trajectory) -> float:
        """Fastest chain point (m/s) of a trajectory, from chain points sampled every 20 ms (and, beyond its
        duration, where it goes on at its final velocity)."""
        return self._speeds(traj)[0]

    def _speeds(self, traj: ruckig.Trajectory, model: SensedModel | None = None,
                after: float = 0.0) -> tuple[float, float]:
        """:meth:`point_speed` of the trajectory, and with ``model`` its :meth:`approach_ratio` from ``after`` s
        on (0 without), ``T_stop`` from its fastest joint speed there."""
        arm = self.arm
        n = min(SPEED_SAMPLES, max(3, int(math.ceil(traj.duration / 0.02)) + 1))
        ts = np.linspace(0.0, max(traj.duration, 1e-6), n)
        states = [traj.at_time(float(x)) for x in ts]
        pts = np.array([arm.chain_points(np.asarray(q)) for q, _, _ in states])
        v = np.linalg.norm(np.diff(pts, axis=0), axis=2) / (ts[1] - ts[0])
        end = np.asarray(states[-1][1])
        tail = 0.0
        if np.any(end):
            dt = 0.02
            q_end = np.asarray(states[-1][0])
            tail_pts = arm.chain_points(q_end + dt * end)
            tail = float(np.max(np.linalg.norm(tail_pts - pts[-1], axis=1)) / dt)
        ratio = 0.0
        if model is not None:
            # from the last sample at or before ``after`` to the first at or after the window's end (what the
            # arm follows before an answer planned later has replaced it, whatever the trajectory's length)
            i0 = max(0, int(np.searchsorted(ts, after, side="right")) - 1)
            i1 = int(np.searchsorted(ts, after + self.separation_window, side="left")) + 1
            seq, dts = pts[i0:i1], float(ts[1] - ts[0])
            joint = float(max(np.max(np.abs(np.asarray(dq))) for _, dq, _ in states[i0:i1]))
            if np.any(end) and i1 >= len(ts):
                seq = np.concatenate([seq, tail_pts[None]], axis=0)
            ratio = self.approach_ratio(seq, dts, model, joint)
        return max(float(np.max(v)), tail), ratio

    def clear(self, traj: ruckig.Trajectory, horizon: float, model: SensedModel) -> PoseClearance:
        """Smallest clearance (m) of the trajectory's poses up to ``horizon`` s to the sensed model and, apart,
        to the known geometry (:meth:`planner.planning.rules.Rules.segment_clearance`). Sampled evenly in time,
        at least ``n_check`` poses and no joint moving more than ``max_step / 4`` between two: every joint is
        slower than the largest velocity limit, so it travels at most ``horizon`` times that."""
        horizon = max(horizon, 1e-9)
        n = segment_samples(horizon * float(np.max(self.limits.velocity)), self.max_step, self.control.n_check)
        poses = (np.asarray(traj.at_time(float(tt))[0]) for tt in np.linspace(0.0, horizon, n))
        return self.rules.segment_clearance(poses, model)

    # ------------------------------------------------------------------ answers
    def plan(self, req: PlanRequest) -> PlanAnswer:
        """The answer to ``req`` (module docstring), with the wall time it took."""
        t0 = time.perf_counter()
        st = _State(np.asarray(req.q, float), np.asarray(req.dq, float), np.asarray(req.ddq, float))
        model = req.model if req.model is not None else self._empty
        with self.planner.time_limit(req.budget_s):
            if req.kind == EVADE:
                ans = self.evade(req, st, model)
                if ans is None:
                    ans = PlanAnswer(req.id, req.version, req.t_due, hazard="no evasive move")
            else:
                ans = self.replan(req, st, model)
        return _with(ans, planner_s=time.perf_counter() - t0)

    def replan(self, req: PlanRequest, st, model: SensedModel) -> PlanAnswer:
        """IK at the path parameter and a checked Ruckig trajectory to it; else an evasion; else, held and stuck,
        the global recovery; else a hazard. While a recovery is followed, its next move."""
        if self.recovery is not None:
            ans = self._recovery_move(req, st, model)
            if ans is not None:
                return ans
        c, arm = self.control, self.arm
        target = np.asarray(self.path.point(req.s), float)
        frozen = req.status in HOLDING
        goal = req.goal
        # continuity reference: the previous IK target while moving; the held pose while frozen
        q_ref = st.q if (goal is None or frozen) else goal
        crit = req.critical if self.mode != Mode.FREE else np.zeros((0, 3))
        hazard = PlanAnswer(req.id, req.version, req.t_due)
        if goal is None and req.status == ControlStatus.MOVING:
            # the first target: a safe start configuration (the move there is checked like any transition)
            r = self.planner.start(target)
            why = "" if r is not None else "no safe start configuration"
        else:
            # (the planner's reconfiguration flag is not needed: every new trajectory is checked below)
            r, _, why = self.planner.solve_waypoint(target, crit, q_ref, req.k_prev, model, self.max_step)
        if why or r is None:
            ev = self.evade(req, st, model)
            if ev is None and self._may_recover(why, req, st):
                found = self._start_recovery(req, st, model, crit)
                if isinstance(found, PlanAnswer):
                    return found
                why = Reason(FreezeReason.NO_RECOVERY, f"{why}; {found}")
            return ev if ev is not None else _with(hazard, hazard=why or "no IK")
        q_new = np.asarray(r.q, float)
        big = float(np.max(np.abs(q_new - q_ref))) > self.max_step * (1 + 1e-6)
        if big or frozen or req.at_end or goal is None:
            v_goal = np.zeros(arm.nv)
        else:
            cap = 0.9 * self.limits.velocity
            v_goal = np.clip((q_new - goal) / c.ik_period, -cap, cap)
        # speed and separation: near the sensed model the motion is slower, the closer the slower
        traj, scale = self.point_limited(st, q_new, v_goal, model)
        blocked = ""
        if traj is None and self.separation_failed:  # Ruckig has one, but too fast near the model
            blocked = ("the motion to the IK target approaches the sensed model faster than the arm could stop "
                       "(speed and separation)")
        elif traj is None:
            return _with(hazard, hazard="Ruckig found no trajectory to the IK target")
        else:
            horizon = max(2 * c.ik_period, traj.duration if (big or frozen or goal is None) else 2 * c.ik_period)
            # every pose keeps transit_margin from the sensed model and from the known geometry, or (closer than
            # that already) no less than the arm has now, each apart
            need = self.rules.segment_need(st.q, model)
            clear = self.clear(traj, horizon, model)
            if clear.sensed < need.sensed:
                blocked = f"the motion to the IK target comes within {clear.sensed:.3f} m of the sensed model"
            elif clear.known < need.known:
                blocked = f"the motion to the IK target comes within {clear.known:.3f} m of the known geometry"
        if blocked:  # the method's step is not clear: no safe target either; evade, or held and stuck, the recovery
            # (an arm whose target is blocked by something inside the margin moves away from it, the path held, as
            # with no target at all: what blocks it may be coming on; before, a held arm stayed held)
            ev = self.evade(req, st, model)
            if ev is not None:
                return ev
            why = Reason(FreezeReason.STEP_NOT_CLEAR, blocked)
            if self._may_recover(why, req, st):
                found = self._start_recovery(req, st, model, crit)
                if isinstance(found, PlanAnswer):
                    return found
                blocked = f"{blocked}; {found}"
            return _with(hazard, hazard=blocked)
        status = None
        if req.status in FOLLOWING:
            near = len(crit) or (req.model is not None and req.model.clearance(
                arm.chain_points(q_new), arm.link_radius) < self.settings.model_range)
            status = ControlStatus.AVOIDING if near else ControlStatus.MOVING
        return PlanAnswer(req.id, req.version, req.t_due, goal=q_new, v_goal=v_goal, scale=scale, horizon=horizon,
                          status=status, k=len(crit))

    def evade(self, req: PlanRequest, st, model: SensedModel) -> PlanAnswer | None:
        """No safe IK target and something within the margin: move up the gradient of the binding clearance,
        without giving up the other.

        The binding clearance is the smaller of the clearance to the sensed model and to the known geometry;
        ``g_b`` is its gradient in q and ``g_o`` the other one's, both by central differences (1 mm-rad steps, the
        same poses). The directions tried are ``g_b`` and, where the two pull against each other
        (``g_b . g_o < 0``), ``g_b`` less its component along ``g_o`` (to first order the other clearance does not
        fall: an obstacle coming down onto an arm near the floor is evaded sideways and up the arm, not into the
        floor). Each is tried at ``q + f max_step d / |d|_inf`` (f = 1, 1/2, 1/4, 1/8; within the joint limits);
        the poses that make the binding clearance grow and keep the other part, each at least
        ``transit_margin`` or no less than now, are taken in the order of the binding clearance they reach
        (largest first), and the first whose Ruckig trajectory passes the same check is the answer (the path
        holds). When none is and the sensed model binds, the max-min step ``d`` of
        :func:`planner.planning.ascent.max_min_step` over every link-sphere clearance (gradients by the same
        differences; the known clearance may not fall below its need to first order) is tried the same way, at
        ``q + f d``: where two spheres bind, ``g_b`` may lead into the other, so that every step along it lowers
        the clearance (an arm engulfed by the grown spheres of what keeps coming was held so). The LP only when
        the gradients fail: tried beside them, its long steps across the box took the arm nearer the column it
        had not sensed all of (the faults experiment's smallest true clearance 0.5 cm, from 2.1). None: no
        evasive move.
        """
        arm, rules = self.arm, self.rules
        now = rules.pose_clearance(st.q, model)
        if not (now.least < self.settings.margin):
            return None
        binding = 0 if now.sensed <= now.known else 1
        c0 = (now.sensed, now.known)[binding]
        need = rules.segment_need(st.q, model)
        eps = 1e-3
        g = np.zeros((2, arm.nq))  # rows: the gradients of the sensed and the known clearance, m/rad
        pieces = binding == 0 and len(model) > 0  # the sensed clearance's pieces, for the max-min step
        c0_pieces = model.link_clearances(arm.chain_points(st.q), arm.link_radius).ravel() if pieces else None
        g_pieces = np.zeros((0 if c0_pieces is None else c0_pieces.size, arm.nq))
        for j in range(arm.nq):
            e = np.zeros(arm.nq)
            e[j] = eps
            up, down = self._clearance_parts(st.q + e, model, pieces), self._clearance_parts(st.q - e, model, pieces)
            g[0, j] = (up[0].sensed - down[0].sensed) / (2 * eps)
            g[1, j] = (up[0].known - down[0].known) / (2 * eps)
            if pieces:
                g_pieces[:, j] = (up[1] - down[1]) / (2 * eps)
        g_b, g_o = g[binding], g[1 - binding]
        if not np.all(np.isfinite(g_b)) or np.max(np.abs(g_b)) < 1e-9:
            return None
        directions = ascent_directions(g_b, g_o)
        # the clearance is a minimum over many spheres (not smooth): several step lengths, checked at the pose
        # and along the motion there (a longer step whose motion is not clear may have a shorter one that is)
        found = self._evasive_move(st, model, [self.max_step * d / np.max(np.abs(d)) for d in directions], binding,
                                   c0, need)
        if found is None and pieces:
            # none: the step that raises every nearly binding link-sphere clearance at once
            # (planner.planning.ascent), the LP's own length (where the linearised pieces balance): where two
            # spheres bind, the binding one's gradient may lead into the other
            lp = max_min_step(c0_pieces, g_pieces, self.max_step, arm.limits.lower - st.q, arm.limits.upper - st.q,
                              other=(now.known, g_o, need.known))
            if lp is not None:
                found = self._evasive_move(st, model, [lp[0]], binding, c0, need)
        if found is None:
            return None
        q_ev, scale, horizon = found
        return PlanAnswer(req.id, req.version, req.t_due, goal=q_ev, v_goal=np.zeros(arm.nv), scale=scale,
                          horizon=horizon, evasion=True,
                          reason=f"evading: {'sensed' if binding == 0 else 'known-geometry'} clearance {c0:.3f} m")

    def _evasive_move(self, st, model: SensedModel, steps: list, binding: int, c0: float, need: PoseClearance
                      ) -> tuple[np.ndarray, float, float] | None:
        """Of the poses ``q + f d`` (``d`` in ``steps``, rad; f = 1, 1/2, 1/4, 1/8; within the joint limits) that
        raise the binding clearance (``binding``: 0 sensed, 1 known) above ``c0`` (m) and keep ``need``, in the
        order of the clearance they reach (largest first), the first whose Ruckig trajectory from ``st`` keeps
        ``need`` too: ``(goal, velocity scale, horizon s)``; None: none."""
        arm, rules = self.arm, self.rules
        candidates = []
        for d in steps:
            for frac in (1.0, 0.5, 0.25, 0.125):
                q_ev = np.clip(st.q + frac * d, arm.limits.lower, arm.limits.upper)
                c = rules.pose_clearance(q_ev, model)
                reached = (c.sensed, c.known)[binding]
                if reached > c0 + 1e-4 and c.holds(need):
                    candidates.append((reached, q_ev))
        v0 = np.zeros(arm.nv)
        for _, q_ev in sorted(candidates, key=lambda x: -x[0]):  # (stable: ties keep the order tried)
            traj, scale = self.point_limited(st, q_ev, v0)
            if traj is None:
                continue
            horizon = max(traj.duration, 2 * self.control.ik_period)
            if self.clear(traj, horizon, model).holds(need):
                return q_ev, scale, horizon
        return None

    def _clearance_parts(self, q: np.ndarray, model: SensedModel, pieces: bool
                         ) -> tuple[PoseClearance, np.ndarray | None]:
        """The arm's clearance at ``q`` (rad) to ``model`` and to the known geometry (m), and with ``pieces`` every
        link-sphere clearance, (N S,) m (one evaluation of the chain serves both)."""
        arm = self.arm
        pts = arm.chain_points(q)
        known = self.rules.known.min_clearance(pts, arm.link_radius, arm.shoulder_height)
        if not pieces:
            return PoseClearance(model.clearance(pts, arm.link_radius), known), None
        each = model.link_clearances(pts, arm.link_radius).ravel()
        return PoseClearance(float(each.min()) if each.size else math.inf, known), each

    # ------------------------------------------------------------------ the global recovery
    def _may_recover(self, why, req: PlanRequest, st) -> bool:
        """The recovery is on, the freeze is one it answers (the offline planner's rule), the arm is held at rest
        before the path's end, and the last search that found nothing is ``recovery_seconds`` (at least
        :data:`RECOVERY_RETRY_S`) of controller time ago."""
        wait = max(RECOVERY_RETRY_S, float(self.settings.recovery_seconds or 0.0))
        return (self.planner._may_recover(why) and req.status in HOLDING and not req.at_end
                and float(np.max(np.abs(st.dq))) <= REST_SPEED and req.t_request - self._recovery_failed_t >= wait)

    def _start_recovery(self, req: PlanRequest, st, model: SensedModel, crit) -> PlanAnswer | str:
        """Search the global recovery's motion (:meth:`PathPlanner._recover`, on the request's sensed model) to a
        safe configuration of the family at a path parameter ahead (one IK period of the path per waypoint):
        its first move, or why there is none."""
        end = float(self.path.stop)
        ahead = np.arange(max(RECOVERY_AHEAD) + 1) * self.path_step + float(req.s)
        ahead = np.minimum(ahead, end) if self.path_step > 0 else np.maximum(ahead, end)
        targets = np.array([np.asarray(self.path.point(float(x)), float) for x in ahead])
        found, why = self.planner._recover(0, targets, crit, st.q, model)
        if found is None:
            self._recovery_failed_t = float(req.t_request)
            return why
        self.recovery = {"vertices": [np.asarray(v, float) for v in found["path"][1:]],
                         "s": float(ahead[found["goal"]]), "k": len(crit), "message": str(found["message"])}
        ans = self._recovery_move(req, st, model)
        return ans if ans is not None else "global recovery: its first move is not clear"

    def _recovery_move(self, req: PlanRequest, st, model: SensedModel) -> PlanAnswer | None:
        """The recovery's next move: to its next vertex at rest (the path held), checked like every trajectory;
        at its last vertex (the goal, a configuration of the family), the answer that resumes the path there.
        None (the recovery given up) when a move is not clear or Ruckig has none."""
        rec = self.recovery
        v = rec["vertices"][0]
        arrived = float(np.max(np.abs(st.q - v))) <= ARRIVED and float(np.max(np.abs(st.dq))) <= REST_SPEED
        if arrived and len(rec["vertices"]) == 1:
            self.recovery = None
            return PlanAnswer(req.id, req.version, req.t_due, goal=v.copy(), v_goal=np.zeros(self.arm.nv),
                              horizon=2 * self.control.ik_period, status=ControlStatus.AVOIDING, k=rec["k"],
                              resume_s=rec["s"])
        if arrived:
            rec["vertices"].pop(0)
            v = rec["vertices"][0]
        traj, scale = self.point_limited(st, v, np.zeros(self.arm.nv), model)
        if traj is None:
            self.recovery = None
            return None
        horizon = max(traj.duration, 2 * self.control.ik_period)
        if not self.clear(traj, horizon, model).holds(self.rules.segment_need(st.q, model)):
            self.recovery = None
            return None
        return PlanAnswer(req.id, req.version, req.t_due, goal=v.copy(), v_goal=np.zeros(self.arm.nv), scale=scale,
                          horizon=horizon, evasion=True, reason=rec["message"])


def _with(ans: PlanAnswer, **kw) -> PlanAnswer:
    return PlanAnswer(**{**vars(ans), **kw})


__all__ = ["EVADE", "FOLLOWING", "HOLDING", "REPLAN", "PlanAnswer", "PlanRequest", "Planning", "brake",
           "new_ruckig", "ruckig_to", "snapshot"]
