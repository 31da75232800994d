"""Paper remedy 2: linear joint profiles in the base angle inside obstacle regions (eqs. 3-4)."""

from __future__ import annotations

import numpy as np
import pytest
import robots
from smoothing_cases import paper_waypoints

from planner.model.geometry import segment_distances
from planner.smoothing import linearise
from planner.smoothing.linearise import linearise_profile, region_knots
from planner.model.trajectory import Waypoints


def paper_eqs(theta_o_deg, th_m20, th_obs, th_20):
    """Eqs. (3)-(4) exactly as printed (obstacle at theta_o = 0, R2 = [-20, 20] degrees)."""
    if theta_o_deg <= 0:
        return (th_obs - th_m20) / 20 * theta_o_deg + th_obs
    return (th_20 - th_obs) / 20 * theta_o_deg + th_obs


def paper_geometry_waypoints():
    # base angle in 2-degree steps; R2 strictly inside (-20, 20); knots at -20, 0, +20
    s = np.deg2rad(np.arange(-60, 61, 2.0))
    region = np.where(np.abs(s) < np.deg2rad(19.0), 1, 0)
    rng = np.random.default_rng(7)
    q = np.zeros((len(s), 5))
    q[:, 0] = s
    q[:, 1:] = rng.normal(size=(len(s), 4))  # arbitrary IK values, jumps everywhere
    return Waypoints.uniform(q, 0.05, s, region, {1: 0.0})


def test_printed_equations_are_consistent_for_the_paper_case():
    # the suspected sign/offset error: at theta_o = -20 eq. (3) must give theta_-20
    assert paper_eqs(-20.0, 1.3, -0.4, 0.9) == pytest.approx(1.3)
    assert paper_eqs(0.0, 1.3, -0.4, 0.9) == pytest.approx(-0.4)
    assert paper_eqs(20.0, 1.3, -0.4, 0.9) == pytest.approx(0.9)


def test_matches_the_printed_equations_on_the_paper_geometry():
    wp = paper_geometry_waypoints()
    lin = linearise_profile(wp)
    deg = np.rad2deg(wp.s)
    i_m20, i_0, i_20 = (int(np.argmin(np.abs(deg - d))) for d in (-20, 0, 20))
    assert region_knots(wp) == [(1, i_m20 + 1, i_20 - 1, (i_m20, i_0, i_20))]
    for i in range(i_m20, i_20 + 1):
        for j in range(1, 5):
            expect = paper_eqs(deg[i], wp.q[i_m20, j], wp.q[i_0, j], wp.q[i_20, j])
            assert lin[i, j] == pytest.approx(expect, abs=1e-12)


def test_knots_exact_base_and_outside_unchanged():
    wp = paper_waypoints()
    lin = linearise_profile(wp)
    [(k, first, last, knots)] = region_knots(wp)
    assert (first, last) == (36, 54)
    assert knots == (35, 45, 55)  # entry, obstacle (s = 0 is waypoint 45), exit
    for i in knots:
        assert np.array_equal(lin[i], wp.q[i])  # bit-exact at the knots
    assert np.array_equal(lin[:, 0], wp.q[:, 0])  # base angle untouched
    outside = wp.region == 0
    assert np.array_equal(lin[outside], wp.q[outside])


def test_continuous_and_piecewise_linear_in_s():
    wp = paper_waypoints()
    lin = linearise_profile(wp)
    # continuity: no step larger than the steepest line segment times the step in s
    raw_jump = np.max(np.abs(np.diff(wp.q[:, 1:], axis=0)))
    lin_jump = np.max(np.abs(np.diff(lin[:, 1:], axis=0)))
    assert raw_jump > 0.3 and lin_jump < 0.05
    # linear between knots: second differences (uniform s) vanish except at the obstacle knot
    d2 = np.abs(np.diff(lin[35:56, 1:], 2, axis=0))
    kinks = np.flatnonzero(np.max(d2, axis=1) > 1e-12) + 36
    assert set(kinks) <= {45}


def test_general_asymmetric_region_and_off_centre_obstacle():
    s = np.linspace(0.0, 1.0, 41)
    region = np.zeros(41, dtype=int)
    region[10:31] = 2  # s in [0.25, 0.75]
    rng = np.random.default_rng(1)
    q = np.column_stack([s, rng.normal(size=(41, 3))])
    wp = Waypoints.uniform(q, 0.1, s, region, {2: 0.42})
    lin = linearise_profile(wp)
    e, o, x = 9, int(np.argmin(np.abs(s[10:31] - 0.42))) + 10, 31
    assert region_knots(wp)[0][3] == (e, o, x)
    for i in range(10, 31):
        if s[i] <= s[o]:
            expect = q[e] + (q[o] - q[e]) * (s[i] - s[e]) / (s[o] - s[e])
        else:
            expect = q[o] + (q[x] - q[o]) * (s[i] - s[o]) / (s[x] - s[o])
        np.testing.assert_allclose(lin[i, 1:], expect[1:], atol=1e-12)


