"""The reactive controller: one sense-plan-move step, for a simulation clock or a real board.

:class:`Controller` is what a real arm runs every control period ``dt``
(default 10 ms). :meth:`Controller.step` takes the time ``t`` (s), the
measured configuration ``q`` (rad) and the triplet readings that arrived since
the previous step, and returns a :class:`Command`: the position, velocity and
acceleration to command for the next period, and a status. Inside, in order:

1. **Sensing** (:class:`planner.sensing.pipeline.SensingPipeline`, the one
   pipeline the offline planner and ``planner sense`` use too): each reading
   is interpreted at the placement its triplet had when its middle sensor
   fired. The board's timing (:class:`planner.sensing.timing.FirmwareTiming`, a property
   of the board, not of the world) says when that was: ``t_B = t_line -
   line - sensor(C) - sensor(B)``; the pose then comes from the controller's
   own history of measured configurations. The sensed model forgets what is
   not re-sensed for ``forget_after`` seconds (obstacles move; ``keep_near_for``
   longer within the model range of the arm), and every sphere grows at the
   declared ``obstacle_speed`` from its echo (capped): the margin holds against
   where an obstacle that fast can have got to.
2. **IK** every ``ik_period`` (default 50 ms, one degree of the path at the
   nominal speed: the offline planner's waypoint spacing) for the path target
   ``p(s)`` at the controller's own path parameter ``s``, from the previous IK
   target, with the planner's trust region ``max_step = v_max ik_period``
   (:meth:`planner.planning.path_planner.PathPlanner.solve_waypoint`, every mode).
3. **Ruckig** from the current state to the IK target, with the target's
   velocity as feed-forward (``(q_new - q_old) / ik_period``, within 90 % of the
   velocity limit), under the velocity, acceleration and jerk limits, and
   re-planned with lower velocity limits while any chain point would move
   faster than ``max_point_speed``. The executed motion is Ruckig's trajectory
   sampled every period: it keeps the limits at every sample, by construction.
4. **Supervisor** (the rules of :mod:`planner.planning.rules`, the planner's own).
   The new trajectory is sampled up to the next IK (at least ``n_check`` poses,
   and no joint moving more than ``max_step / 4`` between two: a bound from the
   velocity limits) and accepted only if it is a safe segment: every pose keeps
   ``transit_margin`` from the sensed model and, apart, the known geometry (or,
   closer than that already, no less than now). Otherwise, or when the IK finds
   no safe configuration, or a triplet is in danger (a saturated reading closer
   than ``danger_distance``, whichever way the triplet looks, until its next
   reading), the arm **freezes**: Ruckig brakes to rest within the
   limits (``freezing``), then holds (``frozen``). While frozen the IK is
   retried every ``ik_period`` (the reconfiguration search every tenth). When
   there is no safe target and something sensed is inside the margin (or a
   saturated surface is close), the arm *evades*: it moves up the gradient of
   its sensed clearance (status ``avoiding``, the path held). After
   ``resume_after`` seconds without a hazard the path ramps back up
   (``resuming``).
5. **Path parameter.** ``s`` advances at ``alpha`` times the nominal rate,
   ``alpha = clip((stop_error - e) / (stop_error - slow_error), 0, 1)`` with
   ``e = |q_ik - q|_inf`` (rad): a large IK step (a region transition, a
   reconfiguration) slows and stops the path until the arm has caught up.

Status: ``moving`` (no critical point in use), ``avoiding`` (critical points
or sensed spheres shape the IK), ``freezing``, ``frozen``, ``resuming``,
``done`` (the end of the path reached and at rest).

The controller is never given the world: only readings, its measured
configuration and the declared known geometry.
"""

from __future__ import annotations

import bisect
import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import ruckig

from planner.core.errors import InvalidSetting, UnknownName
from planner.model.known import KnownGeometry
from planner.planning.path_planner import PathPlanner
from planner.planning.rules import DangerWatch, PoseClearance, segment_samples
from planner.planning.settings import DEFAULT_MODE, ControlLimits, ControlSettings, Mode, PlannerSettings, check_mode
from planner.planning.solvers import SolverCache
from planner.planning.status import ControlStatus
from planner.sensing.echo import EchoSensorModel
from planner.sensing.model import SensedModel
from planner.sensing.pipeline import Perception, SensingPipeline
from planner.sensing.readings import TripletReading
from planner.sensing.timing import FirmwareTiming
from robots.arm import Arm

