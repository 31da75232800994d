"""Hardware in the loop: the unmodified firmware on the simulated board in live mode.

Every trigger of the board becomes a :class:`~planner.world.board.Query`
answered by the test; the firmware times the echo and its lines come back as
frames through the project's line classifier.

Tolerances and timings, stated:

* echo time: as in ``test_firmware_sim.py``: one ``micros()`` tick (4 us)
  plus the Timer0 overflow interrupt (<= 80 cycles = 5 us) that can delay
  the detection of one edge: |t - 2 r / c| <= 9 us.
* cycle timing (``firmware/echo_triplet/echo_triplet.ino``): sensor i is
  triggered (2 us low, 10 us high), its echo rises ``latency`` after the end
  of the trigger and lasts its width (38 ms without echo), then the firmware
  waits the 10 ms guard. After sensor C the line is formatted and sent at
  115200 baud (UBRR = 16 with U2X on a 16 MHz Uno: 117647 bit/s; 10 bits a
  byte on the wire, 11 in simavr 1.6, which always counts a parity bit), and
  flushed. The code between the waits (pin writes, ``micros()``, returns)
  is allowed :data:`CODE_US_PER_SENSOR` a sensor, the formatting of a line
  (``snprintf`` of six integers, CRC-8) :data:`FORMAT_US`.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess

import pytest

from planner.sensing.sound import speed_of_sound
from planner.world.board import BoardEnded, Frame, LiveBoard, LiveBoards, Query
from planner.sensing.protocol import MICROS_TICK_US, format_line

pytestmark = pytest.mark.firmware

TEMP_C = 20.0
LATENCY_US = 200.0
C = speed_of_sound(TEMP_C)
TIMER0_ISR_US = 5.0  # 80 cycles at 16 MHz
TIME_TOL_US = MICROS_TICK_US + TIMER0_ISR_US
RANGE_TOL = 0.5 * C * TIME_TOL_US * 1e-6  # 1.55 mm

# the firmware's delays (echo_triplet.ino)
TRIGGER_US = 2.0 + 10.0
GUARD_US = 10000.0
NO_ECHO_WIDTH_US = 38000.0  # the harness holds ECHO this long without an echo, as an HC-SR04
UNO_BAUD = 16e6 / (8 * (16 + 1))  # 117647 bit/s
BITS_MIN, BITS_SIM = 10, 11
CODE_US_PER_SENSOR = 100.0  # 1600 cycles of pin writes, micros() and returns around the waits
FORMAT_US = 1000.0  # 16000 cycles: snprintf of six integers and a CRC-8 of ~30 bytes


def _width_us(d: float | None, temperature_c: float = TEMP_C) -> float:
    return NO_ECHO_WIDTH_US if d is None else 2e6 * d / speed_of_sound(temperature_c)


def _run(board, distance, n_frames: int):
    """Answer every query with ``distance(query)`` (m or None); ``[(frame, [(query, answer)] * 3)]``."""
    out: list[tuple[Frame, list[tuple[Query, float | None]]]] = []
    asked: list[tuple[Query, float | None]] = []
    while len(out) < n_frames:
        ev = board.next_event(timeout=30.0)
        if isinstance(ev, Query):
            d = distance(ev)
            board.answer(d)
            asked.append((ev, d))
        else:
            out.append((ev, asked))
            asked = []
    return out


@pytest.fixture
def live_board(firmware_paths):
    """Factory: ``live_board(**options) -> LiveBoard`` (closed at teardown)."""
    elf, harness = firmware_paths
    boards: list[LiveBoard] = []

    def start(**kw) -> LiveBoard:
        b = LiveBoard(elf=elf, harness=harness, **kw)
        boards.append(b)
        return b

    yield start
    for b in boards:
        b.close()


def _check_cycle(frame: Frame, asked: list[tuple[Query, float | None]], temperature_c: float = TEMP_C) -> None:
    """The frame carries the three answers of its cycle, sensor by sensor."""
    assert [q.sensor for q, _ in asked] == [0, 1, 2]
    r = frame.reading
    for (q, d), us, to, rng in zip(asked, r.echo_us, r.timed_out, r.ranges(temperature_c)):
        if d is None:
            assert to and us == 0, (frame, asked)
        else:
            assert not to, (frame, asked)
            assert abs(us - _width_us(d, temperature_c)) <= TIME_TOL_US, (frame, asked)
            assert abs(rng - d) <= RANGE_TOL


def test_constant_distance(live_board):
    board = live_board(temperature_c=TEMP_C, latency_us=LATENCY_US)
    cycles = _run(board, lambda q: 0.4, 5)
    for frame, asked in cycles:
        _check_cycle(frame, asked)
        assert all(abs(rng - 0.4) <= RANGE_TOL for rng in frame.reading.ranges(TEMP_C))
    assert [f.reading.seq for f, _ in cycles] == list(range(5))
    assert sum(len(asked) for _, asked in cycles) == 15  # three queries a cycle, each answered
    # the board runs on while the test checks: it may already have asked the next cycle's first sensor
    assert board.n_queries in (15, 16)
    st = board.stats
    assert st.good == 5 and st.bad == 0


def test_distance_follows_the_query_time(live_board):
    """Each sensor's range is the distance answered to its own query of that cycle."""
    board = live_board(temperature_c=30.0)  # another speed of sound: the widths follow it

    def distance(q: Query) -> float:
        return 0.2 + 0.1 * q.t + 0.05 * q.sensor

    cycles = _run(board, distance, 6)
    for frame, asked in cycles:
        _check_cycle(frame, asked, temperature_c=30.0)
    ranges = [f.reading.ranges(30.0) for f, _ in cycles]
    # the distances grow with time (4 mm a 40 ms cycle): frame 5 is well beyond frame 0, sensor by sensor
    for i in range(3):
        assert ranges[-1][i] - ranges[0][i] > 0.1 * (cycles[-1][1][i][0].t - cycles[0][1][i][0].t) - 2 * RANGE_TOL


