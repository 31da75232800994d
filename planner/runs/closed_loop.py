"""Closed loops: the controller against a simulated world, with simulated or board-in-the-loop sensing.

:func:`simulate` runs a :class:`planner.planning.controller.Controller` every control
period ``dt`` against a :class:`planner.world.echoes.TimedEchoSimulator` of a
:class:`planner.world.truth.World` (or any source of readings with ``poll(t, q)``,
a real board's among them). Tracking is perfect: the arm is where the drive's
last command puts it (position, velocity and acceleration). The world is read
only by the simulator and the scorer (the true clearance at every period, coal
plus the floor, scored after the run).

Two clocks (:class:`Clock`):

* ``wall`` (the default): a real-time scheduler (:class:`RealTimeScheduler`).
  Period ``k`` starts at the wall time ``T0 + k dt``; the world and the
  obstacles move with the wall clock while the controller computes. The plant
  at ``t_k = k dt`` is the last command received *before* ``t_k``, sampled
  there: ``q(t_k) = traj.at(t_k)`` (:attr:`planner.planning.controller.Command.trajectory`,
  what a drive follows until its next command). A step that returns after
  ``t_{k+1}`` is a **deadline miss**: the periods it overran are skipped (no
  step; the drive goes on following the older trajectory, and the recorded
  rows there are that trajectory), its command is adopted from its arrival
  on, and the next step is called at the first period boundary after it. A
  simulated world (the plant, the echoes complete by ``t_k``) is computed in
  the slack before the boundary, as the real world moves alongside the
  controller; when that simulation is not done by the boundary the step starts
  late, and the row says so (``overrun``: the harness's, not a deadline miss, unless the step itself took more
  than a period).
  Boards in real time and a port (:func:`is_live`) are read at the boundary.
* ``lockstep``: the clock stands still while the controller computes
  (``step(..., wait=True)``: the planning a step asks for is done before it
  returns); deterministic, for tests and the paper's numbers. Nothing is ever
  late; a step whose wall time exceeds ``dt`` is counted as a deadline miss it
  would have been on a real clock.

Every run records, per period, whether a step ran there (``stepped``) and
whether it was late (``late``), the step's wall time, the scheduler's lateness
in starting it (``jitter_s``, wall clock), and the planner's answers over the
run; :func:`planner.evaluation.metrics.realtime_metrics` turns these into the
numbers of ``run.info`` (deadline misses, step latency median / p99 / p99.9 /
max, planner latency, stale and rejected answers, scheduler jitter).

:func:`simulate_hil` closes the same loop through the firmware itself: one
simulated Uno per triplet (:class:`planner.world.board.LiveBoards`, live
lock-step mode) asks for every echo at its board time and the controller gets
the boards' frames at the first control period after each line is out. It is
lock-step only.
"""

from __future__ import annotations

import gc
import math
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from tqdm.auto import tqdm

from planner.core.errors import InvalidSetting
from planner.evaluation.metrics import deadline_missed, plant_metrics, realtime_metrics
from planner.planning.controller import Command, Controller
from planner.planning.executors import fast_loop_priority
from planner.sensing.echo import SensorTriplet
from planner.sensing.readings import TripletReading
from planner.world.board import LiveBoards, Query, board_frames
from planner.world.echoes import bounding_sphere, true_range
from planner.world.faults import StepGap, skip_source
from planner.world.realtime_boards import DEFAULT_HANG_S, RealTimeBoards


class Clock(StrEnum):
    """The clock of a closed loop (module docstring); each member equals its string value."""

    #: the world moves with the wall clock while the controller computes; a real-time scheduler calls it
    WALL = "wall"
    #: the clock stands still while the controller computes (deterministic)
    LOCKSTEP = "lockstep"


#: the clocks, by name
CLOCKS = tuple(c.value for c in Clock)


def check_clock(clock: Clock | str) -> Clock:
    """``clock`` as a :class:`Clock`; :class:`~planner.core.errors.InvalidSetting` naming the clocks otherwise."""
    try:
        return Clock(clock)
    except ValueError:
        raise InvalidSetting(f"clock must be one of {', '.join(CLOCKS)}, got {clock!r}") from None


class RealTimeScheduler:
    """Wakes a loop at the wall times ``T0 + t`` (s), on :func:`time.perf_counter`.

    :meth:`wait_until` sleeps (:func:`time.sleep`) until ``lead`` s before the boundary (the OS may
    oversleep by a fraction of a millisecond), then spins on the clock until the boundary has passed (at most
    ``lead`` of a core per period: 5 % at 10 ms; yielding instead, ``time.sleep(0)``, woke about 1 ms late in
    the median on a loaded machine, spinning on time); it returns how late it woke (wall time of waking minus
    the boundary, s, >= 0): the scheduler's jitter. Its tail is the OS's: a process preempted on a busy machine
    wakes milliseconds late whatever it does, unless it runs in the real-time class: with ``realtime`` (the
    default) :func:`simulate` runs the loop in ``SCHED_FIFO`` where the system permits it
    (:class:`planner.planning.executors.fast_loop_priority`; the run's ``scheduling`` says which it got).
    """

    def __init__(self, lead: float = 5e-4, *, realtime: bool = True):
        if not (math.isfinite(lead) and lead >= 0):
            raise InvalidSetting(f"lead must be a non-negative time in s, got {lead}")
        self.lead = float(lead)
        #: the loop runs in the real-time class while it runs (:class:`planner.planning.executors.fast_loop_priority`)
        self.realtime = bool(realtime)
        self.t0 = time.perf_counter()

    def start(self) -> None:
        """The loop's time 0 is now."""
        self.t0 = time.perf_counter()

    def now(self) -> float:
        """Seconds since :meth:`start` (wall clock)."""
        return time.perf_counter() - self.t0

    def wait_until(self, t: float) -> float:
        """Return at the loop time ``t`` (s) or just after; how late, s (0 when ``t`` is already past: the
        caller asked for a boundary it had overrun, which :func:`simulate` never does)."""
        target = self.t0 + float(t)
        now = time.perf_counter()
        if now >= target:
            return 0.0
        if target - now > self.lead:
            time.sleep(target - now - self.lead)
        while (now := time.perf_counter()) < target:
            pass
        return now - target


