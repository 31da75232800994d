"""planner.runs.study: specs, tasks, the Parquet table, Dask execution (its own local cluster and a running
scheduler), resume, CLI.

The studies here are cheap (N in {4, 6}, 46 waypoints, the fewest the planner accepts; columns only); every
result goes to a temporary directory. One test starts the engine's own local cluster; the others run on the
test session's cluster (``dask_scheduler`` in ``tests/conftest.py``).
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")
pq = pytest.importorskip("pyarrow.parquet")

from distributed import Client  # noqa: E402

from planner.runs import study  # noqa: E402
from planner.runs.offline import plan  # noqa: E402
from planner.runs.study.spec import tomllib  # noqa: E402
from planner.evaluation.scoring import score  # noqa: E402
from planner.world.scenes import random_scenario  # noqa: E402
from planner.cli import main  # noqa: E402
from planner.core.errors import InvalidSetting  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable

SMALL_TOML = """
[study]
name = "small"
scenes = 3
time_limit_s = 300

[fixed]
kinds = "column"
n_waypoints = 46

[grid]
n_links = [4, 6]
noise_std = [0.002, 0.01]
mode = ["paper", "clearance"]
"""


def small_spec(**study_kw) -> study.StudySpec:
    data = tomllib.loads(SMALL_TOML)
    data["study"].update(study_kw)
    return study.parse_spec(data)


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    return env


# --------------------------------------------------------------------------- spec and tasks
def test_tasks_are_seed_major_and_limited():
    spec = small_spec()
    assert spec.n_tasks == 24
    tasks = spec.tasks()
    assert [t.index for t in tasks] == list(range(24))
    assert [t.seed for t in tasks[:8]] == [0] * 8 and tasks[8].seed == 1
    assert {(t.params["n_links"], t.params["noise_std"], t.params["mode"]) for t in tasks[:8]} == {
        (n, s, m) for n in (4, 6) for s in (0.002, 0.01) for m in ("paper", "clearance")}
    assert [t.task_id for t in spec.tasks(limit=20)] == [t.task_id for t in tasks[:20]]
    assert len({t.task_id for t in tasks}) == 24
    # defaults fill every parameter; the identity ignores the time limit
    assert set(tasks[0].params) == set(study.PARAMETERS)
    assert tasks[0].task_id == small_spec(time_limit_s=5).tasks()[0].task_id


def test_random_draws_are_deterministic_per_seed():
    data = {"study": {"name": "d", "seeds": [3, 4, 3], "draw_seed": 7},
            "grid": {"mode": ["paper", "clearance"]},
            "random": {"noise_std": {"uniform": [0.0, 0.01]}, "n_links": {"choice": [4, 8]}}}
    tasks = study.parse_spec(data).tasks()
    # one draw per scene seed, shared by the grid combinations of that seed
    assert tasks[0].params["noise_std"] == tasks[1].params["noise_std"]
    assert tasks[0].params == {**tasks[4].params}  # seed 3 twice: the same draw
    assert tasks[0].params["noise_std"] != tasks[2].params["noise_std"]
    again = study.parse_spec(data).tasks()
    assert [t.params for t in again] == [t.params for t in tasks]


@pytest.mark.parametrize("patch, words", [
    ({"grid": {"noise_std": [-0.001]}}, "noise_std must be >= 0"),
    ({"grid": {"flux": [1]}}, "unknown study parameter 'flux'"),
    ({"fixed": {"mode": "fast"}}, "mode must be one of"),
    ({"fixed": {"kinds": "column+cube"}}, "kinds must be a '\\+'-joined selection"),
    ({"fixed": {"n_links": 4.5}}, "n_links must be an integer"),
    ({"fixed": {"create_below": 0.3}}, "release_above must be >= create_below"),
    ({"fixed": {"kinds": "wall", "max_obstacles": 2}}, "one wall per scene"),
    ({"grid": {"mode": []}}, "non-empty list"),
    ({"fixed": {"n_links": 4}, "grid": {"n_links": [4, 8]}}, "more than one of"),
])
def test_invalid_specs_are_refused(patch, words):
    data = {"study": {"name": "bad", "scenes": 2}, **patch}
    with pytest.raises(InvalidSetting, match=words):
        study.parse_spec(data)


def test_example_specs_parse():
    full = study.load_spec(ROOT / "experiments" / "studies" / "n_noise_mode.toml")
    assert len(full.seeds) == 500 and full.n_tasks == 4000
    quick = study.load_spec(ROOT / "experiments" / "studies" / "n_noise_mode_quick.toml")
    assert quick.n_tasks >= 500


# --------------------------------------------------------------------------- one task
def test_task_is_deterministic_and_scored_like_random_scenes():
    task = small_spec().tasks()[0]  # seed 0, N = 4, paper mode
    a, b = study.run_task(task), study.run_task(task)
    assert a["status"] == "ok", a["error"]
    for k in ("colliding_waypoints", "min_true_clearance_m", "completed_fraction", "freezes", "jumps"):
        assert a[k] == b[k]
    # the same numbers as planning the scene directly with the library's defaults and the shared scorer
    scen, _ = random_scenario(0, n_links_choices=(4,), n_waypoints=46, kinds=("column",))
    ref = score(scen, plan(scen, "paper", seed=0))
    for k in ref:
        if k != "runtime_s":
            assert a[k] == ref[k], k


def test_failing_and_timed_out_tasks_are_rows():
    base = small_spec().tasks()[0]
    bad = study.Task(0, {**base.params, "mode": "teleport"}, 60.0)
    row = study.run_task(bad)
    assert row["status"] == "error" and "mode must be one of" in row["error"]
    slow = study.Task(0, base.params, 1e-6)
    row = study.run_task(slow)
    assert row["status"] == "timeout" and "time limit" in row["error"]


# --------------------------------------------------------------------------- studies on Dask
@pytest.fixture(scope="module")
def local_study(tmp_path_factory):
    """Four tasks of the third scene (N = 4 and 6, each mode, the low noise: both paper-mode runs collide, the
    clearance-mode runs complete without a freeze, so quickly) on the engine's own LocalCluster of 2 workers
    (the one test of its start-up)."""
    out = tmp_path_factory.mktemp("local_study")
    spec = small_spec()
    rep = study.run_study(spec, out, workers=2, tasks=_chosen(spec), progress=False, flush_every=1)
    return spec, out, rep


def _chosen(spec):
    """The local study's four tasks (of the spec's order: seed, then n_links, noise_std and mode)."""
    tasks = spec.tasks()
    return [tasks[i] for i in (16, 17, 20, 21)]


def test_local_cluster_study(local_study):
    spec, out, rep = local_study
    assert (rep.n_tasks, rep.n_skipped, rep.n_ok, rep.n_error, rep.n_timeout) == (4, 0, 4, 0, 0)
    assert rep.dashboard.startswith("http://127.0.0.1:")
    df = study.load_results(out)
    assert len(df) == 4 and set(df["task_id"]) == {t.task_id for t in _chosen(spec)}
    assert (df["status"] == "ok").all()
    assert df["worker"].nunique() == 2  # both workers took tasks
    assert len(list(out.glob("part-*.parquet"))) == 4
    for col in ("seed", "n_links", "noise_std", "mode", "colliding_waypoints", "min_true_clearance_m",
                "completed_fraction", "freezes", "runtime_s", "worker", "error"):
        assert col in df.columns
    # paper mode collides on some of these scenes; the summary sees it
    summ = study.summarise(df, ["mode"])
    assert list(summ["mode"]) == ["clearance", "paper"] and list(summ["tasks"]) == [2, 2]
    assert summ.set_index("mode").loc["paper", "collision_rate"] > 0
    # a rerun has nothing to do
    rep2 = study.run_study(spec, out, workers=1, tasks=_chosen(spec), progress=False)
    assert (rep2.n_skipped, rep2.n_run) == (4, 0)


@pytest.fixture()
def dask_cluster(dask_scheduler):
    """The test session's running cluster (a scheduler and two single-threaded workers on 127.0.0.1), reached
    by its address; its workers import this worktree's planner."""
    assert dask_scheduler.startswith("tcp://127.0.0.1:")
    with Client(dask_scheduler, timeout="30s") as c:
        c.wait_for_workers(2, timeout=120)
        files = set(c.run(lambda: __import__("planner").__file__).values())
    assert files == {str(ROOT / "planner" / "__init__.py")}
    return dask_scheduler


