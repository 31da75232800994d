"""The reactive controller (planner.planning.controller) in closed loop against the timed echo simulator of a world."""

from __future__ import annotations

import inspect
import sys
from pathlib import Path

import numpy as np
import pytest

from planner.runs.closed_loop import simulate
from planner.planning.settings import ControlLimits
from planner.planning.controller import Controller
from planner.planning.reaction import reaction_budget
from planner.model.obstacles import Wall
from planner.world.scenario import make_scenario, paper_column
from planner.world.scenes import random_moving
from planner.world.moving import Present
from planner.world.echoes import TimedEchoSimulator
from planner.world.truth import World
from tests.closed_loop_checks import assert_limits
from planner.planning.solvers import SolverCache

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))


@pytest.fixture(scope="module")
def column():
    return paper_column()


def _controller(sc, **kw):
    return Controller.for_scenario(sc, solvers=SolverCache.for_scenario(sc), **kw)


def _run(sc, world, duration, seed=0, **kw):
    ctl = _controller(sc, **kw)
    sim = TimedEchoSimulator(world, sc.arm, sc.triplets, sc.sensor, np.random.default_rng(seed))
    q0 = ctl.planner.start(sc.path.point(sc.path.start)).q
    return ctl, simulate(ctl, world, sim, q0, duration=duration, clock="lockstep")


def test_the_controller_is_never_given_the_world():
    for fn in (Controller.__init__, Controller.step):
        names = set(inspect.signature(fn).parameters)
        assert not names & {"world", "scene", "obstacles", "scenario", "simulator"}, names
    src = inspect.getsource(Controller)
    assert "obstacles" not in src and "World" not in src and "evaluation" not in src


def test_column_closed_loop_completes_clear_within_limits(column):
    world = World(column.obstacles)
    ctl, run = _run(column, world, duration=20.0)
    assert run.done, f"stopped at {np.degrees(run.s[-1]):.1f} deg: {run.reasons[-1]}"
    assert np.nanmin(run.true_clearance) > 0.0
    assert run.n_readings > 1000
    assert "avoiding" in run.status
    assert_limits(run, ctl.limits)


def test_wall_stops_the_arm_within_limits_before_contact_and_resumes_when_removed():
    sc = make_scenario(n_links=4)
    az = np.radians(-45.0)
    # a wall whose face is parallel to the radial line at -45 deg, 0.15 m beyond the base axis, facing the arm
    # that comes from -90 deg
    n = np.array([np.sin(az), -np.cos(az), 0.0])
    wall = Wall(tuple(-0.15 * n), tuple(n))
    world = World([], [Present(wall, t_until=4.0)])
    ctl, run = _run(sc, world, duration=20.0)
    assert np.nanmin(run.true_clearance) > 0.0
    t = run.t
    # it stops in front of the wall, braking or slowed to a stand by the speed and separation bound (then held
    # by the evasions and the hazards): the path parameter holds over the last second before its removal
    i3, i4 = np.searchsorted(t, 3.0), np.searchsorted(t, 4.0)
    assert abs(run.s[i4 - 1] - run.s[i3]) < 1e-9
    assert np.degrees(run.s[i4 - 1]) < -45.0
    # it stopped for what it sensed of the wall, long before contact
    why = {r for r, ti in zip(run.reasons, t) if 2.0 < ti < 4.0 and r}
    assert why and all("sensed" in r or "saturated" in r or "retry" in r or "evading" in r for r in why), why
    after = [s for s, ti in zip(run.status, t) if ti >= 4.0]
    assert "resuming" in after and run.done
    assert_limits(run, ctl.limits)


@pytest.mark.parametrize("kind", ["sphere", "pendulum"])
def test_slow_moving_obstacle_is_avoided_or_stopped_for(kind):
    sc = make_scenario(n_links=4)
    spec, world = random_moving(2, kind, 0.05, 4)
    ctl, run = _run(sc, world, duration=25.0, seed=2)
    assert np.nanmin(run.true_clearance) > 0.0, f"{kind}: {np.nanmin(run.true_clearance):.3f} m"
    assert run.done or run.freezes > 0  # it got past, or it stopped for it (and is still held, safely)
    assert_limits(run, ctl.limits)


def test_reaction_budget_terms(column):
    ctl = _controller(column)
    b = reaction_budget(ctl)
    assert b.sensing_cycle_s == pytest.approx(ctl.timing.worst_cycle_s)
    assert b.reaction_s > 2 * b.sensing_cycle_s
    assert 0.1 < b.arm_speed < 1.0  # the tip at 0.7 m sweeping 20 deg/s is 0.24 m/s
    assert b.stopping_speed == pytest.approx((b.detection_range - b.margin - b.arm_speed * b.reaction_s
                                              - b.stop_distance) / (b.reaction_s + b.stop_s))
    v = b.max_obstacle_speed
    assert v == min(b.stopping_speed, ctl.control.obstacle_speed)
    assert b.in_spec(0.5 * v) and not b.in_spec(1.5 * v)
    assert "m/s are in spec" in str(b)


def test_step_refuses_bad_input(column):
    ctl = _controller(column)
    with pytest.raises(ValueError, match="finite joint angles"):
        ctl.step(0.0, np.full(column.arm.nq, np.nan))
    ctl.step(0.0, np.zeros(column.arm.nq))
    with pytest.raises(ValueError, match="time must increase"):
        ctl.step(0.0, np.zeros(column.arm.nq))
    with pytest.raises(ValueError, match="ControlLimits"):
        ControlLimits(np.array([1.0, -1.0]), np.ones(2), np.ones(2))


#: a chaser set off before the run (t_start < 0: it starts 0.6 m out as the run starts)
CHASE_SEED = 3


def test_an_obstacle_that_keeps_coming_at_the_tip_is_got_away_from():
    """A sphere chasing the tip (planner.world.moving.ChasingSphere, 0.1 m/s: the declared obstacle speed) against
    the controller (the all-round layout with its tip cap, lock-step): it comes within reach of the tip and keeps
    coming, the arm evades it, and it never touches the arm."""
    from planner.world.scenes import random_moving_scenario

    sc, spec, world = random_moving_scenario(CHASE_SEED, "chase", 0.1, 4)
    (chaser,) = world.moving
    ctl, run = _run(sc, world, duration=25.0, seed=CHASE_SEED)
    qs = np.reshape(run.q, (len(run.t), -1))
    gap = [float(np.linalg.norm(chaser.centre(t) - sc.arm.chain_points(q)[-1])) - chaser.radius
           for t, q in zip(run.t, qs)]
    assert min(gap) < 0.15  # it came at the tip ...
    assert np.nanmin(run.true_clearance) > 0.0, f"{np.nanmin(run.true_clearance):.3f} m"  # ... and never reached it
    assert any("evading" in r for r in run.reasons)
    assert_limits(run, ctl.limits)
    assert chaser.travelled > 0.5  # it kept coming (an arm held where it aims is reached: test_moving_kinds)
