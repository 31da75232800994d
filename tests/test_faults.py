"""The fault injectors (planner.world.faults) and the loop's gaps: each does what it says to what it wraps, and
nothing else. Lock-step, a small arm, an empty world (the controller's own handling of the faults is in
tests/test_control_faults.py)."""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest

from planner.core.errors import InvalidSetting, UnknownName
from planner.evaluation.limits import period_limits
from planner.evaluation.scoring import score_closed_loop
from planner.planning.controller import Controller
from planner.planning.settings import ControlLimits, ControlSettings
from planner.planning.status import FreezeReason, reason_code
from planner.runs.closed_loop import Clock, ReadingSources, simulate
from planner.runs.faults import FaultCase, FaultSettings, run_fault_case
from planner.sensing.readings import TripletReading
from planner.world.echoes import TimedEchoSimulator
from planner.world.faults import BoardSabotage, BumpedPlant, FaultyReadings, ReadingFault, StepGap
from planner.world.realtime_boards import RealTimeBoards
from planner.world.scenario import make_scenario
from planner.world.truth import World
from tests.closed_loop_checks import require_firmware
from tests.test_hil_loop import _echo_sim_children

HOLD = ("freezing", "frozen")


@pytest.fixture(scope="module")
def small():
    return make_scenario(n_links=3, name="faults")


class _Fixed:
    """A source that returns the same readings, stamped at every poll's time, for every triplet ``frames``."""

    def __init__(self, frames):
        self.frames = tuple(frames)
        self.skipped: list[float] = []

    def poll(self, t, q):
        return [TripletReading(f, (100, 200, 300), t) for f in self.frames]

    def skip(self, t):
        self.skipped.append(t)


def test_faulty_readings_fault_the_window_and_the_triplets_named():
    src = FaultyReadings(_Fixed(("a", "b")), ReadingFault.NAN, 1.0, 0.5, frames={"a"})
    assert [r.echo_us for r in src.poll(0.99, None)] == [(100, 200, 300)] * 2  # before the window
    inside = src.poll(1.0, None)
    assert math.isnan(inside[0].echo_us[0]) and inside[0].echo_us[1:] == (200, 300) and inside[1].echo_us == (100, 200, 300)
    assert [r.echo_us for r in src.poll(1.5, None)] == [(100, 200, 300)] * 2  # the window is half-open
    assert src.n_faulted == 1 and len(src.injected) == 1 and src.injected[0].kind == "readings_nan"
    expect = {ReadingFault.DROP: None, ReadingFault.INF: (math.inf, 200, 300), ReadingFault.NEGATIVE: (-101.0, 200, 300),
              ReadingFault.SHORT: (100, 200)}
    for fault, echo in expect.items():
        got = FaultyReadings(_Fixed(("a",)), fault, 0.0, 1.0).poll(0.5, None)
        assert (got == []) if echo is None else (got[0].echo_us == echo), (fault, got)
    wrapped = FaultyReadings(_Fixed(("a",)), "drop", 0.0, 1.0)
    wrapped.skip(3.0)
    assert wrapped.source.skipped == [3.0] and wrapped.frames == ("a",)
    with pytest.raises(UnknownName):
        FaultyReadings(_Fixed(("a",)), "garbled", 0.0, 1.0)
    with pytest.raises(InvalidSetting):
        FaultyReadings(_Fixed(("a",)), "nan", 0.0, 0.0)


def test_a_dropout_of_every_triplet_brakes_holds_and_resumes(small):
    ctl = Controller.for_scenario(small, control=ControlSettings(worker="inline"))
    q0 = ctl.planner.start(small.path.point(small.path.start)).q
    sim = TimedEchoSimulator(World(()), small.arm, small.triplets, small.sensor, np.random.default_rng(0))
    run = simulate(ctl, World(()), FaultyReadings(sim, "drop", 1.0, 1.0), q0, duration=3.0, clock=Clock.LOCKSTEP)
    t, status = run.t, np.array(run.status)
    timeout = ctl.watchdog.timeout_s
    assert not any(s in HOLD for s in status[t < 1.0 + timeout - 0.16])  # heard until the window (a cycle late)
    held = (t > 1.0 + timeout + 0.1) & (t < 2.0)
    assert np.all(np.isin(status[held], HOLD))
    assert all(reason_code(run.reasons[i]) == FreezeReason.SILENT_TRIPLETS for i in np.flatnonzero(held))
    assert status[-1] not in HOLD  # heard again, resumed
    assert score_closed_loop(run, small.arm, ctl.limits)["limit_violations"] == 0


