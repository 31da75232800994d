"""The reactive controller: a fast loop that holds its period, and planning beside it.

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
   there is no safe target (or the motion to it is not clear) and something
   sensed is inside the margin (or a saturated surface is close), the arm
   *evades*: it moves up the gradient of its binding clearance without giving
   up the other (:meth:`planner.planning.worker.Planning.evade`; status
   ``avoiding``, the path held). After
   ``resume_after`` seconds without a hazard the path ramps back up
   (``resuming``).
5. **Path parameter.** ``s`` advances at ``alpha`` times the nominal rate,
   ``alpha = clip((stop_error - e) / (stop_error - slow_error), 0, 1)`` with
   ``e = |q_ik - q|_inf`` (rad): a large IK step (a region transition, a
   reconfiguration) slows and stops the path until the arm has caught up.

Status: ``moving`` (no critical point in use), ``avoiding`` (critical points
or sensed spheres shape the IK), ``freezing``, ``frozen``, ``resuming``,
``done`` (the end of the path reached and at rest).

**Two loops** (docs/design.md section 2c). Steps 1, 4 (its check) and 5 are the *fast loop*: they run inside
:meth:`Controller.step` at a bounded cost. Steps 2-3 and the evasion search are the *planning*
(:class:`planner.planning.worker.Planning`): every ``ik_period`` the step sends a request, planned from the state
the followed trajectory will have at the request's due time ``t_due = t + ik_period``, to the worker
(:attr:`ControlSettings.worker`: ``thread`` or ``process``, or ``inline``) and goes on. The request carries its
share of the deadline (``planning_share`` of it, ``PlanRequest.budget_s``): the worker plans under
:meth:`planner.planning.path_planner.PathPlanner.time_limit` (no IPOPT, which cannot be stopped; the
reconfiguration search cut there, to go on at the next request), so that its answer, an IK target, an evasion or a
hazard, comes while it can still be used; while an evasive move runs the next evasion is asked for ahead, due as
the move's IK period ends. When an answer arrives the
step rebuilds its trajectory (one Ruckig ``calculate``), checks it over the reaction horizon against the latest
sensed model and the known geometry, and splices it in at ``t_due``; an answer for a trajectory no longer
followed, or arriving after ``t_due``, is *stale* and dropped; one failing the check is *rejected*
(:class:`ControlStats`). ``step(..., wait=True)`` is the lock-step clock: the request is due now, the step waits
for its answer and uses it at once, exactly as a single loop would (the deterministic runs of the tests).

**The fast loop's own check.** Every step, while the arm follows a trajectory, the next ``H`` seconds of it
(:mod:`planner.planning.horizon`: the braking time from the current speed plus three periods; at most 25
poses for the default arms) must keep the safe-segment rule against the latest sensed model and the known
geometry, and the trajectory must still be within the horizon its planner checked; otherwise the arm brakes
(a Ruckig stop within the limits), whatever the planner is doing. A trajectory adopted in this step was checked
at this step's time against this step's model on its adoption: over a horizon at least as long, that check is
this one (the same samples and more, the same needs: a sample set that passes passes in part).

**Retreat.** On the real clock, while the planner is late (a request's answer overdue, or no answer that was
not stale for a deadline and an IK period) and something sensed is within the ``margin`` of the pose where the
command takes effect, the fast loop moves the arm away on its own, at most once an IK period
(:class:`planner.planning.retreat.FastRetreat`: a step up the sensed clearance's gradient from one batched pass
of the chain's closed form, one Ruckig trajectory under ``max_point_speed``), if that move passes the fast loop's
check over its whole length (status ``avoiding``, the path held as after an evasion; ``ControlStats.retreats``).
Held still while the answers were late, an arm was reached by what kept coming (every collision left in the
wall-clock runs of ``experiments/moving_obstacles.py`` was a held arm reached); with a planner that never
answers, a sphere coming at the declared 0.1 m/s goes through an arm that stands (``tests/test_retreat.py``).
An answer adopted from the planner replaces it. Never in lock-step (its answers are never late), after a gap
or with the tracking lost.

**Committed.** On the real clock a step's command takes effect at its deadline, ``t + period``: until then the
drive follows the previous command, which the step cannot change. So the fast loop brakes from the followed
trajectory's state at ``t + period`` (the trajectory followed until then; the reaction horizon's three extra
periods count this one), and an answer due before ``t + period`` is stale. A command that arrives up to one
period late (a deadline miss) then still joins what the drive followed without a jump in position, velocity or
acceleration: the two are the same motion until the command's start. In lock-step (``wait=True``) the clock
waits for the step, and the command takes effect at ``t``.

**When the world misbehaves** (every constant a :class:`ControlSettings` field):

* *At the door.* Every reading goes through a :class:`planner.sensing.admission.ReadingGate` first: a known
  triplet, three finite echo times within the time-out, a finite time stamp not in the future (1 ms of
  rounding allowed) and not older than the pose history (``HISTORY_LENGTH - 1`` periods: older, nobody knows
  where its triplet was). A rejected reading is counted by reason (``Command.rejected_readings``,
  ``ControlStats.rejected_readings``), never raised; an echo beyond the span is a time-out, a short echo (nearer
  than the sensor's minimum range) is kept as measured. A malformed ``q_measured`` or time raises
  :class:`InvalidSetting`, as always.
* *A watchdog per triplet* (:class:`planner.sensing.watchdog.TripletWatchdog`, ``watchdog_cycles`` = 3 worst
  board cycles, about 0.45 s): a watched triplet with no admitted reading for that long is *silent*, its cone
  unknown; the arm brakes and holds (reason code ``silent_triplets``, naming them; no planning) while any is
  silent, whichever way it looks (the conservative rule: a cone the next motion may sweep is not worked out),
  and resumes as after any hazard once all are heard again. While held so, something the other triplets sense
  inside the margin still makes the arm *evade* (below: up the gradient of the sensed clearance, the path
  holding), one IK period at a time: held still, an obstacle that keeps coming hits the arm (a sphere at
  0.1 m/s did, by 5.7 cm, after one triplet fell silent as the arm was evading it); the evasive move is checked
  against the sensed model, in which the silent cone is not. While any triplet is silent the sensed spheres
  grow at ``obstacle_speed`` without their cap (the cap stands for re-sensing, which a blind arm has not): a
  blind, held arm moves away from where what it last saw can have got to. :meth:`Controller.watch` says which
  triplets are fitted (default all).
* *A gap* of more than ``max_gap_periods`` (5) periods between two steps: the drive followed the last
  command's trajectory unsupervised, and braked to rest on it from ``max_gap_periods`` periods after that step
  on (:class:`DriveTrajectory`: a command's trajectory never runs on at its final velocity, which would take a
  drive left alone out of the joint limits); the controller brakes (a Ruckig stop within the limits) from the
  velocity and acceleration that trajectory has now, starting at the measured configuration (within the joint
  limits), and plans again from there once the brake is done (reason code ``step_gap``, ``Command.resync``).
* *Tracking.* ``e = |q_measured - q_commanded(t)|_inf`` (rad, ``Command.tracking_error``) above
  ``tracking_tolerance`` (0.01 rad) re-initialises the followed trajectory at the measured configuration with
  the commanded velocity and acceleration (a Ruckig stop from there) and asks the planner at once
  (``Command.resync``); ``tracking_resyncs`` (3) of them within ``tracking_window`` (1 s) mean the arm does not
  follow: it brakes and holds (reason code ``tracking_lost``) until the window holds fewer.

The controller is never given the world: only readings, its measured
configuration and the declared known geometry.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import numbers
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import ruckig

from planner.core.errors import InvalidSetting, UnknownName
from planner.model.known import KnownGeometry
from planner.planning.executors import StepWindow, make_executor
from planner.planning.history import PoseHistory
from planner.planning.horizon import HorizonCheck
from planner.planning.path_planner import PathPlanner
from planner.planning.profile_table import ProfileTable
from planner.planning.retreat import FastRetreat
from planner.planning.rules import DangerWatch
from planner.planning.settings import DEFAULT_MODE, ControlLimits, ControlSettings, Mode, PlannerSettings, check_mode
from planner.planning.solvers import SolverCache
from planner.planning.status import ControlStatus, FreezeReason, Reason
from planner.planning.worker import (EVADE, FOLLOWING, HOLDING, REPLAN, PlanAnswer, Planning, PlanRequest, brake,
                                     new_ruckig, ruckig_to, snapshot)
from planner.sensing.admission import ReadingGate
from planner.sensing.echo import EchoSensorModel
from planner.sensing.model import SensedModel
from planner.sensing.pipeline import Perception, SensingPipeline
from planner.sensing.readings import TripletReading
from planner.sensing.timing import FirmwareTiming
from planner.sensing.watchdog import TripletWatchdog
from robots.arm import Arm

#: measured configurations the controller remembers (its pose history: 4 s at the default 10 ms period)
HISTORY_LENGTH = 400

#: while frozen, the controller retries the reconfiguration search every this many IK periods (0.5 s)
RETRY_EVERY = 10

_HOLDING = HOLDING


_FOLLOWING = FOLLOWING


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
        compute_s: wall time of the fast step, s (the planning a ``wait=True`` step waited for excluded).
        trajectory: the trajectory the drive follows from now until the next command (absolute time,
            :class:`DriveTrajectory`): a drive whose next command is late keeps following it, and one that has had
            no newer command for ``max_gap_periods`` periods brakes to rest on it.
        planner_latency_s: age of the planner answer adopted in this step (request to adoption, s; nan if none).
        planner_s: wall time this step waited for planning (``wait=True``), s.
        rejected_readings: this step's readings turned away at the door, by reason
            (:class:`planner.sensing.admission.RejectReason` values).
        silent_triplets: the triplets the watchdog finds silent at this step.
        tracking_error: ``|q_measured - q_commanded|_inf`` at this step, rad (0 at the first step and after a gap).
        resync: why the followed trajectory was re-initialised at the measured configuration in this step ("" if
            it was not): a gap between steps, or the tracking error.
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
    trajectory: DriveTrajectory | None = None
    planner_latency_s: float = math.nan
    planner_s: float = 0.0
    rejected_readings: dict[str, int] = field(default_factory=dict)
    silent_triplets: tuple[str, ...] = ()
    tracking_error: float = 0.0
    resync: str = ""


_KEYS = itertools.count(1)


class FollowedTrajectory:
    """A Ruckig trajectory started at the absolute time ``t0`` (s): :meth:`at` samples it at absolute time ``t``
    (before ``t0``: the trajectory ``before`` it when there is one, else its start; after its duration: at rest at
    its end, or going on at its final velocity, as Ruckig extrapolates). A planner's answer is spliced in at its
    due time: ``before`` is what the arm follows until then (the answer starts from its state at ``t0``)."""

    __slots__ = ("_traj", "t0", "before", "key", "prefilled", "table", "_chain")

    def __init__(self, traj: ruckig.Trajectory, t0: float, before: FollowedTrajectory | None = None,
                 key: int | None = None, table: ProfileTable | None = None):
        self._traj, self.t0, self.before = traj, float(t0), before
        #: its profiles as one array (:class:`planner.planning.profile_table.ProfileTable`, read elsewhere: the
        #: courier of a process worker), sampled in compiled code; None: sampled with Ruckig's ``at_time``
        self.table = table
        self._chain = None
        #: its states on the reaction-horizon check's grid from ``t0`` on, computed elsewhere (None: none;
        #: :meth:`planner.planning.horizon.HorizonCheck.grid_states`)
        self.prefilled = None
        #: names the motion (the reaction-horizon check caches its samples under it): a new number for a new
        #: trajectory, the same for :meth:`settled` (the same motion from then on)
        self.key = next(_KEYS) if key is None else key

    @property
    def duration(self) -> float:
        """Duration of the motion from ``t0``, s."""
        return float(self._traj.duration)

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (rad), velocity (rad/s), acceleration (rad/s^2) at absolute time ``t`` (s)."""
        if self.before is not None and t < self.t0:
            return self.before.at(t)
        if self.table is not None:
            return self.table.at(float(t) - self.t0)
        p, v, a = self._traj.at_time(max(0.0, float(t) - self.t0))
        return np.asarray(p, float), np.asarray(v, float), np.asarray(a, float)

    def _state(self, t: float):
        if self.before is not None and t < self.t0:
            return self.before._state(t)
        return self._traj.at_time(max(0.0, t - self.t0))

    def states(self, times) -> tuple[np.ndarray, np.ndarray]:
        """Positions (rad) and velocities (rad/s), each (len(times), nq), at the absolute times ``times`` (s):
        :meth:`at`'s, without the accelerations (the reaction-horizon check samples many)."""
        if self.table is None:
            got = [self._state(float(t)) for t in times]
            return np.array([g[0] for g in got], float), np.array([g[1] for g in got], float)
        times = np.asarray(times, float)
        Q, V = self.table.states(times - self.t0)
        if self.before is not None:
            early = times < self.t0
            if early.any():
                Q[early], V[early] = self.before.states(times[early])
        return Q, V

    def chain(self, t_from: float = -math.inf) -> tuple[np.ndarray, np.ndarray] | None:
        """``(starts, tables)`` for :func:`planner.planning.profile_table.chain_state` at times from ``t_from`` (s)
        on: this trajectory and those ``before`` it that such times reach, newest first (s; (m, n, 49)); None
        when one of them has no :attr:`table`."""
        parts, f = [], self
        while f is not None:
            if f.table is None:
                return None
            parts.append(f)
            if f.t0 <= t_from:
                break
            f = f.before
        if self._chain is None or len(self._chain[0]) != len(parts):
            self._chain = (np.array([p.t0 for p in parts]),
                           np.ascontiguousarray(np.stack([p.table.rows for p in parts])))
        return self._chain

    def settled(self, t: float) -> FollowedTrajectory:
        """The same motion from ``t`` on, without what it no longer needs (the part before ``t0`` once passed)."""
        if self.before is not None and t >= self.t0:
            return FollowedTrajectory(self._traj, self.t0, key=self.key, table=self.table)
        return self


