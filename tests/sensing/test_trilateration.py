"""Trilateration (paper eqs. 5-13): round trips, each equation, impossible and saturated input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.sensing.trilateration import (
    TrilaterationError,
    is_saturated,
    medians,
    ranges_to_point,
    sensor_positions,
    trilaterate,
)

ROUND_TRIP_TOL = 1e-9  # m


def test_sensor_layout_is_the_papers():
    d = 0.03
    np.testing.assert_array_equal(sensor_positions(d), [[0, d, -d], [0, -d, -d], [0, d, d]])


def _in_front_points():
    """Points in front of the triplet (X >= 5 mm), within the 4 m span of every sensor."""
    return st.tuples(
        st.floats(0.005, 3.0), st.floats(-1.5, 1.5), st.floats(-1.5, 1.5)
    ).map(np.array)


@settings(max_examples=2000, deadline=None)
@given(p=_in_front_points(), d=st.floats(0.005, 0.2))
def test_round_trip_noise_free(p, d):
    r = ranges_to_point(p, d)
    if np.any(r < 0.02) or np.any(r > 4.0):
        return  # outside the sensor span: covered by test_out_of_span
    got = trilaterate(*r, d)
    assert got.shape == (3,)
    assert np.linalg.norm(got - p) < ROUND_TRIP_TOL


@settings(max_examples=500, deadline=None)
@given(p=_in_front_points(), d=st.floats(0.005, 0.2))
def test_each_equation(p, d):
    """Eqs. 5-7 equal the true distances to O1, O2, O; eqs. 11-12 equal the closed forms."""
    ra, rb, rc = ranges_to_point(p, d)
    m = medians(ra, rb, rc, d, span=None)
    o1, o2 = np.array([0, 0, -d]), np.array([0, d, 0])
    scale = max(1.0, float(p @ p))
    assert m.r1_sq == pytest.approx(float((p - o1) @ (p - o1)), abs=1e-12 * scale)  # eq. (5)
    assert m.r2_sq == pytest.approx(float((p - o2) @ (p - o2)), abs=1e-12 * scale)  # eq. (6)
    assert m.r3_sq == pytest.approx(float(p @ p), abs=1e-12 * scale)  # eq. (7), |BC|^2 = 8 d^2
    got = trilaterate(ra, rb, rc, d, span=None)
    assert got[1] == pytest.approx((rb**2 - ra**2) / (4 * d), abs=1e-9)  # eq. (11) simplified
    assert got[2] == pytest.approx((ra**2 - rc**2) / (4 * d), abs=1e-9)  # eq. (12), derived sign


def test_printed_eq12_is_off_by_d():
    """The print's Z = (R1^2 - R3^2 + d^2) / 2d returns Z + d; the derived form returns Z."""
    d = 0.02
    p = np.array([0.5, 0.04, -0.07])
    m = medians(*ranges_to_point(p, d), d)
    z_printed = (m.r1_sq - m.r3_sq + d * d) / (2 * d)
    z_derived = (m.r1_sq - m.r3_sq - d * d) / (2 * d)
    assert z_derived == pytest.approx(p[2], abs=1e-12)
    assert z_printed == pytest.approx(p[2] + d, abs=1e-12)
    assert trilaterate(*ranges_to_point(p, d), d)[2] == pytest.approx(p[2], abs=1e-12)


def test_mirror_point_behind_is_resolved_in_front():
    d = 0.02
    p = np.array([0.7, -0.1, 0.2])
    behind = p * np.array([-1, 1, 1])
    np.testing.assert_allclose(trilaterate(*ranges_to_point(behind, d), d), p, atol=1e-12)


@pytest.mark.parametrize(
    "ranges, reason",
    [
        ((math.nan, 0.5, 0.5), "non-finite"),
        ((0.5, math.inf, 0.5), "non-finite"),
        ((0.5, 0.5, "x"), "non-finite"),
        ((0.01, 0.5, 0.5), "out-of-span"),  # below 2 cm
        ((0.5, 4.5, 4.49), "out-of-span"),  # beyond 4 m
        ((-0.5, 0.5, 0.5), "out-of-span"),
        ((0.5, 0.6, 0.5), "triangle-inequality"),  # |Ra - Rb| = 0.1 > |AB| = 0.04
        ((0.5, 0.5, 0.56), "triangle-inequality"),  # |Rb - Rc| > |BC| = 0.0566
    ],
)
def test_impossible_inputs_raise_with_reason(ranges, reason):
    with pytest.raises(TrilaterationError) as exc:
        trilaterate(*ranges, 0.02)
    assert exc.value.reason == reason
    assert reason in str(exc.value)


def test_ranges_shorter_than_the_baseline():
    # d = 5 cm: |AB| = 10 cm > Ra + Rb = 6 cm
    with pytest.raises(TrilaterationError) as exc:
        trilaterate(0.03, 0.03, 0.05, 0.05)
    assert exc.value.reason == "triangle-inequality"
    assert "shorter than the baseline" in str(exc.value)


def test_bad_spacing():
    with pytest.raises(TrilaterationError) as exc:
        trilaterate(0.5, 0.5, 0.5, 0.0)
    assert exc.value.reason == "bad-spacing"


def test_spheres_that_do_not_meet_are_a_negative_radicand():
    # Ra, Rb, Rc satisfy every pairwise triangle inequality but X^2 < 0:
    # ranges of a point in the sensor plane X = 0, all shrunk by 1 mm.
    d = 0.02
    r = ranges_to_point(np.array([0.0, 0.3, 0.1]), d) - 0.001
    with pytest.raises(TrilaterationError) as exc:
        trilaterate(*r, d)
    assert exc.value.reason == "negative-radicand"


@settings(max_examples=1000, deadline=None)
@given(st.floats(-10, 10), st.floats(-10, 10), st.floats(-10, 10), st.floats(0.001, 0.3))
def test_never_returns_garbage(ra, rb, rc, d):
    """Either a point whose ranges reproduce the input, or a TrilaterationError: nothing else."""
    try:
        p = trilaterate(ra, rb, rc, d)
    except TrilaterationError as exc:
        assert exc.reason in TrilaterationError.REASONS
        return
    assert p.shape == (3,) and np.all(np.isfinite(p)) and p[0] >= 0
    # the solution reproduces the ranges up to the conditioning of eq. (13)
    np.testing.assert_allclose(ranges_to_point(p, d), [ra, rb, rc], atol=1e-5)


def test_saturation():
    res = 0.5 * 343.42 * 4e-6  # one 4 us tick of range
    assert is_saturated(1.0, 1.0, 1.0, res)
    assert is_saturated(1.0, 1.0 + 0.5 * res, 1.0 - 0.4 * res, res)
    assert not is_saturated(1.0, 1.0 + 2 * res, 1.0, res)
    assert not is_saturated(math.nan, 1.0, 1.0, res)
    with pytest.raises(ValueError):
        is_saturated(1, 1, 1, -1.0)


def test_wall_facing_the_triplet_is_saturated_not_inverted():
    """A wall normal to +X at distance D: every sensor reads D. The flag is set; the caller must not invert."""
    d, D = 0.02, 1.2
    ra = rb = rc = D
    assert is_saturated(ra, rb, rc, 1e-4)
    # Trilaterating anyway would place P on the axis at sqrt(D^2 - 2d^2), not on the wall: the
    # reason the paper freezes instead.
    p = trilaterate(ra, rb, rc, d)
    assert p[0] < D