def test_a_gap_jumps_the_loop_and_the_readings_of_the_gap_are_lost(small):
    ctl = Controller.for_scenario(small, control=ControlSettings(worker="inline", watchdog_cycles=None))
    q0 = ctl.planner.start(small.path.point(small.path.start)).q
    sim = TimedEchoSimulator(World(()), small.arm, small.triplets, small.sensor, np.random.default_rng(0))
    seen: list = []
    step = ctl.step

    def spied(t, q, readings=(), **kw):
        seen.append((t, list(readings)))
        return step(t, q, readings, **kw)

    ctl.step = spied
    run = simulate(ctl, World(()), sim, q0, duration=1.0, clock=Clock.LOCKSTEP, gaps=[StepGap(0.5, 1000.0)])
    t = run.t
    gap = run.info["gaps"]
    assert len(t) == 100 and len(gap) == 1
    assert {k: gap[0][k] for k in ("at_s", "length_s", "resumed_s")} == {
        "at_s": 0.5, "length_s": 1000.0, "resumed_s": pytest.approx(1000.5)}
    # the arm inside the gap: at every boundary of it, where the drive left it, scored (the floor, > 0)
    assert len(run.gap_t) == 1 and len(run.gap_t[0]) == 100_000 and run.gap_q[0].shape == (100_000, small.arm.nq)
    assert np.allclose(np.diff(run.gap_t[0]), 0.01)
    assert run.gap_t[0][0] == pytest.approx(0.5) and run.gap_t[0][-1] == pytest.approx(1000.49)
    low = float(np.min(run.gap_true_clearance[0]))
    assert gap[0]["min_true_clearance_m"] == pytest.approx(low) and low > 0
    i = int(np.flatnonzero(np.diff(t) > 1.0)[0])
    assert t[i] == pytest.approx(0.49) and t[i + 1] == pytest.approx(1000.5)
    assert np.allclose(np.diff(t[: i + 1]), 0.01) and np.allclose(np.diff(t[i + 1:]), 0.01)
    assert run.status[i + 1] in HOLD and reason_code(run.reasons[i + 1]) == FreezeReason.STEP_GAP
    assert ctl.stats.gaps == 1
    # nobody read the boards in the gap: the first step after it gets nothing sent before it resumed
    after = [r for tt, rs in seen if tt > 1000 for r in rs]
    assert after and min(r.t for r in after) > 1000.5
    # the arm where the drive left it (at rest, within the limits), the scores over the real time between rows
    lo, hi = small.arm.limits.lower, small.arm.limits.upper
    assert np.all(run.q >= lo - 1e-9) and np.all(run.q <= hi + 1e-9) and np.max(np.abs(run.dq[i + 1])) < 1e-9
    assert score_closed_loop(run, small.arm, ctl.limits)["limit_violations"] == 0
    with pytest.raises(InvalidSetting, match="lock-step"):
        simulate(ctl, World(()), sim, q0, duration=0.1, clock=Clock.WALL, gaps=[StepGap(0.5, 1.0)])
    with pytest.raises(InvalidSetting):
        StepGap(-1.0, 1.0)


def test_what_comes_at_the_arm_in_a_gap_is_scored_and_counted_apart(small):
    """An obstacle there only inside a gap (over the arm's base: any pose collides) is a collision the rows never
    see; it is scored, and counted as begun while no step ran; one there after the gap too began in the gap."""
    from planner.model.obstacles import Sphere
    from planner.world.moving import Present

    base = Sphere(tuple(small.arm.chain_points(np.zeros(small.arm.nq))[0]), 0.12, "on the base")
    q0 = None
    for until, after in ((1.2, False), (2.0, True)):
        ctl = Controller.for_scenario(small, control=ControlSettings(worker="inline", watchdog_cycles=None))
        q0 = ctl.planner.start(small.path.point(small.path.start)).q if q0 is None else q0
        world = World((), moving=[Present(base, 0.7, until)])
        run = simulate(ctl, world, None, q0, duration=2.5, clock=Clock.LOCKSTEP, gaps=[StepGap(0.5, 1.0)])
        sc = score_closed_loop(run, small.arm, ctl.limits)
        hit = run.gap_true_clearance[0] < 0
        assert np.any(hit) and sc["collided"] and sc["collided_unsupervised"] and sc["collisions_under_control"] == 0
        assert sc["unsupervised_colliding_periods"] == int(np.sum(hit)) and sc["min_true_clearance_m"] < 0
        assert bool(np.any(run.true_clearance < 0)) == after  # the rows see it only when it is still there after
        assert sc["colliding_periods"] == int(np.sum(hit)) + int(np.sum(run.true_clearance < 0))
    # the same obstacle put there while the loop runs is a collision under control
    ctl = Controller.for_scenario(small, control=ControlSettings(worker="inline", watchdog_cycles=None))
    run = simulate(ctl, World((), moving=[Present(base, 0.7, 1.2)]), None, q0, duration=2.0, clock=Clock.LOCKSTEP)
    sc = score_closed_loop(run, small.arm, ctl.limits)
    assert sc["collisions_under_control"] == 1 and not sc["collided_unsupervised"] and run.gap_t == ()


