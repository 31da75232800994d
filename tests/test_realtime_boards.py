"""The boards in real time (planner.world.realtime_boards.RealTimeBoards over ``echo_sim --live --realtime``).

One simulated Uno paced to the wall clock, its queries answered by a background thread at the pose of the
latest poll. No test asserts how fast the machine is: the frame periods are checked in board time against
the firmware's own timing (:class:`planner.sensing.timing.FirmwareTiming`), and "never ahead of the wall
clock" is a property of every frame. Skipped when the simulated board is not built (``make firmware``),
except with ``CI=true``, where that fails.
"""

from __future__ import annotations

import itertools
import math
import os
import signal
import subprocess
import time

import numpy as np
import pytest

from planner.model.obstacles import Sphere
from planner.sensing.echo import SensorTriplet
from planner.sensing.protocol import MICROS_TICK_US, format_line
from planner.sensing.sound import speed_of_sound
from planner.sensing.timing import FirmwareTiming
from planner.world.board import FIRMWARE_ELF, HARNESS
from planner.world.echoes import true_range
from planner.world.realtime_boards import BoardFaultKind, RealTimeBoards
from planner.world.scenario import paper_column
from planner.world.truth import World
from tests.closed_loop_checks import require_firmware
from tests.test_hil_loop import _echo_sim_children

pytestmark = pytest.mark.firmware

FRAME = "tri_2_208_left"
TEMP_C = 20.0
# one micros() tick plus the Timer0 interrupt (80 cycles = 5 us) that may delay one edge (firmware/README.md)
ECHO_TOL_US = MICROS_TICK_US + 5.0
# a cycle's length beyond the FirmwareTiming sum: digitalWrite/pulse-timing overhead of the firmware's loop,
# bounded by the lock-step measurement of tests/test_hil_loop.py (the mean within 2 ms of the model)
CYCLE_TOL_S = 2e-3
WAIT_S = 10.0  # longest wall time a test waits for frames (a board is far faster: a bound, not a speed)


@pytest.fixture(scope="module")
def setup():
    require_firmware()
    sc = paper_column()
    arm = sc.arm
    q_view = np.zeros(arm.nq)
    q_view[1:] = (0.3, -0.4, -0.3, -0.2)  # the arm bent up and over, as along the paper's path
    pl = arm.frame_placement(q_view, FRAME)
    axis = np.asarray(pl.rotation[:, 0], float)
    sphere = Sphere(tuple(np.asarray(pl.translation) + 0.30 * axis), 0.05)
    q_away = q_view.copy()
    q_away[0] += math.pi / 2  # the base turned a quarter: the sphere out of every cone
    return sc, World([sphere], floor_z=None), q_view, q_away


def _ranges(sc, world, q) -> list[float]:
    """The noise-free ranges (m) the three sensors of FRAME measure at ``q`` (inf: no echo)."""
    pl = sc.arm.frame_placement(q, FRAME)
    pos = SensorTriplet.from_arm(sc.arm, FRAME, sc.sensor).positions_world(pl)
    return [true_range(world.static, p, pl.rotation[:, 0], sc.sensor) for p in pos]


def _cycle_s(timing: FirmwareTiming, frame) -> float:
    """The firmware's nominal cycle of ``frame`` (its echo times and the length of its line), s."""
    us = sum(timing.sensor_us(t) for t in frame.reading.echo_us)
    return (us + len(format_line(frame.reading)) * 10 / timing.baud * 1e6) * 1e-6


def _gone(pid: int) -> bool:
    return not os.path.exists(f"/proc/{pid}")


