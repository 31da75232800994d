"""The controller's two loops: lock-step determinism, stale and rejected answers, the fast loop braking on its own,
the thread and process workers, and the fast loop's batched geometry against the per-pose rules."""

from __future__ import annotations

import math
import os
import threading
import time

import numpy as np
import pytest

from planner.core.errors import InvalidSetting
from planner.planning.executors import WORKER_NICENESS, ProcessExecutor, StepWindow, ThreadExecutor, WorkerFailed
from planner.planning.worker import PlanAnswer, PlanRequest
from planner.planning.controller import Controller
from planner.planning.horizon import PlanarChain, known_clearances, sensed_clearances
from planner.planning.settings import ControlSettings
from planner.planning.solvers import SolverCache
from planner.planning.status import ControlStatus
from planner.runs.closed_loop import simulate
from planner.world.echoes import TimedEchoSimulator
from planner.world.scenario import make_scenario, paper_column
from planner.world.truth import World
from tests.closed_loop_checks import assert_limits


@pytest.fixture(scope="module")
def column():
    return paper_column()


@pytest.fixture(scope="module")
def cache(column):
    return SolverCache.for_scenario(column)


class DelayedExecutor:
    """A test double: plans each request at once but delivers its answer only after ``delay`` polls (None: never)."""

    kind = "delayed"

    def __init__(self, planning, delay):
        self.planning, self.delay = planning, delay
        self.held: list[list] = []
        self.closed = False

    def submit(self, req):
        self.held.append([self.planning.plan(req), self.delay])

    def poll(self):
        out, keep = [], []
        for item in self.held:
            if item[1] is not None:
                item[1] -= 1
                if item[1] <= 0:
                    out.append(item[0])
                    continue
            keep.append(item)
        self.held = keep
        return out

    def wait(self, req_id, timeout=None):  # pragma: no cover - the tests below never wait on it
        raise AssertionError("not a lock-step executor")

    def close(self):
        self.closed = True


def _loop(ctl, sc, world, q0, steps, *, wait, seed=0, before_step=None, pace=0.0):
    """Step ``ctl`` ``steps`` periods against the echo simulator of ``world``; the commands."""
    sim = TimedEchoSimulator(world, sc.arm, sc.triplets, sc.sensor, np.random.default_rng(seed))
    q = np.asarray(q0, float).copy()
    cmds = []
    for i in range(steps):
        t = i * ctl.control.period
        readings = sim.poll(t, q)
        if before_step is not None:
            before_step(i, t)
        cmd = ctl.step(t, q, readings, wait=wait)
        cmds.append(cmd)
        q = cmd.q
        if pace:
            time.sleep(pace)
    return cmds


def test_worker_setting_is_validated():
    with pytest.raises(InvalidSetting, match="worker must be one of inline, thread, process"):
        ControlSettings(worker="gpu")


def test_lock_step_runs_are_deterministic(column, cache):
    world = World(column.obstacles)
    runs = []
    for _ in range(2):
        with Controller.for_scenario(column, solvers=cache) as ctl:
            q0 = ctl.planner.start(column.path.point(column.path.start)).q
            sim = TimedEchoSimulator(world, column.arm, column.triplets, column.sensor, np.random.default_rng(0))
            runs.append(simulate(ctl, world, sim, q0, duration=1.5, score=False, clock="lockstep"))
    a, b = runs
    assert np.array_equal(a.q, b.q) and np.array_equal(a.dq, b.dq) and np.array_equal(a.s, b.s)
    assert a.status == b.status and a.reasons == b.reasons
    assert np.max(np.abs(a.q[-1] - a.q[0])) > 0.01  # it moved


def test_taking_the_arm_before_the_clock_changes_no_decision(column, cache):
    """:meth:`Controller.begin` (the arm taken at rest before a real-time loop's clock) gives the very commands of
    a run whose first step takes it, step after step (lock-step); it comes before the first step only, and its
    configuration is checked as a step's is."""
    world = World(column.obstacles)
    runs = []
    for begin in (False, True):
        with Controller.for_scenario(column, solvers=cache) as ctl:
            q0 = ctl.planner.start(column.path.point(column.path.start)).q
            assert not ctl.started
            if begin:
                ctl.begin(0.0, q0)
                assert ctl.started
            runs.append(_loop(ctl, column, world, q0, 120, wait=True))
            with pytest.raises(InvalidSetting, match="before the first step"):
                ctl.begin(2.0, q0)
            ctl.reset()
            assert not ctl.started
            with pytest.raises(InvalidSetting, match="finite joint angles"):
                ctl.begin(0.0, np.full(column.arm.nq, np.nan))
    a, b = runs
    assert [c.status for c in a] == [c.status for c in b] and [c.reason for c in a] == [c.reason for c in b]
    assert all(np.array_equal(x.q, y.q) and np.array_equal(x.dq, y.dq) and x.s == y.s for x, y in zip(a, b))
    assert np.max(np.abs(a[-1].q - a[0].q)) > 0.01  # it moved


