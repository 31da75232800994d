"""Property tests: whatever the jump sizes, ruckig/toppra/timestep keep their limits."""

from __future__ import annotations

import numpy as np
from smoothing_cases import assert_trajectory_consistent, paper_waypoints
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner import smoothing

jumps = st.lists(st.floats(-0.8, 0.8, allow_nan=False), min_size=4, max_size=4).map(np.array)
widths = st.floats(5.0, 40.0)
SETTINGS = settings(max_examples=8, deadline=None, database=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _within(x, lim, rtol=1e-9):
    return float(np.max(np.abs(x) / np.asarray(lim)[None, :])) <= 1 + rtol


def _smoothed_within_limits(name, arm, jump, width):
    """The Fig. 6-like waypoints (``jump`` rad, R2 half-width ``width`` deg) smoothed by ``name``: ``(waypoints,
    trajectory)``, after asserting that the trajectory keeps the velocity and acceleration limits."""
    wp = paper_waypoints(jump, n=61, dt=0.05, half_width_deg=width)
    tr = smoothing.smooth(name, wp, arm.limits)
    assert _within(tr.qd, arm.limits.velocity) and _within(tr.qdd, arm.limits.acceleration)
    return wp, tr


@SETTINGS
@given(jump=jumps, width=widths)
def test_ruckig_limits_hold(arm, jump, width):
    wp, tr = _smoothed_within_limits("ruckig", arm, jump, width)
    assert _within(tr.qddd, arm.limits.jerk)
    np.testing.assert_allclose(tr.q[-1], wp.q[-1], atol=1e-7)  # Ruckig's landing precision ~2e-9
    assert_trajectory_consistent(tr)


@SETTINGS
@given(jump=jumps, width=widths)
def test_toppra_limits_hold(arm, jump, width):
    wp, tr = _smoothed_within_limits("toppra", arm, jump, width)
    np.testing.assert_allclose(tr.q[[0, -1]], wp.q[[0, -1]], atol=1e-9)


@SETTINGS
@given(jump=jumps, width=widths)
def test_timestep_limits_hold_and_waypoints_kept(arm, jump, width):
    wp, tr = _smoothed_within_limits("timestep", arm, jump, width)
    np.testing.assert_allclose(tr.pp(tr.pp.x), wp.q, atol=1e-12)
    assert tr.info["added_time_s"] >= 0
