"""The five smoothing methods on Fig. 6-like waypoints with two joint jumps."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from smoothing_cases import assert_trajectory_consistent, paper_waypoints

import robots
from planner import smoothing
from planner.smoothing.linearise import linearise_profile
from planner.smoothing.raw import servo_spline
from planner.smoothing.ruckig import keyframes, stream_velocity
from planner.smoothing.timestep import segment_peaks

RTOL = 1e-9  # limit check: ruckig/toppra/timestep are exact up to rounding


def ratio(x, lim):
    return float(np.max(np.abs(x) / np.asarray(lim)[None, :]))


# methods that need nothing but the waypoints and the limits; trajopt also needs the
# arm and the task path and has its own tests (tests/smoothing/test_trajopt.py)
PATH_FREE = [name for name in smoothing.METHODS if name != "trajopt"]


def test_method_registry():
    assert list(smoothing.METHODS) == ["raw", "timestep", "linearise", "ruckig", "toppra", "trajopt"]
    with pytest.raises(ValueError, match="unknown smoothing method"):
        smoothing.smooth("nope", paper_waypoints(), None)


@pytest.mark.parametrize("name", PATH_FREE)
def test_start_end_at_waypoints_and_rest(name, trajectories, waypoints):
    tr = trajectories[name]
    assert tr.method == name
    np.testing.assert_allclose(tr.q[0], waypoints.q[0], atol=1e-12)
    np.testing.assert_allclose(tr.q[-1], waypoints.q[-1], atol=1e-7 if name == "ruckig" else 1e-12)
    np.testing.assert_allclose(tr.qd[0], 0.0, atol=1e-9)
    np.testing.assert_allclose(tr.qd[-1], 0.0, atol=1e-9)
    assert tr.t[0] == pytest.approx(waypoints.t[0])
    assert tr.compute_time_s > 0
    assert np.max(np.diff(tr.t)) <= 1e-3 + 1e-12


@pytest.mark.parametrize("name", PATH_FREE)
def test_derivatives_consistent(name, trajectories):
    assert_trajectory_consistent(trajectories[name])


def test_raw_shows_spikes(trajectories, arm, waypoints):
    raw = trajectories["raw"]
    lim = arm.limits
    assert ratio(raw.qd, lim.velocity) > 3
    assert ratio(raw.qdd, lim.acceleration) > 20
    for name in ("timestep", "ruckig", "toppra"):
        tr = trajectories[name]
        assert np.max(np.abs(raw.qdd)) / np.max(np.abs(tr.qdd)) > 20, name
        assert np.max(np.abs(raw.qd)) / np.max(np.abs(tr.qd)) > 3, name
    # the spikes sit at the two transitions
    transitions = waypoints.t[waypoints.transitions]
    t_peak = raw.t[np.argmax(np.max(np.abs(raw.qdd[:, 1:]), axis=1))]
    assert np.min(np.abs(transitions - t_peak)) <= 0.05 + 1e-9


@pytest.mark.parametrize("name", ["timestep", "ruckig", "toppra"])
def test_velocity_and_acceleration_limits_hold_at_every_sample(name, trajectories, arm):
    tr = trajectories[name]
    assert ratio(tr.qd, arm.limits.velocity) <= 1 + RTOL
    assert ratio(tr.qdd, arm.limits.acceleration) <= 1 + RTOL


def test_ruckig_jerk_limit_and_cycles(trajectories, arm, waypoints):
    tr = trajectories["ruckig"]
    assert ratio(tr.qddd, arm.limits.jerk) <= 1 + RTOL
    assert tr.info["cycles"] == len(tr.t) - 1
    np.testing.assert_allclose(np.diff(tr.t), 1e-3, rtol=1e-9)
    # it takes at least the nominal time and uses the limits (not a trivially slow motion)
    assert tr.duration >= waypoints.t[-1] - waypoints.t[0] - 1e-9
    assert ratio(tr.qdd, arm.limits.acceleration) > 0.9


def test_timestep_keeps_waypoints_and_lengthens_around_transitions(trajectories, waypoints):
    tr = trajectories["timestep"]
    knots = tr.pp.x
    assert len(knots) == waypoints.n
    np.testing.assert_allclose(tr.pp(knots), waypoints.q, atol=1e-12)  # the waypoint sequence is kept
    steps = np.diff(knots)
    assert tr.info["added_time_s"] == pytest.approx(tr.duration - 4.5)
    assert tr.info["added_time_s"] > 0
    # the steps are lengthened only within 3 steps of a transition or of the start/stop
    stretched = np.flatnonzero(steps > 0.05 * (1 + 1e-9))
    near = [0, waypoints.n - 1, *waypoints.transitions]
    assert all(min(abs(i + 0.5 - b) for b in near) <= 3.5 for i in stretched), stretched
    # and the longest step touches a transition
    longest = int(np.argmax(steps))
    assert min(abs(longest + 0.5 - b) for b in waypoints.transitions) <= 1.5
    # steps away from the transitions and the start/stop keep the nominal step
    np.testing.assert_allclose(steps[12:25], 0.05, rtol=1e-12)
    np.testing.assert_allclose(steps[66:78], 0.05, rtol=1e-12)
    # closed-form segment peaks bound the samples and are attained
    vp, ap = segment_peaks(tr.pp)
    assert np.max(np.abs(tr.qd)) <= np.max(vp) + 1e-12
    assert np.max(np.abs(tr.qdd)) <= np.max(ap) + 1e-12
    # ... and the sampled peak is within one sample's worth of jerk of them
    assert np.max(np.abs(tr.qdd)) >= np.max(ap) - 1e-3 * np.max(np.abs(tr.qddd))


def test_timestep_segment_peaks_against_dense_sampling():
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.05, 0.3, 12))
    cs = servo_spline(t, rng.normal(size=(12, 3)))
    vp, ap = segment_peaks(cs)
    for i in range(11):
        u = np.linspace(t[i], t[i + 1], 2001)
        np.testing.assert_allclose(np.max(np.abs(cs(u, 1)), axis=0), vp[i], rtol=1e-5)
        np.testing.assert_allclose(np.max(np.abs(cs(u, 2)), axis=0), ap[i], rtol=1e-9)


def test_timestep_without_violations_is_raw(arm):
    slow = paper_waypoints(jump=np.zeros(4), n=31, dt=0.5, wobble=0.0)
    tr = smoothing.smooth("timestep", slow, arm.limits)
    assert tr.info["added_time_s"] == pytest.approx(0.0, abs=1e-12)
    raw = smoothing.smooth("raw", slow, arm.limits)
    np.testing.assert_allclose(tr.q, raw.q, atol=1e-12)


def test_linearise_is_the_profile_at_nominal_step(trajectories, waypoints):
    tr = trajectories["linearise"]
    np.testing.assert_allclose(tr.pp(waypoints.t), linearise_profile(waypoints), atol=1e-12)
    assert tr.duration == pytest.approx(4.5)
    # the linearised joints no longer jump: far smaller acceleration than raw
    assert np.max(np.abs(tr.qdd[:, 1:])) < 0.3 * np.max(np.abs(trajectories["raw"].qdd[:, 1:]))


def test_toppra_passes_through_the_waypoints(trajectories, waypoints):
    tr = trajectories["toppra"]
    at_breaks = tr.pp(tr.pp.x)
    for qi in waypoints.q:
        assert np.min(np.max(np.abs(at_breaks - qi), axis=1)) < 1e-9
    assert tr.info["gridpoints"] >= 200
    assert 0 < tr.info["safety_factor"] <= 0.98


def test_toppra_keeps_a_torque_bound_from_pinocchio(arm, waypoints, trajectories):
    """With the arm, toppra bounds the RNEA torques too: a tight bound on the base joint (no gravity there)
    slows the motion and holds at every sample; without it the same path needs more torque there."""
    free = trajectories["toppra"]
    data = arm.model.createData()
    tau_free = np.array([pin.rnea(arm.model, data, q, qd, qdd) for q, qd, qdd in zip(free.q, free.qd, free.qdd)])
    lim = np.array(arm.model.effortLimit, float)
    lim[0] = 0.5 * float(np.max(np.abs(tau_free[:, 0])))
    tr = smoothing.smooth("toppra", waypoints, arm.limits, arm=arm, torque_limit=lim)
    tau = np.array([pin.rnea(arm.model, data, q, qd, qdd) for q, qd, qdd in zip(tr.q, tr.qd, tr.qdd)])
    assert np.all(np.abs(tau) <= lim * (1 + 1e-6))
    assert tr.info["torque_limited"] and tr.info["peak_torque_ratio"] <= 1 + 1e-9
    assert tr.duration > free.duration
    with pytest.raises(ValueError, match="torque_limit needs the arm"):
        smoothing.smooth("toppra", waypoints, arm.limits, torque_limit=lim)
    with pytest.raises(ValueError, match="positive finite"):
        smoothing.smooth("toppra", waypoints, arm.limits, arm=arm, torque_limit=-lim)


def test_bad_inputs(arm, waypoints):
    for name in PATH_FREE:
        with pytest.raises(ValueError, match="joints"):
            smoothing.smooth(name, waypoints, robots_limits_of(3))
        with pytest.raises(ValueError, match="dt_sample"):
            smoothing.smooth(name, waypoints, arm.limits, dt_sample=0.1)
        with pytest.raises(ValueError, match="dt_sample"):
            smoothing.smooth(name, waypoints, arm.limits, dt_sample=-1.0)
        with pytest.raises(ValueError, match="unknown option"):
            smoothing.smooth(name, waypoints, arm.limits, bogus=1)
        with pytest.raises(ValueError, match="Waypoints"):
            smoothing.smooth(name, waypoints.q, arm.limits)


def robots_limits_of(n_links):
    return robots.nlink_arm(n_links).limits


def test_ruckig_region_aware_stream_velocity(waypoints):
    v = stream_velocity(waypoints)
    # the base: constant sweep speed everywhere (central or one-sided, both exact here)
    np.testing.assert_allclose(v[:, 0], np.pi / 90 / 0.05, rtol=1e-9)
    # pitch joints: zero in the free regions, even right at a transition
    np.testing.assert_allclose(v[waypoints.region == 0, 1:], 0.0, atol=1e-12)
    inside = waypoints.region == 1
    assert np.all(np.abs(v[inside, 1:]) < 0.2)  # only the wobble's slope, never the jump


def test_ruckig_follows_a_slow_stream_closely(arm):
    slow = paper_waypoints(jump=np.zeros(4), n=61, dt=0.1, wobble=0.0)
    tr = smoothing.smooth("ruckig", slow, arm.limits)
    # without jumps the tracking error stays far below one waypoint step of the base
    base_step = np.pi / 60
    tracked = np.interp(slow.t, tr.t, tr.q[:, 0])
    assert np.max(np.abs(tracked - slow.q[:, 0])) < base_step
    assert tr.info["added_time_s"] < 0.5


@pytest.mark.parametrize("name", ["raw", "linearise"])
def test_free_ends_remove_the_start_spike(name, arm, waypoints):
    rest = smoothing.smooth(name, waypoints, arm.limits)
    free = smoothing.smooth(name, waypoints, arm.limits, ends="free")
    assert free.info.get("ends", "free") == "free"
    np.testing.assert_allclose(free.pp(waypoints.t), rest.pp(waypoints.t), atol=1e-12)  # same waypoints
    base_rest, base_free = np.max(np.abs(rest.qdd[:, 0])), np.max(np.abs(free.qdd[:, 0]))
    assert base_rest > 10 * max(base_free, 1e-9)  # the base sweeps uniformly: no spike without the rest ends
    assert free.qd[0, 0] == pytest.approx(np.pi / 90 / 0.05, rel=1e-9)
    with pytest.raises(ValueError, match="ends"):
        smoothing.smooth(name, waypoints, arm.limits, ends="bogus")


def test_ruckig_keyframes_simplify_the_stream(waypoints):
    n = waypoints.n
    assert list(keyframes(waypoints, 0.0)) == list(range(n))  # tol 0: every waypoint
    keys = keyframes(waypoints, 1e-3)
    assert keys[0] == 0 and keys[-1] == n - 1
    for i in np.flatnonzero(np.diff(waypoints.region)):  # both sides of every transition are keyframes
        assert i in keys and i + 1 in keys
    assert len(keys) < n / 3  # the linear base sweep and constant pitches need few keyframes
    spans = np.diff(waypoints.t[keyframes(waypoints, 1e-3, 0.5)])
    assert np.max(spans) <= 0.5 + 1e-9


def test_ruckig_does_not_chatter_on_a_steady_stream(arm):
    """A constant-velocity stream is tracked at constant velocity: no bang-bang jerk in the steady part
    (re-planning every cycle to a waypoint due in a few ms gives jerk pulses at the limit)."""
    steady = paper_waypoints(jump=np.zeros(4), n=91, dt=0.05, wobble=0.0)
    tr = smoothing.smooth("ruckig", steady, arm.limits)
    middle = (tr.t > 1.0) & (tr.t < tr.t[-1] - 1.0)
    assert np.max(np.abs(tr.qddd[middle])) < 1e-6 * arm.limits.jerk[0]
    np.testing.assert_allclose(tr.qd[middle, 0], np.pi / 90 / 0.05, rtol=1e-6)
    # sending every waypoint instead makes Ruckig re-plan every 50 ms: jerk pulses at the limit
    every = smoothing.smooth("ruckig", steady, arm.limits, keyframe_tol=0.0)
    mid = (every.t > 1.0) & (every.t < every.t[-1] - 1.0)
    assert np.max(np.abs(every.qddd[mid])) > 0.5 * arm.limits.jerk[0]
