"""planner.evaluation.metrics against independent computations."""

from __future__ import annotations

import json

import coal
import numpy as np
import pinocchio as pin
import pytest

import robots
from planner import smoothing
from planner.evaluation import metrics
from planner.model.obstacles import Scene, Sphere
from planner.model.paths import SemicirclePath
from planner.model.trajectory import Trajectory, Waypoints
from scipy.interpolate import CubicSpline

ROW_KEYS = ["scenario", "method", "peak_velocity", "peak_acceleration", "peak_jerk", "peak_torque",
            "peak_torque_rate", "ee_deviation_max_m", "ee_deviation_rms_m", "min_clearance_m",
            "min_clearance_bound_m", "sensed_clearance_m", "duration_s", "compute_time_s", "limits_violated",
            "collides"]


class SphereScene:
    """One coal.Sphere obstacle; min signed distance to the arm's capsules, counting calls."""

    def __init__(self, centre, radius):
        self.centre = np.asarray(centre, dtype=float)
        self.shape = coal.Sphere(float(radius))
        self.radius = float(radius)
        self.calls = 0

    def min_distance(self, arm, q):
        self.calls += 1
        arm.update_collision(q)
        tf = coal.Transform3s(np.eye(3), self.centre)
        best = np.inf
        for i, go in enumerate(arm.collision_model.geometryObjects):
            m = arm.collision_data.oMg[i]
            req, res = coal.DistanceRequest(), coal.DistanceResult()
            d = coal.distance(go.geometry, coal.Transform3s(m.rotation, m.translation), self.shape, tf, req, res)
            best = min(best, d)
        return float(best)


def segment_distance(arm, q, centre, radius):
    """Independent: distance from the sphere to the chain's segments minus both radii."""
    pts = arm.chain_points(q)
    best = np.inf
    for a, b in zip(pts[:-1], pts[1:]):
        u = np.clip(np.dot(centre - a, b - a) / np.dot(b - a, b - a), 0, 1)
        best = min(best, np.linalg.norm(centre - (a + u * (b - a))) - radius - arm.link_radius)
    return best


def sweep_waypoints(n=41, dt=0.1, jump=0.5):
    s = np.linspace(-np.pi / 2, np.pi / 2, n)
    region = np.where(np.abs(s) < np.deg2rad(20), 1, 0)
    q = np.zeros((n, 5))
    q[:, 0] = s
    q[:, 1:] = np.array([0.3, 0.4, 0.3, 0.2]) + jump * region[:, None]
    return Waypoints.uniform(q, dt, s, region, {1: 0.0})


@pytest.fixture(scope="module")
def arm():
    return robots.nlink_arm(4)


@pytest.fixture(scope="module")
def path():
    return SemicirclePath(radius=0.7, height=0.1)


@pytest.fixture(scope="module")
def evaluated(arm, path):
    wp = sweep_waypoints()
    out = {}
    for name in ("raw", "timestep", "ruckig"):
        tr = smoothing.smooth(name, wp, arm.limits)
        out[name] = (tr, metrics.evaluate(tr, arm, path, SphereScene([0.75, 0.0, 0.45], 0.05)))
    return out


def test_sphere_scene_is_a_real_distance(arm):
    # coal on the arm's collision capsules == the segment-point distance of the chain
    scene = SphereScene([0.6, 0.1, 0.5], 0.05)
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(-1, 1, 5)
        assert scene.min_distance(arm, q) == pytest.approx(segment_distance(arm, q, scene.centre, 0.05), abs=1e-6)


def test_torque_against_independent_rnea(arm, evaluated):
    tr, m = evaluated["timestep"]
    model = pin.buildModelFromXML(arm.urdf)  # a separate model and data
    data = model.createData()
    fine = tr.resample(times=m.t)
    for k in np.linspace(0, len(m.t) - 1, 40).astype(int):
        tau = pin.rnea(model, data, fine.q[k], fine.qd[k], fine.qdd[k])
        np.testing.assert_allclose(m.torque[k], tau, atol=1e-10)
    np.testing.assert_allclose(m.peak_torque, np.max(np.abs(m.torque), axis=0))
    # gravity is in: at rest the first pitch joint holds the arm's weight
    assert np.max(np.abs(m.torque[0, 1])) > 1.0


