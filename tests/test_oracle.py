"""The oracle (planner.evaluation.oracle): the evaluation's baseline on the true scene, and the hand-built scenes
where the polynomial family freezes, completed by the global recovery or frozen where the oracle finds no motion
either (issue 21)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planner.core.errors import InvalidSetting
from planner.evaluation.oracle import _Truth, oracle_path, push, score_oracle, tip_ik
from planner.evaluation.scoring import score, true_clearance
from planner.model.known import KnownGeometry
from planner.model.obstacles import Capsule, Column, Sphere
from planner.planning.settings import PlannerSettings
from planner.planning.status import FreezeReason, WaypointStatus
from planner.runs.offline import plan
from planner.runs.study.spec import parse_spec
from planner.runs.study.tasks import run_task
from planner.world.scenario import make_scenario

pytest.importorskip("ompl")


def test_tip_ik_puts_the_tip_on_the_target_as_pinocchio_places_it():
    scen = make_scenario(n_links=8)
    arm = scen.arm
    rng = np.random.default_rng(3)
    for _ in range(20):
        q_true = rng.uniform(-1.0, 1.0, arm.nq)
        target = arm.tip_position(q_true)
        q = tip_ik(arm, target, q_true + rng.normal(0, 0.3, arm.nq))
        assert q is not None
        assert np.linalg.norm(arm.tip_position(q) - target) <= 1e-6
        assert arm.limits.contains(q)
    assert tip_ik(arm, np.array([3.0, 0.0, 0.3]), arm.neutral()) is None  # beyond the reach: said so


def _near_sphere_scene():
    return make_scenario([Sphere((0.55, 0.0, 0.35), 0.06)], n_links=8, n_waypoints=61)


def test_the_repulsion_is_the_gradient_of_the_penalty_it_descends():
    """``repulsion(q, band)`` is ``grad F`` with ``F = -1/2 sum (band - d)^2`` over the pairs (and floor points)
    nearer than ``band``: checked against central finite differences of F computed from coal's distances."""
    scen = _near_sphere_scene()
    arm, truth = scen.arm, _Truth(scen)
    band = 0.2

    def F(q):
        d = truth.world._static_scene.distances(arm, q).ravel()
        z = arm.chain_points(q)[1:, 2] - arm.link_radius  # the joints after the shoulder and the tip
        return -0.5 * (np.sum(np.square(np.clip(band - d, 0, None))) + np.sum(np.square(np.clip(band - z, 0, None))))

    rng = np.random.default_rng(0)
    for _ in range(5):
        q = np.r_[0.0, rng.uniform(-0.4, 0.4, arm.nq - 1)]
        g = truth.repulsion(q, band)
        h = 1e-6
        fd = np.array([(F(q + h * e) - F(q - h * e)) / (2 * h) for e in np.eye(arm.nq)])
        assert np.allclose(g, fd, atol=1e-5), (g, fd)


def test_push_clears_a_pose_keeping_the_tip_on_the_target():
    scen = _near_sphere_scene()
    arm, truth = scen.arm, _Truth(scen)
    target = np.array([0.6, 0.0, 0.15])
    q = tip_ik(arm, target, np.r_[0.0, -0.3, np.zeros(arm.nq - 2)])
    assert q is not None and truth.clearance(q) < scen.settings.margin  # starts too close (or inside)
    q2 = push(arm, truth, target, q, scen.settings.margin)
    assert q2 is not None
    assert truth.clearance(q2) >= scen.settings.margin
    assert np.linalg.norm(arm.tip_position(q2) - target) <= 1e-6


def test_the_oracle_completes_a_free_path_and_its_motion_scores_clear():
    scen = make_scenario([], n_links=4, n_waypoints=31)
    o = oracle_path(scen, seconds=0.5)
    assert o.completed_fraction == 1.0 and o.reason == "" and not o.searches
    tips = np.array([scen.arm.tip_position(q) for q in o.q])
    assert np.max(np.linalg.norm(tips - o.targets, axis=1)) <= 1e-6
    sc = score_oracle(scen, o)
    assert sc["colliding_waypoints"] == 0 and sc["colliding_segments"] == 0 and sc["completed_fraction"] == 1.0
    with pytest.raises(InvalidSetting, match="positive number"):
        oracle_path(scen, seconds=0.0)