def test_scheduler_study_matches_local_cluster(local_study, dask_cluster, tmp_path):
    """The local study's two paper-mode tasks (the quick ones: the code path is the same for every mode) on the
    session's running cluster: one per worker, and the same rows as the engine's own cluster gave."""
    spec, local_out, _ = local_study
    out = tmp_path / "remote"
    chosen = [t for t in _chosen(spec) if t.params["mode"] == "paper"]
    assert len(chosen) == 2
    rep = study.run_study(spec, out, scheduler=dask_cluster, tasks=chosen, progress=False)
    assert (rep.n_ok, rep.workers) == (2, 2)
    a, b = study.load_results(local_out), study.load_results(out)
    a = a[a["task_id"].isin({t.task_id for t in chosen})]
    assert b["worker"].str.startswith("tcp://127.0.0.1:").all() and b["worker"].nunique() == 2
    cols = study.score_columns(a)
    assert "colliding_waypoints" in cols and "runtime_s" not in cols and "worker" not in cols
    a = a.set_index("task_id").sort_index()
    b = b.set_index("task_id").sort_index()
    assert list(a.index) == list(b.index)
    for c in [*cols, "seed", *study.PARAMETERS]:
        assert a[c].equals(b[c]), c


def test_workers_with_scheduler_is_a_usage_error(tmp_path):
    with pytest.raises(InvalidSetting, match="--workers"):
        study.run_study(small_spec(), tmp_path, scheduler="tcp://127.0.0.1:1", workers=2)