def test_late_answers_are_stale_and_the_arm_keeps_its_safe_trajectory(column, cache):
    ctl = Controller.for_scenario(column, solvers=cache, executor=lambda p: DelayedExecutor(p, 8))
    q0 = ctl.planner.start(column.path.point(column.path.start)).q
    cmds = _loop(ctl, column, World(column.obstacles), q0, 40, wait=False)
    st = ctl.stats
    # the deadline is 5 periods, every answer arrives after 8: dropped and counted, never used
    assert st.requests >= 3 and st.stale >= 3 and st.adopted == 0 and st.rejected == 0
    assert all(np.array_equal(c.q, q0) for c in cmds)  # it holds the rest trajectory it had
    assert all(np.isnan(c.planner_latency_s) for c in cmds)


def test_prompt_answers_are_adopted_at_their_due_time(column, cache):
    ctl = Controller.for_scenario(column, solvers=cache, executor=lambda p: DelayedExecutor(p, 2))
    q0 = ctl.planner.start(column.path.point(column.path.start)).q
    world = World(column.obstacles)
    cmds = _loop(ctl, column, world, q0, 80, wait=False)
    st = ctl.stats
    assert st.adopted >= 5 and st.stale == 0 and st.rejected == 0
    assert np.max(np.abs(cmds[-1].q - q0)) > 0.01
    # a spliced answer continues the followed trajectory without a jump at its due time
    assert any(c.trajectory.before is not None for c in cmds)
    assert sum(np.isfinite(c.planner_latency_s) for c in cmds) == st.adopted


def test_answers_left_for_a_later_step_are_adopted_before_their_due_time(column, cache):
    """ControlSettings.adoption_budget: with a budget of 0 every answer whose trajectory starts after the next
    step's deadline is left to the last step whose command takes effect before its due time
    (ControlStats.deferred counts them) and adopted there, as many as adopting each at once (budget inf) adopts,
    none stale; the motion stays within the velocity limits; each answer's latency is still from its request to
    its first arrival."""
    runs = []
    for budget in (math.inf, 0.0):
        control = ControlSettings(adoption_budget=budget)
        ctl = Controller.for_scenario(column, solvers=cache, control=control,
                                      executor=lambda p: DelayedExecutor(p, 2))
        seen = []
        receive = ctl._receive

        def spy(a, t, *, check, arrived=None, receive=receive, seen=seen):
            ok = receive(a, t, check=check, arrived=arrived)
            seen.append((t, a.t_due, ok, arrived))
            return ok

        ctl._receive = spy
        q0 = ctl.planner.start(column.path.point(column.path.start)).q
        cmds = _loop(ctl, column, World(column.obstacles), q0, 80, wait=False)
        runs.append((cmds, ctl.stats, seen, ctl.control.period, ctl.limits.velocity))
    (_, st_now, seen_now, dt, vmax), (later, st_later, seen_later, _, _) = runs
    assert st_now.deferred == 0 and st_later.deferred >= st_later.adopted >= 5
    assert st_later.stale == st_now.stale == 0 and st_later.rejected == 0
    assert abs(st_later.adopted - st_now.adopted) <= 1
    adopted = [(t, due) for t, due, ok, _ in seen_later if ok]
    # the last step whose command takes effect before the due time (on the real clock, one period after the step)
    assert adopted and all(due - 2 * dt - 1e-9 <= t <= due - dt + 1e-9 for t, due in adopted)
    assert all(arrived is not None for *_, arrived in seen_later)
    assert np.max(np.abs(later[-1].q - later[0].q)) > 0.01  # it moved
    for a, b in zip(later, later[1:]):
        assert np.all(np.abs(b.q - a.q) <= vmax * dt + 1e-9)
    with pytest.raises(InvalidSetting, match="adoption_budget"):
        ControlSettings(adoption_budget=-1.0)


def _sphere_ahead(ctl, t):
    """A sphere 16 mm (effective) ahead of the tip in its direction of motion: clear now, not along the motion."""
    arm, m = ctl.arm, ctl.model
    p_now = arm.chain_points(ctl._traj.at(t)[0])[-1]
    p_later = arm.chain_points(ctl._traj.at(t + 0.1)[0])[-1]
    d = p_later - p_now
    assert np.linalg.norm(d) > 1e-3, "the arm must be moving"
    rho = 0.03
    m.add_sphere(p_now + d / np.linalg.norm(d) * (rho + arm.link_radius + 0.016), rho)
    m.radii[-1] -= m.effective_radii()[-1] - m.radii[-1]  # its inflation included, the effective radius is rho


def test_an_answer_failing_the_latest_model_is_rejected_and_the_arm_brakes(column, cache):
    ctl = Controller.for_scenario(column, solvers=cache, executor=lambda p: DelayedExecutor(p, 2))
    q0 = ctl.planner.start(column.path.point(column.path.start)).q
    state = {}

    def before(i, t):
        ex = ctl.executor
        # moving, an answer due at the next poll: the sphere arrives before it does
        if "at" not in state and i > 40 and ex.held and ex.held[0][1] == 1 and ctl.status == "moving":
            state["at"], state["adopted"] = i, ctl.stats.adopted
            _sphere_ahead(ctl, t)

    cmds = _loop(ctl, column, World([]), q0, 70, wait=False, before_step=before)
    i = state["at"]
    assert ctl.stats.rejected >= 1
    assert cmds[i].status == ControlStatus.FREEZING and "followed trajectory" in cmds[i].reason
    assert ctl.stats.brakes >= 1