def test_the_oracle_skips_what_no_pose_reaches_and_keeps_its_margins():
    """A sphere on the path: the waypoints inside it (and within the margin of it) have no pose, the oracle
    searches around and resumes; every pose it reaches keeps the margin and every motion the transit margin
    from the truth (the scorer's own continuous check, at 1 mm)."""
    ball = Sphere((0.7, 0.0, 0.15), 0.05)
    scen = make_scenario([ball], n_links=8, n_waypoints=61)
    o = oracle_path(scen, seconds=2.0)
    inside = np.linalg.norm(o.targets - np.asarray(ball.center), axis=1) < ball.radius + scen.arm.link_radius
    assert inside.any() and not np.any(o.reached & inside)
    assert o.reached[-1] and o.completed_fraction >= 0.8
    c = true_clearance(scen, o.q[o.reached])
    assert np.min(c) >= scen.settings.margin - 1e-9
    sc = score_oracle(scen, o)
    assert sc["colliding_segments"] == 0
    assert sc["min_segment_clearance_m"] >= scen.settings.transit_margin - 2e-3
    assert o.searches and any(s["found"] for s in o.searches)


#: hand-built scenes where the polynomial family freezes with the obstacles known (issue 21): a doorway of two
#: posts 13 cm apart, a sphere above the tip's path, and one of ours: a rod lying across the path above it
HAND = {
    "doorway": [Column(0.55, 0.0, 0.02, 0.0, 0.45), Column(0.72, 0.0, 0.02, 0.0, 0.45)],
    "sphere_above": [Sphere((0.62, 0.0, 0.30), 0.06)],
    "rod_across": [Capsule((0.45, -0.35, 0.32), (0.75, 0.35, 0.32), 0.02)],
}


def _hand(name, recovery_seconds):
    obs = HAND[name]
    return make_scenario(obs, n_links=8, name=name, known=KnownGeometry(mapped=tuple(obs)), n_waypoints=61,
                         settings=PlannerSettings(recovery_seconds=recovery_seconds))


@pytest.mark.parametrize("name", sorted(HAND))
def test_a_hand_built_scene_completes_with_the_recovery_or_the_oracle_fails_too(name):
    scen = _hand(name, 3.0)
    p = plan(scen, "clearance")
    sc = score(scen, p)
    o = oracle_path(scen, seconds=2.0)
    # never through the obstacle, at the waypoints or between them
    assert sc["colliding_waypoints"] == 0 and sc["colliding_segments"] == 0
    if p.status[-1] != WaypointStatus.OK:  # the planner did not finish: a reason, and the oracle did no better
        assert any(getattr(r, "code", None) == FreezeReason.NO_RECOVERY for r in p.reasons)
        assert not o.reached[-1]
    else:  # completed: the path's end reached (how much of it on the path, and whether a freeze came first that a
        # later recovery answered, depends on the motions OMPL finds)
        assert sc["completed_fraction"] > 0.5


def test_a_scene_with_no_motion_freezes_with_a_reason_and_the_oracle_stops_too():
    """The end of the path inside a known post: no pose there keeps the margin; the planner freezes saying that
    the recovery found nothing, and the oracle does not reach the end either."""
    post = [Column(0.0, 0.7, 0.06, 0.0, 1.5)]  # around the path's last point (+90 deg)
    scen = make_scenario(post, n_links=4, name="post_at_the_end", known=KnownGeometry(mapped=tuple(post)),
                         n_waypoints=61, settings=PlannerSettings(recovery_seconds=0.5))
    p = plan(scen, "clearance")
    assert p.status[-1] != WaypointStatus.OK
    assert any(getattr(r, "code", None) == FreezeReason.NO_RECOVERY for r in p.reasons)
    o = oracle_path(scen, seconds=0.5)
    assert not o.reached[-1]
    assert score(scen, p)["colliding_segments"] == 0