def test_frames_follow_the_firmware_cycle_and_the_pose(setup):
    sc, world, q_view, q_away = setup
    r_view = _ranges(sc, world, q_view)
    assert all(0.2 < r < 0.3 for r in r_view) and all(math.isinf(r) for r in _ranges(sc, world, q_away))
    c = speed_of_sound(TEMP_C)
    echo_ref = [2 * r / c * 1e6 for r in r_view]
    got: list = []
    with RealTimeBoards(sc.arm, world, sc.sensor, [FRAME], temperature_c=TEMP_C) as boards:
        t0 = time.perf_counter()
        q, switched, n_before = q_view, None, 0
        while time.perf_counter() - t0 < WAIT_S:
            t = time.perf_counter() - t0
            new = boards.poll(t, q)
            assert all(r.t <= t for r in new), (t, new)  # nothing stamped after the time it is handed out for
            got += new
            if switched is None and len(got) >= 4:
                q, switched, n_before = q_away, t, len(got)
            if switched is not None and len(got) >= n_before + 3:
                break
            time.sleep(0.005)
        arrivals = boards.arrivals()
        info = boards.info()
        pids = boards.pids
    assert _echo_sim_children() == [] and all(_gone(p) for p in pids)  # closed: nothing left behind
    assert switched is not None and len(got) >= n_before + 3, info
    assert info["frames_per_board"] == [len(got)] == [len(arrivals)] and info["reader_bad"] == 0
    assert [a.t for a in arrivals] == [r.t for r in got] and all(r.frame == FRAME for r in got)
    assert all(0 < a.t <= b.t for a, b in itertools.pairwise(got))
    # at the pose of the polls: the sphere before the switch, nothing once a whole cycle was run after it
    for r in got[:n_before]:
        assert all(abs(us - ref) <= ECHO_TOL_US for us, ref in zip(r.echo_us, echo_ref)), (r, echo_ref)
    assert all(r.echo_us == (0, 0, 0) for r in got[n_before + 1:]), got[n_before:]
    # board time: each frame's period is the firmware's cycle for what it measured; the queries were answered
    timing = boards.timing
    for a, b in itertools.pairwise(arrivals):
        assert abs((b.frame.t - a.frame.t) - _cycle_s(timing, b.frame)) < CYCLE_TOL_S, (a, b)
    assert arrivals[0].frame.t < _cycle_s(timing, arrivals[0].frame) + 0.1  # the first after the board's setup
    assert info["queries"] >= 3 * len(got) and info["queries_before_pose"] == 0
    lat = info["latency_ms"]
    assert 0 < lat["median"] <= lat["p99"] <= lat["max"]
    # the frame count agrees with the board time reached (the last pacing report), cycle by cycle
    cycles = sum(_cycle_s(timing, a.frame) for a in arrivals)
    assert arrivals[-1].frame.t - CYCLE_TOL_S * len(arrivals) - 0.1 < cycles <= arrivals[-1].frame.t + 1e-3
    assert info["board_time_s"][0] >= arrivals[-1].frame.t - 0.1 - 1e-6
    assert 0 < info["realtime_factor"][0] <= 1.0  # paced: never ahead of the wall clock
    print(f"\nreal time, one board: {info}")


def test_board_time_never_runs_ahead_of_the_wall_clock(setup):
    """In slow motion (board time at 0.1 of the wall clock: a board on any machine would be ahead unpaced),
    no frame is complete in board time before its time on the wall clock, and the pacing reports agree."""
    sc, world, q_view, _ = setup
    scale = 0.1
    with RealTimeBoards(sc.arm, world, sc.sensor, [FRAME], time_scale=scale) as boards:
        boards.start(q=q_view)
        t_end = time.perf_counter() + WAIT_S
        while len(boards.arrivals()) < 3 and time.perf_counter() < t_end:
            boards.poll(boards.info()["elapsed_s"], q_view)
            time.sleep(0.01)
        info = boards.info()
        arrivals = boards.arrivals()
        started = boards._started_at[0]
    assert len(arrivals) >= 3, info
    for a in arrivals:
        assert a.frame.t <= scale * (a.t - started), a  # the harness started after `started`
    assert info["board_time_s"][0] <= scale * (info["elapsed_s"] - started)
    assert 0 < info["realtime_factor"][0] <= 1.0
    assert info["max_lag_ms"][0] >= info["lag_ms"][0] >= 0.0
    # in board time the firmware's cycle is the same as in real time
    for a, b in itertools.pairwise(arrivals):
        assert abs((b.frame.t - a.frame.t) - _cycle_s(boards.timing, b.frame)) < CYCLE_TOL_S


FRAMES2 = (FRAME, "tri_2_125_left")


def _frames_of(boards, i: int) -> int:
    return boards.info()["frames_per_board"][i]


def _poll_until(boards, q, done, wait: float = WAIT_S) -> None:
    t_end = time.perf_counter() + wait
    while not done() and time.perf_counter() < t_end:
        boards.poll(boards.info()["elapsed_s"], q)
        time.sleep(0.01)


def test_a_poll_hands_out_only_the_frames_arrived_by_its_time(setup):
    sc, world, q_view, _ = setup
    with RealTimeBoards(sc.arm, world, sc.sensor, [FRAME]) as boards:
        boards.start(q=q_view)
        t_end = time.perf_counter() + WAIT_S
        while len(boards.arrivals()) < 2 and time.perf_counter() < t_end:
            time.sleep(0.01)
        arrivals = boards.arrivals()
        assert len(arrivals) >= 2
        assert boards.poll(0.0, q_view) == []  # every frame so far arrived after run time 0
        first = boards.poll(arrivals[0].t, q_view)
        assert [r.t for r in first] == [arrivals[0].t]
        rest = boards.poll(boards.info()["elapsed_s"], q_view)
        assert [r.t for r in rest][: len(arrivals) - 1] == [a.t for a in arrivals[1:]]