@dataclass
class ClosedLoopRun:
    """A closed-loop simulation: one row per control period boundary ``t_k = k dt`` (perfect tracking: the arm is
    where the drive's last command puts it).

    Attributes:
        t: (T,) times, s; q, dq, ddq: (T, nq) executed trajectory at the boundaries (with a plant: the arm's
            measured ``q`` and the drive's commanded ``dq``, ``ddq``, which the limits bind); status: (T,) statuses;
        s: (T,) path parameter; true_clearance: (T,) the world's true clearance (m; scorer only);
        sensed_clearance, n_critical, model_size: per period; step_s: controller wall time per step, s (nan
        where no step ran);
        readings: triplet readings delivered; reasons: freeze reasons per period;
        critical_points: per period, the (k, 3) critical points in use (m); sensed_spheres: per period, the
        sensed model as (S, 4) rows ``(cx, cy, cz, rho)`` with the inflated radii the controller keeps clear
        of (m). Both are what the controller believed, for the replay (:func:`planner.viz.replay.replay_closed_loop`).
        clock: ``"wall"`` or ``"lockstep"`` (:class:`Clock`).
        scheduling: the loop's scheduling class on the wall clock, ``"fifo"`` (real-time) or ``"normal"``
            (:class:`planner.planning.executors.fast_loop_priority`); ``"none"`` in lock-step.
        stepped: (T,) a step ran at that boundary (False: skipped, a late step was still computing; the row's
            status, path parameter, sensed values and model are the last step's, its pose the drive's).
        late: (T,) that step's command came after the next boundary (wall clock: it returned late; lock-step:
            its wall time exceeded ``dt``, a deadline it would have missed).
        overrun: (T,) the simulation of the world up to that boundary (the plant, the echoes) was not done by the
            boundary, so the step started late (wall clock, from the second boundary on; a late step there is
            the simulator's overrun, not a deadline miss of the controller).
        jitter_s: per step, how late the scheduler woke for it, s (wall clock; empty in lock-step).
        planner_latency_s: every planner answer received during the run, request to arrival, s.
        planner_requests, adopted_answers, stale_answers, rejected_answers: the controller's planning over the
            run (:class:`planner.planning.controller.ControlStats`, the run's share).
        deferred_answers: answers a busy step left to a later step before their due time (``ControlStats.deferred``,
            the run's share); retreats: the fast loop's own retreats while the planner was late
            (``ControlStats.retreats``, the run's share).
        plant: ``"perfect"`` (the arm where commanded) or the plant's name (:mod:`planner.world.plant`).
        tracking_error: (T,) ``max_j |q_j - q_ref_j|`` at each boundary, rad (zeros with perfect tracking).
        plant_contacts, plant_penetration: (T,) the plant's own arm-to-world contacts in its last physics step
            and the deepest, m (a MuJoCo plant's collision check, independent of the scorer's; zeros otherwise).
        gap_t, gap_q, gap_true_clearance: per gap between steps (lock-step ``gaps``), the period boundaries inside
            it (s), the arm's pose there as the drive left alone put it (rad), and the true clearance there (m;
            scored runs, else empty): the time no step ran, which the rows jump over.
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    status: tuple[str, ...]
    s: np.ndarray
    true_clearance: np.ndarray
    sensed_clearance: np.ndarray
    n_critical: np.ndarray
    model_size: np.ndarray
    step_s: np.ndarray
    reasons: tuple[str, ...]
    targets: np.ndarray
    n_readings: int = 0
    info: dict = field(default_factory=dict)
    critical_points: tuple[np.ndarray, ...] = ()
    sensed_spheres: tuple[np.ndarray, ...] = ()
    clock: str = Clock.LOCKSTEP.value
    scheduling: str = "none"
    stepped: np.ndarray | None = None
    late: np.ndarray | None = None
    overrun: np.ndarray | None = None
    jitter_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    planner_latency_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    planner_requests: int = 0
    adopted_answers: int = 0
    stale_answers: int = 0
    rejected_answers: int = 0
    deferred_answers: int = 0
    retreats: int = 0
    plant: str = "perfect"
    tracking_error: np.ndarray | None = None
    plant_contacts: np.ndarray | None = None
    plant_penetration: np.ndarray | None = None
    gap_t: tuple[np.ndarray, ...] = ()
    gap_q: tuple[np.ndarray, ...] = ()
    gap_true_clearance: tuple[np.ndarray, ...] = ()

    def __post_init__(self):
        n = len(self.t)
        for name, kind in (("tracking_error", float), ("plant_contacts", int), ("plant_penetration", float)):
            if getattr(self, name) is None:
                setattr(self, name, np.zeros(n, kind))
        if self.stepped is None:
            self.stepped = np.ones(n, bool)
        if self.late is None:
            self.late = np.zeros(n, bool)
        if self.overrun is None:
            self.overrun = np.zeros(n, bool)

    @property
    def done(self) -> bool:
        return bool(len(self.status)) and self.status[-1] == "done"

    @property
    def freezes(self) -> int:
        """Times the arm started freezing."""
        f = np.array([s in ("freezing", "frozen") for s in self.status])
        return int(np.sum(f[1:] & ~f[:-1]) + (1 if len(f) and f[0] else 0))

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0]) if len(self.t) > 1 else float("nan")

    @property
    def deadline_misses(self) -> int:
        """Steps whose command came after the next period boundary (see ``late``), but for the steps the
        simulator made start late (``overrun``) that took less than a period themselves
        (:func:`planner.evaluation.metrics.deadline_missed`)."""
        return int(np.sum(deadline_missed(self.late, self.overrun, self.step_s, self.dt)))


class _Rows:
    """The per-period rows of a :class:`ClosedLoopRun` (as :func:`simulate` records them)."""

    KEYS = ("t", "q", "dq", "ddq", "status", "s", "sensed", "k", "msize", "step", "why", "target", "crit",
            "spheres", "stepped", "late", "overrun", "track", "contacts", "depth")

    def __init__(self):
        self.rows = {k: [] for k in self.KEYS}
        self.true: list[float] = []
        #: per gap between steps, the boundaries inside it and the arm's poses there, ((G,), (G, nq)) arrays
        self.unsupervised: list[tuple[np.ndarray, np.ndarray]] = []
        #: per gap, the true clearance at those poses (m; scorer only)
        self.unsupervised_true: list[np.ndarray] = []

    def add(self, controller: Controller, t: float, q, dq, ddq, cmd, true_clearance: float = math.nan, *,
            late: bool = False, state=None, overrun: bool = False) -> None:
        r = self.rows
        self._plant(state)
        r["t"].append(t)
        r["q"].append(np.array(q, float))
        r["dq"].append(np.array(dq, float))
        r["ddq"].append(np.array(ddq, float))
        r["status"].append(cmd.status)
        r["s"].append(cmd.s)
        self.true.append(true_clearance)
        r["sensed"].append(cmd.sensed_clearance)
        r["k"].append(cmd.n_critical)
        r["msize"].append(cmd.model_size)
        r["step"].append(cmd.compute_s)
        r["why"].append(cmd.reason)
        r["target"].append(np.asarray(controller.path.point(cmd.s), float))
        r["crit"].append(np.array(controller.critical_points, float).reshape(-1, 3))
        m = controller.model
        has = m is not None and len(m) > 0
        r["spheres"].append(np.column_stack([m.centres, m.effective_radii()]) if has else np.zeros((0, 4)))
        r["stepped"].append(True)
        r["late"].append(bool(late))
        r["overrun"].append(bool(overrun))

    def _plant(self, state) -> None:
        """The plant's columns of a row (a :class:`planner.world.plant.PlantState`, or None: perfect tracking)."""
        r = self.rows
        r["track"].append(0.0 if state is None else state.tracking_error)
        r["contacts"].append(0 if state is None else int(state.contacts))
        r["depth"].append(0.0 if state is None else float(state.penetration))

    def hold(self, t: float, q, dq, ddq, state=None) -> None:
        """A boundary with no step (a late step still computing): the drive's pose, the last step's values."""
        r = self.rows
        self._plant(state)
        for k in self.KEYS:
            if k not in ("t", "q", "dq", "ddq", "step", "stepped", "late", "overrun", "track", "contacts", "depth"):
                r[k].append(r[k][-1])
        r["t"].append(t)
        r["q"].append(np.array(q, float))
        r["dq"].append(np.array(dq, float))
        r["ddq"].append(np.array(ddq, float))
        r["step"].append(math.nan)
        r["stepped"].append(False)
        r["late"].append(False)
        r["overrun"].append(False)
        self.true.append(math.nan)

    def __len__(self) -> int:
        return len(self.rows["t"])

    def score(self, world, arm) -> None:
        """The true clearance of every row (after the run: scoring never takes the controller's time)."""
        r = self.rows
        self.true = [world.clearance(arm, q, t) for t, q in zip(r["t"], r["q"])]
        self.unsupervised_true = [_clearances(world, arm, ts, qs) for ts, qs in self.unsupervised]

    def run(self, n_readings: int, info: dict, **extra) -> ClosedLoopRun:
        r = self.rows
        return ClosedLoopRun(np.array(r["t"]), np.array(r["q"]), np.array(r["dq"]), np.array(r["ddq"]),
                             tuple(r["status"]), np.array(r["s"]), np.array(self.true, float), np.array(r["sensed"]),
                             np.array(r["k"]), np.array(r["msize"]), np.array(r["step"], float), tuple(r["why"]),
                             np.array(r["target"]), n_readings, info, tuple(r["crit"]), tuple(r["spheres"]),
                             stepped=np.array(r["stepped"], bool), late=np.array(r["late"], bool),
                             overrun=np.array(r["overrun"], bool),
                             tracking_error=np.array(r["track"], float), plant_contacts=np.array(r["contacts"], int),
                             plant_penetration=np.array(r["depth"], float),
                             gap_t=tuple(ts for ts, _ in self.unsupervised),
                             gap_q=tuple(qs for _, qs in self.unsupervised),
                             gap_true_clearance=tuple(self.unsupervised_true), **extra)


