"""The closed loop on a real clock (planner.runs.closed_loop.simulate, clock="wall") and in lock-step.

No test asserts a wall time or a latency value: a wall-clock run is checked for what it must do whatever the
machine's load (a step made late on purpose is a deadline miss, and the plant followed the older trajectory
meanwhile); the lock-step loop for being deterministic.
"""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np
import pytest

from planner.core.errors import InvalidSetting
from planner.planning.controller import Controller
from planner.planning.executors import FAST_LOOP_PRIORITY, fast_loop_priority
from planner.planning.solvers import SolverCache
from planner.runs.closed_loop import CLOCKS, RealTimeScheduler, check_clock, simulate
from planner.world.echoes import TimedEchoSimulator
from planner.world.scenario import paper_column
from planner.world.truth import World

#: this process's scheduling class before any test (a wall-clock run must leave it so)
POLICY_BEFORE = os.sched_getscheduler(0)
#: the realtime_metrics fields every run's info has
FIELDS = ("clock", "scheduling", "deadline_misses", "skipped_periods", "steps", "step_time_ms", "planner_latency_ms",
          "stale_answers", "rejected_answers", "deferred_answers", "retreats",
          "scheduler_jitter_ms")


@pytest.fixture(scope="module")
def column():
    sc = paper_column()
    return sc, World(sc.obstacles), SolverCache.for_scenario(sc)


