"""Smoke test of benchmarks/control_cycle.py: N = 4, a short recording, one replay (no wall-clock assertions)."""

from __future__ import annotations

import importlib.util
import json
import math

from planner.runs.results import REPO_ROOT


def _load():
    spec = importlib.util.spec_from_file_location("control_cycle", REPO_ROOT / "benchmarks" / "control_cycle.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_control_cycle_benchmark_runs_small(tmp_path, capsys):
    mod = _load()
    out = mod.main(["--n", "4", "--seconds", "0.3", "--repeat", "1", "--json", str(tmp_path / "cc.json")])
    text = capsys.readouterr().out
    header = next(line for line in text.splitlines() if line.startswith("| N |"))
    assert [c.strip() for c in header.strip("|").split("|")] == list(mod.COLUMNS)
    (row,) = out["rows"]
    assert row["N"] == 4
    for col in mod.COLUMNS[1:]:
        assert math.isfinite(row[col]) and row[col] > 0, col
    (run,) = out["runs"]
    assert run["steps_per_repeat"] == 30
    assert run["ik_steps"]["samples"] > 0 and run["between_steps"]["samples"] > 0
    assert run["ik_steps"]["samples"] + run["between_steps"]["samples"] == run["step"]["samples"]
    assert run["replay_max_dq"] < 1e-9  # the replayed commands are the recorded ones
    assert run["ik_alone_failures"] == 0 and run["ruckig_failures"] == 0
    saved = json.loads((tmp_path / "cc.json").read_text())
    assert saved["rows"][0]["N"] == 4