def _clearances(world, arm, times, qs) -> np.ndarray:
    """The true clearance of the arm at poses ``qs`` (rad) at ``times`` (s), m; in a world without moving
    obstacles a pose repeated from the previous time is not scored again (the arm at rest in a long gap)."""
    out = np.empty(len(times))
    still = not world.moving
    for i, (t, q) in enumerate(zip(times, qs)):
        out[i] = out[i - 1] if still and i and np.array_equal(q, qs[i - 1]) else world.clearance(arm, q, t)
    return out


class _StatsShare:
    """The share of a run in a controller's cumulative :class:`~planner.planning.controller.ControlStats`."""

    def __init__(self, controller: Controller):
        st = controller.stats
        self.controller = controller
        self.base = (st.requests, st.adopted, st.stale, st.rejected, st.deferred, st.retreats,
                     len(st.planner_latency_s))

    def fields(self) -> dict:
        st = self.controller.stats
        r0, a0, s0, j0, d0, f0, n0 = self.base
        return {"planner_requests": st.requests - r0, "adopted_answers": st.adopted - a0,
                "stale_answers": st.stale - s0, "rejected_answers": st.rejected - j0,
                "deferred_answers": st.deferred - d0, "retreats": st.retreats - f0,
                "planner_latency_s": np.asarray(st.planner_latency_s[n0:], float)}