def test_the_fast_loop_brakes_on_its_own_while_the_planner_is_slow(column, cache):
    holder = {}

    def make(p):
        holder["ex"] = DelayedExecutor(p, 2)
        return holder["ex"]

    ctl = Controller.for_scenario(column, solvers=cache, executor=make)
    q0 = ctl.planner.start(column.path.point(column.path.start)).q
    state = {}

    def before(i, t):
        if i == 45:
            holder["ex"].delay = None  # from now on the planner never answers
        if i == 52:
            state["adopted"], state["brakes"] = ctl.stats.adopted, ctl.stats.brakes
            _sphere_ahead(ctl, t)

    cmds = _loop(ctl, column, World([]), q0, 90, wait=False, before_step=before)
    assert cmds[51].status == ControlStatus.MOVING
    assert cmds[52].status == ControlStatus.FREEZING and "sensed model" in cmds[52].reason
    assert ctl.stats.brakes == state["brakes"] + 1 and ctl.stats.adopted == state["adopted"]
    # braked inside the margin of a sphere, the planner silent: the fast loop moves away on its own
    # (planner.planning.retreat), from the closest the brake came, without a planner answer
    worst = min(range(52, 90), key=lambda k: cmds[k].sensed_clearance)
    assert ctl.stats.retreats >= 1 and cmds[-1].status == ControlStatus.AVOIDING and "retreating" in cmds[-1].reason
    assert cmds[-1].sensed_clearance > cmds[worst].sensed_clearance + 0.02
    lim = ctl.limits
    dq = np.array([c.dq for c in cmds])
    ddq = np.array([c.ddq for c in cmds])
    assert np.all(np.abs(dq) <= lim.velocity * (1 + 1e-6)) and np.all(np.abs(ddq) <= lim.acceleration * (1 + 1e-6))


def test_on_the_real_clock_a_command_changes_nothing_before_its_deadline(column, cache):
    """The controller module's *committed*: every command's trajectory is the previous command's up to one period
    after its step (adopted answers and the fast loop's own brake alike), so a drive that takes a command up to a
    period late joins it without a jump; the brake itself starts from the followed state at the deadline."""
    ctl = Controller.for_scenario(column, solvers=cache, executor=lambda p: DelayedExecutor(p, 2))
    q0 = ctl.planner.start(column.path.point(column.path.start)).q
    state = {}

    def before(i, t):
        if i == 45:  # the arm speeding up: a brake from now differs from its motion at once
            state["adopted"] = ctl.stats.adopted
            _sphere_ahead(ctl, t)

    cmds = _loop(ctl, column, World([]), q0, 70, wait=False, before_step=before)
    dt = ctl.control.period
    assert state["adopted"] >= 5 and cmds[44].status == ControlStatus.MOVING
    assert cmds[45].status == ControlStatus.FREEZING
    for k in range(1, len(cmds)):
        t_k = k * dt
        for tau in t_k + np.linspace(0.0, dt, 9):
            for a, b in zip(cmds[k].trajectory.at(tau), cmds[k - 1].trajectory.at(tau)):
                np.testing.assert_allclose(a, b, rtol=0, atol=1e-9, err_msg=f"command {k} at {tau:.4f} s")
    # the brake: from the state at the deadline it slows the arm down at once (not a period later)
    speed = [float(np.max(np.abs(cmds[45].trajectory.at(45 * dt + dt + h)[1]))) for h in (0.0, 0.02, 0.05)]
    assert speed[0] > speed[1] > speed[2]
    # a drive one period late on every command: the jerk between its period samples stays within the limit
    rows = [cmds[max(0, k - 2)].trajectory.at(k * dt) for k in range(len(cmds))]
    ddq = np.array([r[2] for r in rows])
    assert np.all(np.abs(np.diff(ddq, axis=0)) / dt <= ctl.limits.jerk * (1 + 1e-3) + 1e-9)


@pytest.mark.parametrize("worker", ["thread", "process"])
def test_workers_make_valid_runs_and_close(column, cache, worker):
    world = World(column.obstacles)
    ctl = Controller.for_scenario(column, solvers=cache, control=ControlSettings(worker=worker))
    q0 = ctl.planner.start(column.path.point(column.path.start)).q
    # paced at half the real rate, so a loaded machine's worker still meets most deadlines
    cmds = _loop(ctl, column, world, q0, 150, wait=False, pace=0.02)
    assert ctl.executor.alive
    st = ctl.stats
    assert st.requests > 5 and st.adopted > 0
    assert st.adopted + st.stale + st.rejected + st.hazards <= st.requests
    true = [world.clearance(column.arm, c.q, c.t) for c in cmds]
    assert min(true) > 0.0
    lim = ctl.limits
    assert np.all(np.abs(np.array([c.dq for c in cmds])) <= lim.velocity * (1 + 1e-6))
    assert np.all(np.abs(np.array([c.ddq for c in cmds])) <= lim.acceleration * (1 + 1e-6))
    q = np.array([c.q for c in cmds])
    dq = np.array([c.dq for c in cmds])
    # perfect tracking of a continuous trajectory: positions are the integral of the velocities
    assert np.max(np.abs(np.diff(q, axis=0) / 0.01 - 0.5 * (dq[1:] + dq[:-1]))) < 0.02
    ctl.close()
    assert not ctl.executor.alive
    ctl.close()  # idempotent


