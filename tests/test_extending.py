"""The "Extending" examples (``docs/extending.md``) run as written and do what the page says they do."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest

import planner.extend as ext
from planner import smoothing
from planner.ik.result import IKReason
from planner.planning.status import CONTROL_STATUSES as STATUSES
from planner.planning.status import STATUSES as WAYPOINT_STATUSES
from planner.planning.status import ControlStatus, FreezeReason, Reason, WaypointStatus, reason_code
from planner.runs import comparison
from planner.sensing.echo import SensorModel
from planner.viz import plotting
from planner.world.echoes import EchoSimulator, bounding_sphere
from tests.test_examples import python_blocks, run_block as run_code

EXTENDING = Path(__file__).resolve().parents[1] / "docs" / "extending.md"


def extending_blocks() -> list[str]:
    """The fenced python blocks of ``docs/extending.md``, in order."""
    return python_blocks(EXTENDING)


def run_block(index: int) -> dict:
    """Run block ``index`` as a module of its own (as a reader would paste it); its namespace."""
    blocks = extending_blocks()
    assert len(blocks) == 4, "the Extending page shows an obstacle, a path, a smoothing method and a sensor"
    return run_code(blocks[index], f"docs/extending.md (block {index + 1})")


def _segment_distance(p, a, b):
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def test_obstacle_is_seen_by_the_echo_model_and_scored():
    ns = run_block(0)
    pipe, scenario = ns["pipe"], ns["scenario"]
    assert isinstance(pipe, ext.Obstacle)
    # the echo model: the surface 0.3 - 0.03 m above the sensor
    assert ns["heard"] == pytest.approx(0.27, abs=1e-9)
    # ... and the simulator fires against it: the arm stretched out under the pipe, its upward triplets
    # near x = 0.5 m hear it (and nothing else: the scene has nothing more)
    arm = scenario.arm
    q = np.zeros(arm.nq)
    c, rho = bounding_sphere(pipe)
    assert rho >= 0.3
    heard_by = {r.frame for r in EchoSimulator(scenario.scene, arm).fire(q) if any(r.echo_us)}
    assert heard_by and all(f.endswith("_up") for f in heard_by)
    assert not any(any(r.echo_us) for r in EchoSimulator([], arm).fire(q))
    # the scorer: coal's distance, checked by sampling the links against the pipe's axis
    pts = arm.chain_points(q)
    f = np.linspace(0.0, 1.0, 2001)[:, None]
    samples = np.vstack([(1 - f) * pts[j] + f * pts[j + 1] for j in range(len(pts) - 1)])
    A, B, r = pipe.capsule()
    expected = float(np.min(_segment_distance(samples, A, B))) - r - arm.link_radius
    floor = float(np.min(pts[1:, 2])) - arm.link_radius
    assert ns["clearance"][0] == pytest.approx(min(expected, floor), abs=1e-6)
    assert ns["clearance"][0] == pytest.approx(0.25, abs=1e-6)
    # the figures draw it (from its capsule: it has no drawing of its own)
    fig, ax = plt.subplots()
    try:
        plotting.draw_top(pipe, ax)
        plotting.draw_side(pipe, ax, 0.0, arm.shoulder_height)
        assert len(ax.patches) == 1
    finally:
        plt.close(fig)


def test_task_path_works_with_the_planner():
    ns = run_block(1)
    path, planned = ns["path"], ns["planned"]
    assert isinstance(path, ext.TaskPath)
    assert planned.completed_fraction == 1.0
    assert all(s == "ok" and s is ext.WaypointStatus.OK for s in planned.status)
    np.testing.assert_allclose(planned.targets, path.point(planned.s))
    # the arm's tip follows the path, and the inherited deviation measures it
    tips = np.array([ns["make_scenario"]().arm.tip_position(q) for q in planned.q])
    assert np.max(path.deviation(tips)) < 1e-4
    s = np.array([-0.5, 0.1, 0.3])
    off = path.point(s) + 0.05 * np.stack([np.cos(s), np.sin(s), np.zeros(3)], axis=1)  # across the path
    np.testing.assert_allclose(path.deviation(off), 0.05, atol=1e-6)
    assert path.samples(5)[1].shape == (5, 3)


def test_smoothing_method_runs_through_the_comparison():
    try:
        ns = run_block(2)
        assert smoothing.options_of("slow_spline") == {"factor": 2.0}
        assert isinstance(smoothing.METHODS["slow_spline"], ext.SmoothingMethod)
        result, rows = ns["result"], ns["rows"]
        assert set(rows) == {"raw", "slow_spline"} and all(r.ok for r in result.runs.values())
        raw, slow = rows["raw"], rows["slow_spline"]
        assert raw["peak_acceleration"] / slow["peak_acceleration"] == pytest.approx(4.0, rel=1e-3)
        assert slow["duration_s"] == pytest.approx(2.0 * raw["duration_s"], rel=1e-3)
        assert result.runs["slow_spline"].trajectory.info == {"factor": 2.0}
        # ... and into the comparison's figures
        for figure in (comparison.ee_paths, comparison.metric_bars):
            plt.close(figure(result))
        # the registry refuses a second method of that name and a callable of the wrong shape
        with pytest.raises(ValueError, match="already registered"):
            smoothing.register("slow_spline", ns["slow_spline"])
        with pytest.raises(TypeError):
            smoothing.register("bad", lambda waypoints: None)
    finally:
        smoothing.METHODS.pop("slow_spline", None)
    assert "slow_spline" not in smoothing.METHODS


def test_sensor_model_drives_the_sensing_pipeline():
    ns = run_block(3)
    sonar, planned = ns["sonar"], ns["planned"]
    assert isinstance(sonar, SensorModel) and isinstance(sonar, ext.SensorModel)
    # the pipeline located the column from the sonar's readings
    assert planned.n_critical.max() >= 1 and len(planned.sensed_spheres) > 0
    # ... and those readings are the sonar's: ranges in whole 1 cm steps
    scenario = ns["paper_column"](sensor=sonar)
    q = planned.q[int(np.argmax(planned.n_critical))]
    sim = EchoSimulator(scenario.scene, scenario.arm, sensor=sonar, rng=np.random.default_rng(0))
    echoes = [e for r in sim.fire(q) for e in r.echo_us if e > 0]
    assert echoes
    steps = np.array([sonar.range_from_time(e) for e in echoes]) / sonar.resolution
    np.testing.assert_allclose(steps, np.round(steps), atol=0.01)
    assert np.all(np.array([sonar.range_from_time(e) for e in echoes]) <= sonar.max_range + sonar.resolution)


def test_reasons_are_enums_that_read_as_strings():
    assert IKReason.OUT_OF_REACH == "out_of_reach" and IKReason("solver_failed") is IKReason.SOLVER_FAILED
    assert WAYPOINT_STATUSES == ("ok", "frozen", "failed", "recovering") and STATUSES[-1] is ControlStatus.DONE
    assert json.dumps({"s": WaypointStatus.FROZEN, "r": IKReason.NO_ROOT}) == '{"s": "frozen", "r": "no_root"}'
    assert f"{ControlStatus.AVOIDING}" == str(ControlStatus.AVOIDING) == "avoiding"
    assert list(np.asarray([WaypointStatus.OK, WaypointStatus.FAILED]) == "ok") == [True, False]
    why = Reason(FreezeReason.DANGER, "saturated triplet t3 at 0.050 m")
    assert why == "saturated triplet t3 at 0.050 m" and why.code is FreezeReason.DANGER
    assert reason_code(why) is FreezeReason.DANGER and reason_code("") is FreezeReason.NONE
    back = pickle.loads(pickle.dumps(why))
    assert back == why and back.code is FreezeReason.DANGER
