"""One truth (planner.world.truth): the world's own floor, read by the scorer whatever the planner was told."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from planner.evaluation import metrics
from planner.evaluation.limits import period_limits
from planner.evaluation.scoring import score, true_clearance
from planner.model.known import KnownGeometry
from planner.model.obstacles import Column, Scene, Sphere
from planner.model.paths import SemicirclePath
from planner.planning.settings import ControlLimits
from planner.runs.offline import plan
from planner.world.moving import CrossingSphere
from planner.world.scenario import make_scenario
from planner.world.truth import World, floor_clearance


@pytest.fixture(scope="module")
def below():
    """The paper's semicircle 5 cm below z = 0, planned by a planner told there is no floor."""
    return make_scenario(n_links=4, link_length=0.25, path=SemicirclePath(0.7, -0.05),
                         known=KnownGeometry(floor_z=None))


def test_a_planner_told_of_no_floor_is_scored_against_the_real_one(below):
    p = plan(below, "free", n_waypoints=31)
    assert np.all(p.success)  # the planner knew of nothing in the way
    s = score(below, p)
    assert s["colliding_waypoints"] == len(p.q) and s["silent_collisions"] == len(p.q)
    assert s["min_true_clearance_m"] < -0.05
    # a scene that really has no floor: nothing to collide with
    assert score(replace(below, floor_z=None), p)["colliding_waypoints"] == 0


def test_one_true_clearance_for_the_scorer_the_world_and_the_metrics():
    column = Column(0.40, 0.0, 0.04, 0.48, 1.2)
    scen = make_scenario((column,), n_links=4, link_length=0.25)
    arm = scen.arm
    p = plan(scen, "free", n_waypoints=31)
    c = true_clearance(scen, p.q)
    world = World([column])
    for qi, ci in zip(p.q, c):
        scene_d = Scene([column]).min_distance(arm, qi)
        assert ci == pytest.approx(min(scene_d, floor_clearance(arm, qi, 0.0)), abs=1e-12)
        assert world.clearance(arm, qi, 0.0) == ci
    # a moving obstacle is where it is at t
    ball = CrossingSphere((0.7, 0.0, 0.15), (0.0, 0.0, 1.0), 0.05, t_start=1.0)
    moving = World([], [ball], floor_z=None)
    q = p.q[len(p.q) // 2]
    assert moving.clearance(arm, q, 0.0) == pytest.approx(Scene([Sphere((0.7, 0.0, 0.15), 0.05)]).min_distance(arm, q))
    assert moving.clearance(arm, q, 10.0) > moving.clearance(arm, q, 0.0)
    # the metrics' minimum includes the floor when given one, and only then
    t = np.linspace(0.0, 1.0, len(p.q))
    qd = np.gradient(p.q, t, axis=0)
    without, _, _ = metrics.min_clearance(arm, Scene([]), t, p.q, qd)
    with_floor, _, _ = metrics.min_clearance(arm, Scene([]), t, p.q, qd, floor_z=0.0)
    assert without == np.inf
    assert with_floor == pytest.approx(min(floor_clearance(arm, qi, 0.0) for qi in p.q), abs=1e-12)


def test_the_period_limit_check_counts_each_limit():
    limits = ControlLimits(np.array([1.0, 2.0]), np.array([10.0, 10.0]), np.array([100.0, 100.0]))
    dt = 0.01
    dq = np.zeros((5, 2))
    ddq = np.zeros((5, 2))
    dq[1, 1] = 2.0 * (1 + 1e-7)  # within the relative tolerance
    dq[2, 0] = 1.01  # velocity
    ddq[3, 1] = 10.5  # acceleration, and a jerk step of 1050 at period 3 and back at period 4
    lim = period_limits(dq, ddq, dt, limits)
    assert lim.violated.tolist() == [False, False, True, True, True]
    assert lim.velocity_ratio == pytest.approx(1.01)
    assert lim.acceleration_ratio == pytest.approx(1.05)
    assert lim.jerk_ratio == pytest.approx(10.5)