class SlowController(Controller):
    """A controller whose first step at or after ``slow_at`` (s) takes ``extra`` s longer (and says so in its
    ``compute_s``); it keeps every command, the time of that slow step and whether it was asked to wait."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.slow_at, self.extra, self.slowed = float("inf"), 0.0, None
        self.commands: dict[float, object] = {}
        self.waits: list[bool] = []

    def step(self, t, q_measured, readings=(), *, wait=False):
        cmd = super().step(t, q_measured, readings, wait=wait)
        self.waits.append(wait)
        if self.slowed is None and t >= self.slow_at - 1e-9:
            self.slowed = round(float(t), 6)
            time.sleep(self.extra)
            cmd = dataclasses.replace(cmd, compute_s=cmd.compute_s + self.extra)
        self.commands[round(float(t), 6)] = cmd
        return cmd


def _loop(column, duration, clock, slow_at=float("inf"), extra=0.0):
    sc, world, cache = column
    ctl = SlowController.for_scenario(sc, solvers=cache)
    ctl.slow_at, ctl.extra = slow_at, extra
    sim = TimedEchoSimulator(world, sc.arm, sc.triplets, sc.sensor, np.random.default_rng(0))
    q0 = ctl.planner.start(sc.path.point(sc.path.start)).q
    return ctl, q0, simulate(ctl, world, sim, q0, duration=duration, clock=clock)


def test_a_late_step_is_a_deadline_miss_and_the_drive_follows_the_older_trajectory(column):
    dt = 0.01
    # the first step from 0.2 s on takes 35 ms more: at least three boundaries pass before its command arrives
    ctl, q0, run = _loop(column, 0.6, "wall", slow_at=0.2, extra=0.035)
    assert run.clock == "wall" and not any(ctl.waits)
    k_slow = int(round(ctl.slowed / dt))
    assert run.stepped[k_slow] and run.late[k_slow]
    assert not run.stepped[k_slow + 1 : k_slow + 4].any()  # skipped: the step was still computing
    assert run.info["deadline_misses"] == run.deadline_misses >= 1
    assert run.info["skipped_periods"] == int(np.sum(~run.stepped)) >= 3
    assert run.info["steps"] + run.info["skipped_periods"] == len(run.t)
    np.testing.assert_allclose(run.t, dt * np.arange(len(run.t)), atol=1e-12)
    assert np.all(np.isnan(run.step_s[~run.stepped])) and np.all(np.isfinite(run.step_s[run.stepped]))
    # every row is the plant at its boundary: the trajectory of the last command received before it
    stepped = np.flatnonzero(run.stepped)
    for j, tj in enumerate(run.t):
        before = stepped[stepped < j]
        if run.stepped[j]:
            src = before[-1] if len(before) else None  # the previous step's command arrived before t_j
        else:
            src = before[-2] if len(before) > 1 else None  # the late step's command had not arrived yet
        if src is None:
            np.testing.assert_array_equal(run.q[j], q0)
            continue
        q, dq, _ = ctl.commands[round(float(run.t[src]), 6)].trajectory.at(tj)
        np.testing.assert_allclose(run.q[j], q, atol=1e-12)
        np.testing.assert_allclose(run.dq[j], dq, atol=1e-12)
    # the late step's command is followed after it arrived
    nxt = stepped[stepped > k_slow][0]
    late_cmd = ctl.commands[round(float(run.t[k_slow]), 6)]
    np.testing.assert_allclose(run.q[nxt], late_cmd.trajectory.at(run.t[nxt])[0], atol=1e-12)
    # one scheduler wake-up per step, scored afterwards at every row
    assert len(run.jitter_s) == run.info["steps"] and np.all(run.jitter_s >= 0)
    assert np.all(np.isfinite(run.true_clearance))


def test_a_normal_wall_clock_run_reports_its_timing(column):
    ctl, _, run = _loop(column, 0.5, "wall")
    info = run.info
    assert set(FIELDS) <= set(info) and info["clock"] == "wall"
    assert set(info["step_time_ms"]) == {"median", "p99", "p99.9", "max"}
    assert set(info["planner_latency_ms"]) == {"median", "p99", "max"}
    assert set(info["scheduler_jitter_ms"]) == {"median", "p99", "max"}
    st = info["step_time_ms"]
    assert 0 < st["median"] <= st["p99"] <= st["p99.9"] <= st["max"]
    assert info["scheduler_jitter_ms"]["max"] >= 0
    assert info["steps"] == len(ctl.commands) and info["stale_answers"] >= 0 and info["rejected_answers"] >= 0
    assert len(run.t) == 50 and run.stepped[0]
    # the loop ran in the real-time class where the system let it, and is back in its own class after it
    assert info["scheduling"] == run.scheduling in ("fifo", "normal")
    assert os.sched_getscheduler(0) == POLICY_BEFORE


def test_the_fast_loop_priority_is_this_threads_alone_and_undone_after():
    before = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    with fast_loop_priority() as policy:
        assert policy in ("fifo", "normal")
        if policy == "fifo":
            assert os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO
            assert os.sched_getparam(0).sched_priority == FAST_LOOP_PRIORITY
            # a forked child starts in the normal class (SCHED_RESET_ON_FORK)
            r, w = os.pipe()
            pid = os.fork()
            if pid == 0:  # pragma: no cover - the child
                os.write(w, bytes([os.sched_getscheduler(0)]))
                os._exit(0)
            os.waitpid(pid, 0)
            assert os.read(r, 1)[0] == os.SCHED_OTHER
            os.close(r)
            os.close(w)
        else:
            assert fast_loop_priority().reason == "not entered"
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before
    with fast_loop_priority(enabled=False) as policy:
        assert policy == "normal" and os.sched_getscheduler(0) == before[0]


def test_a_lockstep_run_has_no_scheduling_class(column):
    _, _, run = _loop(column, 0.05, "lockstep")
    assert run.scheduling == run.info["scheduling"] == "none"


def test_lockstep_is_deterministic_and_waits_for_the_planning(column):
    (ctl, _, a), (_, _, b) = _loop(column, 1.5, "lockstep"), _loop(column, 1.5, "lockstep")
    assert all(ctl.waits) and a.clock == b.clock == "lockstep" and a.info["clock"] == "lockstep"
    assert a.status == b.status and a.reasons == b.reasons
    for name in ("t", "q", "dq", "ddq", "s", "true_clearance", "sensed_clearance", "n_critical", "model_size"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.stepped.all() and a.n_readings == b.n_readings > 0
    # nothing is skipped in lock-step; a step slower than the period is the deadline it would have missed
    np.testing.assert_array_equal(a.late, a.step_s > ctl.control.period)
    assert np.isnan(a.info["scheduler_jitter_ms"]["median"]) and len(a.jitter_s) == 0


def test_lockstep_counts_a_slow_step_without_skipping(column):
    _, _, run = _loop(column, 0.3, "lockstep", slow_at=0.1, extra=0.015)
    assert run.stepped.all() and run.info["skipped_periods"] == 0 and len(run.t) == 30
    assert run.late[10] and run.info["deadline_misses"] >= 1


def test_an_unknown_clock_is_a_clear_error(column):
    sc, world, cache = column
    ctl = Controller.for_scenario(sc, solvers=cache)
    q0 = ctl.planner.start(sc.path.point(sc.path.start)).q
    with pytest.raises(InvalidSetting, match="clock must be one of wall, lockstep"):
        simulate(ctl, world, None, q0, duration=0.1, clock="realtime")
    with pytest.raises(InvalidSetting, match="duration"):
        simulate(ctl, world, None, q0, duration=0.0, clock="lockstep")
    assert CLOCKS == ("wall", "lockstep") and check_clock("wall") == "wall"


def test_the_scheduler_wakes_at_or_after_the_boundary():
    sched = RealTimeScheduler()
    sched.start()
    for k in range(1, 6):
        late = sched.wait_until(0.002 * k)
        assert late >= 0 and sched.now() >= 0.002 * k
    assert sched.wait_until(0.0) == 0.0  # a boundary already past: no wait
    with pytest.raises(InvalidSetting):
        RealTimeScheduler(lead=-1.0)


def test_an_exception_in_a_wall_clock_step_propagates_and_leaves_no_thread(column):
    import threading

    sc, world, cache = column

    class Failing(Controller):
        def step(self, t, q_measured, readings=(), *, wait=False):
            if t >= 0.05:
                raise RuntimeError("a failure inside the loop")
            return super().step(t, q_measured, readings, wait=wait)

    def threads():  # tqdm's own monitor thread (one per process, started by the first bar) aside
        return {t for t in threading.enumerate() if type(t).__name__ != "TMonitor"}

    before = threads()
    with Failing.for_scenario(sc, solvers=cache) as ctl:
        q0 = ctl.planner.start(sc.path.point(sc.path.start)).q
        with pytest.raises(RuntimeError, match="a failure inside the loop"):
            simulate(ctl, world, None, q0, duration=0.2, clock="wall", progress="wall")
    assert threads() == before


class _SlowWorld:
    """A simulated source whose poll at ``slow_at`` (s) takes ``extra`` s (a slow simulation of the world)."""

    def __init__(self, sim, slow_at, extra):
        self.sim, self.slow_at, self.extra, self.polled = sim, slow_at, extra, []

    def poll(self, t, q):
        self.polled.append((t, time.perf_counter()))
        if abs(t - self.slow_at) < 1e-9:
            time.sleep(self.extra)
        return self.sim.poll(t, q)


def test_the_simulated_world_is_computed_before_the_boundary_and_its_overrun_is_not_the_controllers(column):
    sc, world, cache = column
    ctl = Controller.for_scenario(sc, solvers=cache)
    sim = _SlowWorld(TimedEchoSimulator(world, sc.arm, sc.triplets, sc.sensor, np.random.default_rng(0)), 0.2, 0.025)
    q0 = ctl.planner.start(sc.path.point(sc.path.start)).q
    run = simulate(ctl, world, sim, q0, duration=0.4, clock="wall", score=False)
    ctl.close()
    k = 20  # the boundary the slow simulation made the step start late at
    assert run.overrun[k] and run.info["simulator_overruns"] >= 1
    # its step returned after the next boundary, the drive kept the older trajectory: the simulator's overrun,
    # not a deadline miss of the controller
    assert run.late[k] and run.step_s[k] < run.dt and run.info["deadline_misses"] == run.deadline_misses
    assert run.deadline_misses == int(np.sum(run.late & (~run.overrun | (np.nan_to_num(run.step_s) > run.dt))))
    # a quick simulation is done before its boundary (the poll for t came before the wall clock reached t)
    start = sim.polled[0][1]
    early = [t for t, wall in sim.polled[1:20] if wall - start < t]
    assert len(early) >= 15


def test_a_live_source_is_read_at_the_boundary():
    from planner.runs.closed_loop import ReadingSources, is_live
    from planner.world.faults import FaultyReadings

    class Live:
        live = True

        def poll(self, t, q):
            return []

    assert is_live(Live()) and is_live(ReadingSources(object(), Live())) and not is_live(object())
    assert not is_live(None) and not is_live(ReadingSources(object()))
    assert is_live(FaultyReadings(Live(), "nan", 0.0, 1.0))  # a fault wrapped around it


def test_reading_sources_fetch_the_simulated_ones_ahead_and_keep_their_order():
    from planner.runs.closed_loop import ReadingSources

    class Source:
        def __init__(self, name, live=False):
            self.name, self.live, self.polls = name, live, []

        def poll(self, t, q):
            self.polls.append(t)
            return [f"{self.name}@{t:g}"]

    live, sim = Source("board", live=True), Source("sim")
    src = ReadingSources(live, sim)
    src.prefetch(0.01, None)
    assert sim.polls == [0.01] and live.polls == []  # the simulated world ahead, the board not yet
    assert src.poll(0.01, None) == ["board@0.01", "sim@0.01"] and sim.polls == [0.01]  # the board at the boundary
    assert src.poll(0.02, None) == ["board@0.02", "sim@0.02"]  # not prefetched: polled then
    assert src.counts == [2, 2]