def test_a_study_compares_the_planner_with_the_oracle_through_its_variants():
    spec = parse_spec({"study": {"name": "t", "seeds": [1]},
                       "fixed": {"n_links": 4, "n_waypoints": 61, "kinds": "sphere", "max_obstacles": 1},
                       "grid": {"variants": [{"mode": "paper"}, {"mode": "oracle", "recovery_s": 0.5}]}})
    tasks = spec.tasks()
    assert [(t.params["mode"], t.params["recovery_s"]) for t in tasks] == [("paper", 0.0), ("oracle", 0.5)]
    assert spec.varied() == ["mode", "recovery_s"]
    row = run_task(tasks[1])
    assert row["status"] == "ok", row["error"]
    assert 0.0 < row["completed_fraction"] <= 1.0 and row["colliding_segments"] == 0
    with pytest.raises(InvalidSetting, match="unknown study parameter 'speed' in a grid variant"):
        parse_spec({"study": {"name": "t", "seeds": [1]}, "grid": {"variants": [{"speed": 0.1}]}})
    with pytest.raises(InvalidSetting, match="non-empty list of non-empty tables"):
        parse_spec({"study": {"name": "t", "seeds": [1]}, "grid": {"variants": [{}]}})
    with pytest.raises(InvalidSetting, match="the oracle is not smoothed"):
        parse_spec({"study": {"name": "t", "seeds": [1]}, "fixed": {"smoothing": "ruckig"},
                    "grid": {"variants": [{"mode": "oracle"}]}})
    with pytest.raises(InvalidSetting, match="more than one"):
        parse_spec({"study": {"name": "t", "seeds": [1]}, "fixed": {"mode": "paper"},
                    "grid": {"variants": [{"mode": "oracle"}]}})


def test_the_oracle_is_not_the_planner():
    """The planner never reads the oracle (the layers: planning below evaluation), and the oracle keeps the
    planner's own margins, from the scenario's settings."""
    scen = make_scenario([], n_links=4, n_waypoints=31)
    tighter = dataclasses.replace(scen, settings=PlannerSettings(margin=0.05, transit_margin=0.02))
    o = oracle_path(tighter, seconds=0.5)
    assert o.margin == 0.05 and o.transit_margin == 0.02


def test_the_variants_against_the_oracle_scene_by_scene():
    """planner study summary --vs-oracle: only the scenes every variant ran, ratios of the means and of the 10th
    percentiles to the oracle's, collisions of scenes below the detection limit apart."""
    import pandas as pd

    from planner.runs.study import oracle_comparison

    rows = []
    for seed, (orc, rec, below) in enumerate([(1.0, 0.9, False), (0.8, 0.8, False), (1.0, 0.5, True)]):
        for mode, rs, c, seg in (("oracle", 2.0, orc, 0), ("clearance", 2.0, rec, 1 if below else 0)):
            rows.append({"seed": seed, "status": "ok", "mode": mode, "recovery_s": rs, "completed_fraction": c,
                         "runtime_s": 1.0, "colliding_waypoints": 0, "colliding_segments": seg,
                         "silent_collisions": 0, "below_detection_limit": below})
    rows.append({**rows[0], "seed": 9, "mode": "clearance"})  # a scene the oracle did not run: left out
    out = {r["variant"]: r for r in oracle_comparison(pd.DataFrame(rows))}
    rec, orc = out["clearance + recovery"], out["oracle"]
    assert rec["scenes"] == orc["scenes"] == 3
    assert rec["completed_mean"] == pytest.approx(round(2.2 / 3, 3))
    assert rec["mean_vs_oracle"] == pytest.approx(round((2.2 / 3) / (2.8 / 3), 3), abs=1e-3)
    assert orc["mean_vs_oracle"] == 1.0 and orc["p10_vs_oracle"] == 1.0
    assert rec["colliding_segments"] == 0 and rec["sub_limit_scenes"] == 1 and rec["sub_limit_collisions"] == 1
    with pytest.raises(InvalidSetting, match="no oracle rows"):
        oracle_comparison(pd.DataFrame([r for r in rows if r["mode"] != "oracle"]))


def test_the_command_line_compares_with_the_oracle(tmp_path, capsys):
    import pandas as pd

    from planner.cli.app import main

    rows = [{"task_id": f"t{i}", "index": i, "finished_at": float(i), "seed": i // 2, "status": "ok",
             "mode": "oracle" if i % 2 else "clearance", "recovery_s": 2.0, "completed_fraction": 1.0 - 0.1 * (i % 2 == 0),
             "runtime_s": 1.0, "colliding_waypoints": 0, "colliding_segments": 0, "silent_collisions": 0,
             "below_detection_limit": False} for i in range(6)]
    pd.DataFrame(rows).to_parquet(tmp_path / "part-0.parquet", index=False)
    assert main(["study", "summary", str(tmp_path), "--vs-oracle", "--markdown"]) == 0
    out = capsys.readouterr().out
    assert "| clearance + recovery | 3 | 0.9 |" in out and "| oracle | 3 | 1 |" in out
    pd.DataFrame([r for r in rows if r["mode"] != "oracle"]).to_parquet(tmp_path / "part-0.parquet", index=False)
    assert main(["study", "summary", str(tmp_path), "--vs-oracle"]) == 2
    assert "no oracle rows" in capsys.readouterr().err
