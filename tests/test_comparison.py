"""The smoothing comparison: the quick experiment, its rows, limits, spikes and figures."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from planner.runs import comparison as cmp
from planner.world.scenario import paper_column, two_obstacles
from planner import smoothing
from planner.smoothing import trajopt, trajopt_solver
from planner.model.trajectory import Trajectory
from tests.notebook_checks import run_notebook

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
import compare_smoothing  # noqa: E402  (experiments/, on the path above)

LIMIT_RTOL = 1e-6
SCENARIOS = ("paper_semicircle_column", "two_obstacles")
LABELS = SCENARIOS + ("paper_semicircle_column" + cmp.PAPER_IK_SUFFIX,)
BOUNDED = ("ruckig", "toppra", "trajopt")  # methods that promise velocity and acceleration limits


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("results") / "compare_smoothing"  # a results folder, for the notebook too
    metrics = compare_smoothing.run(out_dir=out, quick=True)
    return out, metrics, json.loads((out / "comparison.json").read_text())


def _row(rows, label, method):
    (r,) = [r for r in rows if r["scenario"] == label and r["method"] == method]
    return r


def _arm(label):
    return (two_obstacles() if label.startswith("two_obstacles") else paper_column()).arm


def _trajectory(out, label, method) -> Trajectory:
    return Trajectory.from_npz(out / "trajectories" / f"{cmp.file_label(label)}__{method}.npz")


@pytest.mark.slow
def test_one_row_per_scenario_and_method_with_exact_keys(quick):
    out, metrics, rows = quick
    assert metrics["failures"] == {}
    assert sorted((r["scenario"], r["method"]) for r in rows) == sorted(
        (label, m) for label in LABELS for m in smoothing.METHODS)
    for r in rows:
        assert list(r) == list(cmp.ROW_KEYS)
        assert all(isinstance(r[k], bool) for k in cmp.FLAG_KEYS)
        assert all(isinstance(r[k], float) for k in cmp.ROW_KEYS if k not in ("scenario", "method", *cmp.FLAG_KEYS))
    json.dumps(rows, allow_nan=False)
    json.loads((out / "metrics.json").read_text())
    assert metrics["scenarios"]["paper_semicircle_column"]["ik_mode"] == "clearance"
    assert metrics["scenarios"]["paper_semicircle_column" + cmp.PAPER_IK_SUFFIX]["ik_mode"] == "paper"
    # the nominal timing: 0.05 s per degree, 9 s for the semicircle, plus one nominal step per inserted
    # reconfiguration sample
    m = metrics["scenarios"]["two_obstacles"]
    # at 4 degree steps a reconfiguration, sensed on the way, meets a saturated surface: the arm holds a while,
    # then goes on to the end
    assert m["completed_fraction"] > 0.7
    assert m["nominal_duration_s"] >= 9.0 - 1e-9
    assert (m["nominal_duration_s"] > 9.0 + 1e-9) == (m["reconfigurations"] > 0)


@pytest.mark.slow
def test_csv_equals_json(quick):
    out, _, rows = quick
    assert cmp.read_csv_rows(out / "comparison.csv") == rows


@pytest.mark.slow
def test_bounded_methods_keep_their_limits_per_metrics_and_per_sample(quick):
    out, metrics, rows = quick
    for label in LABELS:
        lim = _arm(label).limits
        for method in BOUNDED:
            r = _row(rows, label, method)
            violations = metrics["scenarios"][label]["violations"][method]
            kinds = ["velocity", "acceleration"] + (["jerk"] if method == "ruckig" else [])
            assert not [v for v in violations if v.split()[0] in kinds], (label, method, violations)
            assert r["peak_velocity"] <= np.max(lim.velocity) * (1 + LIMIT_RTOL)
            # independently, on the trajectory itself at every stored sample (ruckig: every 1 ms control
            # cycle) and, where the method returns its exact piecewise polynomial, on a 4x finer grid
            tr = _trajectory(out, label, method)
            for t in (tr, tr.resample(dt=2.5e-4)) if tr.pp is not None else (tr,):
                assert np.all(np.abs(t.qd) <= lim.velocity * (1 + LIMIT_RTOL)), (label, method)
                assert np.all(np.abs(t.qdd) <= lim.acceleration * (1 + LIMIT_RTOL)), (label, method)
            if method == "ruckig":
                assert np.all(np.abs(tr.qddd) <= lim.jerk * (1 + LIMIT_RTOL)), label


@pytest.mark.slow
def test_raw_shows_the_spikes(quick):
    out, metrics, rows = quick
    ratios = metrics["ratios_raw_over_method"]
    recomputed = cmp.spike_ratios(rows)
    assert set(ratios) == set(recomputed)
    for label, by_method in recomputed.items():
        for method, r in by_method.items():
            assert ratios[label][method] == pytest.approx(r)
    # the paper-mode waypoints jump at the region boundaries (Fig. 6): raw breaks the velocity limit there and
    # its acceleration spikes above every smoothed method's
    label = "paper_semicircle_column" + cmp.PAPER_IK_SUFFIX
    raw = _row(rows, label, "raw")
    assert raw["peak_velocity"] > float(np.max(_arm(label).limits.velocity))
    for method in smoothing.METHODS:
        if method == "raw":
            continue
        r = _row(rows, label, method)
        assert raw["peak_acceleration"] > r["peak_acceleration"], (label, method)
        for key in cmp.RATIO_KEYS:
            assert ratios[label][method][key] == pytest.approx(raw[key] / r[key])
    # the clearance-mode waypoints carry their reconfigurations as joint-space segments sampled within the
    # continuity bound (max_step = v_max dt): raw's steps keep the velocity limit, up to the overshoot of its
    # interpolation between waypoints (below a quarter here), far from the paper-mode jumps
    for label in SCENARIOS:
        raw = _row(rows, label, "raw")
        assert raw["peak_velocity"] <= 1.25 * float(np.max(_arm(label).limits.velocity)), label


@pytest.mark.slow
def test_every_row_reports_deviation_and_clearance(quick):
    _, _, rows = quick
    for r in rows:
        for key in ("ee_deviation_max_m", "ee_deviation_rms_m", "min_clearance_m"):
            assert math.isfinite(r[key]), (r["scenario"], r["method"], key)
        assert 0 <= r["ee_deviation_rms_m"] <= r["ee_deviation_max_m"]


@pytest.mark.slow
def test_trajopt_keeps_the_margin_from_what_was_sensed_and_reports_build_and_solve_time(quick):
    _, metrics, rows = quick
    info = {label: metrics["scenarios"][label]["trajopt"] for label in LABELS}
    for v in info.values():
        assert v["build_time_s"] >= 0 and v["solve_time_s"] > 0
    # issue 22: on clearance-mode waypoints trajopt is held clear of everything sensed along the run (the spheres
    # passed included), a bounded number per link, and keeps the margin from the true scene; the paper-mode
    # waypoints keep no margin from what was sensed and their smoothing is given none
    for label in SCENARIOS:
        v = info[label]
        # the bound per link: the default, or twice it when the first attempt left the margin (trajopt says so)
        assert v["obstacles_given"] > 20 and v["spheres_per_link"] in (
            trajopt.NEAREST_SPHERES, 2 * trajopt.NEAREST_SPHERES), label
        assert v["all_obstacles_clearance_min_m"] >= 0.03 - trajopt_solver.SELECTION_TOL_M, label
        assert _row(rows, label, "trajopt")["min_clearance_m"] >= 0.03, label
    assert info["paper_semicircle_column" + cmp.PAPER_IK_SUFFIX]["obstacles_given"] == 0


@pytest.mark.slow
def test_figures_exist(quick):
    out, _, _ = quick
    for label in LABELS:
        for kind in ("joints", "ee_paths", "metrics"):
            assert (out / f"{kind}_{cmp.file_label(label)}.png").stat().st_size > 10_000


@pytest.mark.slow
def test_notebook_executes(quick):
    out, _, rows = quick
    nb, text = run_notebook("smoothing_comparison.ipynb", {"PLANNER_RESULTS": str(out.parent)})
    assert "Recommendation" in text
    assert f"(quick run: True); {len(rows)} rows" in text  # it read the session's quick comparison


def test_parts_gather_into_the_same_table_and_refuse_a_mismatch(quick, tmp_path):
    """The comparison is its parts (one per unit) gathered: gathering them again gives the same table; parts
    of another setting, or a missing one, are refused with the reason."""
    import shutil

    from planner.core.errors import InvalidSetting, MissingFile

    out, metrics, rows = quick
    assert compare_smoothing.PARTS == tuple(compare_smoothing._units())
    assert list(metrics["parts_wall_time_s"]) == list(compare_smoothing.PARTS)
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    again = compare_smoothing.finish(copy, quick=True)
    assert json.loads((copy / "comparison.json").read_text()) == rows
    assert again["ratios_raw_over_method"] == metrics["ratios_raw_over_method"]
    with pytest.raises(InvalidSetting, match="quick=False"):
        compare_smoothing.finish(copy, quick=False)
    (copy / cmp.PARTS_DIR / "two_obstacles.json").unlink()
    with pytest.raises(MissingFile, match="'two_obstacles' was not written"):
        compare_smoothing.finish(copy, quick=True)
