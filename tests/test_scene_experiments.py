"""The seeded random-scene experiments on the one batch engine.

``experiments/random_scenes.py`` and ``experiments/moving_obstacles.py`` run their study specs
(``experiments/studies/*.toml``: offline and closed-loop tasks) on the test session's Dask cluster at their
smallest sizes; :mod:`planner.world.scenes` draws the one scene of a seed whatever else a study varies.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

import robots  # noqa: E402
from planner.experiments import moving_obstacles, random_scenes  # noqa: E402
from planner.planning.settings import ControlSettings  # noqa: E402
from planner import smoothing  # noqa: E402
from planner.runs import study  # noqa: E402
from planner.runs.study.tasks import build_scenario  # noqa: E402
from planner.world.scenes import (  # noqa: E402
    KINDS,
    MOVING_KINDS,
    random_moving,
    random_moving_scenario,
    random_scenario,
)
from tests.replay_checks import assert_self_contained, tracks  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ROOT / "experiments" / "studies"


def test_the_experiment_specs_parse():
    scenes = study.load_spec(STUDIES / "random_scenes.toml")
    assert (scenes.task, len(scenes.seeds), scenes.n_tasks) == ("offline", 300, 600)
    assert {t.params["n_links"] for t in scenes.tasks(60)} == {4, 8, 16}  # drawn per scene seed
    moving = study.load_spec(STUDIES / "moving_obstacles.toml")
    assert (moving.task, len(moving.seeds), moving.n_tasks) == ("closed_loop", 6, 324)
    tasks = moving.tasks()
    assert set(tasks[0].params) == set(study.CLOSED_LOOP_PARAMETERS)
    # every kind but the chaser (an obstacle that keeps coming: the faults issue's, its own runs with --kinds chase)
    assert {t.params["clock"] for t in tasks} == {"wall"}
    assert set(moving.grid["obstacle"]) == set(MOVING_KINDS) - {"chase"}
    assert {t.params["directions"] for t in tasks} == {"+".join(robots.ALL_ROUND_TIP)}
    assert {t.params["n_links"] for t in tasks} == {4, 8, 16}
    # >= 200 runs in spec (no faster than the controller is declared for, the reaction budget's bound for every
    # N here), and out-of-spec ones
    declared = ControlSettings().obstacle_speed
    assert sum(t.params["speed"] <= declared for t in tasks) >= 200
    assert any(t.params["speed"] > declared for t in tasks)
    smoothing_study = study.load_spec(STUDIES / "smoothing.toml")  # issue 22: every method on >= 100 scenes
    assert (smoothing_study.task, len(smoothing_study.seeds)) == ("offline", 100)
    assert set(smoothing_study.grid["smoothing"]) == set(smoothing.METHODS)
    assert {t.params["mode"] for t in smoothing_study.tasks(60)} == {"clearance"}
    quick = {k: v for k, v in moving_obstacles.QUICK.items() if k != "clock"}
    q = moving_obstacles.spec_for(clock="lockstep", **quick)
    assert q.n_tasks == len(MOVING_KINDS) - 1 and {t.params["clock"] for t in q.tasks()} == {"lockstep"}


def test_a_seed_draws_one_scene_whatever_the_study_varies():
    # the random-scenes experiment draws the generator's scene of a seed and N ...
    task = random_scenes.spec_for(4).tasks()[2]  # seed 1, paper mode
    n = task.params["n_links"]
    scen, spec = build_scenario(task.seed, task.params)
    direct, _ = random_scenario(task.seed, n_links_choices=(n,), kinds=KINDS)
    assert repr(scen.obstacles) == repr(direct.obstacles) and spec.n_links == n
    # ... and so does any study with the same generator settings: noise, mode and waypoints do not change it
    other = study.parse_spec({"study": {"name": "other", "seeds": [task.seed]},
                              "fixed": {"n_links": n, "noise_std": 0.01, "mode": "clearance", "n_waypoints": 46}})
    assert repr(build_scenario(task.seed, other.tasks()[0].params)[0].obstacles) == repr(scen.obstacles)
    # the moving-obstacles experiment's world of a seed is random_moving's (also what `planner run --random` draws)
    run = moving_obstacles.spec_for(seeds=2, speeds=(0.1,), links=(4,)).tasks()[7]  # seed 1, the pendulum
    p = run.params
    sc, mspec, world = random_moving_scenario(run.seed, p["obstacle"], p["speed"], p["n_links"])
    _, alone = random_moving(run.seed, p["obstacle"], p["speed"], p["n_links"])
    assert (run.seed, p["obstacle"], mspec.kind) == (1, "pendulum", "pendulum")
    assert repr(world.moving) == repr(alone.moving) and world.static == [] and sc.arm.n_links == 4


def test_random_scenes_experiment_runs_its_spec_on_the_engine(tmp_path, dask_scheduler):
    seed = next(t.seed for t in random_scenes.spec_for(40).tasks() if t.params["n_links"] == 4)
    m = random_scenes.run(tmp_path, n_scenes=1, first_seed=seed, n_waypoints=46, scheduler=dask_scheduler)
    assert (m["n_scenes"], m["seeds"], m["failed_tasks"]) == (1, [seed, seed], 0)
    for mode in random_scenes.MODES:
        s = m["by_mode"][mode]
        assert s["n_scenes"] == 1 and 0.0 <= s["completed_fraction"]["mean"] <= 1.0
        assert {"colliding_waypoints", "silent_collisions", "freezes", "runtime_s"} <= set(s)
    df = study.load_results(tmp_path)
    assert len(df) == 2 and set(df["task"]) == {"offline"} and set(df["mode"]) == {"paper", "clearance"}
    assert (df["seed"] == seed).all() and (df["n_links"] == 4).all() and (df["n_waypoints"] == 46).all()
    assert len((tmp_path / "runs.csv").read_text().splitlines()) == 3
    assert (tmp_path / "random_scenes.png").stat().st_size > 10_000


def test_moving_obstacles_experiment_writes_its_metrics_and_figures(tmp_path, dask_scheduler):
    # the new kinds, lock-step, seed 2 (they meet the arm at 2.9 s), 4.5 s runs: short, and the obstacles arrive
    kinds = ("between", "drop", "pair")
    m = moving_obstacles.run(tmp_path, seeds=[2], speeds=(0.1,), links=(4,), kinds=kinds, clock="lockstep",
                             duration_limit_s=4.5, scheduler=dask_scheduler)
    for key in ("n_runs", "in_spec_runs", "collisions_in_spec", "collisions_out_of_spec", "limit_violations",
                "deadline_misses", "step_time_ms", "planner_latency_ms", "freezes", "completion",
                "reaction_budget", "by_kind", "by_n_links", "by_kind_and_n_links", "by_group"):
        assert key in m
    assert (m["n_runs"], m["in_spec_runs"], m["failed_runs"], m["clock"]) == (3, 3, 0, "lockstep")
    assert set(m["by_kind"]) == set(kinds) and set(m["by_n_links"]) == {"4"} and len(m["by_kind_and_n_links"]) == 3
    assert m["step_time_ms"]["max"] >= m["step_time_ms"]["p99.9"] > 0
    assert m["limit_violations"] == 0
    rows = (tmp_path / "runs.csv").read_text().splitlines()
    assert len(rows) == 4
    for f in ("clearance.png", "joints.png"):
        assert (tmp_path / f).stat().st_size > 10_000
    # the runs are the study's closed-loop tasks, in its table, with the real clock's columns
    df = study.load_results(tmp_path)
    assert len(df) == 3 and set(df["task"]) == {"closed_loop"} and (df["status"] == "ok").all()
    assert set(df["clock"]) == {"lockstep"} and df["in_spec"].all()
    for col in ("deadline_misses", "step_time_ms_p999", "step_time_ms_max", "planner_latency_ms_median",
                "planner_latency_ms_p99", "planner_latency_ms_max", "stale_answers", "rejected_answers",
                "deferred_answers", "position_violations", "n_obstacles", "min_size_m", "frames"):
        assert col in df.columns, col
    by = df.set_index("obstacle")
    assert by.loc["pair", "n_obstacles"] == 2 and by.loc["between", "frames"].count("+") == 1
    # every obstacle got near the arm within the run (it came the arm's way): within 15 cm
    assert (df["min_true_clearance_m"] < 0.15).all()
    assert (df["position_violations"] == 0).all()
    summ = study.summarise(df, ["obstacle"])
    assert list(summ["obstacle"]) == sorted(kinds) and list(summ["tasks"]) == [1, 1, 1]
    assert m["collisions_in_spec"] == round(summ["collision_rate"].sum())  # every run is in spec here
    if importlib.util.find_spec("meshcat"):  # the replays of one run per kind (viewer extra)
        for f in ("replay.html", "replay_drop.html", "replay_pair.html"):
            html = (tmp_path / f).read_text()
            assert_self_contained(html)
            assert any(p.startswith("/meshcat/replay/moving/0_") for p in tracks(html)), f