def test_lock_step_with_a_process_worker_plans_in_the_step(column, cache):
    with Controller.for_scenario(column, solvers=cache, control=ControlSettings(worker="process")) as ctl:
        q0 = ctl.planner.start(column.path.point(column.path.start)).q
        world = World(column.obstacles)
        sim = TimedEchoSimulator(world, column.arm, column.triplets, column.sensor, np.random.default_rng(0))
        run = simulate(ctl, world, sim, q0, duration=1.0, score=False, clock="lockstep")
        assert not ctl.executor.alive  # nothing was sent to a worker: no process was forked
        assert ctl.stats.requests == ctl.stats.adopted + ctl.stats.hazards > 0
    assert_limits(run, ctl.limits)


@pytest.mark.parametrize("n", [4, 16])
def test_batched_geometry_matches_the_rules(n):
    sc = make_scenario(n_links=n)
    arm = sc.arm
    rng = np.random.default_rng(n)
    Q = rng.uniform(-0.8, 0.8, (7, arm.nq))
    P = PlanarChain(arm).points(Q)
    for q, p in zip(Q, P):
        assert np.allclose(p, arm.chain_points(q), atol=1e-12, rtol=0)
    K = known_clearances(sc.known, P, arm.link_radius, arm.shoulder_height)
    for p, k in zip(P, K):
        assert k == pytest.approx(sc.known.min_clearance(p, arm.link_radius, arm.shoulder_height), abs=1e-12)
    ctl = Controller.for_scenario(sc, control=ControlSettings(worker="inline"))
    m = ctl.model
    for c in rng.uniform(-0.6, 0.6, (5, 3)):
        m.add_sphere(c + np.array([0, 0, 0.4]), 0.05)
    S = sensed_clearances(m, P, arm.link_radius, reach=10.0)
    for p, s in zip(P, S):
        assert s == pytest.approx(m.clearance(p, arm.link_radius), abs=1e-12)


class _SchedulingReport:
    """A stand-in planning that answers with the scheduling class and niceness of the task it runs in."""

    def plan(self, req):
        tid = threading.get_native_id()
        return PlanAnswer(req.id, req.version, req.t_due,
                          hazard=f"{os.sched_getscheduler(0)} {os.getpriority(os.PRIO_PROCESS, tid)}")


@pytest.mark.skipif(not hasattr(os, "SCHED_BATCH"), reason="Linux scheduling classes")
@pytest.mark.parametrize("kind", [ThreadExecutor, ProcessExecutor])
def test_background_workers_run_nicer_in_the_batch_class(kind):
    """A request written to the worker must not let the woken worker preempt the fast loop that wrote it:
    the worker runs in SCHED_BATCH, WORKER_NICENESS nicer than the caller (planner.planning.executors)."""
    ex = kind(_SchedulingReport())
    z = np.zeros(2)
    req = PlanRequest(1, "replan", 0.0, 0.01, z, z, z, 0, 0.0, False, ControlStatus.MOVING, None, 0, np.zeros((0, 3)),
                      None)
    try:
        ex.submit(req)
        ans, _ = ex.wait(1, timeout=30.0)
    finally:
        ex.close()
    policy, nice = map(int, ans.hazard.split())
    mine = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    assert policy == os.SCHED_BATCH
    assert nice == min(19, mine + WORKER_NICENESS)
    assert os.sched_getscheduler(0) != os.SCHED_BATCH  # the caller's own class is left alone


def test_the_worker_starts_before_the_first_period_when_asked(column, cache):
    """Controller.start_worker forks the process (or starts the thread) outside any step; a closed worker does
    not start again; an inline controller has nothing to start."""
    with Controller.for_scenario(column, solvers=cache, control=ControlSettings(worker="process")) as ctl:
        assert not ctl.executor.alive
        ctl.start_worker()
        assert ctl.executor.alive and ctl.executor.pid is not None
        pid = ctl.executor.pid
        ctl.start_worker()  # idempotent: the same child
        assert ctl.executor.pid == pid
    assert not ctl.executor.alive
    with pytest.raises(WorkerFailed):
        ctl.executor.start()
    with Controller.for_scenario(column, solvers=cache, control=ControlSettings(worker="inline")) as ctl:
        ctl.start_worker()


