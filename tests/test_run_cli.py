"""``planner run``: the reactive controller from the command line (simulated, and the board in the loop)."""

from __future__ import annotations

import json

import pytest

from planner.cli import main
from tests.closed_loop_checks import require_firmware


def test_run_free_scenario_completes_and_writes_metrics(tmp_path, capsys):
    assert main(["run", "--scenario", "free", "--duration", "20", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "reaction budget: obstacles up to" in out and "done after" in out
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["done"] and not m["collided"] and m["limit_violations"] == 0
    assert m["reaction_budget"]["max_obstacle_speed"] > 0
    assert (tmp_path / "closed_loop.png").stat().st_size > 10_000


@pytest.mark.parametrize("argv, words", [
    (["run"], "give --scenario NAME, --random SEED or --port PORT"),
    (["run", "--scenario", "free", "--random", "1"], "one of --scenario and --random"),
    (["run", "--random", "1", "--speed", "0"], "--speed must be a positive"),
    (["run", "--scenario", "free", "--duration", "nan"], "--duration must be a positive"),
    (["run", "--scenario", "free", "--links", "1"], "--links must be in 2..64"),
    (["run", "--scenario", "free", "--hil", "--port", "/dev/null"], "--hil simulates the board"),
])
def test_run_usage_errors_exit_2(argv, words, capsys):
    assert main(argv) == 2
    assert words in capsys.readouterr().err


def test_run_with_the_board_in_the_loop_receives_frames(tmp_path, capsys):
    require_firmware()
    rc = main(["run", "--scenario", "paper_column", "--hil", "--hil-frames", "2", "--duration", "1.0",
               "--out", str(tmp_path)])
    assert rc == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["hil"] and m["info"]["frames"] > 5 and m["info"]["boards"] == 2
    assert m["info"]["reader_bad"] == 0
    assert m["info"]["simulated_readings"] > 0  # the other triplets, simulated
    assert 0 < m["info"]["latency_ms"]["max"] <= 10.0 + 1e-6
    assert "board in the loop:" in capsys.readouterr().out