def test_period_limits_take_the_time_between_rows():
    lim = ControlLimits(np.ones(1), np.ones(1), np.ones(1))
    ddq = np.array([[0.0], [0.5], [0.5]])
    dq = np.zeros((3, 1))
    assert period_limits(dq, ddq, 0.01, lim).violated.tolist() == [False, True, False]  # 50 rad/s^3 in 10 ms
    assert period_limits(dq, ddq, np.array([1.0, 0.01]), lim).violated.tolist() == [False, False, False]


def test_a_bump_knocks_the_measured_state_once_and_the_controller_replans(small):
    ctl = Controller.for_scenario(small, control=ControlSettings(worker="inline", watchdog_cycles=None))
    q0 = ctl.planner.start(small.path.point(small.path.start)).q
    sim = TimedEchoSimulator(World(()), small.arm, small.triplets, small.sensor, np.random.default_rng(0))
    plant = BumpedPlant(small.arm, 0.5, 1, -0.3)
    run = simulate(ctl, World(()), sim, q0, duration=1.0, clock=Clock.LOCKSTEP, plant=plant)
    k = int(np.argmax(run.tracking_error))
    assert run.t[k] == pytest.approx(0.5) and run.tracking_error[k] == pytest.approx(0.3)
    assert np.count_nonzero(run.tracking_error > 1e-9) == 1 and len(plant.injected) == 1  # once
    assert ctl.stats.resyncs == 1 and abs(run.q[k + 1, 1] - run.q[k, 1]) < 0.03  # on from where it was knocked
    assert score_closed_loop(run, small.arm, ctl.limits)["limit_violations"] == 0
    with pytest.raises(InvalidSetting):
        BumpedPlant(small.arm, 0.5, small.arm.nq, 0.3)


def test_reading_sources_skip_and_count():
    a, b = _Fixed(("a",)), _Fixed(("b", "c"))
    src = ReadingSources(a, None, b)
    src.poll(0.1, None)
    src.skip(2.0)
    assert src.counts == [1, 2] and a.skipped == [2.0] == b.skipped


def test_board_sabotage_kills_or_stops_the_board_at_its_time(small):
    require_firmware()
    frame = small.triplets[0]
    for failure, kind in (("kill", "dead"), ("stop", "hung")):
        with RealTimeBoards(small.arm, World(()), small.sensor, [frame], timeout=0.3) as boards:
            q = np.zeros(small.arm.nq)
            sab = BoardSabotage(boards, failure, 0.2)
            t0 = time.perf_counter()
            sab.poll(0.0, q)
            assert sab.injected == [] and os.path.exists(f"/proc/{boards.pids[0]}")
            while not boards.faults and time.perf_counter() - t0 < 5.0:
                sab.poll(time.perf_counter() - t0, q)
                time.sleep(0.01)
            assert [f.kind for f in boards.faults] == [kind] and sab.injected[0].t >= 0.2
            assert sab.injected[0].kind == f"board_{failure}"
        assert _echo_sim_children() == []
    with RealTimeBoards(small.arm, World(()), small.sensor, [frame]) as boards:
        with pytest.raises(InvalidSetting):
            BoardSabotage(boards, "kill", 0.2, board=1)


@pytest.mark.parametrize("fault", ["dropout_one_5s", "dropout_all_5s"])
def test_a_held_arm_with_silent_triplets_still_moves_away_from_what_came_at_it(tmp_path, fault):
    """Triplets fall silent as the arm evades a sphere crossing at 0.1 m/s (the faults experiment, the sphere,
    N = 4, seed 1): held still, the arm was hit, by 5.7 cm, 1 s after the dropout (one triplet: the others kept
    sensing the sphere come; every triplet: the model stopped growing its spheres at their cap). It moves away
    from what the other triplets sense, and from where a blind arm's spheres can have got to at the declared
    speed."""
    r = run_fault_case(FaultCase(fault, "sphere", 4, 1), tmp_path, FaultSettings(duration_s=7.0, write_replay=False))
    assert r.silent_steps > 100 and r.injected and r.injected[0]["kind"] == "readings_drop"
    assert not r.collided and r.min_true_clearance_m > 0.01 and r.limit_violations == 0