class _HeldPlanning:
    """A planning held inside its first request until ``release`` is set (a search that does not end while the
    fast loop goes on asking); it answers with the request's id."""

    def __init__(self, release):
        self.release = release

    def plan(self, req):
        self.release.wait(60.0)
        return PlanAnswer(req.id, req.version, req.t_due, hazard=f"planned {req.id}")


@pytest.mark.parametrize("kind", [ThreadExecutor, ProcessExecutor])
def test_requests_to_a_busy_worker_never_block_and_each_gets_one_answer(kind):
    """While the worker is stuck in a search the fast loop goes on asking, with requests as big as a large sensed
    model's: every send returns without the worker (a process worker holds the newest request back while one is
    outstanding, so the pipe never fills; with the pipe full a send waited for the search to end), every request
    gets exactly one answer once the worker is free, and the newest is planned."""
    import multiprocessing as mp

    release = mp.get_context("fork").Event()
    ex = kind(_HeldPlanning(release))
    z = np.zeros(2)
    big = np.zeros((40000, 3))  # ~1 MB a request: a few fill a pipe's buffer
    sent = []

    def ask():
        for i in range(1, 31):
            ex.submit(PlanRequest(i, "replan", 0.0, 0.01, z, z, z, 0, 0.0, False, ControlStatus.MOVING, None, 0, big,
                                  None))
            sent.append(i)

    try:
        ex.start()
        asker = threading.Thread(target=ask, daemon=True)
        asker.start()
        asker.join(timeout=30.0)  # liveness, not speed: a blocked send never returns while the search holds
        assert not asker.is_alive() and sent == list(range(1, 31))
        release.set()
        answers, end = [], time.monotonic() + 60.0
        while len(answers) < 30 and time.monotonic() < end:
            answers += ex.poll()
            time.sleep(0.01)
    finally:
        release.set()
        ex.close()
    assert sorted(a.id for a in answers) == list(range(1, 31))
    planned = {a.id for a in answers if not a.skipped}
    assert 30 in planned and len(planned) <= 3


def test_a_trajectory_adopted_in_a_step_is_not_checked_twice_in_it(column, cache):
    """The fast loop's own check reuses the adoption check of a trajectory adopted in the same step when that one
    covered as long a horizon (the same time, the same model): a step that adopts checks once, and the check it
    stands for holds, run afresh over every shorter horizon (the sample set that passed, in part)."""
    ctl = Controller.for_scenario(column, solvers=cache, executor=lambda p: DelayedExecutor(p, 2))
    q0 = ctl.planner.start(column.path.point(column.path.start)).q
    calls, adopted = [], []
    check = ctl.horizon.check

    def spy(traj, version, t, model, horizon=None):
        res = check(traj, version, t, model, horizon=horizon)
        calls.append((t, traj, None if model is None else model.snapshot(t), res))
        return res

    ctl.horizon.check = spy
    sim = TimedEchoSimulator(World(column.obstacles), column.arm, column.triplets, column.sensor,
                             np.random.default_rng(0))
    q = q0.copy()
    for i in range(300):
        t = i * ctl.control.period
        n = ctl.stats.adopted
        q = ctl.step(t, q, sim.poll(t, q)).q
        if ctl.stats.adopted > n:
            adopted.append(t)
    assert len(adopted) >= 10
    sensed = 0
    for t in adopted:
        in_step = [x for x in calls if x[0] == t]
        assert len(in_step) == 1 and in_step[0][3].ok  # the adoption check only
        _, traj, snap, res = in_step[0]
        sensed += snap is not None and len(snap) > 0
        for f in (0.25, 0.5, 0.75, 1.0):
            assert check(traj, None, t, snap, horizon=f * res.horizon).ok
    assert sensed >= 3  # adopted with something sensed


class _Echo:
    """A stand-in planning that answers at once with a trajectory to the request's configuration."""

    def plan(self, req):
        return PlanAnswer(req.id, req.version, req.t_due, goal=req.q + 1.0, v_goal=np.zeros_like(req.q))


def _request(i):
    z = np.zeros(2)
    return PlanRequest(i, "replan", 0.0, 0.01, z, z, z, 0, 0.0, False, ControlStatus.MOVING, None, 0,
                       np.zeros((0, 3)), None)


def test_the_step_window_keeps_the_couriers_work_out_of_the_next_step():
    """:class:`StepWindow`: work the courier starts late in a period, when its estimate (the longest recent
    piece) would run it into the next step, waits for that step to end; work that fits goes at once; a loop that
    stops stepping does not hold the work for ever."""
    import threading
    w = StepWindow()
    w.period = 0.4
    order = []
    with w.slack():  # a first piece of work: twice its duration is the estimate
        time.sleep(0.12)
    assert w.estimate() >= 0.12
    with w:
        order.append("step 1")
    with w.slack():  # right after a step: it fits
        order.append("fits")
    assert w.held_back == 0

    def late_work():
        with w.slack():
            order.append("late work")

    time.sleep(0.2)  # late in the period: 0.2 + 2 x 0.12 > 0.4
    courier = threading.Thread(target=late_work)
    courier.start()
    time.sleep(0.25)
    with w:
        order.append("step 2")
    courier.join(timeout=10)
    assert order == ["step 1", "fits", "step 2", "late work"] and w.held_back == 1
    time.sleep(0.2)  # no step comes any more: held back at most until two periods after the last start
    done = threading.Event()

    def after_the_last_step():
        with w.slack():
            done.set()

    threading.Thread(target=after_the_last_step, daemon=True).start()
    assert done.wait(timeout=10) and w.held_back == 2