#: while frozen, the controller retries the reconfiguration search every this many IK periods (0.5 s)
RETRY_EVERY = 10

_HOLDING = (ControlStatus.FREEZING, ControlStatus.FROZEN)


_FOLLOWING = (ControlStatus.MOVING, ControlStatus.AVOIDING)


_ON_PATH = _FOLLOWING + (ControlStatus.RESUMING,)


@dataclass(frozen=True)
class Command:
    """What the controller commands for the next period.

    Attributes:
        t: time the command is for (the end of the period), s.
        q, dq, ddq: position (rad), velocity (rad/s), acceleration (rad/s^2).
        status: a :class:`ControlStatus`.
        s: the path parameter, rad.
        reason: why the arm freezes or holds ("" otherwise).
        n_critical: critical points in use.
        sensed_clearance: clearance of ``q`` to the sensed model, m (inf when empty).
        model_size: spheres in the sensed model.
        ik_target: the IK target Ruckig is heading to, rad.
        compute_s: wall time of the step, s.
        trajectory: the trajectory the drive follows from now until the next command (absolute time): a drive
            whose next command is late keeps following it.
        planner_latency_s: age of the planner answer adopted in this step (request to adoption, s; nan if none).
    """

    t: float
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    status: ControlStatus
    s: float
    reason: str = ""
    n_critical: int = 0
    sensed_clearance: float = math.inf
    model_size: int = 0
    ik_target: np.ndarray | None = None
    compute_s: float = 0.0
    trajectory: FollowedTrajectory | None = None
    planner_latency_s: float = math.nan