def _finish(rows: _Rows, controller: Controller, world, score: bool, n_read: int, info: dict, share: _StatsShare,
            **extra) -> ClosedLoopRun:
    if score and world is not None and len(rows):
        rows.score(world, controller.arm)
        for g, c in zip(info.get("gaps", ()), rows.unsupervised_true):
            g["min_true_clearance_m"] = float(np.min(c)) if len(c) else math.nan
    run = rows.run(n_read, info, **share.fields(), **extra)
    run.info.update(realtime_metrics(run))
    run.info.update(plant_metrics(run))
    return run


def is_live(source) -> bool:
    """Does ``source`` read the real world as it comes (its ``poll`` returns what has arrived by the wall clock's
    now: boards running in real time, a serial port; a ``live`` attribute says so), itself or a source it wraps
    (``source``, ``simulator``, ``boards`` or ``sources`` attributes)? A simulated world is not live: the wall
    clock's loop computes it ahead of each boundary (:func:`simulate`)."""
    if source is None:
        return False
    if getattr(source, "live", False):
        return True
    inner = [getattr(source, a, None) for a in ("source", "simulator", "boards")] + list(getattr(source, "sources", ()))
    return any(is_live(x) for x in inner if x is not None and x is not source)


class ReadingSources:
    """Several sources of readings (each with ``poll(t, q)``, as :func:`simulate` takes one) as one: every poll
    returns their readings in the order the sources were given; exhausted when any is. Sources that start
    themselves at their first poll (:class:`planner.world.realtime_boards.RealTimeBoards`) are not started
    again (no ``start``). :attr:`counts`: the readings each source has returned so far."""

    def __init__(self, *sources):
        self.sources = [s for s in sources if s is not None]
        self.counts = [0] * len(self.sources)
        self._live = [is_live(s) for s in self.sources]
        self._fetched: dict[int, list] = {}

    def prefetch(self, t: float, q: np.ndarray) -> None:
        """Poll the simulated sources (not :func:`is_live`) for ``t`` now, ahead of the boundary: :meth:`poll` at
        ``t`` then hands their readings over with the live sources' (the wall clock's loop computes a simulated
        world in the slack before each boundary, and reads boards at it)."""
        for i, s in enumerate(self.sources):
            if not self._live[i]:
                self._fetched.setdefault(i, []).extend(s.poll(t, q))

    def poll(self, t: float, q: np.ndarray) -> list:
        out: list = []
        for i, s in enumerate(self.sources):
            got = self._fetched.pop(i) if i in self._fetched else s.poll(t, q)
            self.counts[i] += len(got)
            out.extend(got)
        return out

    @property
    def exhausted(self) -> bool:
        return any(getattr(s, "exhausted", False) for s in self.sources)

    def skip(self, t: float) -> None:
        """Nobody read the sources until ``t`` (s): :func:`planner.world.faults.skip_source` of each."""
        for s in self.sources:
            skip_source(s, t)


