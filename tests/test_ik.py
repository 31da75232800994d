"""Polynomial-shape IK: the CasADi NLP against the reference method, residuals, limits, failures."""

import numpy as np
import pytest

import robots
from planner.ik import IKError, PolynomialIK, ReferenceIK
from planner.model.shape import to_plane
from tests.ik_cases import solved_warm_cases


@pytest.fixture(scope="module")
def arms():
    return {n: robots.nlink_arm(n, total_length=1.0) for n in (4, 8, 16)}


@pytest.mark.parametrize("n_links", [4, 8, 16])
@pytest.mark.parametrize("k", [0, 1, 2])
def test_nlp_and_reference_reach_the_same_configuration(arms, n_links, k):
    arm = arms[n_links]
    # the default (structured), CasADi's rootfinder and the reference method, started near the same solution
    for q_true, a_true, target, crit, results in solved_warm_cases(arm, k, (None, "newton", "reference"),
                                                                   100 * n_links + k, 6):
        for r in results:
            assert r.success, r.message
            assert r.degree == 2 + k and len(r.coefficients) == 3 + k
            assert r.ee_error < 1e-6 and r.shape_residual < 1e-6 and r.critical_residual < 1e-6
            assert arm.limits.contains(r.q)
            np.testing.assert_allclose(r.q, q_true, atol=1e-6)
        np.testing.assert_allclose(results[0].q, results[2].q, atol=1e-6)
        np.testing.assert_allclose(results[1].q, results[2].q, atol=1e-6)
        np.testing.assert_allclose(results[0].coefficients, a_true, atol=1e-6)


def test_joints_lie_on_the_returned_polynomial(arm4):
    """Independent of the solver's own check: recompute with Pinocchio here."""
    ik = PolynomialIK(arm4)
    r = ik.solve([0.6, 0.2, 0.2])
    assert r.success, r.message
    xz = to_plane(arm4.chain_points(r.q), r.q[0], arm4.shoulder_height)
    assert np.max(np.abs(xz[:, 1] - r.polynomial(xz[:, 0]))) < 1e-6
    assert np.all(np.diff(xz[:, 0]) > 0)
    assert r.coefficients[0] == 0.0
    np.testing.assert_allclose(arm4.tip_position(r.q), [0.6, 0.2, 0.2], atol=1e-6)


def test_joint_limits_hold_and_violations_are_reported():
    arm = robots.nlink_arm(4, pitch_limit=np.deg2rad(40))
    ik = PolynomialIK(arm)
    rng = np.random.default_rng(3)
    n_ok = 0
    for _ in range(15):
        az, rad, dz = rng.uniform(-1.5, 1.5), rng.uniform(0.4, 0.95), rng.uniform(-0.3, 0.3)
        r = ik.solve([rad * np.cos(az), rad * np.sin(az), arm.shoulder_height + dz])
        if r.success:
            n_ok += 1
            assert arm.limits.contains(r.q)
        else:
            assert r.violations and r.message
    assert n_ok > 0
    # the reference method cannot honour limits: it must say so, not hand back the configuration as a success
    ref = ReferenceIK(arm)
    r = ref.solve([0.45, 0.0, arm.shoulder_height - 0.2])
    if not arm.limits.contains(r.q):
        assert not r.success and "outside" in r.message


@pytest.mark.parametrize("solver_cls", [PolynomialIK, ReferenceIK])
@pytest.mark.parametrize("target, reason, words", [
    ([2.0, 0.0, 0.3], "out_of_reach", "out of reach"),
    ([0.0, 0.0, 0.9], "above_base", "straight above"),
    ([0.0, 0.0, 0.1], "above_base", "straight below"),
    ([0.03, 0.02, 0.5], "too_close_to_base", "too close to the base"),
])
def test_unreachable_targets_fail_with_their_message(arm4, solver_cls, target, reason, words):
    r = solver_cls(arm4).solve(target)
    assert not r.success
    assert r.reason == reason
    assert words in r.message
    assert np.all(np.isnan(r.q))
    with pytest.raises(IKError, match=reason):
        r.raise_on_failure()


@pytest.mark.parametrize("solver_cls", [PolynomialIK, ReferenceIK])
def test_malformed_arguments_raise_value_error(arm4, solver_cls):
    s = solver_cls(arm4)
    for bad in ([np.nan, 0, 0.3], [0.5, 0.1], [[0.5, 0.1, 0.2]], [np.inf, 0, 0]):
        with pytest.raises(ValueError):
            s.solve(bad)
    with pytest.raises(ValueError):
        s.solve([0.6, 0, 0.3], q_init=np.zeros(3))
    with pytest.raises(ValueError):
        s.solve([0.6, 0, 0.3], q_init=np.full(arm4.nq, np.nan))
    with pytest.raises(ValueError):
        s.solve([0.6, 0, 0.3], critical_points=[[0.3, 0.0]])


def test_critical_point_count_must_match_the_built_solver(arm4):
    with pytest.raises(ValueError, match="built for 1"):
        PolynomialIK(arm4, n_critical=1).solve([0.6, 0, 0.3])


def test_infeasible_critical_point_is_reported_not_returned(arm4):
    """A critical point the chain cannot reach (far above) leaves success False with the reason."""
    ik = PolynomialIK(arm4, n_critical=1)
    r = ik.solve([0.7, 0.0, 0.2], critical_points=[[0.35, 0.0, 1.5]])
    assert not r.success
    assert r.reason in ("solver_failed", "constraint_violation")


def test_warm_start_tracks_a_moving_target(arm4):
    ik = PolynomialIK(arm4)
    prev = None
    for az in np.linspace(-0.5, 0.5, 11):
        r = ik.solve([0.7 * np.cos(az), 0.7 * np.sin(az), 0.2])
        assert r.success, r.message
        if prev is not None:  # continuity: only the base turns on a circle centred on the base
            np.testing.assert_allclose(r.q[1:], prev.q[1:], atol=1e-6)
        prev = r


def test_clearance_mode_keeps_the_margin(arm4):
    """A capsule obstacle across the free solution's chain is avoided by the stated margin."""
    free = PolynomialIK(arm4).solve([0.7, 0.0, 0.2])
    mid = arm4.chain_points(free.q)[2]
    obstacle = (mid + [0, -0.2, 0.02], mid + [0, 0.2, 0.02], 0.03)
    ik = PolynomialIK(arm4, n_obstacles=1, clearance=0.02)
    r = ik.solve([0.7, 0.0, 0.2], q_init=free.q, obstacles=[obstacle])
    assert r.success, r.message
    assert np.min(ik._clearance_values(r.q, [obstacle])) >= 0.02 - 1e-7