def test_failing_and_timed_out_tasks_do_not_stop_the_study(tmp_path, dask_cluster):
    spec = small_spec()
    # two paper-mode tasks (the quick ones), at positions 0 and 1
    good = [dataclasses.replace(spec.tasks(3)[i], index=k) for k, i in enumerate((0, 2))]
    bad = study.Task(1, {**good[0].params, "mode": "teleport"}, 60.0, 2)
    slow = study.Task(2, good[0].params, 1e-6, 3)
    rep = study.run_study(spec, tmp_path, scheduler=dask_cluster, tasks=[*good, bad, slow], progress=False)
    assert (rep.n_ok, rep.n_error, rep.n_timeout) == (2, 1, 1)
    df = study.load_results(tmp_path).set_index("index")
    assert list(df["status"]) == ["ok", "ok", "error", "timeout"]
    assert "teleport" in df.loc[2, "error"] and "time limit" in df.loc[3, "error"]
    assert np.isnan(df.loc[2, "colliding_waypoints"])
    summ = study.summarise(df.reset_index(), [])
    assert (summ.loc[0, "errors"], summ.loc[0, "timeouts"], summ.loc[0, "tasks"]) == (1, 1, 4)
    # the failed rows are done (skipped by a rerun) unless asked to retry them
    assert study.run_study(spec, tmp_path, scheduler=dask_cluster, tasks=[*good, bad, slow], progress=False).n_run == 0