def test_the_process_courier_exchanges_only_outside_the_steps_and_prepares_answers():
    """The process worker's courier (planner.planning.executors.ProcessExecutor) sends nothing and unpickles
    nothing while the fast loop holds ``quiet`` (a step); after it, the answer arrives with what ``prepare``
    made of it (taken once), and a skipped request gets no preparation."""
    ex = ProcessExecutor(_Echo())
    seen = []
    ex.prepare = lambda req, a: seen.append((req.id, a.id)) or ("trajectory of", a.id)
    try:
        ex.start()
        with ex.quiet:
            ex.submit(_request(1))
            ex.submit(_request(2))  # replaces 1, which is answered skipped here
            time.sleep(0.3)
            got = ex.poll()
            assert [(a.id, a.skipped) for a in got] == [(1, True)]  # nothing from the child within a step
        ans, others = ex.wait(2, timeout=30.0)
        assert not others and ans.has_trajectory and np.allclose(ans.goal, 1.0)
        assert seen == [(2, 2)]
        assert ex.take_prepared(2) == (("trajectory of", 2),)
        assert ex.take_prepared(2) is None and ex.take_prepared(1) is None
    finally:
        ex.close()


def test_a_dead_process_worker_is_reported_to_the_next_request():
    """A planner process that dies: the courier sees the pipe close, and the next request raises WorkerFailed
    (the fast loop's caller turns it into a brake and a reason) instead of hanging."""
    ex = ProcessExecutor(_Echo())
    try:
        ex.start()
        ex.submit(_request(1))
        ex.wait(1, timeout=30.0)
        os.kill(ex.pid, 9)
        end = time.monotonic() + 30.0
        while time.monotonic() < end:
            try:
                ex.submit(_request(2))
            except WorkerFailed as exc:
                assert "gone" in str(exc)
                break
            time.sleep(0.05)
        else:
            pytest.fail("a dead worker was never reported")
    finally:
        ex.close()


def test_a_held_arm_whose_target_is_blocked_evades_what_is_inside_the_margin(monkeypatch):
    """The worker's replan: the IK gives a target but the motion to it comes too close to a sensed sphere. With the
    sphere inside the margin of the held arm, the answer is an evasion (up the clearance gradient, checked), not a
    hazard: what blocks the arm may be coming on. With the sphere outside the margin, a hazard that says why."""
    from types import SimpleNamespace

    from planner.planning.worker import REPLAN
    from planner.sensing.model import SensedModel

    sc = make_scenario((), n_links=4)
    arm = sc.arm
    with Controller.for_scenario(sc, mode="clearance") as ctl:
        planning = ctl.planning
        q = np.asarray(ctl.planner.start(sc.path.point(sc.path.start)).q, float)
        target = q.copy()
        target[2] += 0.25  # a positive pitch lowers links 2.. : the tip comes down onto the sphere below it
        tip = arm.chain_points(q)[-1]
        monkeypatch.setattr(planning.planner, "solve_waypoint",
                            lambda *a, **k: (SimpleNamespace(q=target), None, ""))
        answers = {}
        for gap in (0.022, 0.045):  # below the tip: inside the margin (0.03), then outside it
            model = SensedModel(sc.sensor)
            radius = 0.03
            model.add_sphere(tip - np.array([0.0, 0.0, gap + radius + arm.link_radius]), radius)
            now = planning.rules.pose_clearance(q, model).sensed
            assert now == pytest.approx(gap, abs=2e-3)
            req = PlanRequest(1, REPLAN, 0.0, 0.05, q, np.zeros(arm.nv), np.zeros(arm.nv), 1, float(sc.path.start),
                              False, ControlStatus.FROZEN, q.copy(), 0, np.zeros((0, 3)), model, None)
            answers[gap] = (planning.plan(req), model)
        ev, model = answers[0.022]
        assert ev.evasion and ev.has_trajectory and "evading" in ev.reason
        assert planning.rules.pose_clearance(ev.goal, model).sensed > 0.022  # away from it
        held, _ = answers[0.045]
        assert not held.has_trajectory and "the motion to the IK target comes within" in held.hazard


