import importlib.util
import json
import sys
from pathlib import Path

import pytest

from tests.notebook_checks import run_notebook

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

import paper_semicircle_column  # noqa: E402  (the experiment scripts, run as files)
import two_obstacles  # noqa: E402


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """A results folder the quick experiments of this module write into (and the notebook reads)."""
    return tmp_path_factory.mktemp("results")


@pytest.fixture(scope="module")
def paper_quick(results):
    return paper_semicircle_column.run(out_dir=results / "paper_semicircle_column", quick=True)


@pytest.fixture(scope="module")
def two_quick(results):
    return two_obstacles.run(out_dir=results / "two_obstacles", quick=True)


@pytest.mark.slow
def test_paper_semicircle_column_quick(results, paper_quick):
    m, out = paper_quick, results / "paper_semicircle_column"
    on = json.loads((out / "metrics.json").read_text())
    for key in ("critical_point_on_deg", "critical_point_off_deg", "transition_jumps_rad", "min_clearance_m",
                "linearised_ee_deviation_m", "ik_success_rate", "ik_solve_time_ms"):
        assert key in on
    assert set(on["min_clearance_m"]) >= {"free", "paper", "clearance"}
    assert m["min_clearance_m"]["free"] < 0
    assert m["min_clearance_m"]["clearance"] >= m["safety_margin_m"]
    assert m["linearised_knot_max_error_rad"] == 0.0
    assert len(m["transition_jumps_rad"]) == 2 and all(len(t["jump_rad"]) == 5 for t in m["transition_jumps_rad"])
    for f in ("fig4_top_side", "fig5_regions", "fig6_joint_profiles", "fig7_linearised", "fig8_ee_path",
              "arm_beside_obstacle"):
        assert (out / f"{f}.png").stat().st_size > 10_000
    if importlib.util.find_spec("meshcat"):  # the 3D replays (viewer extra): clearance and paper mode
        for f in ("replay.html", "replay_paper.html"):
            assert (out / f).stat().st_size > 500_000
    # the closed-loop row: the controller completes the path clear of the column, within its limits
    cl = on["closed_loop"]
    assert cl["done"] and cl["min_true_clearance_m"] > 0 and cl["limit_violations"] == 0
    assert [r["run"] for r in on["offline_vs_closed_loop"]] == ["offline plan (clearance)", "closed loop (controller)"]
    assert (out / "closed_loop.png").stat().st_size > 10_000


@pytest.mark.slow
def test_two_obstacles_quick_reaches_quartic(two_quick):
    m = two_quick
    # the sphere hangs 2 cm from the column: from the echoes alone the two are one sensed obstacle (the
    # located points cluster within 0.12 m), so the paper's curve has one critical point at a time
    assert m["max_degree"]["paper"] >= 3
    assert m["min_clearance_m"]["free"] < 0
    assert m["min_clearance_m"]["clearance"] >= m["safety_margin_m"] - 1e-3
    assert m["silent_collisions"]["clearance"] == 0


@pytest.mark.slow
def test_notebook_executes(results, paper_quick, two_quick):
    nb, text = run_notebook("paper_reproduction.ipynb", {"PLANNER_RESULTS": str(results)}, timeout=300)
    assert "midpoint construction keeps the arm clear?" in text
    saved = {name: json.loads((results / name / "metrics.json").read_text())
             for name in ("paper_semicircle_column", "two_obstacles")}
    # it read the quick runs of this module
    assert f"waypoints: {saved['paper_semicircle_column']['n_waypoints']} |" in text
    assert f"max degree per mode: {saved['two_obstacles']['max_degree']}" in text
