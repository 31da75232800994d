"""The continuous check of a motion (planner.model.sweep), the planner's steps checked with it, and the
scorer's segments: against dense sampling, on random chains and spheres."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import robots
from planner.core.errors import InvalidSetting
from planner.model.geometry import chains_sphere_clearance
from planner.model.known import KnownGeometry
from planner.model.obstacles import Column
from planner.model.sweep import chain_levers, sweep
from planner.planning.rules import SEGMENT_TOL, PoseClearance, Rules
from planner.planning.settings import PlannerSettings
from planner.sensing.model import SensedModel
from planner.evaluation.scoring import SEGMENT_RESOLUTION_M, segment_clearances
from planner.world.scenario import make_scenario

ARMS = {n: robots.nlink_arm(n) for n in (3, 4, 8)}


def _dense(arm, qa, qb, f, n=1500):
    s = np.linspace(0.0, 1.0, n)
    return np.array([f(qa + si * (qb - qa)) for si in s])


@settings(max_examples=60, deadline=None)
@given(n=st.sampled_from(sorted(ARMS)), seed=st.integers(0, 2**31 - 1), scale=st.floats(0.01, 1.0))
def test_chain_levers_bound_every_link_points_motion(n, seed, scale):
    """A joint step dq moves no point of the links' polyline more than sum |dq_j| lever_j."""
    arm, rng = ARMS[n], np.random.default_rng(seed)
    qa = rng.uniform(-1.5, 1.5, arm.nq)
    dq = scale * rng.uniform(-1, 1, arm.nq)
    a, b = arm.chain_points(qa), arm.chain_points(qa + dq)
    u = rng.uniform(0, 1, (20, 1))
    moved = [np.max(np.linalg.norm((1 - u) * (a[i] - b[i]) + u * (a[i + 1] - b[i + 1]), axis=1))
             for i in range(len(a) - 1)]
    # a straight joint motion: every point moves along an arc no longer than the bound
    assert max(moved) <= np.abs(dq) @ chain_levers(arm) + 1e-12


@settings(max_examples=40, deadline=None)
@given(n=st.sampled_from(sorted(ARMS)), seed=st.integers(0, 2**31 - 1), res=st.sampled_from([1e-3, 5e-3]))
def test_sweep_against_dense_sampling(n, seed, res):
    """The sweep's least is a sampled value, its bound lies below the dense minimum, and a motion that holds
    goes no deeper than the resolution below 0 anywhere."""
    arm, rng = ARMS[n], np.random.default_rng(seed)
    qa = rng.uniform(-1.2, 1.2, arm.nq)
    qb = qa + rng.uniform(-0.6, 0.6, arm.nq)
    spheres = np.column_stack([rng.uniform(-0.8, 0.8, (6, 2)), rng.uniform(0.0, 1.0, (6, 1)),
                               rng.uniform(0.02, 0.1, (6, 1))])
    keep = rng.uniform(-0.02, 0.08)

    def excess(q):
        return float(chains_sphere_clearance(arm.chain_points(q)[None], spheres)[0]) - keep

    sw = sweep(excess, qa, qb, chain_levers(arm), resolution=res, stop_at_failure=False)
    dense = _dense(arm, qa, qb, excess)
    motion = float(np.abs(qb - qa) @ chain_levers(arm))
    spacing = motion / (len(dense) - 1)  # the dense grid's own blind spot, m of point motion
    assert sw.bound <= dense.min() + 1e-9
    assert sw.least >= dense.min() - spacing  # a sampled value: no lower than the true minimum
    assert sw.evaluations <= motion / res + 2
    if sw.holds:
        assert dense.min() >= -res - 1e-9
    else:
        assert dense.min() < spacing


def test_sweep_refuses_bad_input():
    with pytest.raises(InvalidSetting, match="resolution"):
        sweep(lambda q: 1.0, np.zeros(2), np.ones(2), np.ones(2), resolution=0.0)
    with pytest.raises(InvalidSetting, match="must match"):
        sweep(lambda q: 1.0, np.zeros(2), np.ones(3), np.ones(2), resolution=1e-3)