def test_interrupted_study_reruns_only_missing_tasks(tmp_path, dask_cluster):
    spec_path = tmp_path / "small.toml"
    spec_path.write_text(SMALL_TOML.replace('mode = ["paper", "clearance"]', 'mode = ["paper"]'))
    spec = study.load_spec(spec_path)
    out = tmp_path / "out"
    proc = subprocess.Popen([PY, "-m", "planner.cli", "study", "run", str(spec_path), "--scheduler", dask_cluster, "--out",
                             str(out), "--flush-every", "2", "--no-progress"], env=_env(), cwd=tmp_path,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while len(list(out.glob("part-*.parquet"))) < 2:
            assert proc.poll() is None, "the study ended before it could be interrupted"
            assert time.monotonic() < deadline
            time.sleep(0.1)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the client (the cluster drops its tasks)
        proc.wait()
    done = study.load_results(out)
    k = len(done)
    assert 4 <= k < spec.n_tasks
    rep = study.run_study(spec, out, scheduler=dask_cluster, progress=False)
    assert (rep.n_skipped, rep.n_run, rep.n_ok) == (k, spec.n_tasks - k, spec.n_tasks - k)
    df = study.load_results(out)
    assert sorted(df["index"]) == list(range(spec.n_tasks))
    raw = [tid for p in out.glob("part-*.parquet") for tid in pq.read_table(p, columns=["task_id"])["task_id"].to_pylist()]
    assert len(raw) == len(set(raw)) == spec.n_tasks  # no task ran twice
    assert not list(out.glob(".*.tmp"))


# --------------------------------------------------------------------------- CLI and notebook
def test_cli_usage_errors(tmp_path, capsys):
    assert main(["study", "run", str(tmp_path / "missing.toml")]) == 2
    bad = tmp_path / "bad.toml"
    bad.write_text("[study]\nname = 'x'\nscenes = 2\n[grid]\nnoise_std = [-1.0]\n")
    assert main(["study", "run", str(bad)]) == 2
    assert main(["study", "run", str(bad), "--scheduler", "tcp://127.0.0.1:1", "--workers", "2"]) == 2
    assert main(["study", "summary", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and all(line.startswith("planner: error: ") for line in err)
    assert "noise_std must be >= 0" in err[1]
    assert "Traceback" not in "".join(err)


def test_cli_unreachable_scheduler_is_exit_2(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("planner.runs.study.engine.CONNECT_TIMEOUT_S", 2.0)  # nothing listens: no need to wait 15 s
    spec = tmp_path / "s.toml"
    spec.write_text(SMALL_TOML)
    with __import__("socket").socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens there
    assert main(["study", "run", str(spec), "--scheduler", f"tcp://127.0.0.1:{port}", "--out", str(tmp_path / "o"),
                 "--no-progress"]) == 2
    assert "cannot reach the Dask scheduler" in capsys.readouterr().err


def test_cli_summary(local_study, capsys):
    _, out, _ = local_study
    assert main(["study", "summary", str(out), "--by", "n_links,mode", "--markdown"]) == 0
    text = capsys.readouterr().out
    lines = text.strip().splitlines()
    assert lines[0].startswith("| n_links | mode | tasks |") and len(lines) == 2 + 4  # header, rule, 2 x 2 groups
    assert main(["study", "summary", str(out), "--by", "colour"]) == 2


@pytest.mark.slow
def test_notebook_executes(local_study):
    from tests.notebook_checks import executor, run_notebook

    _, out, _ = local_study
    nb, text = run_notebook("study.ipynb", {"STUDY_RESULTS": str(out)})
    assert "4 tasks" in text
    assert executor.images_of(nb) >= 3


def _moving_row(kind, n, speed, *, in_spec=True, collided=False, done=True, misses=None, p999=2.0, smax=5.0,
                lat=None, limit=0, position=0):
    nan = float("nan")
    return {"obstacle": kind, "n_links": n, "speed": speed, "in_spec": in_spec, "collided": collided, "done": done,
            "contact_at_rest_periods": 0, "min_true_clearance_m": -0.01 if collided else 0.04, "freezes": 1,
            "time_to_complete_s": 10.0 if done else nan, "limit_violations": limit, "position_violations": position,
            "deadline_misses": nan if misses is None else misses, "step_time_ms_p999": p999, "step_time_ms_max": smax,
            "planner_latency_ms_median": nan if lat is None else lat[0],
            "planner_latency_ms_p99": nan if lat is None else lat[1], "planner_latency_ms_max": nan if lat is None else lat[2],
            "stale_answers": nan if misses is None else 0, "rejected_answers": nan if misses is None else 1,
            "deferred_answers": nan if misses is None else 2}


def test_moving_obstacle_metrics_keep_in_spec_collisions_apart():
    from planner.runs.study.report import closed_loop_groups, closed_loop_metrics

    rows = [_moving_row("drop", 4, 0.1, misses=0, lat=(20.0, 40.0, 50.0)),
            _moving_row("drop", 8, 0.1, misses=2, lat=(30.0, 45.0, 80.0), smax=12.0, limit=1, position=2),
            _moving_row("pair", 4, 0.2, in_spec=False, collided=True, done=False, misses=1, lat=(10.0, 20.0, 30.0)),
            _moving_row("pair", 8, 0.1, collided=True, misses=0, lat=(25.0, 35.0, 40.0), p999=7.0)]
    m = closed_loop_metrics(rows)
    assert (m["runs"], m["in_spec_runs"], m["collisions_in_spec"], m["collisions_out_of_spec"]) == (4, 3, 1, 1)
    assert m["deadline_misses"] == 3 and m["limit_violations"] == 3 and m["position_violations"] == 2
    assert m["step_time_ms"] == {"p99.9": 7.0, "max": 12.0}
    assert m["planner_latency_ms"] == {"median": 22.5, "p99": 45.0, "max": 80.0}
    assert (m["stale_answers"], m["rejected_answers"], m["deferred_answers"], m["completion"]) == (0, 4, 8, 0.75)
    assert m["min_true_clearance_in_spec_m"] == -0.01
    assert m["by_kind"]["pair"]["collisions_in_spec"] == 1 and m["by_kind"]["drop"]["collisions_in_spec"] == 0
    assert m["by_n_links"]["8"]["deadline_misses"] == 2 and m["by_n_links"]["4"]["in_spec_runs"] == 1
    assert [(g["obstacle"], g["n_links"]) for g in m["by_kind_and_n_links"]] == [("drop", 4), ("drop", 8),
                                                                                 ("pair", 4), ("pair", 8)]
    # lock-step rows report no deadlines and no planner latency: None, not 0
    lock = closed_loop_metrics([_moving_row("between", 4, 0.05)])
    assert lock["deadline_misses"] is None and lock["planner_latency_ms"]["max"] is None
    assert lock["step_time_ms"]["max"] == 5.0
    groups = closed_loop_groups(rows)
    assert [(g["obstacle"], g["speed"], g["n_links"], g["in_spec"]) for g in groups] == [
        ("drop", 0.1, 4, True), ("drop", 0.1, 8, True), ("pair", 0.1, 8, True), ("pair", 0.2, 4, False)]
    # the study summary: a rate over the runs that report it (lock-step NaN dropped), the worst step time
    import pandas as pd

    df = pd.DataFrame([{**r, "status": "ok", "task": "closed_loop", "wall_s": 1.0, "freezes": 0, "step_ms_p99": 1.0}
                       for r in rows + [_moving_row("drop", 4, 0.1)]])
    summ = study.summarise(df, ["obstacle"]).set_index("obstacle")
    assert summ.loc["drop", "deadline_miss_rate"] == 0.5 and summ.loc["pair", "deadline_miss_rate"] == 0.5
    assert summ.loc["drop", "step_time_ms_max"] == 12.0 and summ.loc["pair", "in_spec_rate"] == 0.5