def simulate(controller: Controller, world, simulator, q0: np.ndarray, *, duration: float,
             clock: Clock | str = Clock.WALL, progress: bool | str = False, score: bool = True,
             scheduler: RealTimeScheduler | None = None,
             on_command: Callable[[float, Command], None] | None = None, plant=None,
             gaps: Sequence[StepGap] = ()) -> ClosedLoopRun:
    """Run ``controller`` against ``simulator`` from ``q0`` at rest, for at most ``duration`` s (stops at
    ``done``) on ``clock`` (:class:`Clock`, module docstring: ``"wall"`` by default, ``"lockstep"`` for
    deterministic runs).

    ``simulator``: a :class:`planner.world.echoes.TimedEchoSimulator` of ``world``, or any source of readings
    with ``poll(t, q) -> list[TripletReading]`` (the readings complete by the loop time ``t`` s with the arm at
    ``q`` rad), or None. Optionally it has ``start(now)``, called once as the wall clock starts with a function
    giving the loop's time (s; a real board stamps its frames with it), and ``exhausted`` (true: no reading will
    come any more; the run stops).

    Wall clock: period ``k`` starts at ``T0 + k dt`` (``dt`` = ``controller.control.period``, s;
    :class:`RealTimeScheduler`); the plant is sampled there from the trajectory of the last command received
    before (``q0`` at rest before the first) and ``simulator.poll(t_k, q)`` gives the readings complete by then
    (both computed in the slack before the boundary, or at it for a live source, :func:`is_live`), then
    ``controller.step(t_k, q, readings, wait=False)`` at the boundary. A step returning after ``t_{k+1}`` is a
    deadline miss: the boundaries it overran get rows of the older trajectory (and the simulator is polled there
    with that pose, after the step returned: the echoes fired meanwhile), its command is followed from its
    arrival, and the next step runs at the first boundary after it. Lock-step: ``step(t_k, q, readings,
    wait=True)`` with ``q`` the previous command's, every period.

    ``plant``: the arm the commands drive (:class:`planner.world.plant.PerfectPlant`,
    :class:`planner.world.plant.MujocoPlant`, or any object with ``reset(q0, t0)`` and ``advance(t, reference)``
    returning a :class:`planner.world.plant.PlantState`); None: perfect tracking, the arm where its last command
    puts it (the same rows as a :class:`~planner.world.plant.PerfectPlant`). With a plant the controller is given
    the plant's measured ``q`` at every boundary, the drive following the last command's trajectory between
    them, and the run records the tracking error and the plant's own contacts.

    ``gaps`` (lock-step only; :class:`planner.world.faults.StepGap`): the first step due at or after a gap's
    ``at`` comes its ``length`` s late, and the loop runs on every ``dt`` from there (the rows jump over the gap;
    the run still has at most ``duration / dt`` rows). Meanwhile the drive follows the last command's trajectory
    unsupervised (the arm is where it puts it at the gap's end, at rest past its end; with a ``plant``, the plant
    follows it) and nobody reads the sensors: the simulator's ``skip(t)`` (when it has one) loses what it sent in
    the gap. The rows' time stamps say where the gaps are; ``info["gaps"]`` lists them (``at_s``, ``length_s``,
    ``resumed_s``: the time of the late step; scored, ``min_true_clearance_m``: the least true clearance at the
    boundaries inside the gap), and ``gap_t``, ``gap_q`` and ``gap_true_clearance`` hold the arm there.

    The world is read only by the simulator and, with ``score`` (and a ``world``), by the scorer, after the run:
    the true clearance at every recorded row. A world whose obstacles move with the arm (``world.reactive``: a
    :class:`planner.world.moving.ChasingSphere`) is moved on (``world.advance(t, arm, q)``) at every time the
    simulator is polled, with the arm's pose there, before the poll. ``on_command(t_k, command)`` (optional) is
    called after every step (on the wall clock its time counts in the period). The caller owns (and closes) the
    controller.

    ``info`` of the run: :func:`planner.evaluation.metrics.realtime_metrics` of it (``clock``,
    ``deadline_misses``, ``skipped_periods``, ``step_time_ms``, ``planner_latency_ms``, ``stale_answers``,
    ``rejected_answers``, ``scheduler_jitter_ms``, ...).

    Raises:
        InvalidSetting: an unknown ``clock``; a non-positive or non-finite ``duration``; on the wall clock, a
            command without a trajectory to follow, or ``gaps``.
    """
    clock = check_clock(clock)
    if not (math.isfinite(duration) and duration > 0):
        raise InvalidSetting(f"duration must be a positive number of seconds, got {duration}")
    gaps = sorted(gaps, key=lambda g: g.at)
    if gaps and clock != Clock.LOCKSTEP:
        raise InvalidSetting("gaps between steps are injected on the lock-step clock only")
    dt = controller.control.period
    n = int(math.ceil(duration / dt))
    share = _StatsShare(controller)
    simulator = _Advancing.around(simulator, world, controller.arm)
    bar = tqdm(total=n, desc=progress if isinstance(progress, str) else "closed loop", leave=False) \
        if progress else None
    try:
        info: dict = {}
        if clock == Clock.LOCKSTEP:
            rows, n_read, done_gaps = _lockstep(controller, simulator, q0, dt, n, bar, on_command, plant, gaps)
            extra = {}
            if gaps:
                info["gaps"] = done_gaps
        else:
            sched = scheduler or RealTimeScheduler()
            # what is set up by now is left out of every garbage collection of the run (gc.freeze): a full
            # collection of the planner's heap inside a step took 107 ms (experiments/moving_obstacles.py, N = 16)
            # and another thread of the process hands the interpreter back within FAST_LOOP_SWITCH_INTERVAL_S of
            # the step asking for it
            gc.freeze()
            switch = sys.getswitchinterval()
            sys.setswitchinterval(min(switch, FAST_LOOP_SWITCH_INTERVAL_S))
            try:
                with fast_loop_priority(sched.realtime) as policy:
                    rows, n_read, jitter = _wall(controller, simulator, q0, dt, n, bar, on_command, sched, plant)
            finally:
                sys.setswitchinterval(switch)
                gc.unfreeze()
            extra = {"jitter_s": np.asarray(jitter, float), "scheduling": policy}
        if plant is not None:
            extra["plant"] = str(getattr(plant, "name", type(plant).__name__))
    finally:
        if bar is not None:
            bar.close()
    return _finish(rows, controller, world, score, n_read, info, share, clock=clock.value, **extra)


class _Advancing:
    """A simulator whose world has obstacles that move with the arm: every ``poll(t, q)`` first moves the world
    on to ``t`` with the arm at ``q`` (:meth:`planner.world.truth.World.advance`); the rest is the simulator's."""

    def __init__(self, simulator, world, arm):
        self.simulator, self._world, self._arm = simulator, world, arm  # ``simulator``: what is_live looks into

    @classmethod
    def around(cls, simulator, world, arm):
        """``simulator`` itself unless ``world`` is reactive (then wrapped; with no simulator, one that only
        advances the world and reads nothing)."""
        if world is None or not getattr(world, "reactive", False):
            return simulator
        return cls(simulator, world, arm)

    def poll(self, t: float, q) -> list:
        self._world.advance(t, self._arm, q)
        return self.simulator.poll(t, q) if self.simulator is not None else []

    def __getattr__(self, name):  # start, skip, exhausted, prefetch, frames ...: the simulator's
        if name == "simulator" or self.__dict__.get("simulator") is None:
            raise AttributeError(name)
        return getattr(self.__dict__["simulator"], name)