def test_an_evasion_whose_longest_step_is_not_clear_takes_a_shorter_one(monkeypatch):
    """Planning.evade: when the motion to the best candidate step fails its check, another candidate (a shorter
    step or another direction) whose pose and motion keep the needs is the answer, not "no evasive move"."""
    from planner.planning.worker import EVADE
    from planner.sensing.model import SensedModel

    sc = make_scenario((), n_links=4)
    arm = sc.arm
    with Controller.for_scenario(sc, mode="clearance") as ctl:
        planning = ctl.planning
        q = np.asarray(ctl.planner.start(sc.path.point(sc.path.start)).q, float)
        tip = arm.chain_points(q)[-1]
        model = SensedModel(sc.sensor)
        model.add_sphere(tip - np.array([0.0, 0.0, 0.022 + 0.03 + arm.link_radius]), 0.03)
        req = PlanRequest(1, EVADE, 0.0, 0.05, q, np.zeros(arm.nv), np.zeros(arm.nv), 1, float(sc.path.start),
                          False, ControlStatus.FROZEN, q.copy(), 0, np.zeros((0, 3)), model, None)
        free = planning.evade(req, planning_state(req), model)
        assert free is not None and free.evasion
        clear, calls = planning.clear, []

        def first_fails(traj, horizon, m):  # the motion of the first candidate step is not clear
            calls.append(traj.duration)
            got = clear(traj, horizon, m)
            return got if len(calls) > 1 else type(got)(-1.0, -1.0)

        monkeypatch.setattr(planning, "clear", first_fails)
        shorter = planning.evade(req, planning_state(req), model)
        assert len(calls) >= 2 and shorter is not None and shorter.evasion
        assert float(np.max(np.abs(shorter.goal - free.goal))) > 1e-9  # not the step whose motion failed
        assert planning.rules.pose_clearance(shorter.goal, model).sensed > 0.022  # still away from the sphere


def test_an_evasion_between_a_sensed_obstacle_and_the_floor_keeps_off_the_floor():
    """Planning.evade: a sphere coming down onto a link near the floor. The sensed clearance's gradient points
    into the floor (every step along it breaks the known geometry's need); the evasion takes the gradient less its
    component along the known clearance's, and the answer raises the sensed clearance and keeps the known one."""
    from planner.planning.worker import EVADE
    from planner.sensing.model import SensedModel

    sc = make_scenario((), n_links=8)
    arm = sc.arm
    with Controller.for_scenario(sc, mode="clearance") as ctl:
        planning, rules = ctl.planning, ctl.planning.rules
        q = np.asarray(ctl.planner.start(sc.path.point(sc.path.start)).q, float)
        # lower the arm until its lowest link is about 2.5 cm over the floor
        lowest = lambda q: rules.known_clearance(q)  # noqa: E731
        for _ in range(200):
            if lowest(q) <= 0.025:
                break
            q[1] += 0.005
        known0 = lowest(q)
        assert 0.015 < known0 <= 0.03
        pts = arm.chain_points(q)
        k = int(np.argmin(pts[1:, 2])) + 1  # the lowest chain point: the sphere comes down on to it
        model = SensedModel(sc.sensor)
        radius = 0.03
        model.add_sphere(pts[k] + np.array([0.0, 0.0, 0.018 + radius + arm.link_radius]), radius)
        now = rules.pose_clearance(q, model)
        assert now.sensed < now.known and now.sensed < planning.settings.margin
        req = PlanRequest(1, EVADE, 0.0, 0.05, q, np.zeros(arm.nv), np.zeros(arm.nv), 1, float(sc.path.start),
                          False, ControlStatus.FROZEN, q.copy(), 0, np.zeros((0, 3)), model, None)
        ans = planning.evade(req, planning_state(req), model)
        assert ans is not None and ans.evasion and ans.has_trajectory
        got = rules.pose_clearance(ans.goal, model)
        need = rules.segment_need(q, model)
        assert got.sensed > now.sensed + 1e-3 and got.holds(need)


def planning_state(req):
    """The planner worker's state of a request (as Planning.plan makes it)."""
    from planner.planning.worker import _State
    return _State(np.asarray(req.q, float), np.asarray(req.dq, float), np.asarray(req.ddq, float))


def test_an_evasion_between_two_sensed_spheres_raises_both():
    """Planning.evade: the tip link between a sphere below it and one above it, a little further. The binding
    sphere's gradient points into the other (every step along it, of every length tried, lowers the clearance);
    the max-min step (planner.planning.ascent) raises both, and the answer is an evasion that gains clearance."""
    from planner.planning.worker import EVADE
    from planner.sensing.model import SensedModel

    sc = make_scenario((), n_links=4)
    arm = sc.arm
    with Controller.for_scenario(sc, mode="clearance") as ctl:
        planning, rules = ctl.planning, ctl.planning.rules
        q = np.asarray(ctl.planner.start(sc.path.point(sc.path.start)).q, float)
        pts = arm.chain_points(q)
        mid = 0.5 * (pts[-2] + pts[-1])  # the tip link's middle, and its normal in the vertical plane through it
        u = (pts[-1] - pts[-2]) / np.linalg.norm(pts[-1] - pts[-2])
        n = np.array([0.0, 0.0, 1.0]) - u[2] * u
        n /= np.linalg.norm(n)
        model = SensedModel(sc.sensor)
        radius = 0.03
        model.add_sphere(mid - (0.010 + radius + arm.link_radius) * n, radius)
        model.add_sphere(mid + (0.013 + radius + arm.link_radius) * n, radius)
        now = rules.pose_clearance(q, model)
        assert now.sensed == pytest.approx(0.010, abs=2e-3) and now.sensed < now.known
        # the precondition: along the sensed clearance's gradient every step tried lowers it
        eps, g = 1e-3, np.zeros(arm.nq)
        for j in range(arm.nq):
            e = np.zeros(arm.nq)
            e[j] = eps
            g[j] = (rules.pose_clearance(q + e, model).sensed - rules.pose_clearance(q - e, model).sensed) / (2 * eps)
        step = planning.max_step * g / np.max(np.abs(g))
        assert all(rules.pose_clearance(q + f * step, model).sensed <= now.sensed for f in (1.0, 0.5, 0.25, 0.125))
        req = PlanRequest(1, EVADE, 0.0, 0.05, q, np.zeros(arm.nv), np.zeros(arm.nv), 1, float(sc.path.start),
                          False, ControlStatus.FROZEN, q.copy(), 0, np.zeros((0, 3)), model, None)
        ans = planning.evade(req, planning_state(req), model)
        assert ans is not None and ans.evasion and ans.has_trajectory
        got = rules.pose_clearance(ans.goal, model)
        assert got.sensed > now.sensed + 1e-4 and got.holds(rules.segment_need(q, model))