class DriveTrajectory:
    """What a command hands the drive (:attr:`Command.trajectory`): the followed trajectory ``followed`` (a
    :class:`FollowedTrajectory`) until the absolute time ``t_stop`` (s), then the Ruckig stop from its state there
    within ``limits`` (velocity, acceleration, jerk; :class:`ControlLimits`): at rest once the stop is done.

    The controller sets ``t_stop`` to its step's time plus ``max_gap_periods`` periods, the gap after which it
    brakes itself when it comes back: a drive left without a newer command (a stalled controller, a gap between
    steps) brakes to rest within the limits, instead of following the trajectory's extrapolation at its final
    velocity (out of the joint limits, given time). Within ``t_stop`` it is ``followed`` exactly. The stop is
    computed at the first :meth:`at` past ``t_stop`` (one Ruckig calculation; none in normal running)."""

    __slots__ = ("followed", "t_stop", "limits", "_stop")

    def __init__(self, followed: FollowedTrajectory, t_stop: float, limits: ControlLimits):
        self.followed, self.t_stop, self.limits = followed, float(t_stop), limits
        self._stop: ruckig.Trajectory | None = None

    @property
    def before(self) -> FollowedTrajectory | None:
        """The followed trajectory's own ``before`` (what the arm follows until a spliced answer's due time)."""
        return self.followed.before

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (rad), velocity (rad/s), acceleration (rad/s^2) at absolute time ``t`` (s)."""
        if t <= self.t_stop:
            return self.followed.at(t)
        if self._stop is None:
            q, dq, ddq = self.followed.at(self.t_stop)
            otg, inp = new_ruckig(self.limits)
            self._stop = brake(otg, inp, _State(q, dq, ddq))
        p, v, a = self._stop.at_time(float(t) - self.t_stop)
        return np.asarray(p, float), np.asarray(v, float), np.asarray(a, float)


@dataclass
class ControlStats:
    """What the controller's planning did over a run (cumulative since :meth:`Controller.reset`).

    Attributes:
        requests: planning requests made by the fast loop.
        adopted: answers the fast loop adopted (they passed its check against the latest sensed model).
        stale: answers dropped because they came too late or were planned from a state no longer followed (and
            requests the worker skipped for a newer one).
        rejected: answers that failed the fast loop's check against the latest sensed model.
        planner_latency_s: for every answer received, the time from its request to its arrival, s.
        hazards: valid answers that found no safe trajectory (the arm holds).
        brakes: times the fast loop braked on its own (its horizon check failed, or the planner was overdue).
        rejected_readings: readings turned away at the door, by reason.
        gaps: steps that came more than ``max_gap_periods`` periods after the previous one.
        resyncs: re-initialisations at the measured configuration for the tracking error.
        silent: steps with a silent triplet.
        recoveries: global recoveries completed (the path resumed at a recovery's goal).
        deferred: times an answer was left for a later step (``ControlSettings.adoption_budget``).
        retreats: retreats the fast loop made on its own while the planner's answer was late
            (:mod:`planner.planning.retreat`).
    """

    requests: int = 0
    adopted: int = 0
    stale: int = 0
    rejected: int = 0
    planner_latency_s: list[float] = field(default_factory=list)
    hazards: int = 0
    brakes: int = 0
    rejected_readings: dict[str, int] = field(default_factory=dict)
    gaps: int = 0
    resyncs: int = 0
    silent: int = 0
    recoveries: int = 0
    deferred: int = 0
    retreats: int = 0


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
        executor: ``f(planning) -> executor`` (:mod:`planner.planning.executors`) to run the planning elsewhere
            than ``control.worker`` says (a test double).

    With a thread worker, the planner (:attr:`planner`) is the worker's while steps run: do not call it meanwhile.
    """

    def __init__(self, arm: Arm, path, *, mode: Mode | str = DEFAULT_MODE, limits: ControlLimits | None = None,
                 settings: PlannerSettings | None = None, control: ControlSettings | None = None,
                 known: KnownGeometry | None = None, sensor: EchoSensorModel | None = None,
                 timing: FirmwareTiming | None = None, solvers: SolverCache | None = None,
                 executor: Callable[[Planning], object] | None = None):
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
        #: the fast loop's own copy of the arm (its own Pinocchio data: a planner thread uses the other)
        self._arm = dataclasses.replace(arm, data=arm.model.createData())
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
        #: a request is due this long after it is made (one IK period, in whole control periods), s
        self.deadline = max(1, round(c.ik_period / c.period)) * c.period
        self.planning = Planning(self.planner, self.limits, c)
        self.executor = (executor or (lambda p: make_executor(c.worker, p)))(self.planning)
        self.horizon = HorizonCheck(self._arm, self.settings, self.known, self.limits, c.period, self.max_step)
        #: the fast loop's own retreat while the planner's answer is late (module docstring, *retreat*)
        self.retreat = FastRetreat(self.horizon, self.rules, c, self.limits, self.max_step)
        self._otg, self._inp = new_ruckig(self.limits)
        if hasattr(self.executor, "prepare"):
            # a worker's courier rebuilds each answer's Ruckig trajectory as it arrives, outside the steps (the
            # same deterministic calculation as _receive's, with Ruckig objects of its own), and samples it on the
            # reaction-horizon check's grid over the longest horizon from its due time (the same numbers as the
            # check would compute)
            otg, inp, vmax = *new_ruckig(self.limits), self.limits.velocity
            span = self.horizon.h_max + 2 * c.period

            def prepare(req, a):
                traj = ruckig_to(otg, inp, req, a.goal, a.v_goal, a.scale, vmax)
                if traj is None:
                    return None, None, None
                table = ProfileTable.of(traj)
                return traj, self.horizon.grid_states(FollowedTrajectory(traj, a.t_due, key=-1, table=table),
                                                      a.t_due, a.t_due + span), table

            self.executor.prepare = prepare
        window = getattr(self.executor, "quiet", None)
        if isinstance(window, StepWindow):  # the courier's work kept out of the next step too
            window.period = c.period
        self._lower = np.asarray(arm.limits.lower, float)
        self._upper = np.asarray(arm.limits.upper, float)
        #: the door of the readings (module docstring): older than the pose history they cannot be placed
        #: (a short echo, nearer than the sensor's minimum range, is kept as measured: the nearer, the safer)
        self.gate = ReadingGate(arm.sensor_frames, self.sensor, horizon_s=(HISTORY_LENGTH - 1) * c.period,
                                raise_short=False)
        self.watch(arm.sensor_frames)
        self.reset()

    def watch(self, frames) -> None:
        """Watch the triplets ``frames`` (default: all of the arm's; :attr:`ControlSettings.watchdog_cycles`): one
        of them not heard for the watchdog's timeout brakes and holds the arm until it is heard again. A run with
        only some triplets fitted (the others never read) watches those. Restarts the watchdog's clock."""
        frames = tuple(frames)
        for f in frames:
            if f not in self.arm.sensor_frames:
                raise UnknownName(f"{f!r} is not a triplet frame of {self.arm.name}")
        c = self.control
        on = c.watchdog_cycles is not None and self.pipeline is not None and self.mode != "free" and frames
        self.watchdog = TripletWatchdog(frames, self.timing, missed_cycles=c.watchdog_cycles) if on else None

    @classmethod
    def for_scenario(cls, scenario, *, mode: Mode | str = DEFAULT_MODE, control: ControlSettings | None = None,
                     limits: ControlLimits | None = None, timing: FirmwareTiming | None = None,
                     solvers: SolverCache | None = None, executor=None) -> Controller:
        """A controller for ``scenario``: its arm, path, settings, known geometry and sensor model.

        The scenario's true scene is not handed over (the controller knows only its readings and the
        known geometry); any object with the attributes ``arm``, ``path``, ``settings``, ``known`` and
        ``sensor`` will do.
        """
        return cls(scenario.arm, scenario.path, mode=mode, limits=limits, settings=scenario.settings,
                   control=control, known=scenario.known, sensor=scenario.sensor, timing=timing,
                   solvers=solvers, executor=executor)

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the start of the path, nothing sensed (answers still in flight will be ignored)."""
        self.s = float(self.path.start)
        self.status = ControlStatus.MOVING
        self.reason = ""
        self._state: _State | None = None
        self._traj: FollowedTrajectory | None = None
        self._version = 0
        self._valid_until = math.inf
        self._pending: dict[int, tuple[PlanRequest, float]] = {}
        #: answers left for a later step (adoption_budget), with when they arrived (perf_counter, s)
        self._deferred: list[tuple[PlanAnswer, float]] = []
        self._waited_s = 0.0  # the planning the current step waited for (wait=True), s
        #: how long after its time the current step's command takes effect, s (module docstring, *committed*)
        self._commit = 0.0
        self._next_id = getattr(self, "_next_id", 0)
        self._goal: np.ndarray | None = None
        self._t_ik = -math.inf
        self._k_prev = 0
        self._active = np.zeros((0, 3))
        self._danger = DangerWatch(self.rules)
        self._ik_hazard = ""
        self._hold_until = -math.inf
        self._evading_until = -math.inf
        #: when the last answer that was not stale arrived (controller time, s); the fast loop's retreat follows
        self._heard_t = -math.inf
        self._hazard_since: float | None = None
        self._clear_since: float | None = None
        self._resume_t: float | None = None
        self._history = PoseHistory(self.arm.nq, HISTORY_LENGTH)
        self._chain_key: bytes | None = None
        self._chain_pts: np.ndarray | None = None
        self._t_last: float | None = None
        self.last_perception: Perception | None = None
        self.last_check = None
        #: the adoption check of this step: (trajectory key, time, horizon), its result in last_check
        self._adoption_check: tuple | None = None
        self.stats = ControlStats()
        self._last_cmd: _State | None = None
        self._last_drive: DriveTrajectory | None = None  # the last command's trajectory for the drive
        self._resync_times: deque[float] = deque()
        if getattr(self, "watchdog", None) is not None:
            self.watchdog = TripletWatchdog(self.watchdog.frames, self.timing,
                                            missed_cycles=self.control.watchdog_cycles)
        if self.pipeline is not None:
            self.pipeline.reset()
            self._inflate()
        if getattr(self, "planning", None) is not None:
            self.planning.recovery = None  # (a process worker's copy starts none: it is forked at start_worker)

    def _inflate(self) -> None:
        if self.pipeline is not None:
            m, c = self.pipeline.model, self.control
            m.inflation_rate = float(c.obstacle_speed)
            m.inflation_offset = float(self.timing.worst_cycle_s)
            # a sphere grows for at most forget_after; one beside the arm is kept until seen free
            self._inflation_cap = float(c.obstacle_speed) * (c.forget_after + self.timing.worst_cycle_s)
            m.inflation_cap = self._inflation_cap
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

    def start_worker(self) -> None:
        """Start the planner worker now, before the first control period (a real-time loop calls it before its
        clock starts); without it the first request starts the worker inside its step. An executor without a
        ``start`` (a custom one) starts as it does. The planner's solvers are built first
        (:meth:`planner.planning.path_planner.PathPlanner.prepare`: no planning on the clock builds one)."""
        self.planner.prepare()
        start = getattr(self.executor, "start", None)
        if start is not None:
            start()

    @property
    def started(self) -> bool:
        """The arm has been taken (by :meth:`begin` or a step) since construction or :meth:`reset`."""
        return self._state is not None

    def begin(self, t: float, q_measured: np.ndarray) -> None:
        """Take the arm at rest where it is measured, ``q_measured`` (rad) at time ``t`` (s), before the first
        step: the trajectory it holds (one Ruckig calculation) and one reaction-horizon check of it, the first
        step's own set-up. A real-time loop calls it before its clock starts, after :meth:`start_worker`; without
        it the first step does the same (the same decisions either way).

        Raises:
            InvalidSetting: ``q_measured`` not ``nq`` finite angles, ``t`` not a finite number of seconds, or a
                step already taken (:meth:`reset` first).
        """
        t, q_measured = self._validated(t, q_measured)
        if self._t_last is not None or self._state is not None:
            raise InvalidSetting("begin() comes before the first step (reset() to start again)")
        self._take_at_rest(t, q_measured)
        self.horizon.check(self._traj, self._traj.key, t, self.model)

    def _validated(self, t, q_measured) -> tuple[float, np.ndarray]:
        """``(t, q_measured)`` as a float and an array, or :class:`InvalidSetting` (:meth:`step`'s Raises)."""
        nq = self._arm.nq
        try:
            q_measured = np.asarray(q_measured, float)
        except (TypeError, ValueError):
            raise InvalidSetting(f"q_measured must be {nq} finite joint angles in rad, got {q_measured!r}") \
                from None
        if q_measured.shape != (nq,) or not np.all(np.isfinite(q_measured)):
            raise InvalidSetting(f"q_measured must be {nq} finite joint angles in rad, got {q_measured!r}")
        if isinstance(t, bool) or not isinstance(t, numbers.Real) or not math.isfinite(float(t)):
            raise InvalidSetting(f"time must be a finite number of seconds, got {t!r}")
        return float(t), q_measured

    def _take_at_rest(self, t: float, q_measured: np.ndarray) -> None:
        """The followed trajectory: at rest at ``q_measured`` (rad) from ``t`` (s)."""
        nv = self._arm.nv
        self._state = _State(q_measured.copy(), np.zeros(nv), np.zeros(nv))
        rest = ruckig_to(self._otg, self._inp, self._state, q_measured, np.zeros(nv), 1.0, self.limits.velocity)
        self._traj = FollowedTrajectory(rest, t)
        self._version += 1
        self._valid_until = math.inf
        self._goal = None

    def close(self) -> None:
        """Stop the planner worker (thread or process); idempotent."""
        self.executor.close()

    def __enter__(self) -> Controller:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ helpers
    def _fire_times(self, readings: Sequence[TripletReading]) -> np.ndarray:
        """When the middle sensor B of each reading fired (the board's timing: ``t_B = t_line - line - sensor(C) -
        sensor(B)``), s."""
        tm = self.timing
        return np.array([r.t - (tm.line_us + tm.sensor_us(r.echo_us[2]) + tm.sensor_us(r.echo_us[1])) * 1e-6
                         for r in readings])

    def _sense(self, t: float, q: np.ndarray, readings: Sequence[TripletReading]) -> None:
        if self.pipeline is None or self.mode == "free" or not readings:
            return
        arm = self._arm
        # (every reading names one of the arm's triplets: the gate let it in); a frame's readings of this step are interpreted at the placement of its last one (the last wins)
        last = {r.frame: i for i, r in enumerate(readings)}
        frames = list(last)
        poses = self._history.at(self._fire_times([readings[last[f]] for f in frames]))
        placements = {f: arm.frame_placements(poses[k], (f,))[f] for k, f in enumerate(frames)}
        per = self.pipeline.sense_arm(arm, q, readings, approach_sign=self.direction, t=t,
                                      placements=placements, may_create=self.rules.creator(self.direction),
                                      chain_points=self._chain_points(q))
        self.last_perception = per
        self._active = per.critical_points
        self._danger.update(per.observations)

    def _sensed_within_margin(self, q: np.ndarray) -> bool:
        """Something in the sensed model is within the planner's ``margin`` (m) of the arm at ``q`` (rad)."""
        if self.model is None or len(self.model) == 0:
            return False
        return bool(self.model.clearance(self._chain_points(q), self._arm.link_radius) < self.settings.margin)

    def _chain_points(self, q: np.ndarray) -> np.ndarray:
        """:meth:`Arm.chain_points` of ``q`` (rad) from the planar chain's compiled closed form (the reaction-horizon
        check's, checked against Pinocchio), remembered for the last configuration asked (the next step's measured
        configuration is, with perfect tracking, this step's command)."""
        key = q.tobytes()
        if self._chain_key != key:
            self._chain_key, self._chain_pts = key, self.horizon.chain.points(q)[0]
        return self._chain_pts

    def _fast_horizon(self, t: float, dq: np.ndarray, valid_until: float) -> float:
        """The horizon (s) of the fast loop's own check at ``t`` (s) with the velocity ``dq`` (rad/s): the reaction
        horizon, but not past ``valid_until``, what the planner checked (the arm brakes there)."""
        return min(self.horizon.horizon(dq), max(self.control.period, valid_until - t))

    def _sample(self, t: float) -> _State:
        return _State(*self._traj.at(t))

    def _at_rest(self, st: _State) -> bool:
        return bool(np.max(np.abs(st.dq)) <= self.control.rest_speed)

    # ------------------------------------------------------------------ planning requests and answers
    def _may_request(self, t: float, wait: bool) -> bool:
        """A new request may go out: the clock waits, or no request is in flight that can still be used."""
        return wait or all(r.t_due < t + self._commit - 1e-9 for r, _ in self._pending.values())

    def _ask(self, kind: str, t: float, st: _State, at_end: bool, wait: bool) -> PlanAnswer | None:
        """:meth:`_send`; with ``wait`` the time it took is the planning the step waited for (``_waited_s``, left
        out of the fast step's time). Sending a request without waiting is the fast step's own work."""
        w0 = time.perf_counter()
        try:
            return self._send(kind, t, st, at_end, wait)
        finally:
            if wait:
                self._waited_s += time.perf_counter() - w0

    def _ask_ahead(self, t: float, st: _State, at_end: bool) -> None:
        """On the real clock, while an evasive move runs and the danger it answers is still there: the next evasion
        is asked for now, due when this IK period ends, as a step whose clock waits asks for it then (and uses it
        at once): its answer arrives in time to follow on from this one."""
        self._t_ik = float(t)
        self._ask(EVADE, t, st, at_end, False)

    def _send(self, kind: str, t: float, st: _State, at_end: bool, wait: bool) -> PlanAnswer | None:
        """Send a request (module docstring); with ``wait``, the answer (planned from now, with the live model).

        A waited request is planned in this thread by :attr:`planning` (with a thread worker, by the worker, which
        shares it); with a process worker the child's planner and this one then keep states of their own (the
        frozen-retry count, the solvers' warm starts), each deterministic."""
        t_due = float(t) if wait else float(t) + self.deadline
        due = st if wait else self._sample(t_due)
        model = self.model if wait else snapshot(self.model, t_due)
        self._next_id += 1
        req = PlanRequest(self._next_id, kind, float(t), t_due, due.q.copy(), due.dq.copy(), due.ddq.copy(),
                          self._version, float(self.s), bool(at_end), self.status,
                          None if self._goal is None else self._goal.copy(), int(self._k_prev),
                          np.array(self._active, float).reshape(-1, 3), model,
                          None if wait else self.control.planning_share * (t_due - float(t)))
        self._pending[req.id] = (req, time.perf_counter())
        self.stats.requests += 1
        if not wait:
            self.executor.submit(req)
            return None
        if getattr(self.executor, "kind", "") != "thread":
            # planned here (a forked worker has a copy of the planner of its own; the inline one is this one)
            return self.planning.plan(req)
        # a thread worker shares this planner: it plans, and the step waits
        self.executor.submit(req)
        ans, others = self.executor.wait(req.id)
        for a in others:
            self._receive(a, t, check=True)
        return ans

    def _receive(self, a: PlanAnswer, t: float, *, check: bool, arrived: float | None = None) -> bool:
        """Take one answer at time ``t``: drop it if stale, keep its hazard, or rebuild, check (``check``: against
        the latest sensed model over the reaction horizon) and adopt its trajectory. Returns whether adopted.
        ``arrived``: when the fast loop first saw it (``time.perf_counter()``; default now), for its latency."""
        take = getattr(self.executor, "take_prepared", None)
        got = take(a.id) if take is not None else None  # the courier's Ruckig trajectory of it (taken in any case)
        pend = self._pending.pop(a.id, None)
        if pend is None:  # an answer to a request from before a reset
            return False
        req, sent = pend
        age = (time.perf_counter() if arrived is None else arrived) - sent
        self.stats.planner_latency_s.append(age)
        if a.skipped or a.version != self._version or a.t_due < t + self._commit - 1e-9:
            self.stats.stale += 1
            return False
        self._heard_t = float(t)
        if not a.has_trajectory:
            self.stats.hazards += 1
            if req.kind == REPLAN:
                self._ik_hazard = a.hazard
            return False
        traj, grid, table = got[0] if got else (ruckig_to(self._otg, self._inp, req, a.goal, a.v_goal, a.scale,
                                                          self.limits.velocity), None, None)
        if traj is None:
            self.stats.rejected += 1
            return False
        new = FollowedTrajectory(traj, a.t_due, self._traj if a.t_due > t else None, table=table)
        new.prefilled = grid
        if check:
            h = min((a.t_due - t) + self.horizon.horizon(req.dq), a.t_due - t + a.horizon)
            if self._state is not None:
                # and over what this step's own check of it asks (from the velocity now: the arm may be slowing
                # down to the request's state), so that check is this one (the step does not check twice)
                h = max(h, self._fast_horizon(t, self._state.dq, a.t_due + a.horizon))
            res = self.horizon.check(new, new.key, t, self.model, horizon=h)
            self.last_check = res
            if not res.ok:
                self.stats.rejected += 1
                return False
            self._adoption_check = (new.key, t, res.horizon)
        self.stats.adopted += 1
        self._adopted_age = age
        self._traj = new
        self._version += 1
        self._valid_until = a.t_due + a.horizon
        if a.evasion:
            # the path holds while evading, and for resume_after after the last evasive move
            self._hold_until = a.t_due + max(self.control.ik_period, self.control.resume_after)
            self._evading_until = a.t_due + self.control.ik_period - 1e-9
            self.status = ControlStatus.AVOIDING
            self.reason = a.reason
        else:
            self._goal, self._k_prev = a.goal, a.k
            self.reason = ""
            if a.resume_s is not None:  # the end of a global recovery: the path goes on from where its goal is
                self.s = float(a.resume_s)
                self.stats.recoveries += 1
            if a.status is not None and self.status in _FOLLOWING:
                self.status = a.status
        if req.kind == REPLAN:
            self._ik_hazard = ""
        return True

    # ------------------------------------------------------------------ the step
    def step(self, t: float, q_measured: np.ndarray, readings: Sequence[TripletReading] = (), *,
             wait: bool = False) -> Command:
        """One control period (module docstring): the command for time ``t + period``.

        ``wait``: the planning this step asks for is done before the step returns and used in it (a simulation
        whose clock stands still while the controller thinks: deterministic, for tests). Otherwise it goes to the
        worker, and its answer is used in a later step (with ``worker="inline"`` every step waits).

        ``readings`` may hold anything: what is not an admissible reading is counted and dropped (module
        docstring, *at the door*; None: no readings).

        Raises:
            InvalidSetting: ``q_measured`` not ``nq`` finite angles; ``t`` not a finite number of seconds, or not
                later than the previous step's.
        """
        t0 = time.perf_counter()
        wait = bool(wait) or getattr(self.executor, "kind", "") == "inline"
        # a worker's courier (planner.planning.executors.ProcessExecutor) pickles and unpickles outside the steps:
        # the step holds its lock (a step that waits for its planning does not: the courier brings the answer)
        quiet = None if wait else getattr(self.executor, "quiet", None)
        if quiet is None:
            return self._step(t0, t, q_measured, readings, wait)
        with quiet:
            return self._step(t0, t, q_measured, readings, wait)

    def _step(self, t0: float, t: float, q_measured, readings, wait: bool) -> Command:
        """:meth:`step` from ``t0`` (``time.perf_counter()`` when it was called: the step's time counts from
        there, whatever it waited for)."""
        self._waited_s = 0.0
        c, arm = self.control, self._arm
        # on the real clock the command takes effect at the step's deadline; until then the arm does what the
        # previous command said (module docstring, *committed*)
        self._commit = 0.0 if wait else c.period
        t, q_measured = self._validated(t, q_measured)
        if self._t_last is not None and not t > self._t_last:
            raise InvalidSetting(f"time must increase: {t!r} after {self._t_last!r}")
        gap = self._t_last is not None and t - self._t_last > c.max_gap_periods * c.period + 1e-9
        gap_s = 0.0 if self._t_last is None else t - self._t_last
        self._t_last = t
        self._history.append(t, q_measured)
        # the door: every reading checked, the rejected counted (never raises)
        admitted, bad = self.gate.admit(() if readings is None else readings, t)
        rejected = {str(k.value): int(v) for k, v in bad.items()}
        for k, v in rejected.items():
            self.stats.rejected_readings[k] = self.stats.rejected_readings.get(k, 0) + v
        silent: tuple[str, ...] = ()
        if self.watchdog is not None:
            self.watchdog.heard([r.frame for r in admitted if r.frame in self.watchdog.frames], t)
            silent = self.watchdog.silent(t)
            if self.model is not None and self.control.obstacle_speed > 0:
                # the cap stands for re-sensing; with triplets silent what was seen may have come on at the
                # declared speed all the while: the spheres grow without cap until every triplet is heard again
                self.model.inflation_cap = math.inf if silent else self._inflation_cap
        resync, tracking = "", 0.0
        if self._state is None:  # the arm is taken at rest where it is measured
            self._take_at_rest(t, q_measured)
        elif gap:
            # the drive followed the last command's trajectory unsupervised (braking on it after max_gap_periods):
            # brake from the velocity and acceleration it has there now, starting where the arm is measured, and
            # plan again from there
            if self._last_drive is not None:
                _, dq_now, ddq_now = self._last_drive.at(t)
            else:
                last = self._last_cmd or self._sample(t)
                dq_now, ddq_now = last.dq, last.ddq
            self._state = _State(np.clip(q_measured, self._lower, self._upper), np.array(dq_now, float),
                                 np.array(ddq_now, float))
            self._freeze(t, self._state)
            self._goal = self._state.q.copy()
            self.stats.gaps += 1
            resync = (f"a gap of {gap_s:.3f} s between steps (more than {c.max_gap_periods:g} periods): braking from "
                      "the measured configuration")
        else:
            # the trajectory continues from the commanded state at t, if the arm follows it
            self._traj = self._traj.settled(t)
            self._state = self._sample(t)
            tracking = float(np.max(np.abs(q_measured - self._state.q)))
            if tracking > c.tracking_tolerance:
                resync = self._resync(t, q_measured, tracking)
        st = self._state
        while self._resync_times and self._resync_times[0] < t - c.tracking_window:
            self._resync_times.popleft()
        if self.model is not None:
            self.model.advance(t)
        self._sense(t, q_measured, admitted)
        end = float(self.path.stop)
        at_end = (self.s - end) * self.direction >= -1e-12
        self._adopted_age = math.nan
        if not wait:
            now = time.perf_counter()
            got = self._deferred + [(a, now) for a in self.executor.poll()]
            self._deferred = []
            # a step that has run adoption_budget already leaves an answer whose trajectory starts later than
            # the next step to a later step (its trajectory is spliced in at its due time either way; it is then
            # checked against a newer model): the slowest steps no longer add an adoption's check to the sensing
            # of many readings
            busy = now - t0 > c.adoption_budget
            for a, arrived in got:
                if busy and a.has_trajectory and a.id in self._pending and \
                        a.t_due > t + c.period + self._commit + 1e-9:
                    self._deferred.append((a, arrived))
                    self.stats.deferred += 1
                    continue
                self._receive(a, t, check=True, arrived=arrived)

        due = t - self._t_ik >= c.ik_period - 1e-9
        # an evasive move runs until the next IK period; on the real clock, until the answer to the request sent
        # while it ran is due (freezing in the meantime would make that answer stale: the arm would evade every
        # other IK period, at half the speed, against an obstacle that keeps coming); the fast check below still
        # holds the move to the latest model
        evading = t < self._evading_until or (not wait and any(
            r.t_request < self._evading_until <= r.t_due and r.t_due >= t for r, _ in self._pending.values()))
        forced = ""
        if silent:
            self.stats.silent += 1
            forced = Reason(FreezeReason.SILENT_TRIPLETS,
                            f"silent triplets {', '.join(silent)}: not heard for more than "
                            f"{self.watchdog.timeout_s:.2f} s, their cones unknown")
        elif len(self._resync_times) >= c.tracking_resyncs:
            forced = Reason(FreezeReason.TRACKING_LOST,
                            f"tracking lost: {len(self._resync_times)} re-initialisations at the measured "
                            f"configuration within {c.tracking_window:g} s (error {tracking:.4f} rad, tolerance "
                            f"{c.tracking_tolerance:g} rad)")
        elif gap:
            forced = Reason(FreezeReason.STEP_GAP, resync)
        if forced:
            # the arm brakes and holds, and nothing is planned, until the cause is gone; but a held arm with silent
            # triplets still moves away from what the others sense inside the margin (it may be coming at it)
            hazard = forced
            if silent and not gap and len(self._resync_times) < c.tracking_resyncs:
                if evading:
                    hazard = ""
                    if not wait and due and self._may_request(t, wait) and self._sensed_within_margin(st.q):
                        self._ask_ahead(t, st, at_end)
                elif due and self._may_request(t, wait) and self._sensed_within_margin(st.q):
                    self._t_ik = float(t)
                    a = self._ask(EVADE, t, st, at_end, wait)
                    if a is not None and self._receive(a, t, check=False) and a.evasion:
                        hazard = ""
        elif self._danger and evading:
            hazard = ""
            if not wait and due and self._may_request(t, wait):
                self._ask_ahead(t, st, at_end)
        elif self._danger:
            hazard = self._danger.reason
            if due and self._may_request(t, wait):
                # a large surface close: no path motion, but the arm still moves away from what it senses
                # (the surface may be coming at it)
                self._t_ik = float(t)
                a = self._ask(EVADE, t, st, at_end, wait)
                if a is not None and self._receive(a, t, check=False) and a.evasion:
                    hazard = ""
        elif due and self._may_request(t, wait):
            self._t_ik = float(t)
            a = self._ask(REPLAN, t, st, at_end, wait)
            if a is not None:
                self._receive(a, t, check=False)
            hazard = self._ik_hazard
        else:
            hazard = self._ik_hazard
        if not hazard and self.status not in _HOLDING:
            # the fast loop's own check of what it follows (module docstring)
            if t + c.period > self._valid_until + 1e-9 and not self._at_rest(st):
                hazard = "the planner's answer is overdue"
            else:
                h = self._fast_horizon(t, st.dq, self._valid_until)
                done = self._adoption_check
                if done is not None and done[0] == self._traj.key and done[1] == t and done[2] >= h:
                    res = self.last_check  # adopted in this step after the same check over as long (docstring)
                else:
                    res = self.horizon.check(self._traj, self._traj.key, t, self.model, horizon=h)
                self.last_check = res
                if not res.ok:
                    hazard = res.reason
            if hazard:
                self._ik_hazard = hazard
                self.stats.brakes += 1
        retreat_from = self._may_retreat(t, wait, gap)
        if retreat_from is not None and self._retreat(t, retreat_from):
            hazard = ""
        if hazard:
            self.reason = hazard
            self._clear_since = None
            if self.status not in _HOLDING:
                self._brake(t)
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
        sc = self.model.clearance(self._chain_points(nxt.q), arm.link_radius) if self.model is not None else math.inf
        self._last_cmd = nxt
        self._last_drive = DriveTrajectory(self._traj, t + c.max_gap_periods * c.period, self.limits)
        return Command(float(t + c.period), nxt.q, nxt.dq, nxt.ddq, self.status, self.s, self.reason,
                       len(self._active), sc, 0 if self.model is None else len(self.model),
                       None if self._goal is None else self._goal.copy(), time.perf_counter() - t0 - self._waited_s,
                       self._last_drive, self._adopted_age, self._waited_s, rejected, silent, tracking, resync)

    def _resync(self, t: float, q_measured: np.ndarray, error: float) -> str:
        """The arm is ``error`` rad (inf-norm) off its command: re-initialise the followed trajectory at the measured
        configuration (within the joint limits) with the commanded velocity and acceleration (a Ruckig stop from
        there, within the limits), and plan from it at once. Returns the report."""
        st = self._state
        self._state = _State(np.clip(q_measured, self._lower, self._upper), st.dq.copy(), st.ddq.copy())
        self._traj = FollowedTrajectory(brake(self._otg, self._inp, self._state), t)
        self._version += 1
        self._valid_until = math.inf
        self._t_ik = -math.inf  # a request now, from the measured state
        if self._goal is not None and self.status in _HOLDING:
            self._goal = self._state.q.copy()
        self._resync_times.append(t)
        self.stats.resyncs += 1
        return (f"tracking error {error:.4f} rad > {self.control.tracking_tolerance:g} rad: re-planned from the "
                "measured configuration")

    def _may_retreat(self, t: float, wait: bool, gap: bool) -> _State | None:
        """The fast loop may retreat on its own at ``t`` (module docstring, *retreat*): on the real clock, with
        something sensed, no evasive move begun within the last IK period, no gap and the tracking not lost, the
        planner late (a request's answer overdue, or no answer that was not stale for a deadline and an IK
        period), and something sensed within the margin of the pose where the command takes effect: the followed
        state there, where the retreat starts (None: no retreat)."""
        c = self.control
        if wait or gap or self.model is None or len(self.model) == 0 or t < self._evading_until:
            return None
        if len(self._resync_times) >= c.tracking_resyncs:
            return None
        overdue = any(r.t_due < t + self._commit - 1e-9 for r, _ in self._pending.values())
        if not (overdue or t - self._heard_t > self.deadline + c.ik_period + 1e-9):
            return None
        st = self._sample(t + self._commit)
        return st if self._sensed_within_margin(st.q) else None

    def _retreat(self, t: float, st: _State) -> bool:
        """Retreat (:class:`planner.planning.retreat.FastRetreat`) from ``st``, the followed state where the command
        takes effect, if the move passes the fast loop's check over its whole length from ``t`` (s): then it is
        followed (status ``avoiding``, the path held as after an evasion) and True."""
        c = self.control
        t_b = t + self._commit
        mv = self.retreat.plan(st, self.model)
        if mv is None:
            return False
        new = FollowedTrajectory(mv.trajectory, t_b, self._traj if t_b > t else None)
        res = self.horizon.check(new, new.key, t, self.model, horizon=(t_b - t) + mv.trajectory.duration)
        self.last_check = res
        if not res.ok:
            return False
        self._traj = new
        self._version += 1
        self._valid_until = t_b + mv.trajectory.duration
        self._hold_until = t_b + max(c.ik_period, c.resume_after)
        self._evading_until = t_b + c.ik_period - 1e-9
        self._ik_hazard = ""
        self.status = ControlStatus.AVOIDING
        self.reason = (f"retreating: sensed clearance {mv.sensed_now:.3f} m, the planner's answer late (the fast "
                       "loop's own move)")
        self.stats.retreats += 1
        return True

    def _brake(self, t: float) -> None:
        """The fast loop brakes at ``t`` (s): a Ruckig stop within the limits from the followed trajectory's state
        where the command takes effect (``t``, or on the real clock ``t + period``; the trajectory followed until
        then), and holds."""
        if self._commit <= 0.0:
            self._freeze(t, self._state)
            return
        t_b = t + self._commit
        self._freeze(t_b, self._sample(t_b), before=self._traj)

    def _freeze(self, t: float, st: _State, before: FollowedTrajectory | None = None) -> None:
        """A Ruckig stop from the state ``st`` at ``t`` (s) (``before``: what the arm follows until then), and hold."""
        self._traj = FollowedTrajectory(brake(self._otg, self._inp, st), t, before)
        self._version += 1
        self._valid_until = math.inf
        self.status = ControlStatus.FROZEN if self._at_rest(st) else ControlStatus.FREEZING
        self._goal = st.q.copy() if self._goal is None else self._goal


__all__ = ["RETRY_EVERY", "Command", "ControlStats", "Controller", "DriveTrajectory", "FollowedTrajectory"]
