"""Ruckig trajectories sampled from their profile tables (planner.planning.profile_table) and the reaction-horizon
check's compiled refinement that samples them (planner.planning.horizon._between_kernel)."""

from __future__ import annotations

import numpy as np
import pytest
import ruckig
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.model.obstacles import Column
from planner.planning.profile_table import ProfileTable, chain_state
from planner.sensing.echo import EchoSensorModel
from planner.sensing.model import SensedModel
from planner.world.scenario import make_scenario


def _random_trajectory(rng, n: int) -> ruckig.Trajectory:
    """A Ruckig trajectory of ``n`` degrees of freedom from a random state (at times outside the limits: a brake
    first) to a random target, moving or at rest there."""
    otg, inp, traj = ruckig.Ruckig(n), ruckig.InputParameter(n), ruckig.Trajectory(n)
    vmax, amax, jmax = rng.uniform(0.5, 3, n), rng.uniform(1, 10, n), rng.uniform(10, 100, n)
    inp.current_position = rng.uniform(-1, 1, n)
    inp.current_velocity = rng.uniform(-1.3, 1.3, n) * vmax
    inp.current_acceleration = rng.uniform(-1.3, 1.3, n) * amax
    inp.target_position = rng.uniform(-1, 1, n)
    inp.target_velocity = rng.uniform(-0.5, 0.5, n) * vmax * float(rng.random() < 0.5)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = vmax, amax, jmax
    assert otg.calculate(inp, traj) in (ruckig.Result.Working, ruckig.Result.Finished)
    return traj


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 70))
def test_the_table_samples_what_ruckig_samples(seed, n):
    """At random times within the trajectory, at its ends and past its end (extrapolated), the table's positions
    and velocities (and, one time at once, accelerations) are Ruckig's ``at_time`` to 1e-9, braking starts among
    the cases."""
    rng = np.random.default_rng(seed)
    traj = _random_trajectory(rng, n)
    table = ProfileTable.of(traj)
    assert table is not None and table.rows.shape == (n, 49)
    times = np.concatenate([rng.uniform(0.0, 1.3 * traj.duration, 30), [0.0, traj.duration, -0.1]])
    Q, V = table.states(times)
    for k, t in enumerate(times):
        p, v, a = traj.at_time(max(0.0, float(t)))
        np.testing.assert_allclose(Q[k], p, rtol=0, atol=1e-9)
        np.testing.assert_allclose(V[k], v, rtol=0, atol=1e-9)
        q1, v1, a1 = table.at(float(t))
        np.testing.assert_allclose(q1, p, rtol=0, atol=1e-9)
        np.testing.assert_allclose(v1, v, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a1, a, rtol=0, atol=1e-9)


def test_braking_starts_are_held_by_the_table():
    """Starts outside the limits give profiles with a brake, and the table holds them (the case is exercised)."""
    rng = np.random.default_rng(3)
    braked = sum(int(np.sum(ProfileTable.of(_random_trajectory(rng, 8)).rows[:, 0] > 0)) for _ in range(20))
    assert braked > 0


def test_a_spliced_chain_is_sampled_as_the_followed_trajectory():
    """:func:`chain_state` of a trajectory spliced in at its due time is the followed trajectory's state on
    both sides of the splice (the older one before it)."""
    from planner.planning.controller import FollowedTrajectory
    rng = np.random.default_rng(7)
    a, b = _random_trajectory(rng, 5), _random_trajectory(rng, 5)
    old = FollowedTrajectory(a, 0.2, table=ProfileTable.of(a))
    new = FollowedTrajectory(b, 0.5, old, table=ProfileTable.of(b))
    starts, tables = new.chain()
    assert list(starts) == [0.5, 0.2]
    plain = FollowedTrajectory(b, 0.5, FollowedTrajectory(a, 0.2))
    q, v = np.empty(5), np.empty(5)
    for t in np.linspace(0.0, 1.5, 61):
        chain_state(starts, tables, float(t), q, v)
        p_ref, v_ref, _ = plain.at(float(t))
        np.testing.assert_allclose(q, p_ref, rtol=0, atol=1e-9)
        np.testing.assert_allclose(v, v_ref, rtol=0, atol=1e-9)
    Q1, V1 = new.states(np.linspace(0.0, 1.5, 61))
    Q2, V2 = plain.states(np.linspace(0.0, 1.5, 61))
    np.testing.assert_allclose(Q1, Q2, rtol=0, atol=1e-9)
    np.testing.assert_allclose(V1, V2, rtol=0, atol=1e-9)
    # an older part without a table: no chain for times it covers; from the splice on, the newer part alone
    half = FollowedTrajectory(b, 0.5, FollowedTrajectory(a, 0.2), table=ProfileTable.of(b))
    assert half.chain() is None and half.chain(0.49) is None
    starts, tables = half.chain(0.5)
    assert list(starts) == [0.5] and tables.shape == (1, 5, 49)


@pytest.mark.parametrize("n", [4, 16])
def test_the_compiled_refinement_decides_as_the_interpreted_one(n):
    """The reaction-horizon check of trajectories with profile tables (the refinement between samples compiled,
    :func:`planner.planning.horizon._between_kernel`) gives the result of the same check sampling with Ruckig
    (the interpreted refinement), on random jerk-limited motions near random spheres: pass or fail, the reason,
    the poses added and the smallest clearances (1e-9 m); and the cases refine."""
    from planner.planning.controller import Controller, FollowedTrajectory
    from planner.planning.worker import _State, new_ruckig, ruckig_to

    sc = make_scenario((Column(0.4, 0.0, 0.04, 0.48, 1.2),), n_links=n)
    arm = sc.arm
    rng = np.random.default_rng(11 + n)
    refined = failed = 0
    with Controller.for_scenario(sc) as ctl:
        check = ctl.horizon
        limits = ctl.limits
        otg, inp = new_ruckig(limits)
        for trial in range(60):
            st0 = _State(rng.uniform(-0.5, 0.5, arm.nq), rng.uniform(-1, 1, arm.nq) * limits.velocity * 0.6,
                         rng.uniform(-1, 1, arm.nq) * limits.acceleration * 0.3)
            traj = ruckig_to(otg, inp, st0, rng.uniform(-0.7, 0.7, arm.nq), np.zeros(arm.nq), 1.0, limits.velocity)
            m = SensedModel(EchoSensorModel())
            pts = arm.chain_points(traj.at_time(float(rng.uniform(0, 0.3)))[0])
            for _ in range(int(rng.integers(1, 4))):  # spheres near the arm's chain somewhere on its way
                c = pts[int(rng.integers(1, len(pts)))] + rng.normal(0, 0.06, 3)
                m.add_sphere(c, float(rng.uniform(0.01, 0.05)))
            t = float(rng.uniform(0.0, 0.2))
            fast = FollowedTrajectory(traj, 0.0, table=ProfileTable.of(traj))
            slow = FollowedTrajectory(traj, 0.0)
            a = check.check(fast, None, t, m)
            b = check.check(slow, None, t, m)
            assert (a.ok, a.reason, a.samples, a.horizon) == (b.ok, b.reason, b.samples, b.horizon), trial
            assert a.sensed == pytest.approx(b.sensed, abs=1e-9) and a.known == pytest.approx(b.known, abs=1e-9)
            refined += a.samples > len(check._samples(slow, None, t, a.horizon)[0])
            failed += not a.ok
    assert refined > 5 and failed > 0
