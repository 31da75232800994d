"""``planner run --port``: the controller in real time against a board on a serial port (the simulated Uno on a pty)."""

from __future__ import annotations

import csv
import json

from planner.cli.app import main


def test_run_against_a_board_on_a_port_reads_frames_and_writes_commands(sim_board, tmp_path):
    board = sim_board(["--distances", "0.5,0.5,0.51"])
    commands = tmp_path / "commands.csv"
    rc = main(["run", "--port", board.pty, "--frame", "tri_2_208_left", "--duration", "1.5",
               "--commands", str(commands), "--out", str(tmp_path / "out")])
    assert rc == 0
    rows = list(csv.reader(commands.open()))
    assert rows[0][:3] == ["t", "status", "s_deg"]
    assert len(rows) > 50  # one command per 10 ms period
    assert {r[1] for r in rows[1:]} <= {"moving", "avoiding", "freezing", "frozen", "resuming", "done"}
    # a real board is on the wall clock, through simulate's real-time scheduler
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["clock"] == "wall" and m["frames"] > 5 and m["frame"] == "tri_2_208_left"
    assert m["info"]["steps"] == len(rows) - 1  # one command a step
    assert set(m["step_time_ms"]) == {"median", "p99", "p99.9", "max"} and m["deadline_misses"] >= 0


def test_run_port_needs_a_triplet_frame(sim_board, tmp_path, capsys):
    board = sim_board(["--distances", "0.5,0.5,0.5"])
    assert main(["run", "--port", board.pty, "--duration", "0.5", "--out", str(tmp_path)]) == 2
    assert "--port needs --frame" in capsys.readouterr().err