def _lockstep(controller, simulator, q0, dt, n, bar, on_command, plant=None, gaps=()
              ) -> tuple[_Rows, int, list[dict]]:
    q = np.asarray(q0, float).copy()
    dq, ddq = np.zeros_like(q), np.zeros_like(q)
    rows, n_read = _Rows(), 0
    state = plant.reset(q, 0.0) if plant is not None else None
    pending, done_gaps, offset, cmd = list(gaps), [], 0.0, None
    for i in range(n):
        t = i * dt + offset
        while pending and cmd is not None and t >= pending[0].at - 1e-12:
            gap = pending.pop(0)
            offset += gap.length
            t += gap.length
            # the drive followed the last command's trajectory unsupervised; nobody read the sensors. The arm is
            # recorded at every boundary of the gap (for the scorer: what came at it while no step ran)
            follow = cmd.trajectory.at if cmd.trajectory is not None else (lambda _t, c=cmd: (c.q, c.dq, c.ddq))
            inside = t - gap.length + dt * np.arange(max(1, int(math.ceil(gap.length / dt - 1e-9))))
            poses = []
            for tb in inside:
                poses.append(np.asarray(follow(tb)[0], float) if plant is None else plant.advance(tb, follow).q)
            if plant is None:
                q, dq, ddq = (np.asarray(x, float) for x in follow(t))
            else:
                state = plant.advance(t, follow)
                q = state.q
                _, dq, ddq = (np.asarray(x, float) for x in follow(t))
            rows.unsupervised.append((inside, np.reshape(poses, (len(inside), -1))))
            if simulator is not None:
                skip_source(simulator, t)
            done_gaps.append({"at_s": float(gap.at), "length_s": float(gap.length), "resumed_s": float(t)})
        readings = simulator.poll(t, q) if simulator is not None else []
        n_read += len(readings)
        cmd = controller.step(t, q, readings, wait=True)
        rows.add(controller, t, q, dq, ddq, cmd, late=cmd.compute_s > dt, state=state)
        if on_command is not None:
            on_command(t, cmd)
        if bar is not None:
            bar.update(1)
        if plant is None:
            q, dq, ddq = cmd.q, cmd.dq, cmd.ddq  # perfect tracking
        else:  # the drive follows the command's trajectory for one period: the arm's q, the commanded dq, ddq
            state = plant.advance(t + dt, cmd.trajectory.at)
            q, dq, ddq = state.q, cmd.dq, cmd.ddq
        if cmd.status == "done" or getattr(simulator, "exhausted", False):
            break
    return rows, n_read, done_gaps


def _wall(controller, simulator, q0, dt, n, bar, on_command, sched: RealTimeScheduler, arm=None
          ) -> tuple[_Rows, int, list[float]]:
    q_rest = np.asarray(q0, float).copy()
    zero = np.zeros_like(q_rest)
    follow = None  # the trajectory the drive follows (None: at rest at q0)
    state = arm.reset(q_rest, 0.0) if arm is not None else None

    def reference(t: float):
        return (q_rest, zero, zero) if follow is None else follow.at(t)

    def plant(t: float):
        nonlocal state
        if arm is None:
            return reference(t)
        state = arm.advance(t, reference)
        _, dq_ref, ddq_ref = reference(t)
        return state.q, dq_ref, ddq_ref  # the arm's position, the drive's commanded velocity and acceleration

    rows, n_read, jitter = _Rows(), 0, []
    readings: list = []
    start = getattr(simulator, "start", None)
    controller.start_worker()  # the worker process is forked here, not inside the first period that plans
    if not getattr(controller, "started", True):  # the arm taken at rest before the clock, not in its first period
        controller.begin(0.0, q_rest)
    sched.start()
    if start is not None:
        start(sched.now)
    live = is_live(simulator)
    prefetch = getattr(simulator, "prefetch", None) if live else None  # simulated sources beside live ones
    ahead = not live or prefetch is not None
    k = 0
    while k < n:
        t = k * dt
        overrun = False
        if ahead:
            # a simulated world up to the boundary (the plant along the trajectory it follows, the echoes complete
            # by then) is computed in the slack before it: the real world moves alongside the controller, at no
            # cost to it
            q, dq, ddq = plant(t)
            if simulator is not None:
                if live:
                    prefetch(t, q)
                else:
                    readings.extend(simulator.poll(t, q))
            overrun = k > 0 and sched.now() > t
        jitter.append(sched.wait_until(t))
        if live:  # boards or a port: what has arrived by the boundary
            if not ahead:
                q, dq, ddq = plant(t)
            readings.extend(simulator.poll(t, q))
        n_read += len(readings)
        cmd = controller.step(t, q, readings, wait=False)
        arrived = sched.now()
        readings = []
        if cmd.trajectory is None:
            raise InvalidSetting("on the wall clock every command needs a trajectory to follow (Command.trajectory)")
        nxt = k + 1 if arrived <= (k + 1) * dt else int(math.floor(arrived / dt)) + 1
        rows.add(controller, t, q, dq, ddq, cmd, late=nxt > k + 1, state=state, overrun=overrun)
        # the boundaries the step overran: the drive was still following the older trajectory
        for j in range(k + 1, min(nxt, n)):
            qj, dqj, ddqj = plant(j * dt)
            rows.hold(j * dt, qj, dqj, ddqj, state)
            if simulator is not None:
                readings.extend(simulator.poll(j * dt, qj))
        follow = cmd.trajectory  # adopted from its arrival on
        if on_command is not None:
            on_command(t, cmd)
        if bar is not None:
            bar.update(min(nxt, n) - k)
        k = nxt
        if cmd.status == "done" or getattr(simulator, "exhausted", False):
            break
    return rows, n_read, jitter


