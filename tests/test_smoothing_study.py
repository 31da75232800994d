"""The smoothing study (issue 22 point 5): a task's smoothing scores and failures, and the study's report."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("pandas")
pytest.importorskip("pyarrow")

import pandas as pd  # noqa: E402

from planner.runs import study  # noqa: E402
from planner.runs.study import smoothing as report  # noqa: E402
from tests.notebook_checks import run_notebook  # noqa: E402


def _task(method: str, **fixed) -> study.Task:
    spec = study.parse_spec({"study": {"name": "s", "seeds": [3]},
                             "fixed": {"n_links": 4, "mode": "clearance", "kinds": "column", "n_waypoints": 61,
                                       "smoothing": method, **fixed}})
    (task,) = spec.tasks()
    return task


def test_a_smoothing_task_scores_the_method_and_a_failed_one_keeps_the_plan():
    row = study.run_task(_task("ruckig"))
    assert row["status"] == "ok" and row["smooth_status"] == "ok", row["error"]
    for k in study.tasks.SMOOTHING_SCORES:
        assert np.isfinite(float(row[k])), k
    assert row["smooth_violations"] == 0 and row["smooth_peak_torque_rate_nm_s"] > 0
    # trajopt out of its time budget: a failed smoothing, the plan's scores still there
    row = study.run_task(_task("trajopt", smoothing_time_s=1e-3))
    assert row["status"] == "ok" and row["smooth_status"] == "failed"
    assert "WallTime" in row["smooth_error"] or "time limit" in row["smooth_error"]
    assert np.isnan(row["smooth_peak_jerk_rad_s3"]) and row["smooth_compute_time_s"] > 0
    assert np.isfinite(row["completed_fraction"])


def test_the_methods_of_one_scene_share_its_plan():
    from planner.runs.study import tasks

    tasks._PLANS.clear()
    a, b = study.run_task(_task("raw")), study.run_task(_task("timestep"))
    assert len(tasks._PLANS) == 1 and a["task_id"] != b["task_id"]
    for k in ("completed_fraction", "min_true_clearance_m", "colliding_waypoints", "runtime_s"):
        assert a[k] == b[k], k
    other = study.run_task(_task("raw", noise_std=0.004))  # another plan
    assert len(tasks._PLANS) == 2 and other["task_id"] != a["task_id"]


def _table() -> pd.DataFrame:
    """Three methods over 20 scenes: ``smooth`` is the smoothest and never fails, ``fast`` the fastest but leaves
    a limit in a quarter of its scenes, ``bad`` collides in one scene and fails in two."""
    rng = np.random.default_rng(0)
    rows = []
    for seed in range(20):
        for method, jerk, duration, fails, collides, violates in (
                ("smooth", 5.0, 9.0, False, False, False), ("fast", 500.0, 3.0, False, False, seed % 4 == 0),
                ("bad", 1.0, 8.0, seed in (3, 4), seed == 7, False)):
            r = {"task_id": f"{seed}-{method}", "seed": seed, "status": "ok", "smoothing": method,
                 "smooth_status": "failed" if fails else "ok",
                 "smooth_error": ("TrajoptError: trajopt: IPOPT did not converge (Maximum_WallTime_Exceeded, 40 "
                                  "iterations)" if seed == 3 else "TrajoptError: trajopt: time limit reached after "
                                  "2 selection round(s)") if fails else ""}
            vals = {"smooth_peak_jerk_rad_s3": jerk * (1 + 0.1 * rng.random()),
                    "smooth_peak_torque_rate_nm_s": 10 * jerk, "smooth_ee_deviation_max_m": 0.0,
                    "smooth_min_clearance_bound_m": -0.01 if collides else 0.05,
                    "smooth_duration_s": duration, "smooth_compute_time_s": 0.01,
                    "smooth_collides": collides, "smooth_violations": int(violates)}
            r.update({k: (np.nan if fails else v) for k, v in vals.items()})
            rows.append(r)
    return pd.DataFrame(rows)


def test_the_report_names_the_winners_with_spread_and_marks_what_collides_or_leaves_a_limit(tmp_path):
    df = _table()
    assert report.is_smoothing_table(df) and not report.is_smoothing_table(df[df["smoothing"] == "fast"])
    sums = {s.method: s for s in report.method_summaries(df)}
    assert list(sums) == ["smooth", "fast", "bad"]  # the study's order
    assert sums["bad"].failed_rate == pytest.approx(0.1) and sums["bad"].collision_rate == pytest.approx(1 / 18)
    assert sums["fast"].violation_rate == pytest.approx(0.25) and sums["fast"].marked and not sums["smooth"].marked
    # the winners on the scenes every method smoothed (bad failed in seeds 3 and 4): the same 18 scenes for all
    assert report.common_scenes(df) == [s for s in range(20) if s not in (3, 4)]
    rep = report.smoothing_report(df)
    paired = {s.method: s for s in rep["paired"]}
    assert all(s.scenes == 18 and s.smoothed == 18 for s in paired.values())
    win = {w["column"]: [e["method"] for e in w["ranking"]] for w in rep["winners"]}
    assert win["smooth_peak_jerk_rad_s3"] == ["bad", "smooth", "fast"]  # ranked, and marked: it collides
    assert win["smooth_duration_s"] == ["fast", "bad", "smooth"]
    lines = rep["lines"]
    assert lines[0] == "Over the 18 scenes every method smoothed (a paired comparison):"
    jerk = next(ln for ln in lines if ln.startswith("- **peak jerk"))
    assert "bad (median" in jerk and "collides in 6 % of these scenes" in jerk and "10-90 %" in jerk
    assert "ahead of smooth (median" in jerk  # the runner-up is clear and within the limits: named already
    duration = next(ln for ln in lines if ln.startswith("- **duration"))
    assert "fast (median" in duration and "leaves a limit in" in duration
    assert "clear and within the limits in every one of these scenes: smooth (median" in duration
    assert any("**bad** collides" in ln and "6 % of the scenes it smoothed" in ln for ln in lines)
    assert sums["bad"].failures == {"Maximum_WallTime_Exceeded": 1, "time_limit": 1}
    assert any("**bad** failed in 2 of its 20 scenes (Maximum_WallTime_Exceeded 1, time_limit 1)" in ln
               for ln in lines)
    readme = report.write_smoothing_report(df, tmp_path, command="planner study run x.toml")
    text = readme.read_text()
    assert "| fast * |" in text and "| smooth |" in text and "`planner study run x.toml`" in text
    assert "## Per method, over the 18 scenes every method smoothed" in text
    assert (tmp_path / "smoothing.png").stat().st_size > 20_000
    js = json.loads((tmp_path / "smoothing.json").read_text())
    assert {m["method"] for m in js["methods"]} == {"smooth", "fast", "bad"}
    # the ee deviation is 0 everywhere: its statistics are numbers, and a method with no smoothed scene gives nulls
    df.loc[df["smoothing"] == "fast", "smooth_status"] = "failed"
    report.write_smoothing_report(df, tmp_path)
    js = json.loads((tmp_path / "smoothing.json").read_text())
    (fast,) = [m for m in js["methods"] if m["method"] == "fast"]
    assert fast["smoothed"] == 0 and fast["stats"]["smooth_duration_s"]["median"] is None


def test_the_summary_of_a_smoothing_table_has_the_distributions():
    df = _table().assign(colliding_waypoints=0, silent_collisions=0, freezes=0, completed_fraction=1.0,
                         min_true_clearance_m=0.05, runtime_s=1.0)
    t = study.summarise(df, ["smoothing"]).set_index("smoothing")
    assert t.loc["bad", "smooth_failed_rate"] == pytest.approx(0.1)
    assert t.loc["fast", "smooth_violation_rate"] == pytest.approx(0.25)
    assert t.loc["smooth", "smooth_peak_jerk_p10"] <= t.loc["smooth", "smooth_peak_jerk_median"] <= \
        t.loc["smooth", "smooth_peak_jerk_p90"]


def test_notebook_executes_on_a_small_smoothing_study(tmp_path):


    (tmp_path / "smoothing").mkdir()
    writer = study.ResultWriter(tmp_path / "smoothing", flush_every=100)
    for seed in (3, 5):
        for method in ("raw", "ruckig", "trajopt"):
            spec = study.parse_spec({"study": {"name": "s", "seeds": [seed]},
                                     "fixed": {"n_links": 4, "mode": "clearance", "kinds": "column",
                                               "n_waypoints": 61, "smoothing": method,
                                               "smoothing_time_s": 1e-3}})  # trajopt fails: a quick test
            writer.add(study.run_task(spec.tasks()[0]))
    writer.flush()
    nb, text = run_notebook("smoothing_study.ipynb", {"PLANNER_RESULTS": str(tmp_path)})
    assert "smoothing: 6 tasks (6 ok" in text and "2 scenes" in text
    assert "**trajopt** failed in 2 of its 2 scenes (Maximum_WallTime_Exceeded 2)" in text
    assert "**peak jerk" in text and "trajopt: 2 scenes; failed in 100%" in text
    figures = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if "image/png" in o.get("data", {})]
    assert len(figures) >= 2
