"""``planner run``: the reactive controller from the command line (simulated, and the board in the loop)."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import threading
import time

import numpy as np
import pytest

from planner.cli.app import main
from planner.world.board import hil_frames
from planner.world.scenario import paper_column
from planner.world.scenes import random_moving
from tests.closed_loop_checks import require_firmware
from tests.test_hil_loop import _echo_sim_children
from tests.replay_checks import assert_self_contained, hud, tracks

HAVE_MESHCAT = importlib.util.find_spec("meshcat") is not None


#: the timing fields metrics.json has at its top level (planner.evaluation.metrics.realtime_metrics)
TIMING = ("clock", "deadline_misses", "skipped_periods", "step_time_ms", "planner_latency_ms", "stale_answers",
          "rejected_answers", "deferred_answers", "retreats",
          "scheduler_jitter_ms")


def test_run_free_scenario_completes_and_writes_metrics(tmp_path, capsys):
    assert main(["run", "--scenario", "free", "--duration", "20", "--lockstep", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "reaction budget: obstacles up to" in out and "done after" in out and "lockstep clock:" in out
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["done"] and not m["collided"] and m["limit_violations"] == 0
    assert set(TIMING) <= set(m) and m["clock"] == "lockstep" and m["skipped_periods"] == 0
    assert set(m["step_time_ms"]) == {"median", "p99", "p99.9", "max"} and m["step_time_ms"]["max"] > 0
    assert m["scheduler_jitter_ms"]["max"] is None  # no scheduler in lock-step (NaN is written as null)
    assert m["info"]["clock"] == "lockstep"
    assert m["reaction_budget"]["max_obstacle_speed"] > 0
    assert (tmp_path / "closed_loop.png").stat().st_size > 10_000
    if HAVE_MESHCAT:  # the 3D replay (viewer extra)
        html = (tmp_path / "replay.html").read_text()
        assert_self_contained(html)
        data = hud(html)
        assert data["status"][-1] == "done"
        assert data["clock"] == "lockstep" and data["deadline_misses"][-1] == m["deadline_misses"]


def test_run_on_the_wall_clock_by_default_reports_its_timing(tmp_path, capsys):
    rc = main(["run", "--scenario", "free", "--duration", "1", "--out", str(tmp_path)])
    assert rc == 1  # not done in 1 s
    out = capsys.readouterr().out
    assert "wall clock:" in out and "deadline miss(es)" in out
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert set(TIMING) <= set(m) and m["clock"] == "wall" and m["periods"] == 100
    assert m["deadline_misses"] >= 0 and m["skipped_periods"] >= 0
    assert m["scheduler_jitter_ms"]["max"] >= 0 and m["step_time_ms"]["median"] > 0
    if HAVE_MESHCAT:
        data = hud((tmp_path / "replay.html").read_text())
        assert data["clock"] == "wall" and data["deadline_misses"][-1] == m["deadline_misses"]


@pytest.mark.skipif(not HAVE_MESHCAT, reason="the replay needs the viewer extra (pip install '.[viewer]')")
def test_run_with_a_moving_obstacle_replays_it_where_it_is(tmp_path):
    # a pendulum swings from t = 0: 3 s of it (the run does not finish: exit status 1)
    assert main(["run", "--random", "0", "--kind", "pendulum", "--speed", "0.2", "--duration", "3", "--lockstep",
                 "--out", str(tmp_path)]) in (0, 1)
    html = (tmp_path / "replay.html").read_text()
    assert_self_contained(html)
    data = hud(html)
    assert len(data["t"]) == 31 and data["t"][-1] == pytest.approx(2.99, abs=1e-9)  # 10 frames/s, the last period
    assert set(data["status"]) <= {"moving", "avoiding", "freezing", "frozen", "resuming", "done"}
    _, world = random_moving(0, "pendulum", 0.2, 4)
    rod = world.moving[0]
    anim = tracks(html)
    (path,) = [p for p in anim if p.startswith("/meshcat/replay/moving/0_")]
    pos = anim[path][".position"]["keys"]
    quat = anim[path][".quaternion"]["keys"]
    assert len(pos) == len(quat) == 31
    for k, ti in zip(pos, data["t"]):  # the rod's centre where the pendulum has it at that time
        cap = rod.at(ti)
        np.testing.assert_allclose(k["value"], 0.5 * (np.add(cap.a, cap.b)), atol=1e-9)
    assert len({tuple(np.round(k["value"], 6)) for k in quat}) > 20  # it swings


@pytest.mark.parametrize("argv, words", [
    (["run"], "give --scenario NAME, --random SEED or --port PORT"),
    (["run", "--scenario", "free", "--random", "1"], "one of --scenario and --random"),
    (["run", "--random", "1", "--speed", "0"], "--speed must be a positive"),
    (["run", "--scenario", "free", "--duration", "nan"], "--duration must be a positive"),
    (["run", "--scenario", "free", "--n-links", "1"], "--n-links must be in 2..64"),
    (["run", "--scenario", "free", "--hil", "--port", "/dev/null"], "--hil simulates the board"),
    (["run", "--port", "/dev/null", "--lockstep"], "always on the wall clock"),
    (["run", "--scenario", "free", "--hil", "--plant", "mujoco"], "--plant drives a simulated arm"),
])
def test_run_usage_errors_exit_2(argv, words, capsys):
    assert main(argv) == 2
    assert words in capsys.readouterr().err


def test_run_with_the_board_in_the_loop_receives_frames(tmp_path, capsys):
    """Lock-step: the boards co-simulated in board time (deterministic: a frame reaches the controller at the
    first control period after its last byte, within 10 ms of board time)."""
    require_firmware()
    rc = main(["run", "--scenario", "paper_semicircle_column", "--hil", "--hil-frames", "2", "--duration", "1.0",
               "--lockstep", "--out", str(tmp_path)])
    assert rc == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["hil"] and m["info"]["frames"] > 5 and m["info"]["boards"] == 2
    assert m["info"]["reader_bad"] == 0
    assert m["info"]["simulated_readings"] > 0  # the other triplets, simulated
    assert 0 < m["info"]["latency_ms"]["max"] <= 10.0 + 1e-6
    out = capsys.readouterr().out
    assert "board in the loop:" in out and "lockstep clock:" in out
    assert m["clock"] == "lockstep" and m["info"]["clock"] == "lockstep"


def test_run_with_real_time_boards_on_the_wall_clock(tmp_path, capsys):
    """The default clock: the boards run at the firmware's speed beside the controller (what they deliver in
    a second depends on the machine; that they deliver, cleanly, does not)."""
    require_firmware()
    rc = main(["run", "--scenario", "paper_semicircle_column", "--hil", "--hil-frames", "2", "--duration", "1.0",
               "--out", str(tmp_path)])
    assert rc == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["hil"] and m["clock"] == "wall" and m["info"]["boards"] == 2
    assert m["info"]["frames"] >= 1 and m["info"]["reader_bad"] == 0
    assert len(m["info"]["rate_ratio"]) == 2 and m["info"]["simulated_readings"] > 0
    assert "board in the loop:" in capsys.readouterr().out


def _kill_a_board(after_s: float, found: list) -> threading.Thread:
    """A thread that SIGKILLs the first echo_sim child of this process ``after_s`` s after it appears."""
    def kill():
        t_end = time.perf_counter() + 60.0
        while time.perf_counter() < t_end:
            pids = _echo_sim_children()
            if pids:
                time.sleep(after_s)
                found.append(min(pids))
                os.kill(min(pids), signal.SIGKILL)
                return
            time.sleep(0.02)

    th = threading.Thread(target=kill, daemon=True)
    th.start()
    return th


def test_a_board_killed_during_the_run_ends_safely_with_everything_written(tmp_path, capsys):
    """A dead board is a silent triplet: the run goes on to its end held (frozen, silent_triplets), writes
    metrics.json (the fault recorded) and the replay, and exits 1 (it ended on a fault), not 2 and not raising."""
    require_firmware()
    # the controller's kernels compiled first (a cold first step on the wall clock would take the whole run)
    assert main(["run", "--scenario", "paper_semicircle_column", "--lockstep", "--duration", "0.5",
                 "--out", str(tmp_path / "warm")]) == 1  # not done in 0.5 s
    capsys.readouterr()
    killed: list = []
    th = _kill_a_board(1.0, killed)
    rc = main(["run", "--scenario", "paper_semicircle_column", "--hil", "--hil-frames", "2", "--duration", "2.5",
               "--out", str(tmp_path)])
    th.join()
    assert killed and rc == 1
    m = json.loads((tmp_path / "metrics.json").read_text())
    (fault,) = m["board_faults"]
    assert m["info"]["board_faults"] == m["board_faults"] and fault["kind"] == "dead" and fault["pid"] == killed[0]
    assert 0.5 < fault["t_s"] < 2.5 and fault["last_output_t_s"] <= fault["t_s"]
    assert fault["frame"] in hil_frames(paper_column().arm, 2)
    # not limit_violations == 0: on the wall clock a late command's trajectory is adopted with a jerk step when
    # the machine is loaded (issue 18), whatever the boards do; the board fault itself is what is checked here
    assert not m["collided"]
    out = capsys.readouterr().out
    assert f"board fault: board {fault['board']} ({fault['frame']}) dead" in out and "silent triplets" in out
    if HAVE_MESHCAT:
        data = hud((tmp_path / "replay.html").read_text())
        assert data["status"][-1] in ("freezing", "frozen"), data["status"][-1]
        # the loop ran on after the fault: steps in the frames after it (not how many: on the wall clock a loaded
        # machine skips periods, which is the clock's record, not the fault's)
        after = [s for t, s in zip(data["t"], data["step_ms"]) if t > fault["t_s"] + 0.2]
        assert any(s is not None for s in after)
    assert _echo_sim_children() == []


def test_run_on_the_mujoco_arm_reports_its_tracking(tmp_path, capsys):
    pytest.importorskip("mujoco")
    rc = main(["run", "--scenario", "paper_semicircle_column", "--plant", "mujoco", "--lockstep", "--duration", "1.0",
               "--out", str(tmp_path)])
    assert rc in (0, 1)  # 1 s is not the whole path
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["plant"] == "mujoco" and 0 < m["tracking_error_rad"]["max"] < 5e-3
    assert m["plant_contact_periods"] == 0 and m["min_true_clearance_m"] > 0
    assert "plant mujoco: tracking error" in capsys.readouterr().out