# --------------------------------------------------------------------------- the boards in real time
#: the interpreter's switch interval while real-time boards run beside the controller, s (Python's default 5 ms
#: held the boards' answers up to 33 ms behind a busy main thread; 0.2 ms: 6.6 ms, benchmarks/hil_realtime.py)
HIL_SWITCH_INTERVAL_S = 2e-4
#: the interpreter's switch interval during a wall-clock loop, s: a thread beside the fast loop that holds the
#: interpreter (the thread worker's planning, a board's answerer, a Dask worker's event loop) hands it back within
#: this of the step asking for it, not Python's default 5 ms
FAST_LOOP_SWITCH_INTERVAL_S = 2e-4


def simulate_realtime_boards(controller: Controller, world, q0: np.ndarray, *, duration: float,
                             frames: Sequence[str], simulator=None, progress: bool | str = False,
                             timeout: float = DEFAULT_HANG_S,
                             wrap: Callable[[RealTimeBoards], object] | None = None) -> ClosedLoopRun:
    """Run ``controller`` from ``q0`` on the wall clock (:func:`simulate`) with its triplets ``frames`` on simulated
    boards in real time (:class:`planner.world.realtime_boards.RealTimeBoards`: the firmware at its own speed,
    every echo answered at once at the arm's latest pose) and, beside them, the readings of ``simulator`` (a
    :class:`planner.world.echoes.TimedEchoSimulator` of other triplets, or None), for at most ``duration`` s.

    The controller's watchdog watches the boards' triplets and the simulator's. The interpreter's switch interval
    is :data:`HIL_SWITCH_INTERVAL_S` during the run (the boards' answerer thread must get the interpreter within
    a fraction of a millisecond). ``timeout``: wall time a board may send nothing before it is recorded as hung,
    s. ``wrap(boards)`` (optional) gives the source the loop reads instead of the boards themselves (a fault
    injector, :class:`planner.world.faults.BoardSabotage`). A board that dies or hangs is a board fault, not an
    error: its triplet falls silent (the watchdog brakes and holds the arm) and the run goes on.

    ``info`` of the run, beside :func:`simulate`'s: ``frames`` (from the boards), ``boards``,
    ``frames_per_board``, ``fps_per_board``, ``nominal_fps_per_board``, ``rate_ratio``, ``realtime_factor``,
    ``max_lag_ms``, ``latency_ms``, ``reader_bad`` (:meth:`RealTimeBoards.info`), ``board_faults`` (the dead or
    hung boards: :meth:`planner.world.realtime_boards.BoardFault.as_dict`) and ``simulated_readings`` (the
    readings the simulator returned to the loop).
    """
    names = tuple(frames)
    controller.watch(names + (tuple(simulator.frames) if simulator is not None else ()))
    switch = sys.getswitchinterval()
    sys.setswitchinterval(HIL_SWITCH_INTERVAL_S)
    try:
        with RealTimeBoards(controller.arm, world, controller.sensor, names, timeout=timeout) as boards:
            sources = ReadingSources(boards if wrap is None else wrap(boards), simulator)
            run = simulate(controller, world, sources, q0, duration=duration, progress=progress, clock=Clock.WALL)
            info = boards.info()
    finally:
        sys.setswitchinterval(switch)
    from_boards = int(sum(info["frames_per_board"]))
    run.info.update({"frames": from_boards, "boards": info["boards"], "frames_per_board": info["frames_per_board"],
                     "fps_per_board": info["fps_per_board"], "nominal_fps_per_board": info["nominal_fps_per_board"],
                     "rate_ratio": info["rate_ratio"], "realtime_factor": info["realtime_factor"],
                     "max_lag_ms": info["max_lag_ms"], "latency_ms": info["latency_ms"],
                     "reader_bad": info["reader_bad"], "board_faults": info["board_faults"],
                     "simulated_readings": sources.counts[1] if simulator is not None else 0})
    return run


