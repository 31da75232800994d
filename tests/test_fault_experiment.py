"""experiments/faults.py: the grid, and its --quick subset run end to end (results in tmp_path)."""

from __future__ import annotations

import importlib.util
import json
import sys

import pytest

from planner.runs.faults import FAULTS, SCENES, FaultCase, fault_named, fault_time, FaultSettings
from planner.runs.results import REPO_ROOT

HAVE_MESHCAT = importlib.util.find_spec("meshcat") is not None


@pytest.fixture(scope="module")
def experiment():
    """The script of this checkout (not an installed planner.experiments)."""
    spec = importlib.util.spec_from_file_location("experiments.faults", REPO_ROOT / "experiments" / "faults.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def test_the_grid_is_every_fault_on_both_scenes(experiment):
    grid = experiment.cases([f.name for f in FAULTS], SCENES, (4, 8), 3)
    assert len(grid) == len(FAULTS) * 2 * 2 * 3 == 180 and len(set(grid)) == 180
    hil = [fault_named(c.fault).hil for c in grid]
    assert hil == sorted(hil) and sum(hil) == 3 * 12  # the board runs (wall clock) last
    names = {f.name for f in FAULTS}
    assert {"dropout_one_0.5s", "dropout_all_5s", "nan_echo", "inf_echo", "negative_echo", "short_reading",
            "gap_1s", "gap_1000s", "bump_0.3rad", "board_killed", "board_stopped"} <= names
    st = FaultSettings()
    assert fault_time(fault_named("nan_echo"), st, None) == st.column_fault_s
    assert fault_time(fault_named("nan_echo"), st, 6.0) == 6.0 - st.sphere_lead_s
    assert fault_time(fault_named("board_killed"), st, 6.0) == st.hil_fault_s
    assert fault_time(fault_named("none"), st, None) != fault_time(fault_named("none"), st, None)  # nan
    with pytest.raises(KeyError):
        fault_named("nosuch")
    assert FaultCase("gap_1s", "column", 4, 0).name == "gap_1s/column_N4_seed0"


def test_quick_runs_inject_report_and_write_everything(experiment, tmp_path):
    m = experiment.run(tmp_path, quick=True)
    assert m["n_runs"] == 2 and m["exceptions"] == 0 and m["collided_runs"] == 0 and m["limit_violations"] == 0
    assert m["metrics_written"] == 2 and m["replays_written"] == (2 if HAVE_MESHCAT else 0)
    # 3 s runs cannot finish the path: the bar is measured, not assumed
    assert m["ended_safely"] == 0 and len(m["not_safe"]) == 2
    runs = {r["fault"]: r for r in m["runs"]}
    drop, gap = runs["dropout_all_0.5s"], runs["gap_1000s"]
    assert drop["injected"][0]["kind"] == "readings_drop" and drop["silent_steps"] > 0
    assert gap["injected"][0]["kind"] == "step_gap" and gap["gaps"] == 1 and gap["duration_s"] > 1000
    for r in m["runs"]:
        own = json.loads((tmp_path / "runs" / r["fault"] / "column_N4_seed0" / "metrics.json").read_text())
        assert own["fault"] == r["fault"] and own["info"]["clock"] == "lockstep"
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["n_runs"] == 2 and set(saved["by_fault"]) == set(runs)
    readme = (tmp_path / "README.md").read_text()
    assert "| dropout_all_0.5s | column | 1 | 0 |" in readme and "Runs that did not meet the bar" in readme
    assert (tmp_path / "runs.csv").read_text().count("\n") == 3