def test_runs_touching_the_ends_and_default_obstacle_parameter():
    s = np.linspace(-1.0, 1.0, 21)
    region = np.array([1] * 5 + [0] * 11 + [3] * 5)
    q = np.column_stack([s, np.cos(7 * s), np.sin(5 * s)])
    wp = Waypoints.uniform(q, 0.1, s, region)  # no obstacle_s: mid-parameter of each run
    knots = region_knots(wp)
    assert knots[0] == (1, 0, 4, (0, 2, 5))  # entry knot = first waypoint itself
    assert knots[1] == (3, 16, 20, (15, 18, 20))  # exit knot = last waypoint itself
    lin = linearise_profile(wp)
    assert np.array_equal(lin[0], q[0]) and np.array_equal(lin[-1], q[-1])


def test_decreasing_parameter_and_non_monotonic_error():
    s = np.linspace(1.0, -1.0, 21)
    region = np.where(np.abs(s) < 0.45, 1, 0)
    q = np.column_stack([s, np.where(region == 1, 1.0, 0.0)])
    lin = linearise_profile(Waypoints.uniform(q, 0.1, s, region, {1: 0.0}))
    assert np.all(np.abs(np.diff(lin[:, 1])) <= 0.25 + 1e-12)
    s_bad = s.copy()
    s_bad[9], s_bad[10] = s_bad[10], s_bad[9]
    with pytest.raises(ValueError, match="monotonic"):
        linearise_profile(Waypoints.uniform(q, 0.1, s_bad, region, {1: 0.0}))
    with pytest.raises(ValueError, match="base_joint"):
        linearise_profile(Waypoints.uniform(q, 0.1, s, region), base_joint=5)


def _arm():
    return robots.nlink_arm(4)


def test_guarded_linearisation_keeps_the_margin_it_is_given():
    """Issue 22 point 4: with the arm and a margin, a region is linearised whole only where the straight
    profile keeps the margin (or the clearance of the waypoints it replaces); else its transitions alone,
    over the widest window that does, else not at all. Without obstacles it is the paper's profile."""
    arm, wp = _arm(), paper_waypoints()
    free = linearise.smooth(wp, arm.limits, arm=arm, clearance=0.03)
    assert [r["linearised"] for r in free.info["regions"]] == ["region"]
    np.testing.assert_allclose(free.q, linearise.smooth(wp, arm.limits).q, atol=1e-12)
    # a sphere where the straight profile passes, 5 cm from the waypoints' own links at least
    whole = linearise_profile(wp)
    k, first, last, _ = region_knots(wp)[0]
    chains = [arm.chain_points(q) for q in wp.q]

    def own(c):  # clearance of the waypoints' links to a 1 cm sphere at c
        return min(float(np.min(segment_distances(P[:-1], P[1:], c[None]))) for P in chains) - arm.link_radius - 0.01

    candidates = [0.5 * (P[j] + P[j + 1]) for P in (arm.chain_points(q) for q in whole[first : last + 1])
                  for j in range(1, len(P) - 1)]
    centre = max(candidates, key=own)  # on the straight profile, as far as it gets from every waypoint
    assert own(centre) > 0.04  # the waypoints keep the 3 cm margin from it
    obstacles = [(centre, centre, 0.01)]
    guarded = linearise.smooth(wp, arm.limits, arm=arm, clearance=0.03, obstacles=obstacles)
    (done,) = guarded.info["regions"]
    assert done["linearised"] in ("transitions", "kept")
    margin = linearise._Margin(arm, obstacles, None, 0.03)
    q_guarded, _ = linearise.guarded_profile(wp, margin)
    assert margin.of(q_guarded) >= min(0.03, margin.of(wp.q)) - 1e-12
    assert margin.of(whole) < 0.03  # the paper's profile would not have kept it
    for a, b in done.get("windows", []):  # each window is the straight line between its ends
        np.testing.assert_allclose(q_guarded[a : b + 1, 1:], linearise._linear(wp.q, wp.s, a, b, [1, 2, 3, 4])[:, 1:])
    with pytest.raises(ValueError, match="both arm and clearance"):
        linearise.smooth(wp, arm.limits, arm=arm)
