"""End to end: the unmodified firmware ELF on the simavr board, read through pyserial.

The harness (firmware/sim/echo_sim) answers each trigger with an echo pulse
of width 2 r / c for a scripted distance r and exposes the UART on a pty;
the test reads it with :class:`planner.sensing.arduino.SerialReader`, the
reader a real port uses (``serial.serial_for_url``).

Tolerances, stated:

* echo time: the firmware times the pulse as the difference of two
  ``micros()`` readings (4 us tick) from tight polling loops, and finishes
  sending each line before the next cycle (no UART interrupts while timing).
  The error is within one tick plus the Timer0 overflow interrupt
  (<= 80 cycles = 5 us) that can delay the detection of one edge:
  |t - 2 r / c| <= 9 us, i.e. the range within 9 us * c / 2 = 1.55 mm.
* obstacle point: that range bound propagated to first order through the
  trilateration, |dP| <= sum_i |dP/dR_i| * 1.55 mm, plus 10 % for the
  second-order terms.

The readings go through the planner's sensing pipeline with a noise-free
sensor model (the simulated board has no range noise): its saturation
tolerance is then two ticks of range, 1.37 mm.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from planner.cli import main as cli_main
from planner.sensing.arduino import SerialReader
from planner.cli.sense import triplet_reading
from planner.sensing.echo import EchoSensorModel
from planner.sensing.sound import speed_of_sound
from planner.sensing.pipeline import SensingPipeline
from planner.sensing.readings import TripletStatus
from planner.sensing.trilateration import ranges_to_point, trilaterate

REPO = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.firmware

C = speed_of_sound(20.0)
TIME_TOL_US = 9.0
RANGE_TOL = 0.5 * C * TIME_TOL_US * 1e-6  # 1.55 mm
D = 0.05  # triplet spacing used to interpret the scripted ranges, m

# obstacle points in the triplet frame (m); None rows are "no echo" for that sensor
POINTS = [
    np.array([0.30, 0.01, 0.00]),
    np.array([0.25, 0.03, -0.02]),
    np.array([0.40, -0.04, 0.05]),
    np.array([0.15, 0.01, 0.02]),
    np.array([0.60, 0.05, -0.06]),
    np.array([0.20, -0.02, -0.03]),
]


def _script(tmp_path: Path) -> tuple[Path, list[tuple[float | None, float | None, float | None]]]:
    rows: list[tuple[float | None, float | None, float | None]] = [tuple(ranges_to_point(p, D)) for p in POINTS]
    # a point on the triplet's axis is equidistant from A, B, C: indistinguishable from a wall
    rows.append(tuple(ranges_to_point(np.array([0.3, 0.0, 0.0]), D)))
    rows.append((None, None, None))  # nothing in front: all three time out
    rows.append((None, 0.3, 0.31))  # sensor A sees nothing
    rows.append((5.5, 5.5, 5.5))  # beyond the firmware's 30 ms timeout
    text = "# scripted distances (m) of sensors A B C, one row per cycle\n"
    text += "\n".join(" ".join("-" if v is None else f"{v:.9f}" for v in r) for r in rows) + "\n"
    path = tmp_path / "script.txt"
    path.write_text(text)
    return path, rows


def _point_tolerance(ranges: np.ndarray) -> float:
    jac = np.zeros((3, 3))
    h = 1e-7
    for i in range(3):
        dr = np.zeros(3)
        dr[i] = h
        jac[:, i] = (trilaterate(*(ranges + dr), D) - trilaterate(*(ranges - dr), D)) / (2 * h)
    return 1.1 * float(np.linalg.norm(np.abs(jac) @ np.full(3, RANGE_TOL)))


def test_stdout_stream_is_pure_protocol(firmware_paths):
    """With the UART on stdout, every byte is protocol (no simulator chatter)."""
    elf, harness = firmware_paths
    out = subprocess.run(
        [str(harness), "--distances", "0.5,1.0,-", "--lines", "4", str(elf)], capture_output=True, timeout=30, check=True
    ).stdout
    lines = out.splitlines(keepends=True)
    assert len(lines) == 4 and all(ln.startswith(b"$ECHO,") and ln.endswith(b"\r\n") for ln in lines)


def test_scripted_distances_recovered_through_pyserial(sim_board, tmp_path):
    script, rows = _script(tmp_path)
    board = sim_board(["--script", str(script), "--loop"])
    # danger_distance 0.5 m: the saturated row (a "wall" at 0.31 m) is a freeze
    pipe = SensingPipeline(EchoSensorModel(noise_std=0.0), {"triplet": D}, create_below=0.35, release_above=0.42,
                           danger_distance=0.5)
    reader = SerialReader(board.pty, 115200)
    seen_rows: set[int] = set()
    n_checked = 0
    with reader:
        for reading in reader.readings(max_readings=2 * len(rows) + 2, duration=30.0):
            row = rows[reading.seq % len(rows)]
            seen_rows.add(reading.seq % len(rows))
            for i, truth in enumerate(row):
                if truth is None or truth > 4.0 * 1.3:  # no echo, or beyond the 30 ms timeout
                    assert reading.timed_out[i] and reading.echo_us[i] == 0, (reading, row)
                else:
                    assert not reading.timed_out[i]
                    assert abs(reading.echo_us[i] - 2 * truth / C * 1e6) <= TIME_TOL_US, (reading, row)
            obs = pipe.observe(triplet_reading(reading, "triplet"), pin.SE3.Identity())
            per = pipe.step([obs], t=reading.millis / 1000.0)
            k = reading.seq % len(rows)
            if k < len(POINTS):
                assert obs.status is TripletStatus.LOCATED and not per.danger, obs
                ranges = np.array([r for r in obs.ranges])
                assert np.all(np.abs(ranges - np.array(row)) < RANGE_TOL)
                tol = _point_tolerance(np.array(row))
                err = float(np.linalg.norm(obs.p_local - POINTS[k]))
                assert err <= tol, f"row {k}: |P - P_true| = {err * 1e3:.2f} mm > {tol * 1e3:.2f} mm"
                n_checked += 1
            elif k == len(POINTS):
                # a point on the axis: taken on the axis at the common range, and a freeze
                assert obs.status is TripletStatus.SATURATED and per.n_saturated == 1 and per.danger
                r = row[0]
                assert np.linalg.norm(obs.p_local - [0.3, 0.0, 0.0]) <= 1.1 * r / 0.3 * RANGE_TOL
            elif row == (None, None, None) or row[0] == 5.5:
                assert obs.status is TripletStatus.NO_ECHO and obs.p_local is None
            else:
                assert obs.status is TripletStatus.PARTIAL and obs.p_local is None and per.n_partial == 1
    assert seen_rows == set(range(len(rows)))
    assert n_checked >= len(POINTS)
    st = reader.stats
    assert st.good >= 2 * len(rows) and st.checksum == 0 and st.garbage == 0 and st.out_of_range == 0


def _cli(args: list[str], capsys) -> subprocess.CompletedProcess:
    """``planner sense ARGS`` in this interpreter (the CLI's own entry, ``planner.cli.main``): its exit status
    and what it printed, as a finished process would report them."""
    capsys.readouterr()
    code = cli_main(["sense", *args])
    cap = capsys.readouterr()
    return subprocess.CompletedProcess(["planner", "sense", *args], code, cap.out, cap.err)


def test_planner_sense_against_board_then_replay(sim_board, tmp_path, capsys):
    # P = (0.2, 0.01, -0.02) m at d = 2 cm: |OP| = 0.2027 m < 0.3 m threshold -> critical point
    p = np.array([0.2, 0.01, -0.02])
    ra, rb, rc = ranges_to_point(p, 0.02)
    board = sim_board(["--distances", f"{ra:.9f},{rb:.9f},{rc:.9f}"])
    rec = tmp_path / "run.log"
    # the simulated board is noise-free: saturation within two ticks of range (1.37 mm), not the 2 mm noise model's
    two_ticks = f"{2 * EchoSensorModel(noise_std=0.0).resolution:.9f}"
    live = _cli(["--port", board.pty, "--record", str(rec), "--max-readings", "6", "--duration", "30", "--json",
                 "--saturation-tolerance", two_ticks], capsys)
    assert live.returncode == 0, live.stderr
    out = [json.loads(ln) for ln in live.stdout.splitlines()]
    assert len(out) == 6
    assert out[0]["critical_event"] == "created" and out[1]["critical_event"] == "updated"
    for o in out:
        assert o["status"] == "located" and not o["freeze"]
        # at d = 2 cm the range bound (1.55 mm) becomes a few cm laterally
        tol = 1.1 * float(
            np.linalg.norm(
                np.abs(
                    np.column_stack(
                        [
                            (trilaterate(*(np.array([ra, rb, rc]) + h), 0.02) - trilaterate(*(np.array([ra, rb, rc]) - h), 0.02)) / 2e-7
                            for h in np.eye(3) * 1e-7
                        ]
                    )
                )
                @ np.full(3, RANGE_TOL)
            )
        )
        assert np.linalg.norm(np.array(o["point"]) - p) <= tol
        np.testing.assert_allclose(o["critical_world"], np.array(o["point"]) / 2, atol=1e-12)
    # the recording replays to the same output
    replay = _cli(["--replay", str(rec), "--json", "--saturation-tolerance", two_ticks], capsys)
    assert replay.returncode == 0, replay.stderr
    assert [json.loads(ln) for ln in replay.stdout.splitlines()] == out
    # with the default sensor model (2 mm noise) ranges 4 mm apart are one surface: saturated, freeze
    noisy = _cli(["--replay", str(rec), "--json"], capsys)
    assert noisy.returncode == 0 and all(json.loads(ln)["status"] == "saturated" and json.loads(ln)["freeze"]
                                         for ln in noisy.stdout.splitlines())
    human = _cli(["--replay", str(rec), "--saturation-tolerance", two_ticks], capsys)
    assert human.returncode == 0 and "critical created" in human.stdout and "good=6" in human.stdout


def test_reader_survives_the_board_going_away(sim_board):
    board = sim_board(["--distances", "0.5,0.5,0.51"])
    reader = SerialReader(board.pty, backoff_initial=0.05, backoff_max=0.2)
    got = []
    with reader:
        it = reader.readings(duration=4.0)
        for r in it:
            got.append(r)
            if len(got) == 3:
                board.stop()  # unplug
        # the generator ends at the deadline, having tried to reconnect
    assert len(got) >= 3
    assert reader.stats.disconnects == 1
    assert board.proc.poll() is not None