def test_torque_rate_against_finite_differences(arm, path):
    t = np.linspace(0, 3, 7)
    q = np.column_stack([np.linspace(-1, 1, 7), 0.3 * np.sin(t), 0.2 * np.cos(t), 0.1 * t, -0.2 * t])
    tr = Trajectory.from_ppoly(CubicSpline(t, q, axis=0, bc_type="clamped"), 1e-3, method="smooth")
    m = metrics.evaluate(tr, arm, path, SphereScene([2.0, 0, 0], 0.1))
    fd = np.gradient(m.torque, m.t, axis=0)
    # dtau/dt jumps with the jerk at the spline knots (tau is only C1 there): compare away from them
    away = np.min(np.abs(m.t[:, None] - t[None, :]), axis=1) > 2.5e-3
    err = np.abs(fd - m.torque_rate)[away]
    # exact chain rule vs central differences: equal up to the O(h^2) error of the differences
    assert np.max(err) < 1e-4 * np.max(np.abs(m.torque_rate))
    # the test can tell: dropping the M(q) qddd term misses the differences by far more
    fine = tr.resample(times=m.t)
    _, no_jerk = metrics.torques(arm.model, fine.q, fine.qd, fine.qdd, np.zeros_like(fine.qddd))
    assert np.max(np.abs(fd - no_jerk)[away]) > 100 * np.max(err)


def test_deviation_against_a_hand_computed_case(arm):
    # base fixed at 0, shoulder pitch alpha(t) = 0.6 t, other joints 0: the stretched 1 m
    # chain turns down by alpha about the shoulder (height 0.3), so the tip is at
    # (cos a, 0, 0.3 - sin a); from the circle R = 1 at z = 0.3 that is 2 sin(a / 2).
    t = np.array([0.0, 1.0])
    q = np.zeros((2, 5))
    q[1, 1] = 0.6
    tr = Trajectory(t=t, q=q, qd=np.tile([0, 0.6, 0, 0, 0], (2, 1)), qdd=np.zeros((2, 5)), qddd=np.zeros((2, 5)))
    m = metrics.evaluate(tr, arm, SemicirclePath(radius=1.0, height=0.3), SphereScene([0, 0, 2.0], 0.1))
    alpha = 0.6 * m.t
    expected = 2 * np.sin(alpha / 2)
    np.testing.assert_allclose(m.ee_deviation, expected, atol=1e-12)
    assert m.ee_deviation_max_m == pytest.approx(2 * np.sin(0.3), abs=1e-12)
    assert m.ee_deviation_rms_m == pytest.approx(np.sqrt(np.mean(expected**2)), abs=1e-12)


