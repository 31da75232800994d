import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))


@pytest.mark.slow
def test_paper_semicircle_column_quick(tmp_path):
    import paper_semicircle_column

    m = paper_semicircle_column.run(out_dir=tmp_path, quick=True)
    on = json.loads((tmp_path / "metrics.json").read_text())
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
        assert (tmp_path / f"{f}.png").stat().st_size > 10_000
    if importlib.util.find_spec("meshcat"):  # the 3D replays (viewer extra): clearance and paper mode
        for f in ("replay.html", "replay_paper.html"):
            assert (tmp_path / f).stat().st_size > 500_000
    # the closed-loop row: the controller completes the path clear of the column, within its limits
    cl = on["closed_loop"]
    assert cl["done"] and cl["min_true_clearance_m"] > 0 and cl["limit_violations"] == 0
    assert [r["run"] for r in on["offline_vs_closed_loop"]] == ["offline plan (clearance)", "closed loop (controller)"]
    assert (tmp_path / "closed_loop.png").stat().st_size > 10_000


@pytest.mark.slow
def test_two_obstacles_quick_reaches_quartic(tmp_path):
    import two_obstacles

    m = two_obstacles.run(out_dir=tmp_path, quick=True)
    # the sphere hangs 2 cm from the column: from the echoes alone the two are one sensed obstacle (the
    # located points cluster within 0.12 m), so the paper's curve has one critical point at a time
    assert m["max_degree"]["paper"] >= 3
    assert m["min_clearance_m"]["free"] < 0
    assert m["min_clearance_m"]["clearance"] >= m["safety_margin_m"] - 1e-3
    assert m["silent_collisions"]["clearance"] == 0


@pytest.mark.slow
def test_notebook_executes(tmp_path):
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(ROOT / "notebooks" / "paper_reproduction.ipynb", as_version=4)
    NotebookClient(nb, kernel_name="python3", timeout=300, resources={"metadata": {"path": str(ROOT)}}).execute()
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert "midpoint construction keeps the arm clear?" in text