def _approach(planning, traj, centre, radius, t_from, t_to, dt=0.005):
    """Independently of the planner: at every ``dt`` s in ``[t_from, t_to]``, each chain point's and link midpoint's
    speed toward ``centre`` (m/s) and the speed the separation bound allows it at its clearance to the sphere
    (``(c - v_o (T_r + T_stop)) / (T_r + T_stop / 2)``, ``T_stop`` from the fastest joint speed sampled)."""
    arm, c = planning.arm, planning.control
    ts = np.arange(t_from, min(t_to, traj.duration), dt)
    states = [traj.at_time(float(x)) for x in ts]
    pts = np.array([arm.chain_points(np.asarray(q)) for q, _, _ in states])
    pts = np.concatenate([pts, 0.5 * (pts[:, 1:] + pts[:, :-1])], axis=1)
    vel, mid = np.diff(pts, axis=0) / dt, 0.5 * (pts[1:] + pts[:-1])
    rel = centre - mid
    dist = np.linalg.norm(rel, axis=2)
    toward = np.einsum("smx,smx->sm", rel, vel) / dist
    t_stop = planning.limits.stopping(max(np.max(np.abs(np.asarray(dq))) for _, dq, _ in states))[0]
    t, t_arm = c.separation_reaction + t_stop, c.separation_reaction + 0.5 * t_stop
    allowed = np.maximum(0.0, (dist - radius - arm.link_radius - c.obstacle_speed * t) / t_arm)
    return toward, allowed


def test_the_separation_bound_slows_an_approach_to_a_sensed_sphere_but_not_a_retreat():
    """Planning.point_limited with the sensed model (speed and separation): a move of the tip down toward a sphere
    4 cm below it is slowed until no point approaches the sphere faster than the bound allows at its clearance
    (checked here at every 5 ms, independently of the planner's 20 ms samples); the same move away from the
    sphere is planned as without the model; a sphere so close that no approach can stop short of it leaves no
    trajectory, and says so."""
    from planner.planning.worker import _State
    from planner.sensing.model import SensedModel

    sc = make_scenario((), n_links=4)
    arm = sc.arm
    with Controller.for_scenario(sc, mode="clearance") as ctl:
        planning = ctl.planning
        q = np.asarray(ctl.planner.start(sc.path.point(sc.path.start)).q, float)
        rest = _State(q, np.zeros(arm.nv), np.zeros(arm.nv))
        down, up = q.copy(), q.copy()
        down[2] += 0.3  # a positive pitch lowers links 2.. : the tip comes down toward the sphere
        up[2] -= 0.3
        tip, radius = arm.chain_points(q)[-1], 0.03
        centre = tip - np.array([0.0, 0.0, 0.04 + radius + arm.link_radius])
        model = SensedModel(sc.sensor)
        model.add_sphere(centre, radius)
        zero = np.zeros(arm.nv)
        fast, s_fast = planning.point_limited(rest, down, zero)
        slow, s_slow = planning.point_limited(rest, down, zero, model)
        assert fast is not None and slow is not None and not planning.separation_failed
        assert s_slow < 0.7 * s_fast and slow.duration > fast.duration
        window = planning.separation_window
        toward, allowed = _approach(planning, fast, centre, radius, 0.0, window)
        assert np.max(toward - allowed) > 0.05  # unlimited, it comes on faster than it could stop
        toward, allowed = _approach(planning, slow, centre, radius, 0.0, window)
        assert np.all(toward <= 1.05 * allowed + 2e-3), float(np.max(toward - allowed))
        away, s_away = planning.point_limited(rest, up, zero, model)
        assert s_away == planning.point_limited(rest, up, zero)[1]
        near = SensedModel(sc.sensor)
        near.add_sphere(tip - np.array([0.0, 0.0, 0.004 + radius + arm.link_radius]), radius)
        none, _ = planning.point_limited(rest, down, zero, near)
        assert none is None and planning.separation_failed
