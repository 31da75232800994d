"""The controller when the world misbehaves (issue 20, items 1-3): junk readings, silent triplets, gaps between
steps, an arm that does not follow. Lock-step (``worker="inline"``), a small arm, an empty world."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.core.errors import InvalidSetting
from planner.planning.controller import Controller
from planner.planning.settings import ControlSettings
from planner.planning.status import ControlStatus, FreezeReason, reason_code
from planner.sensing.readings import TripletReading
from planner.world.echoes import TimedEchoSimulator
from planner.world.scenario import make_scenario
from planner.world.truth import World

HOLD = (ControlStatus.FREEZING, ControlStatus.FROZEN)


@pytest.fixture(scope="module")
def small():
    return make_scenario(n_links=3, name="faults")


def _controller(sc, **kw):
    ctl = Controller.for_scenario(sc, control=ControlSettings(worker="inline", **kw))
    q0 = ctl.planner.start(sc.path.point(sc.path.start)).q
    return ctl, q0


def _sim(sc, frames=None, seed=0):
    return TimedEchoSimulator(World(()), sc.arm, frames if frames is not None else sc.triplets, sc.sensor,
                              np.random.default_rng(seed))


def _run(ctl, sim, q, t0, steps, *, extra=(), sim_from=0.0):
    """``steps`` lock-step periods from ``t0``; the simulator's clock starts at ``sim_from`` (a fresh simulator
    after a gap: its boards start then, rather than firing through the whole gap first)."""
    cmds = []
    for i in range(steps):
        t = t0 + i * ctl.control.period
        got = [TripletReading(r.frame, r.echo_us, r.t + sim_from) for r in sim.poll(t - sim_from, q)]
        cmd = ctl.step(t, q, got + list(extra), wait=True)
        cmds.append(cmd)
        q = cmd.q
    return cmds, q


def test_junk_readings_are_counted_never_raised(small):
    ctl, q0 = _controller(small)
    f = small.triplets[0]
    junk = [None, 3, "x", TripletReading("nosuch", (1, 2, 3), 0.0), TripletReading(f, (math.nan, 0, 0), 0.0),
            TripletReading(f, (0, 0, 0), 50.0), TripletReading(f, (0, 0, -1), 0.0), TripletReading(f, (1, 2), 0.0)]
    cmd = ctl.step(0.0, q0, junk, wait=True)
    assert cmd.rejected_readings == {"unknown_triplet": 4, "non_finite_echo": 1, "from_the_future": 1,
                                     "negative_echo": 1, "malformed": 1}
    cmd = ctl.step(0.01, cmd.q, 42, wait=True)  # not even a collection
    assert cmd.rejected_readings == {"unknown_triplet": 1}
    assert ctl.stats.rejected_readings["unknown_triplet"] == 5
    cmd = ctl.step(0.02, cmd.q, [TripletReading(f, (0, 0, 0), -10.0)], wait=True)  # older than the pose history
    assert cmd.rejected_readings == {"too_old": 1}
    for bad_q in (np.full(small.arm.nq, np.nan), np.zeros(small.arm.nq + 1), "q"):
        with pytest.raises(InvalidSetting):
            ctl.step(0.03, bad_q, [], wait=True)
    for bad_t in (math.nan, math.inf, 0.02, "0.05"):
        with pytest.raises(InvalidSetting):
            ctl.step(bad_t, cmd.q, [], wait=True)


def test_a_silent_triplet_brakes_and_holds_until_heard_again(small):
    ctl, q0 = _controller(small)
    quiet = small.triplets[1]
    others = [f for f in small.triplets if f != quiet]
    timeout = ctl.watchdog.timeout_s
    cmds, q = _run(ctl, _sim(small, others), q0, 0.0, int(timeout / ctl.control.period) + 30)
    assert all(not c.silent_triplets for c in cmds[: int(timeout / ctl.control.period) - 1])
    last = cmds[-1]
    assert last.silent_triplets == (quiet,) and last.status in HOLD
    assert reason_code(last.reason) == FreezeReason.SILENT_TRIPLETS and quiet in last.reason
    t1 = len(cmds) * ctl.control.period
    cmds, q = _run(ctl, _sim(small, seed=1), q, t1, 60)
    assert not cmds[-1].silent_triplets and cmds[-1].status not in HOLD
    assert ControlStatus.RESUMING in [c.status for c in cmds]


def test_a_gap_brakes_from_the_measured_state_within_the_limits(small):
    ctl, q0 = _controller(small, watchdog_cycles=None)
    cmds, q = _run(ctl, _sim(small), q0, 0.0, 60)
    assert np.max(np.abs(cmds[-1].dq)) > 0  # moving when the gap comes
    t = 59 * ctl.control.period + 1000.0
    cmd = ctl.step(t, q, [], wait=True)
    lim = small.arm.limits
    assert np.all(cmd.q >= lim.lower - 1e-9) and np.all(cmd.q <= lim.upper + 1e-9)
    assert np.max(np.abs(cmd.q - q)) < 0.05 and cmd.status in HOLD and "gap" in cmd.resync
    assert reason_code(cmd.reason) == FreezeReason.STEP_GAP and ctl.stats.gaps == 1
    cmds, _ = _run(ctl, _sim(small, seed=2), cmd.q, t + ctl.control.period, 50, sim_from=t)
    assert cmds[-1].status not in HOLD  # planned again from there (hazard-free for resume_after: resuming)


def test_a_bump_replans_from_the_measured_state_and_a_drifting_arm_brakes(small):
    ctl, q0 = _controller(small, watchdog_cycles=None)
    cmds, q = _run(ctl, _sim(small), q0, 0.0, 60)
    bumped = q + 0.03
    cmd = ctl.step(0.6, bumped, [], wait=True)
    assert cmd.tracking_error == pytest.approx(0.03, abs=1e-9) and "tracking error" in cmd.resync
    assert np.max(np.abs(cmd.q - bumped)) < 0.02 and cmd.status not in HOLD and ctl.stats.resyncs == 1
    q = cmd.q
    for k in range(1, 4):  # the arm keeps leaving its command
        q = q + 0.02
        cmd = ctl.step(0.6 + 0.01 * k, q, [], wait=True)
        q = cmd.q
    assert cmd.status in HOLD and reason_code(cmd.reason) == FreezeReason.TRACKING_LOST


def _within_limits(cmds, limits, arm, period):
    lo, hi = np.asarray(arm.limits.lower), np.asarray(arm.limits.upper)
    v, a, j = limits.velocity, limits.acceleration, limits.jerk
    for c in cmds:
        assert np.all(c.q >= lo - 1e-9) and np.all(c.q <= hi + 1e-9)
        assert np.all(np.abs(c.dq) <= v * (1 + 1e-6) + 1e-9) and np.all(np.abs(c.ddq) <= a * (1 + 1e-6) + 1e-9)
    for c0, c1 in zip(cmds, cmds[1:]):
        # the motion is continuous and jerk-limited: c1 comes from a trajectory that leaves c0's at c1's step time
        # t1 = c1.t - period; a step earlier than c0.t (jitter) may leave it before c0.t was reached, so
        # |ddq1 - ddq0| <= j ((c1.t - t1) + (c0.t - t1)) then, and j (c1.t - c0.t) otherwise
        t1 = c1.t - period
        span = (c1.t - c0.t) + 2 * max(0.0, c0.t - t1)
        jerk = np.abs(c1.ddq - c0.ddq) / span
        assert np.all(jerk <= j * (1 + 1e-3) + 1e-6), (jerk, j)


_JUNK = st.one_of(st.none(), st.integers(), st.text(max_size=3),
                  st.builds(TripletReading, st.sampled_from(["nosuch", "tri_x"]), st.just((1, 2, 3))),
                  st.builds(lambda e, t: ("echo", e, t), st.floats(allow_nan=True), st.floats(allow_nan=True)))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(data=st.data())
def test_fuzzed_steps_keep_every_command_within_the_limits(small, data):
    ctl, q0 = _controller(small)
    sim = _sim(small, seed=data.draw(st.integers(0, 3)))
    arm, dt = small.arm, ctl.control.period
    lo, hi = np.asarray(arm.limits.lower), np.asarray(arm.limits.upper)
    q, t, cmds = q0.copy(), 0.0, []
    for _ in range(data.draw(st.integers(5, 40))):
        kind = data.draw(st.sampled_from(["normal"] * 6 + ["jitter", "gap", "repeat", "bump", "junk", "echo"]))
        if kind == "repeat" and cmds:
            with pytest.raises(InvalidSetting):
                ctl.step(t, q, [], wait=True)
            continue
        t += dt * (data.draw(st.floats(1.2, 300.0)) if kind == "gap" else
                   data.draw(st.floats(0.3, 1.9)) if kind == "jitter" else 1.0)
        readings = list(sim.poll(t, q))
        if kind == "bump":
            q = np.clip(q + data.draw(st.floats(-0.2, 0.2)) * np.eye(arm.nq)[data.draw(st.integers(0, arm.nq - 1))],
                        lo, hi)
        if kind == "junk":
            readings += data.draw(st.lists(_JUNK, max_size=4))
        if kind == "echo":
            f = data.draw(st.sampled_from(small.triplets))
            e = tuple(data.draw(st.lists(st.one_of(st.integers(-5, 40_000), st.floats(allow_nan=True)),
                                         min_size=3, max_size=3)))
            readings.append(TripletReading(f, e, t - data.draw(st.floats(-0.01, 5.0))))
        cmd = ctl.step(t, q, readings, wait=True)
        cmds.append(cmd)
        q = cmd.q
    _within_limits(cmds, ctl.limits, arm, dt)


def test_a_command_followed_alone_brakes_to_rest_within_the_limits(small):
    """A drive that gets no newer command (the controller stalled) follows the last command's trajectory, which
    brakes to rest within the limits after max_gap_periods periods instead of running on at its final velocity;
    the controller, back after the gap, brakes from where that trajectory is then."""
    ctl, q0 = _controller(small, watchdog_cycles=None)
    cmds, q = _run(ctl, _sim(small), q0, 0.0, 60)
    c, dt = cmds[-1], ctl.control.period
    assert np.max(np.abs(c.dq)) > 0.05  # moving when the controller stalls
    drive, t_step = c.trajectory, c.t - dt
    t_stop = t_step + ctl.control.max_gap_periods * dt
    for t in np.linspace(t_step, t_stop, 7):  # the followed trajectory itself until then
        for a, b in zip(drive.at(t), drive.followed.at(t)):
            np.testing.assert_allclose(a, b, atol=1e-12)
    lim, arm = ctl.limits, small.arm
    lo, hi = np.asarray(arm.limits.lower), np.asarray(arm.limits.upper)
    ts = t_stop + np.arange(0, 200) * 1e-3
    states = [drive.at(t) for t in ts]
    dq = np.array([s[1] for s in states])
    ddq = np.array([s[2] for s in states])
    assert np.all(np.abs(dq) <= lim.velocity * (1 + 1e-6)) and np.all(np.abs(ddq) <= lim.acceleration * (1 + 1e-6))
    assert np.all(np.abs(np.diff(ddq, axis=0)) / 1e-3 <= lim.jerk * (1 + 1e-3) + 1e-6)
    q_late, dq_late, ddq_late = drive.at(t_step + 1000.0)
    assert np.max(np.abs(dq_late)) < 1e-9 and np.max(np.abs(ddq_late)) < 1e-9 and np.all(q_late >= lo) and np.all(q_late <= hi)
    assert np.max(np.abs(q_late - c.q)) < 0.05  # stopped near where it was, not 1000 s further on
    assert not np.all((drive.followed.at(t_step + 1000.0)[0] >= lo) & (drive.followed.at(t_step + 1000.0)[0] <= hi))
    cmd = ctl.step(t_step + 1000.0, q_late, [], wait=True)  # the arm where the drive left it
    assert reason_code(cmd.reason) == FreezeReason.STEP_GAP and cmd.status == ControlStatus.FROZEN
    assert np.max(np.abs(cmd.dq)) == 0 and np.max(np.abs(cmd.q - q_late)) < 1e-9