def test_min_clearance_is_the_grid_minimum_with_few_evaluations(arm, path, evaluated):
    tr, m = evaluated["ruckig"]
    scene = SphereScene([0.75, 0.0, 0.45], 0.05)
    fine = tr.resample(times=m.t)
    brute = np.array([segment_distance(arm, q, scene.centre, 0.05) for q in fine.q])
    assert m.min_clearance_m == pytest.approx(brute.min(), abs=1e-6)
    assert m.min_clearance_time_s == pytest.approx(m.t[np.argmin(brute)], abs=2e-3)
    assert m.clearance_evaluations < 0.5 * len(m.t)
    # an obstacle in the arm's way gives a negative (penetration) clearance
    inside = metrics.evaluate(tr, arm, path, SphereScene(arm.chain_points(fine.q[len(fine.q) // 2])[2], 0.05))
    assert inside.min_clearance_m < -0.05


def test_min_clearance_counts_the_floor(arm, path, evaluated):
    """The smoothed trajectory is scored against the floor too (the comparison and the studies pass the true
    scene's floor): the minimum equals the brute-force minimum of the floor clearance where the floor binds."""
    tr, m = evaluated["ruckig"]
    fine = tr.resample(times=m.t)
    far = SphereScene([0.0, 0.0, 10.0], 0.05)  # nothing near: the floor binds
    lowest = np.array([np.min(arm.chain_points(q)[1:, 2]) for q in fine.q]) - arm.link_radius
    for floor_z in (0.0, float(np.min(lowest)) + 0.05):
        with_floor = metrics.evaluate(tr, arm, path, far, floor_z=floor_z)
        assert with_floor.min_clearance_m == pytest.approx(float(np.min(lowest)) - floor_z, abs=1e-6)
    assert metrics.evaluate(tr, arm, path, far).min_clearance_m > 9.0  # without a floor only the sphere counts


def test_lever_arm_bound_holds(arm):
    lever = metrics.lever_arms(arm)
    assert lever is not None and np.all(lever > 0)
    rng = np.random.default_rng(2)
    h = 1e-7
    for _ in range(20):
        q, v = rng.uniform(-2, 2, 5), rng.uniform(-2, 2, 5)
        p0, p1 = arm.chain_points(q), arm.chain_points(q + h * v)
        speed = np.max(np.linalg.norm(p1 - p0, axis=1)) / h
        assert speed <= np.abs(v) @ lever + 1e-6


def test_limits_violated_and_messages(evaluated):
    _, raw = evaluated["raw"]
    assert raw.limits_violated
    assert any(v.startswith("velocity joint 1:") for v in raw.violations)
    assert any(v.startswith("acceleration joint") for v in raw.violations)
    _, ts = evaluated["timestep"]
    assert not any(v.startswith(("velocity", "acceleration")) for v in ts.violations)
    _, rk = evaluated["ruckig"]
    assert rk.violations == () and not rk.limits_violated


def test_as_row(evaluated):
    tr, m = evaluated["ruckig"]
    row = m.as_row("paper")
    assert list(row) == ROW_KEYS
    json.dumps(row)
    assert row["scenario"] == "paper" and row["method"] == "ruckig"
    assert all(type(row[k]) is float for k in ROW_KEYS[2:-2])
    assert type(row["limits_violated"]) is bool and type(row["collides"]) is bool
    assert row["min_clearance_bound_m"] <= row["min_clearance_m"]
    assert row["peak_acceleration"] == pytest.approx(np.max(np.abs(tr.qdd)), rel=1e-9)
    assert row["duration_s"] == tr.duration and row["compute_time_s"] == tr.compute_time_s
    # raw's spikes appear as ratios over the smoothed methods
    raw_row = evaluated["raw"][1].as_row("paper")
    assert raw_row["peak_acceleration"] / row["peak_acceleration"] > 5
    assert raw_row["peak_torque_rate"] / row["peak_torque_rate"] > 5


def test_evaluate_long_trajectory_and_checks_sizes(arm, path):
    # speed is measured by benchmarks, not asserted here (no wall-clock assertions in tests)
    wp = sweep_waypoints(n=101, dt=0.1)
    tr = smoothing.smooth("raw", wp, arm.limits)  # 10 s at 1 ms: 10001 samples
    m = metrics.evaluate(tr, arm, path, SphereScene([0.75, 0.0, 0.45], 0.05))
    assert len(m.t) == 10001
    other = robots.nlink_arm(3)
    with pytest.raises(ValueError, match="joints"):
        metrics.evaluate(tr, other, path, SphereScene([1, 0, 0], 0.1))


def _timed_run(**kw):
    """A stand-in for a closed-loop run with the fields realtime_metrics reads."""
    from types import SimpleNamespace

    base = dict(clock="wall", stepped=np.array([True, True, False, False, True]),
                late=np.array([False, True, False, False, False]),
                step_s=np.array([0.001, 0.025, np.nan, np.nan, 0.003]), jitter_s=np.array([0.0, 1e-4, 2e-4]),
                planner_latency_s=[0.04, 0.06], planner_requests=3, adopted_answers=1, stale_answers=1,
                rejected_answers=1, deferred_answers=2)
    return SimpleNamespace(**{**base, **kw})


def test_a_late_start_excuses_a_step_only_if_it_took_less_than_a_period():
    """A step the simulated world made start late (overrun) is the harness's, not a deadline miss, unless it took
    longer than the period itself."""
    late = np.array([True, True, True, False])
    overrun = np.array([False, True, True, True])
    step_s = np.array([0.004, 0.004, 0.027, 0.002])
    np.testing.assert_array_equal(metrics.deadline_missed(late, overrun, step_s, 0.01), [True, False, True, False])
    m = metrics.realtime_metrics(_timed_run(t=np.arange(4) * 0.01, late=late, overrun=overrun, step_s=step_s,
                                            stepped=np.ones(4, bool)))
    assert m["deadline_misses"] == 2 and m["simulator_overruns"] == 3


def test_realtime_metrics_of_a_run_with_a_late_step():
    m = metrics.realtime_metrics(_timed_run())
    assert m["clock"] == "wall" and m["deadline_misses"] == 1 and m["skipped_periods"] == 2 and m["steps"] == 3
    st = m["step_time_ms"]
    assert set(st) == {"median", "p99", "p99.9", "max"}
    assert st["median"] == pytest.approx(3.0) and st["max"] == pytest.approx(25.0)
    assert st["p99"] == pytest.approx(np.percentile([1.0, 25.0, 3.0], 99))  # the skipped rows left out
    assert st["median"] <= st["p99"] <= st["p99.9"] <= st["max"]
    assert m["planner_latency_ms"] == pytest.approx({"median": 50.0, "p99": 59.8, "max": 60.0})
    assert (m["planner_requests"], m["adopted_answers"], m["stale_answers"], m["rejected_answers"]) == (3, 1, 1, 1)
    assert m["deferred_answers"] == 2
    assert m["scheduler_jitter_ms"]["max"] == pytest.approx(0.2)
    json.dumps(m)  # plain numbers


def test_realtime_metrics_without_answers_or_scheduler_are_nan():
    m = metrics.realtime_metrics(_timed_run(clock="lockstep", jitter_s=np.zeros(0), planner_latency_s=[]))
    assert m["clock"] == "lockstep"
    assert all(np.isnan(v) for v in m["planner_latency_ms"].values())
    assert all(np.isnan(v) for v in m["scheduler_jitter_ms"].values())
    assert metrics.latency_summary([np.nan, 0.002], (50.0,)) == {"median": 2.0, "max": 2.0}


def test_the_certified_bound_sees_a_collision_between_samples():
    """A tip that sweeps through a 5 mm sphere between two samples 0.1 s apart: every sample keeps clear, the
    certified bound says it may collide, and it lies below the true minimum (a 0.1 ms grid) on this and on
    random sweeps."""
    arm = robots.nlink_arm(4)
    q_at = lambda t: np.array([-1.0 + 2.0 * t, 0.4, -0.3, 0.2, -0.1])  # noqa: E731 - base yaw at 2 rad/s
    qd = np.tile([2.0, 0, 0, 0, 0], (11, 1))
    t = np.linspace(0.0, 1.0, 11)
    q = np.array([q_at(x) for x in t])
    scene = Scene([Sphere(tuple(float(v) for v in arm.tip_position(q_at(0.55))), 0.005)])
    grid_min, _, _, bound = metrics.min_clearance(arm, scene, t, q, qd, qdd=np.zeros_like(q), bound=True, stride=2)
    fine = np.linspace(0.0, 1.0, 10001)
    q_fine = np.array([q_at(x) for x in fine])
    truth = metrics.min_clearance(arm, scene, fine, q_fine, np.tile(qd[0], (len(fine), 1)))[0]
    assert grid_min > 0.02 and truth < 0 and bound <= truth
    rng = np.random.default_rng(4)
    for _ in range(5):
        q0, q1 = rng.uniform(-1.5, 1.5, (2, arm.nq))
        q = q0 + np.outer(t, q1 - q0)
        q_fine = q0 + np.outer(fine, q1 - q0)
        v = np.tile(q1 - q0, (len(t), 1))
        bound = metrics.min_clearance(arm, scene, t, q, v, qdd=np.zeros_like(q), bound=True, stride=2)[3]
        assert bound <= metrics.min_clearance(arm, scene, fine, q_fine, np.tile(q1 - q0, (len(fine), 1)))[0] + 1e-9


def test_sensed_clearance_refined_by_the_lever_bound_equals_every_sample(evaluated, arm):
    rng = np.random.default_rng(2)
    for name in ("raw", "ruckig"):
        tr, _ = evaluated[name]
        pts = np.array([arm.chain_points(q)[-2] for q in tr.q[:: max(1, len(tr.q) // 30)]])
        spheres = np.column_stack([pts + rng.normal(0, 0.05, pts.shape), rng.uniform(0.01, 0.03, len(pts))])
        every = metrics.sensed_clearance(arm, tr.q, spheres)
        refined = metrics.sensed_clearance(arm, tr.q, spheres, t=tr.t, qd=tr.qd)
        assert refined == pytest.approx(every, abs=1e-12)
        # the brute force is the minimum over the samples of the segment-point distance
        i = len(tr.q) // 3
        P = arm.chain_points(tr.q[i])
        d = min(float(np.min(np.linalg.norm(np.linspace(P[j], P[j + 1], 2001)[:, None, :] - spheres[None, :, :3], axis=2)
                             - spheres[None, :, 3])) for j in range(len(P) - 1)) - arm.link_radius
        assert metrics.sensed_clearance(arm, tr.q[i : i + 1], spheres) == pytest.approx(d, abs=2e-4)