def test_no_echo_times_out(live_board):
    board = live_board()
    cycles = _run(board, lambda q: None if q.sensor == 1 else 0.3, 3)
    for frame, asked in cycles:
        _check_cycle(frame, asked)
        assert frame.reading.timed_out == (False, True, False) and frame.reading.status == 0b010


def _period_bounds(distances: tuple[float | None, float | None, float | None], line: bytes) -> tuple[float, float]:
    """The frame period the firmware's timing implies, us: (lowest, highest)."""
    waits = sum(TRIGGER_US + LATENCY_US + _width_us(d) + GUARD_US for d in distances)
    byte_us = 1e6 / UNO_BAUD
    lo = waits + len(line) * BITS_MIN * byte_us
    hi = waits + len(line) * BITS_SIM * byte_us + 3 * CODE_US_PER_SENSOR + FORMAT_US
    return lo, hi


@pytest.mark.parametrize("distance", [0.3, None], ids=["echo-0.3m", "free-space"])
def test_frame_timing(live_board, distance):
    board = live_board(temperature_c=TEMP_C, latency_us=LATENCY_US)
    cycles = _run(board, lambda q: distance, 4)
    for frame, asked in cycles:
        qt = [q.t for q, _ in asked]
        assert qt[0] < qt[1] < qt[2] < frame.t
        # from the end of one trigger to the end of the next: latency, echo, guard, the next trigger
        for a, b in zip(qt, qt[1:]):
            gap_us = (b - a) * 1e6
            base = LATENCY_US + _width_us(distance) + GUARD_US + TRIGGER_US
            assert base <= gap_us <= base + CODE_US_PER_SENSOR, gap_us
    periods = []
    for (f0, _), (f1, _) in zip(cycles, cycles[1:]):
        period_us = (f1.t - f0.t) * 1e6
        lo, hi = _period_bounds((distance,) * 3, format_line(f1.reading))
        assert lo <= period_us <= hi, (period_us, lo, hi)
        periods.append(period_us)
    print(f"frame period ({'no echo' if distance is None else f'{distance} m'}): "
          f"{min(periods):.1f}..{max(periods):.1f} us")


def test_two_boards_in_time_order(firmware_paths):
    elf, harness = firmware_paths

    def run() -> list[tuple[int, str, float]]:
        seen: list[tuple[int, str, float]] = []
        asked: list[list[tuple[Query, float | None]]] = [[], []]
        frames = [0, 0]
        with LiveBoards(2, latency_us=[LATENCY_US, 450.0], temperature_c=[20.0, 25.0], elf=elf,
                        harness=harness) as boards:
            while min(frames) < 3:
                i, ev = boards.next_event(timeout=30.0)
                seen.append((i, type(ev).__name__, ev.t))
                if isinstance(ev, Query):
                    d = 0.3 if i == 0 else 0.2 + 0.1 * ev.t + 0.05 * ev.sensor
                    boards.answer(d)
                    asked[i].append((ev, d))
                else:
                    _check_cycle(ev, asked[i], temperature_c=[20.0, 25.0][i])
                    asked[i] = []
                    frames[i] += 1
            pids = [b.pid for b in boards.boards]
        assert all(not os.path.exists(f"/proc/{pid}") for pid in pids)
        return seen

    seen = run()
    times = [t for _, _, t in seen]
    assert times == sorted(times)
    assert {i for i, _, _ in seen} == {0, 1}
    assert any(kind == "Frame" for i, kind, _ in seen if i == 0) and any(kind == "Frame" for i, kind, _ in seen if i == 1)
    # the boards interleave: neither runs all its events before the other's
    order = [i for i, _, _ in seen]
    assert order.index(1) < len(order) - 1 - order[::-1].index(0)
    # deterministic: the same co-simulation again gives the same events at the same board times
    assert run() == seen