# --------------------------------------------------------------------------- the board in the loop
def simulate_hil(controller: Controller, world, q0: np.ndarray, *, duration: float,
                 frames: Sequence[str] | None = None, temperature_c: float = 20.0, latency_us: float = 200.0,
                 progress: bool | str = False, score: bool = True, simulator=None) -> ClosedLoopRun:
    """Run ``controller`` from ``q0`` at rest with its triplets ``frames`` (default: all of the arm's) on
    simulated boards (:class:`planner.world.board.LiveBoards`, one unmodified firmware per triplet, in live
    lock-step mode), for at most ``duration`` s of simulated time (stops at ``done``).

    A co-simulation in simulated time, deterministic (lock-step: ``controller.step(..., wait=True)``, the clock
    stands still while the controller computes): the boards' clocks start at 0 with the controller's
    and their events are taken in the merged board-time order. A query of sensor ``i`` (A, B, C = the
    triplet's positions, :meth:`planner.sensing.echo.SensorTriplet.positions_world`) of board ``b`` at
    time ``t`` first runs the control periods before ``t`` (period ``k`` at ``k dt``, perfect tracking
    and scoring as in :func:`simulate`); it is answered with the noise-free range
    (:func:`planner.world.echoes.true_range`, the controller's sensor model: cone, ``max_range``; no echo beyond)
    of that sensor with the arm at the current commanded pose (the one for the next period, as the
    simulator of :func:`simulate` uses) among ``world.obstacles_at(t)``. The firmware times the echo at
    ``temperature_c`` (deg C; the controller converts with its own sensor model's temperature) after
    ``latency_us`` (us). A frame complete at board time ``t`` is delivered to the controller, as a
    :class:`~planner.sensing.readings.TripletReading` stamped ``t``, at the first control period at or
    after ``t`` (the serial reader's latency). The boards are closed in every case. ``simulator`` (a
    :class:`planner.world.echoes.TimedEchoSimulator` of the *other* triplets, or None) adds their readings every
    period, so that a few triplets on boards and the rest simulated sense the whole arm.

    ``info`` of the run: ``frames`` (received), ``queries`` (answered), ``frames_per_board``,
    ``latency_ms`` (``median``, ``p99``, ``max`` of delivery time minus the frame's board time, delivered
    frames), ``reader_bad`` (lines the boards' line classifiers rejected), ``boards``, and
    :func:`planner.evaluation.metrics.realtime_metrics` of the run (``clock`` ``"lockstep"``; a deadline miss is
    a step slower than ``dt``); ``n_readings`` is the frames delivered.
    """
    arm, sensor = controller.arm, controller.sensor
    names = board_frames(arm, frames, "simulate_hil")
    triplets = [SensorTriplet.from_arm(arm, f, sensor) for f in names]
    # the controller's watchdog watches the triplets this run reads (on boards, or simulated), not the others
    controller.watch(tuple(names) + tuple(f for f in getattr(simulator, "frames", ()) if f not in names))
    dt = controller.control.period
    n = int(math.ceil(duration / dt))
    q = np.asarray(q0, float).copy()
    dq, ddq = np.zeros_like(q), np.zeros_like(q)
    rows = _Rows()
    share = _StatsShare(controller)
    pending: deque = deque()  # (board, Frame) received, not yet delivered, in board-time order
    latency: list[float] = []
    per_board = [0] * len(names)
    state = {"k": 0, "done": False, "queries": 0}
    apexes: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # board -> (apexes, axis) at the current pose
    bar = tqdm(total=n, desc=progress if isinstance(progress, str) else "closed loop (boards)",
               leave=False) if progress else None

    def run_periods_before(t: float) -> None:
        nonlocal q, dq, ddq
        while state["k"] < n and not state["done"] and state["k"] * dt < t:
            tk = state["k"] * dt
            readings = []
            if getattr(world, "reactive", False):  # obstacles that move with the arm, moved on to tk
                world.advance(tk, arm, q)
            while pending and pending[0][1].t <= tk:
                b, fr = pending.popleft()
                readings.append(TripletReading(names[b], tuple(fr.reading.echo_us), fr.t))
                latency.append(tk - fr.t)
            if simulator is not None:
                extra = simulator.poll(tk, q)
                state["simulated"] = state.get("simulated", 0) + len(extra)
                readings.extend(extra)
            cmd = controller.step(tk, q, readings, wait=True)
            rows.add(controller, tk, q, dq, ddq, cmd, world.clearance(arm, q, tk) if score else np.nan,
                     late=cmd.compute_s > dt)
            q, dq, ddq = cmd.q, cmd.dq, cmd.ddq  # perfect tracking
            apexes.clear()
            state["k"] += 1
            state["done"] = cmd.status == "done"
            if bar is not None:
                bar.update(1)

    def measured(b: int, sensor_index: int, t: float) -> float | None:
        if b not in apexes:
            pl = arm.frame_placement(q, names[b])
            apexes[b] = (triplets[b].positions_world(pl), np.asarray(pl.rotation[:, 0], float))
        pos, axis = apexes[b]
        obstacles = world.obstacles_at(t)
        r = true_range(obstacles, pos[sensor_index], axis, sensor, [bounding_sphere(o) for o in obstacles])
        return r if math.isfinite(r) and r <= sensor.max_range else None

    boards = None
    try:
        boards = LiveBoards(len(names), temperature_c=temperature_c, latency_us=latency_us)
        while state["k"] < n and not state["done"]:
            b, ev = boards.next_event()
            if isinstance(ev, Query):
                run_periods_before(ev.t)
                if state["k"] >= n or state["done"]:
                    break
                boards.answer(measured(b, ev.sensor, ev.t))
                state["queries"] += 1
            else:
                pending.append((b, ev))
                per_board[b] += 1
        stats = [bd.stats for bd in boards.boards]
    finally:
        if boards is not None:
            boards.close()
        if bar is not None:
            bar.close()
    lat = np.asarray(latency) * 1e3
    info = {
        "frames": int(sum(per_board)),
        "queries": state["queries"],
        "frames_per_board": per_board,
        "latency_ms": {"median": float(np.median(lat)) if lat.size else math.nan,
                       "p99": float(np.percentile(lat, 99)) if lat.size else math.nan,
                       "max": float(np.max(lat)) if lat.size else math.nan},
        "reader_bad": int(sum(s.bad for s in stats)),
        "simulated_readings": int(state.get("simulated", 0)),
        "boards": len(names),
    }
    run = rows.run(len(latency), info, **share.fields(), clock=Clock.LOCKSTEP.value)
    run.info.update(realtime_metrics(run))
    run.info.update(plant_metrics(run))
    return run


__all__ = ["CLOCKS", "FAST_LOOP_SWITCH_INTERVAL_S", "HIL_SWITCH_INTERVAL_S", "Clock", "ClosedLoopRun",
           "ReadingSources", "RealTimeScheduler", "check_clock", "is_live", "simulate", "simulate_hil",
           "simulate_realtime_boards"]