def test_a_step_through_a_thin_post_is_refused_between_two_safe_waypoints():
    """Two poses that each keep the margin from a thin post, with the post between them: the rules refuse
    the step (the old sampling at the ends took it), and the scorer finds the segment colliding."""
    scen = make_scenario(n_links=4, obstacles=[Column(0.55, 0.0, 0.006, 0.0, 1.0)])
    arm = scen.arm
    model = SensedModel(scen.sensor)
    model.add_sphere((0.55, 0.0, 0.3), 0.006)  # what the planner sensed of the post, at the arm's height
    rules = Rules(arm, PlannerSettings(), KnownGeometry())
    # the straight, level arm (at the post's height) at base angles -0.2 and +0.2 rad: both far from the
    # post, the motion between them sweeps through it
    qa, qb = np.zeros(arm.nq), np.zeros(arm.nq)
    qa[0], qb[0] = -0.2, 0.2
    assert rules.safe_pose(qa, model) and rules.safe_pose(qb, model)
    sw, least = rules.safe_motion(qa, qb, model, rules.step_need())
    assert not sw.holds and least.sensed < rules.settings.margin  # it stops at the first pose below the need
    collides, seg_least, _ = segment_clearances(scen, np.array([qa, qb]))
    assert collides[0] and seg_least[0] < 0
    # the same step beside the post is taken and scored clear
    qa2, qb2 = qa.copy(), qb.copy()
    qa2[0], qb2[0] = 0.3, 0.7
    sw2, _ = rules.safe_motion(qa2, qb2, model, rules.step_need())
    assert sw2.holds
    assert not segment_clearances(scen, np.array([qa2, qb2]))[0][0]
    assert SEGMENT_TOL > SEGMENT_RESOLUTION_M > 0
    assert rules.step_need() == PoseClearance(rules.settings.margin - 1e-6, rules.settings.margin - 1e-6 - 2e-3)


class _Line:
    """A trajectory for the horizon check: the base joint turning at ``w`` rad/s from ``q0`` at time 0."""

    def __init__(self, q0, w):
        self.q0, self.w = np.asarray(q0, float), float(w)

    def at(self, t):
        q = self.q0.copy()
        q[0] += self.w * t
        v = np.zeros_like(q)
        v[0] = self.w
        return q, v, np.zeros_like(q)


def test_the_horizon_check_certifies_between_its_samples():
    """The fast loop's check of the followed trajectory: a thin sensed sphere that the links sweep through
    between two samples (each of which keeps the transit margin) fails the check; the same motion beside it
    passes; the cost stays bounded (at most REFINE_BUDGET poses added)."""
    from planner.planning.controller import Controller
    from planner.planning.horizon import REFINE_BUDGET, HorizonCheck

    scen = make_scenario(n_links=4)
    ctl = Controller.for_scenario(scen)
    try:
        arm, limits = scen.arm, ctl.limits
        # samples 0.1 s apart: the base turns 0.2 rad between two of them at 2 rad/s
        check = HorizonCheck(arm, scen.settings, scen.known, limits, 0.01, 0.4 * float(np.max(limits.velocity)))
        assert check.delta == pytest.approx(0.1)
        q0 = np.zeros(arm.nq)
        traj = _Line(q0, 2.0)
        tip_at = arm.chain_points(traj.at(0.15)[0])[-2]  # between the samples at 0.1 and 0.2 s
        model = SensedModel(scen.sensor)
        model.add_sphere(tip_at, 0.002)
        times, poses, _ = check._samples(traj, None, 0.0, 0.3)
        S = [model.clearance(arm.chain_points(q), arm.link_radius) for q in poses]
        assert min(S) > scen.settings.transit_margin  # every sample keeps the margin: the old check passed
        res = check.check(traj, None, 0.0, model, horizon=0.3)
        assert not res.ok and "between its samples" in res.reason and "sensed model" in res.reason
        assert res.samples <= len(times) + REFINE_BUDGET
        far = SensedModel(scen.sensor)
        far.add_sphere(tip_at + np.array([0.0, 0.0, 0.3]), 0.002)  # 30 cm above the swept plane
        assert check.check(traj, None, 0.0, far, horizon=0.3).ok
    finally:
        ctl.close()
