"""Smoke test of benchmarks/control_cycle.py: N = 4, a short warm-up, a short wall-clock run per worker (no
wall-clock assertions)."""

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
    out = mod.main(["--n", "4", "--seconds", "0.5", "--warmup", "0.2", "--json", str(tmp_path / "cc.json")])
    text = capsys.readouterr().out
    header = next(line for line in text.splitlines() if line.startswith("| N |"))
    assert [c.strip() for c in header.strip("|").split("|")] == list(mod.COLUMNS)
    assert [r["worker"] for r in out["rows"]] == ["thread", "process"]
    for row, run in zip(out["rows"], out["runs"]):
        assert row["N"] == 4
        for col in ("step median ms", "step p99 ms", "step p99.9 ms", "step max ms"):
            assert math.isfinite(row[col]) and row[col] > 0, col
        assert run["steps"] == 50 and run["step"]["samples"] == 50
        assert run["requests"] > 0
        assert run["adopted"] + run["stale"] + run["rejected"] + run["hazards"] <= run["requests"]
    saved = json.loads((tmp_path / "cc.json").read_text())
    assert saved["rows"][0]["N"] == 4 and len(saved["load_average_before"]) == 3
