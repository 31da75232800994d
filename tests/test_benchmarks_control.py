"""Smoke test of benchmarks/control_cycle.py: N = 4, a short warm-up, a short wall-clock run per worker (no
wall-clock assertions)."""

from __future__ import annotations

import importlib.util
import json
import math

import coal
import numpy as np
import pinocchio as pin

import robots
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
    assert [r["worker"] for r in out["rows"]] == ["thread", "process", "QP velocity peer"]
    peer = out["runs"][-1]
    assert peer["steps"] == 50 and peer["step"]["samples"] == 50 and peer["step"]["median_ms"] > 0
    assert peer["true_clearance_m"] > 0 and peer["tip_error_m"] < 0.02  # it followed the path, clear
    assert [(x["N"], x["worker"]) for x in out["peer_ratios"]] == [(4, "thread"), (4, "process")]
    assert "fast step median / peer's" in text
    for row, run in zip(out["rows"][:2], out["runs"][:2]):
        assert row["N"] == 4
        for col in ("step median ms", "step p99 ms", "step p99.9 ms", "step max ms"):
            assert math.isfinite(row[col]) and row[col] > 0, col
        assert run["steps"] == 50 and run["step"]["samples"] == 50
        assert run["requests"] > 0
        assert run["adopted"] + run["stale"] + run["rejected"] + run["hazards"] <= run["requests"]
    # every loop ran in one scheduling class, the closed loop's (real-time where the system permits it)
    assert len({r["scheduling"] for r in out["rows"]}) == 1 and out["rows"][0]["scheduling"] in ("fifo", "normal")
    saved = json.loads((tmp_path / "cc.json").read_text())
    assert saved["rows"][0]["N"] == 4 and len(saved["load_average_before"]) == 3


def test_the_peer_keeps_its_velocity_damper_and_limits():
    """The QP velocity controller: a sphere just above link 2 and a tip target pulled through it; one step may
    close the distance by no more than xi (d - d_safe) (first order), and no joint moves faster than its limit."""
    mod = _load()
    arm = robots.nlink_arm(4)
    q = np.array([0.0, 0.6, -0.4, -0.4, -0.2])
    pts = arm.chain_points(q)
    c = 0.5 * (pts[2] + pts[3]) + np.array([0.0, 0.0, 0.08])
    peer = mod.QPVelocityPeer(arm, np.array([[*c, 0.03]]), d_safe=0.02, xi=0.5)
    dt = 0.01

    def distance(qq):
        gm, gd = arm.collision_model, pin.GeometryData(arm.collision_model)
        data = arm.model.createData()
        pin.forwardKinematics(arm.model, data, qq)
        pin.updateGeometryPlacements(arm.model, data, gm, gd)
        sph, M = coal.Sphere(0.03), coal.Transform3s(np.eye(3), c)
        return min(coal.distance(g.geometry, coal.Transform3s(gd.oMg[k].rotation, gd.oMg[k].translation), sph, M,
                                 coal.DistanceRequest(), coal.DistanceResult())
                   for k, g in enumerate(gm.geometryObjects))

    d0 = distance(q)
    target = arm.tip_position(q) + np.array([0.0, 0.0, 0.5])  # up through the sphere's side of the arm
    q1 = peer.step(q, target, dt)
    assert np.all(np.abs(q1 - q) <= np.asarray(arm.limits.velocity) * dt * (1 + 1e-6))
    assert not np.allclose(q1, q)  # it moved
    assert distance(q1) >= d0 - 0.5 * (d0 - 0.02) - 1e-4