def test_bad_answer_then_usable_then_closed(live_board):
    board = live_board()
    ev = board.next_event(timeout=30.0)
    assert isinstance(ev, Query) and ev.sensor == 0
    for bad in (math.nan, math.inf, -math.inf, -0.01, "0.3", True):
        with pytest.raises(ValueError):
            board.answer(bad)  # type: ignore[arg-type]
    with pytest.raises(RuntimeError, match="pending"):
        board.next_event(timeout=1.0)  # the query still waits for its answer
    board.answer(0.3)
    with pytest.raises(RuntimeError, match="no query"):
        board.answer(0.3)
    cycles = _run(board, lambda q: 0.3, 2)
    assert cycles[0][0].reading.seq == 0 and len(cycles[0][1]) == 2  # its first query was answered above
    _check_cycle(*cycles[1])
    assert board.stats.good == 2
    pid = board.pid
    board.close()
    assert not os.path.exists(f"/proc/{pid}")  # reaped: no zombie
    with pytest.raises(RuntimeError, match="closed"):
        board.next_event(timeout=1.0)
    board.close()  # idempotent


def test_time_limit_ends_the_board(live_board):
    board = live_board(seconds=0.2)
    frames = []
    for ev in board.events(timeout=30.0):
        if isinstance(ev, Query):
            board.answer(0.3)
        else:
            frames.append(ev)
    # the harness checks the limit every 16384 instructions (a few ms)
    assert frames and all(f.t <= 0.2 + 0.01 for f in frames)
    assert len(frames) == board.stats.good
    with pytest.raises(BoardEnded):
        board.next_event(timeout=1.0)


def test_timeout_and_death(live_board):
    board = live_board()
    ev = board.next_event(timeout=30.0)
    board.answer(0.3)
    # the board now simulates 12 ms (latency, echo, guard) before its next query: not within 0 s
    with pytest.raises(TimeoutError):
        board.next_event(timeout=0.0)
    assert isinstance(board.next_event(timeout=30.0), Query)  # still usable
    board.answer(0.3)
    os.kill(board.pid, signal.SIGKILL)
    with pytest.raises(RuntimeError, match="killed by signal 9.*Loaded"):
        while True:
            ev = board.next_event(timeout=30.0)
            if isinstance(ev, Query):
                board.answer(0.3)


def test_missing_build_names_the_make_target(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"make -C firmware sim"):
        LiveBoard(harness=tmp_path / "echo_sim", elf=tmp_path / "fw.elf")
    harness = tmp_path / "echo_sim"
    harness.write_text("")
    with pytest.raises(FileNotFoundError, match=r"make -C firmware firmware"):
        LiveBoard(harness=harness, elf=tmp_path / "fw.elf")


@pytest.mark.parametrize("how", ["sigterm-at-query", "eof-at-query", "eof-while-running"])
def test_harness_exits_cleanly(firmware_paths, how):
    """``echo_sim --live`` ends with status 0 on SIGTERM or when its control channel closes."""
    elf, harness = firmware_paths
    to_sim_r, to_sim_w = os.pipe()
    from_sim_r, from_sim_w = os.pipe()
    proc = subprocess.Popen(
        [str(harness), "--live", f"{to_sim_r},{from_sim_w}", str(elf)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, pass_fds=(to_sim_r, from_sim_w),
    )
    os.close(to_sim_r)
    os.close(from_sim_w)
    try:
        with os.fdopen(from_sim_r, "rb") as ctl:
            assert ctl.readline().startswith(b"Q 0 ")  # blocked at the first trigger
            if how == "sigterm-at-query":
                proc.send_signal(signal.SIGTERM)
            elif how == "eof-at-query":
                os.close(to_sim_w)
            else:
                os.write(to_sim_w, b"A 0.3\n")
                os.close(to_sim_w)  # noticed while the firmware waits for the echo
            assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        try:
            os.close(to_sim_w)
        except OSError:
            pass