class FollowedTrajectory:
    """A Ruckig trajectory started at the absolute time ``t0`` (s): :meth:`at` samples it at absolute time ``t``
    (before ``t0``: its start; after its duration: at rest at its end, or going on at its final velocity, as
    Ruckig extrapolates)."""

    __slots__ = ("_traj", "t0")

    def __init__(self, traj: ruckig.Trajectory, t0: float):
        self._traj, self.t0 = traj, float(t0)

    @property
    def duration(self) -> float:
        """Duration of the motion from ``t0``, s."""
        return float(self._traj.duration)

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (rad), velocity (rad/s), acceleration (rad/s^2) at absolute time ``t`` (s)."""
        p, v, a = self._traj.at_time(max(0.0, float(t) - self.t0))
        return np.asarray(p, float), np.asarray(v, float), np.asarray(a, float)


@dataclass
class ControlStats:
    """What the controller's planning did over a run (cumulative since :meth:`Controller.reset`).

    Attributes:
        requests: planning requests made by the fast loop.
        adopted: answers the fast loop adopted (they passed its check against the latest sensed model).
        stale: answers dropped because they came too late or were planned from a state no longer followed.
        rejected: answers that failed the fast loop's check against the latest sensed model.
        planner_latency_s: for every answer received, the time from its request to its arrival, s.
    """

    requests: int = 0
    adopted: int = 0
    stale: int = 0
    rejected: int = 0
    planner_latency_s: list[float] = field(default_factory=list)


@dataclass
class _State:
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray


class Controller:
    """The reactive controller of the module docstring.

    Args:
        arm: the arm (its triplet frames name the readings).
        path: the task path (``point(s)``, ``start``, ``stop``).
        mode: IK mode (:class:`planner.planning.settings.Mode`; default ``clearance``).
        limits: :class:`ControlLimits` (default: the arm's).
        settings: the planner's :class:`PlannerSettings` (thresholds, margins).
        control: :class:`ControlSettings`.
        known: the declared known geometry (default: the floor and the base).
        sensor: the sensor model; timing: the board's :class:`FirmwareTiming`.
        solvers: a :class:`SolverCache` to share between controllers.
    """

    def __init__(self, arm: Arm, path, *, mode: Mode | str = DEFAULT_MODE, limits: ControlLimits | None = None,
                 settings: PlannerSettings | None = None, control: ControlSettings | None = None,
                 known: KnownGeometry | None = None, sensor: EchoSensorModel | None = None,
                 timing: FirmwareTiming | None = None, solvers: SolverCache | None = None):
        self.arm, self.path, self.mode = arm, path, check_mode(mode)
        self.settings = settings or PlannerSettings()
        self.control = control or ControlSettings()
        self.limits = limits or ControlLimits.of(arm)
        if len(self.limits.velocity) != arm.nv:
            raise InvalidSetting(f"limits have {len(self.limits.velocity)} joints, the arm {arm.nv}")
        self.known = known if known is not None else KnownGeometry()
        self.sensor = sensor or EchoSensorModel()
        self.timing = timing or FirmwareTiming()
        self.planner = PathPlanner(arm, path, mode, settings=self.settings, known=self.known, sensor=self.sensor,
                                   solvers=solvers, retry_every=RETRY_EVERY)
        self.rules = self.planner.rules
        #: what the controller keeps clear of without triplets: an empty sensed model
        self._no_model = SensedModel(self.sensor)
        self.pipeline = SensingPipeline.for_arm(arm, self.settings, self.sensor, self.known,
                                                forget_after=self.control.forget_after) if arm.sensor_frames else None
        self._inflate()
        c = self.control
        span = float(path.stop - path.start)
        self.direction = 1.0 if span >= 0 else -1.0
        self.rate = c.path_rate if c.path_rate is not None else math.radians(1.0) / self.settings.seconds_per_degree
        self.max_step = float(np.min(self.limits.velocity)) * c.ik_period
        n = arm.nv
        self._otg = ruckig.Ruckig(n)
        self._inp = ruckig.InputParameter(n)
        self._inp.max_velocity = self.limits.velocity.tolist()
        self._inp.max_acceleration = self.limits.acceleration.tolist()
        self._inp.max_jerk = self.limits.jerk.tolist()
        self.reset()

    @classmethod
    def for_scenario(cls, scenario, *, mode: Mode | str = DEFAULT_MODE, control: ControlSettings | None = None,
                     limits: ControlLimits | None = None, timing: FirmwareTiming | None = None,
                     solvers: SolverCache | None = None) -> Controller:
        """A controller for ``scenario``: its arm, path, settings, known geometry and sensor model.

        The scenario's true scene is not handed over (the controller knows only its readings and the
        known geometry); any object with the attributes ``arm``, ``path``, ``settings``, ``known`` and
        ``sensor`` will do.
        """
        return cls(scenario.arm, scenario.path, mode=mode, limits=limits, settings=scenario.settings,
                   control=control, known=scenario.known, sensor=scenario.sensor, timing=timing,
                   solvers=solvers)

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the start of the path, nothing sensed."""
        self.s = float(self.path.start)
        self.status = ControlStatus.MOVING
        self.reason = ""
        self._state: _State | None = None
        self._traj: ruckig.Trajectory | None = None
        self._traj_t0 = 0.0
        self._goal: np.ndarray | None = None
        self._t_ik = -math.inf
        self._k_prev = 0
        self._active = np.zeros((0, 3))
        self._danger = DangerWatch(self.rules)
        self._ik_hazard = ""
        self._hold_until = -math.inf
        self._evading_until = -math.inf
        self._hazard_since: float | None = None
        self._clear_since: float | None = None
        self._resume_t: float | None = None
        self._history: deque[tuple[float, np.ndarray]] = deque(maxlen=400)
        self._t_last: float | None = None
        self.last_perception: Perception | None = None
        self.stats = ControlStats()
        if self.pipeline is not None:
            self.pipeline.reset()
            self._inflate()

    def _inflate(self) -> None:
        if self.pipeline is not None:
            m, c = self.pipeline.model, self.control
            m.inflation_rate = float(c.obstacle_speed)
            m.inflation_offset = float(self.timing.worst_cycle_s)
            # a sphere grows for at most forget_after; one beside the arm is kept until seen free
            m.inflation_cap = float(c.obstacle_speed) * (c.forget_after + self.timing.worst_cycle_s)
            # within the model range of the arm a stale sphere may be an obstacle in a blind spot of the cones
            m.keep_near = float(self.settings.model_range)
            m.keep_near_for = float(c.keep_near_for)

    @property
    def model(self):
        """The sensed model (None without triplets)."""
        return None if self.pipeline is None else self.pipeline.model

    def _sensed(self) -> SensedModel:
        """The sensed model, or (no triplets) an empty one."""
        return self.model if self.model is not None else self._no_model

    @property
    def critical_points(self) -> np.ndarray:
        """The critical points in use, (k, 3), m."""
        return self._active

    def close(self) -> None:
        """Stop the controller's planning (a background worker, once there is one); idempotent."""

    def __enter__(self) -> Controller:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ helpers
    def _pose_at(self, t: float) -> np.ndarray:
        """The measured configuration at time ``t`` (linear between measurements; clamped to the history)."""
        h = self._history
        ts = [x[0] for x in h]
        i = bisect.bisect_left(ts, t)
        if i <= 0:
            return h[0][1]
        if i >= len(h):
            return h[-1][1]
        (ta, qa), (tb, qb) = h[i - 1], h[i]
        f = 0.0 if tb <= ta else (t - ta) / (tb - ta)
        return (1 - f) * qa + f * qb

    def _fire_time(self, r: TripletReading) -> float:
        """When the middle sensor B of a reading fired (the board's timing), s."""
        tm = self.timing
        return r.t - (tm.line_us + tm.sensor_us(r.echo_us[2]) + tm.sensor_us(r.echo_us[1])) * 1e-6

    def _sense(self, t: float, q: np.ndarray, readings: Sequence[TripletReading]) -> None:
        if self.pipeline is None or self.mode == "free" or not readings:
            return
        placements = {}
        for r in readings:
            if r.frame not in self.arm.sensor_frames:
                raise UnknownName(f"a reading names {r.frame!r}, not a triplet frame of {self.arm.name}")
            placements[r.frame] = self.arm.frame_placement(self._pose_at(self._fire_time(r)), r.frame)
        per = self.pipeline.sense_arm(self.arm, q, readings, approach_sign=self.direction, t=t,
                                      placements=placements, may_create=self.rules.creator(self.direction))
        self.last_perception = per
        self._active = per.critical_points
        self._danger.update(per.observations)

    def _plan_to(self, st: _State, goal: np.ndarray, v_goal: np.ndarray) -> ruckig.Trajectory | None:
        """Ruckig from the current state to ``goal`` (rad) arriving at ``v_goal`` (rad/s), every chain point
        kept below ``max_point_speed`` (m/s): planned under the joint limits, then, while a sampled chain point
        is faster, re-planned with the velocity limits scaled down (at most four times)."""
        inp = self._inp
        inp.control_interface = ruckig.ControlInterface.Position
        inp.current_position, inp.current_velocity, inp.current_acceleration = st.q.tolist(), st.dq.tolist(), \
            st.ddq.tolist()
        inp.target_position = goal.tolist()
        inp.target_acceleration = [0.0] * len(goal)
        vmax = self.limits.velocity
        floor = float(np.max(np.abs(st.dq) / vmax))  # never below the current speed: Ruckig starts from it
        scale, traj = 1.0, None
        for _ in range(5):
            inp.max_velocity = (vmax * scale).tolist()
            inp.target_velocity = np.clip(v_goal, -0.9 * vmax * scale, 0.9 * vmax * scale).tolist()
            cand = ruckig.Trajectory(len(goal))
            try:
                res = self._otg.calculate(inp, cand)
            except (RuntimeError, ruckig.RuckigError):
                break
            if res not in (ruckig.Result.Working, ruckig.Result.Finished):
                break
            traj = cand
            fastest = self._point_speed(cand)
            if fastest <= self.control.max_point_speed * 1.02 or scale <= floor + 1e-9:
                break
            scale = max(floor, scale * 0.95 * self.control.max_point_speed / fastest)
        inp.max_velocity = vmax.tolist()
        return traj

    def _point_speed(self, traj: ruckig.Trajectory) -> float:
        """Fastest chain point (m/s) of a trajectory, from chain points sampled every 20 ms."""
        arm = self.arm
        n = max(3, int(math.ceil(traj.duration / 0.02)) + 1)
        ts = np.linspace(0.0, max(traj.duration, 1e-6), n)
        pts = np.array([arm.chain_points(np.asarray(traj.at_time(float(x))[0])) for x in ts])
        if len(ts) < 2:
            return 0.0
        v = np.linalg.norm(np.diff(pts, axis=0), axis=2) / (ts[1] - ts[0])
        # beyond its duration the trajectory goes on at its final velocity
        end = np.asarray(traj.at_time(float(traj.duration))[1])
        tail = 0.0
        if np.any(end):
            dt = 0.02
            q_end = np.asarray(traj.at_time(float(traj.duration))[0])
            tail = float(np.max(np.linalg.norm(arm.chain_points(q_end + dt * end) - arm.chain_points(q_end),
                                               axis=1)) / dt)
        return max(float(np.max(v)), tail)

    def _brake(self, st: _State) -> ruckig.Trajectory:
        inp = self._inp
        inp.control_interface = ruckig.ControlInterface.Velocity
        inp.current_position, inp.current_velocity, inp.current_acceleration = st.q.tolist(), st.dq.tolist(), \
            st.ddq.tolist()
        inp.target_velocity = [0.0] * len(st.q)
        inp.target_acceleration = [0.0] * len(st.q)
        traj = ruckig.Trajectory(len(st.q))
        self._otg.calculate(inp, traj)
        inp.control_interface = ruckig.ControlInterface.Position
        return traj

    def _clear(self, traj: ruckig.Trajectory, horizon: float, model: SensedModel) -> PoseClearance:
        """Smallest clearance (m) of the trajectory's poses up to ``horizon`` s to the sensed model and, apart,
        to the known geometry (:meth:`planner.planning.rules.Rules.segment_clearance`). Sampled evenly in time,
        at least ``n_check`` poses and no joint moving more than ``max_step / 4`` between two: every joint is
        slower than the largest velocity limit, so it travels at most ``horizon`` times that."""
        horizon = max(horizon, 1e-9)
        n = segment_samples(horizon * float(np.max(self.limits.velocity)), self.max_step, self.control.n_check)
        poses = (np.asarray(traj.at_time(float(tt))[0]) for tt in np.linspace(0.0, horizon, n))
        return self.rules.segment_clearance(poses, model)

    def _sample(self, t: float) -> _State:
        p, v, a = self._traj.at_time(max(0.0, t - self._traj_t0))
        return _State(np.asarray(p, float), np.asarray(v, float), np.asarray(a, float))

    def _at_rest(self, st: _State) -> bool:
        return bool(np.max(np.abs(st.dq)) <= self.control.rest_speed)

    # ------------------------------------------------------------------ the step
    def step(self, t: float, q_measured: np.ndarray, readings: Sequence[TripletReading] = (), *,
             wait: bool = False) -> Command:
        """One control period (module docstring): the command for time ``t + period``.

        ``wait``: the planning this step asks for is done before the step returns and used in it (a simulation
        whose clock stands still while the controller thinks: deterministic, for tests). Today the planning
        always runs inside the step (``wait`` has no effect yet).
        """
        t0 = time.perf_counter()
        c, arm = self.control, self.arm
        q_measured = np.asarray(q_measured, float)
        if q_measured.shape != (arm.nq,) or not np.all(np.isfinite(q_measured)):
            raise InvalidSetting(f"q_measured must be {arm.nq} finite joint angles in rad, got {q_measured!r}")
        if self._t_last is not None and not t > self._t_last:
            raise InvalidSetting(f"time must increase: {t!r} after {self._t_last!r}")
        self._t_last = float(t)
        self._history.append((float(t), q_measured.copy()))
        if self._state is None:  # the arm is taken at rest where it is measured
            self._state = _State(q_measured.copy(), np.zeros(arm.nv), np.zeros(arm.nv))
            self._traj = self._plan_to(self._state, q_measured, np.zeros(arm.nv))
            self._traj_t0 = float(t)
            self._goal = None
        else:
            # perfect tracking is assumed: the trajectory continues from the commanded state at t
            self._state = self._sample(t)
        st = self._state
        if self.model is not None:
            self.model.advance(t)
        self._sense(t, q_measured, readings)
        end = float(self.path.stop)
        at_end = (self.s - end) * self.direction >= -1e-12

        due = t - self._t_ik >= c.ik_period - 1e-9
        evading = t < self._evading_until  # an evasive move runs until the next IK period
        if self._danger and evading:
            hazard = ""
        elif self._danger:
            hazard = self._danger.reason
            if due:
                # a large surface close: no path motion, but the arm still moves away from what it senses
                # (the surface may be coming at it)
                self._t_ik = float(t)
                if self._evade(t, st, self._sensed()):
                    hazard = ""
        elif due:
            self._t_ik = float(t)
            self._ik_hazard = self._replan(t, st, at_end)
            hazard = self._ik_hazard
        else:
            hazard = self._ik_hazard
        if hazard:
            self.reason = hazard
            self._clear_since = None
            if self.status not in _HOLDING:
                self._freeze(t, st)
        else:
            if self._clear_since is None:
                self._clear_since = float(t)
            if self.status in _HOLDING:
                self.status, self._resume_t, self.reason = ControlStatus.RESUMING, float(t), ""
        # the path parameter
        if self.status in _ON_PATH and not at_end and self._goal is not None and \
                t >= self._hold_until:
            e = float(np.max(np.abs(self._goal - st.q)))
            alpha = min(1.0, max(0.0, (c.stop_error - e) / (c.stop_error - c.slow_error)))
            if self.status == ControlStatus.RESUMING:
                ramp = (t - self._resume_t - c.resume_after) / c.resume_ramp
                alpha *= min(1.0, max(0.0, ramp))
                if ramp >= 1.0:
                    self.status = ControlStatus.AVOIDING if len(self._active) else ControlStatus.MOVING
            self.s += self.direction * alpha * self.rate * c.period
            if (self.s - end) * self.direction > 0:
                self.s = end
        nxt = self._sample(t + c.period)
        if self.status == ControlStatus.FREEZING and self._at_rest(nxt):
            self.status = ControlStatus.FROZEN
        if at_end and self._goal is not None and self.status in _FOLLOWING and \
                float(np.max(np.abs(self._goal - nxt.q))) <= c.done_error and self._at_rest(nxt):
            self.status = ControlStatus.DONE
        sc = self.model.clearance(arm.chain_points(nxt.q), arm.link_radius) if self.model is not None else math.inf
        return Command(float(t + c.period), nxt.q, nxt.dq, nxt.ddq, self.status, self.s, self.reason,
                       len(self._active), sc, 0 if self.model is None else len(self.model),
                       None if self._goal is None else self._goal.copy(), time.perf_counter() - t0,
                       FollowedTrajectory(self._traj, self._traj_t0))

    def _freeze(self, t: float, st: _State) -> None:
        self._traj, self._traj_t0 = self._brake(st), float(t)
        self.status = ControlStatus.FROZEN if self._at_rest(st) else ControlStatus.FREEZING
        self._goal = st.q.copy() if self._goal is None else self._goal

    def _replan(self, t: float, st: _State, at_end: bool) -> str:
        """IK at the current path parameter and a checked Ruckig trajectory to it; the hazard or ""."""
        c, arm = self.control, self.arm
        target = np.asarray(self.path.point(self.s), float)
        frozen = self.status in _HOLDING
        # continuity reference: the previous IK target while moving; the held pose while frozen
        q_ref = st.q if (self._goal is None or frozen) else self._goal
        model = self._sensed()
        crit = self._active if self.mode != "free" else np.zeros((0, 3))
        if self._goal is None and self.status == ControlStatus.MOVING:
            # the first target: a safe start configuration (the move there is checked like any transition)
            r = self.planner.start(target)
            why = "" if r is not None else "no safe start configuration"
        else:
            # (the planner's reconfiguration flag is not needed: every new trajectory is checked below)
            r, _, why = self.planner.solve_waypoint(target, crit, q_ref, self._k_prev, model, self.max_step)
        if why or r is None:
            if self._evade(t, st, model):
                return ""
            return why or "no IK"
        q_new = np.asarray(r.q, float)
        big = float(np.max(np.abs(q_new - q_ref))) > self.max_step * (1 + 1e-6)
        if big or frozen or at_end or self._goal is None:
            v_goal = np.zeros(arm.nv)
        else:
            v_goal = (q_new - self._goal) / c.ik_period
            cap = 0.9 * self.limits.velocity
            v_goal = np.clip(v_goal, -cap, cap)
        traj = self._plan_to(st, q_new, v_goal)
        if traj is None:
            return "Ruckig found no trajectory to the IK target"
        horizon = max(2 * c.ik_period, traj.duration if (big or frozen or self._goal is None) else 2 * c.ik_period)
        # every pose keeps transit_margin from the sensed model and from the known geometry, or (closer than
        # that already) no less than the arm has now, each apart
        need = self.rules.segment_need(st.q, model)
        clear = self._clear(traj, horizon, model)
        if clear.sensed < need.sensed:
            return f"the motion to the IK target comes within {clear.sensed:.3f} m of the sensed model"
        if clear.known < need.known:
            return f"the motion to the IK target comes within {clear.known:.3f} m of the known geometry"
        self._traj, self._traj_t0, self._goal = traj, float(t), q_new
        self._k_prev = len(crit)
        self.reason = ""
        if self.status in _FOLLOWING:
            near = len(crit) or (self.model is not None and self.model.clearance(
                arm.chain_points(q_new), arm.link_radius) < self.settings.model_range)
            self.status = ControlStatus.AVOIDING if near else ControlStatus.MOVING
        return ""

    def _evade(self, t: float, st: _State, model) -> bool:
        """No safe IK target and something within the margin: move up the gradient of the binding clearance.

        The binding clearance is the smaller of the clearance to the sensed model and to the known geometry;
        ``g`` is its gradient in q by central differences (1 mm-rad steps). The arm heads for
        ``q + f max_step g / |g|_inf`` (f = 1, 1/2, 1/4, 1/8: the first that makes the binding clearance grow
        and keeps the other one, each at least ``transit_margin`` or no less than now; within the joint limits)
        along a Ruckig trajectory checked the same way, and the path holds. Returns whether it evades.
        """
        arm, rules = self.arm, self.rules

        def part(q: np.ndarray) -> float:
            c = rules.pose_clearance(q, model)
            return c.sensed if binding == 0 else c.known

        now = rules.pose_clearance(st.q, model)
        if not (now.least < self.settings.margin):
            return False
        binding = 0 if now.sensed <= now.known else 1
        c0 = part(st.q)
        need = rules.segment_need(st.q, model)
        eps = 1e-3
        g = np.zeros(arm.nq)
        for j in range(arm.nq):
            e = np.zeros(arm.nq)
            e[j] = eps
            g[j] = (part(st.q + e) - part(st.q - e)) / (2 * eps)
        if not np.all(np.isfinite(g)) or np.max(np.abs(g)) < 1e-9:
            return False
        # the clearance is a minimum over many spheres (not smooth): halve the step until it improves
        for frac in (1.0, 0.5, 0.25, 0.125):
            q_ev = np.clip(st.q + frac * self.max_step * g / np.max(np.abs(g)), arm.limits.lower, arm.limits.upper)
            c = rules.pose_clearance(q_ev, model)
            if (c.sensed, c.known)[binding] > c0 + 1e-4 and c.holds(need):
                break
        else:
            return False
        traj = self._plan_to(st, q_ev, np.zeros(arm.nv))
        if traj is None:
            return False
        if not self._clear(traj, max(traj.duration, 2 * self.control.ik_period), model).holds(need):
            return False
        self._traj, self._traj_t0 = traj, float(t)
        # the path holds while evading, and for resume_after after the last evasive move
        self._hold_until = float(t) + max(self.control.ik_period, self.control.resume_after)
        self._evading_until = float(t) + self.control.ik_period - 1e-9
        self.status = ControlStatus.AVOIDING
        self.reason = f"evading: {'sensed' if binding == 0 else 'known-geometry'} clearance {c0:.3f} m"
        return True


__all__ = ["RETRY_EVERY", "Command", "ControlStats", "Controller", "FollowedTrajectory"]