def test_a_killed_harness_is_a_dead_board_fault_and_the_others_go_on(setup):
    """A board killed mid-run: poll never raises, the fault is recorded (dead, when, its exit), the other board
    is still answered and keeps sending, and the boards close cleanly."""
    sc, world, q_view, _ = setup
    with RealTimeBoards(sc.arm, world, sc.sensor, FRAMES2) as boards:
        assert boards.poll(0.0, q_view) == [] and boards.faults == ()
        _poll_until(boards, q_view, lambda: min(boards.info()["frames_per_board"]) >= 1)
        pid = boards.pids[0]
        t_kill = boards.info()["elapsed_s"]
        os.kill(pid, signal.SIGKILL)
        _poll_until(boards, q_view, lambda: bool(boards.faults))
        assert len(boards.faults) == 1, boards.faults
        (fault,) = boards.faults
        assert (fault.board, fault.frame, fault.kind, fault.pid) == (0, FRAME, BoardFaultKind.DEAD, pid)
        assert fault.last_output_t <= t_kill + 0.05 < fault.t + 0.05 and fault.resumed_t is None
        assert "killed by signal 9" in fault.detail or "could not answer" in fault.detail
        before = _frames_of(boards, 1)
        _poll_until(boards, q_view, lambda: _frames_of(boards, 1) >= before + 2)
        assert _frames_of(boards, 1) >= before + 2  # the living board is still answered
        info = boards.info()
        assert info["board_faults"] == [fault.as_dict()] and info["board_faults"][0]["kind"] == "dead"
        assert len(boards.faults) == 1  # recorded once
    boards.close()  # idempotent
    assert _echo_sim_children() == [] and _gone(pid)


def test_a_hung_harness_is_a_hung_board_fault_until_it_speaks_again(setup):
    sc, world, q_view, _ = setup
    with RealTimeBoards(sc.arm, world, sc.sensor, [FRAME], timeout=0.3) as boards:
        boards.poll(0.0, q_view)
        _poll_until(boards, q_view, lambda: _frames_of(boards, 0) >= 1)
        pid = boards.pids[0]
        os.kill(pid, signal.SIGSTOP)
        time.sleep(0.6)
        boards.poll(boards.info()["elapsed_s"], q_view)  # no BoardTimeout: a fault
        (fault,) = boards.faults
        assert fault.kind == BoardFaultKind.HUNG and fault.t - fault.last_output_t > 0.3 and fault.resumed_t is None
        assert "sent nothing" in fault.detail
        os.kill(pid, signal.SIGCONT)
        n = _frames_of(boards, 0)
        _poll_until(boards, q_view, lambda: _frames_of(boards, 0) > n)
        (fault,) = boards.faults
        assert fault.resumed_t is not None and fault.resumed_t > fault.t
        os.kill(pid, signal.SIGSTOP)  # hung again, and left stopped: close must still end it
        time.sleep(0.6)
        boards.poll(boards.info()["elapsed_s"], q_view)
        assert [f.kind for f in boards.faults] == ["hung", "hung"] and boards.faults[1].resumed_t is None
    assert _echo_sim_children() == [] and _gone(pid)


def test_bad_frames_are_refused_before_any_board_starts(setup):
    sc, world, _, _ = setup
    with pytest.raises(KeyError, match="not a triplet frame"):
        RealTimeBoards(sc.arm, world, sc.sensor, ["tri_9_42_left"])
    with pytest.raises(ValueError, match="at least one"):
        RealTimeBoards(sc.arm, world, sc.sensor, [])
    RealTimeBoards(sc.arm, world, sc.sensor, [FRAME]).close()  # never started: nothing to stop
    assert _echo_sim_children() == []


@pytest.mark.parametrize("how, status", [("eof-before-go", 0), ("answer-before-go", 2), ("scale-without-realtime", 2)])
def test_harness_start_protocol(setup, how, status):
    """``echo_sim --live --realtime`` waits for ``G``: end of file before it ends the harness (status 0), any
    other line is a protocol error (status 2); ``--time-scale`` needs ``--realtime``."""
    r_in, w_in = os.pipe()
    r_out, w_out = os.pipe()
    flags = ["--time-scale", "0.5"] if how == "scale-without-realtime" else ["--realtime"]
    proc = subprocess.Popen([str(HARNESS), "--live", f"{r_in},{w_out}", *flags, str(FIRMWARE_ELF)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, pass_fds=(r_in, w_out))
    os.close(r_in)
    os.close(w_out)
    try:
        if how == "answer-before-go":
            os.write(w_in, b"A 0.3\n")
        os.close(w_in)
        assert proc.wait(timeout=10) == status
        err = proc.stderr.read().decode()
        if how == "answer-before-go":
            assert "expected 'G'" in err
        elif how == "scale-without-realtime":
            assert "--time-scale needs --realtime" in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(r_out)
        proc.stderr.close()
