"""The fast loop's own retreat (planner.planning.retreat): a held arm moves away from what keeps coming while the
planner's answer is late, at a bounded cost; its move checked against the Pinocchio kinematics and the limits."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from planner.planning.controller import Controller
from planner.planning.worker import _State
from planner.sensing.model import SensedModel
from planner.world.echoes import TimedEchoSimulator
from planner.world.moving import CrossingSphere
from planner.world.scenario import make_scenario
from planner.world.truth import World
from robots.layout import ALL_ROUND_TIP
from tests.closed_loop_checks import assert_limits
from tests.test_control_worker import DelayedExecutor


def _run(n_links: int, way: str, delay, *, disable: bool = False, steps: int = 500):
    """An arm at its start pose, a planner whose answers come after ``delay`` polls (None: never), a sphere of 5 cm
    coming at 0.1 m/s (the declared obstacle speed) from 25 cm ``way`` of the middle link's midpoint, on through
    the arm; stepped every 10 ms on the real clock's rules (``wait=False``: the planner's answers are used when
    they arrive). ``disable``: the fast loop's retreat off. Returns (controller, commands, true clearances)."""
    sc = make_scenario((), n_links=n_links, directions=ALL_ROUND_TIP)
    ctl = Controller.for_scenario(sc, executor=lambda p: DelayedExecutor(p, delay))
    if disable:
        ctl.retreat.plan = lambda st, model: None
    q = np.asarray(ctl.planner.start(sc.path.point(sc.path.start)).q, float)
    pts = sc.arm.chain_points(q)
    mid = 0.5 * (pts[n_links // 2] + pts[n_links // 2 + 1])
    u = {"below": np.array([0.0, 0.0, 1.0]), "beside": np.array([0.0, 1.0, 0.0])}[way]
    world = World((), [CrossingSphere(tuple(mid - u * 0.30), tuple(0.1 * u), 0.05)])
    sim = TimedEchoSimulator(world, sc.arm, sc.triplets, sc.sensor, np.random.default_rng(0))
    cmds, clear = [], []
    for i in range(steps):
        t = i * ctl.control.period
        cmd = ctl.step(t, q, sim.poll(t, q), wait=False)
        cmds.append(cmd)
        q = cmd.q
        clear.append(world.clearance(sc.arm, q, cmd.t))
    return ctl, cmds, np.array(clear)


@pytest.mark.parametrize("n_links, way", [(4, "below"), (8, "beside"), (16, "below")])
def test_a_planner_that_never_answers_leaves_the_fast_loop_to_retreat_from_what_keeps_coming(n_links, way):
    ctl, cmds, clear = _run(n_links, way, None)
    st = ctl.stats
    assert st.adopted == 0 and st.requests > 0  # nothing came from the planner
    assert st.retreats >= 3 and any("retreating" in c.reason for c in cmds)
    assert clear.min() > 0.005, f"the sphere reached the arm: {clear.min():+.4f} m"
    run = SimpleNamespace(q=np.array([c.q for c in cmds]), dq=np.array([c.dq for c in cmds]),
                          ddq=np.array([c.ddq for c in cmds]), dt=ctl.control.period)
    assert_limits(run, ctl.limits)
    lo, hi = ctl.arm.limits.lower, ctl.arm.limits.upper
    assert np.all(run.q >= lo - 1e-9) and np.all(run.q <= hi + 1e-9)
    ctl.close()


def test_without_the_retreat_the_held_arm_is_reached():
    """The same scene with the retreat off: the arm stands and the sphere goes through it (the test above can
    fail)."""
    ctl, _, clear = _run(4, "below", None, disable=True, steps=400)
    assert ctl.stats.retreats == 0 and clear.min() < 0.0
    ctl.close()


def test_answers_in_time_leave_the_planner_in_charge():
    """Answers three polls after their request (inside their deadline): the planner's evasions and targets are
    adopted, and the fast loop never retreats on its own."""
    ctl, _, clear = _run(4, "below", 3, steps=400)
    assert ctl.stats.adopted > 0 and ctl.stats.retreats == 0 and clear.min() > 0.005
    ctl.close()


@pytest.fixture(scope="module")
def arm8():
    sc = make_scenario((), n_links=8)
    ctl = Controller.for_scenario(sc)
    yield sc, ctl
    ctl.close()


def test_a_retreat_raises_the_clearance_keeps_the_floor_and_the_point_speed(arm8):
    """FastRetreat.plan against Pinocchio: a sphere 1.5 cm below a link near the floor. The retreat's pose raises
    the sensed clearance (measured with the Pinocchio chain, not the closed form it planned with) and keeps the
    known geometry's need; its trajectory ends there at rest, and sampled every 5 ms no chain point is faster
    than max_point_speed (+5 % for the sampling)."""
    sc, ctl = arm8
    arm, rules = sc.arm, ctl.rules
    q = np.asarray(ctl.planner.start(sc.path.point(sc.path.start)).q, float)
    pts = arm.chain_points(q)
    mid = 0.5 * (pts[3] + pts[4])
    model = SensedModel(sc.sensor)
    model.add_sphere(mid - np.array([0.0, 0.0, 0.015 + 0.04 + arm.link_radius]), 0.04)
    now = rules.pose_clearance(q, model)
    assert now.sensed == pytest.approx(0.015, abs=2e-3)
    st = _State(q, np.zeros(arm.nv), np.zeros(arm.nv))
    mv = ctl.retreat.plan(st, model)
    assert mv is not None and mv.sensed_now == pytest.approx(now.sensed, abs=1e-6)
    after = rules.pose_clearance(mv.goal, model)
    assert after.sensed > now.sensed + 1e-3 and after.sensed == pytest.approx(mv.sensed_goal, abs=1e-6)
    need = rules.segment_need(q, model)
    assert after.known >= need.known
    traj = mv.trajectory
    end = np.asarray(traj.at_time(traj.duration)[0])
    assert np.allclose(end, mv.goal, atol=1e-9)
    ts = np.arange(0.0, traj.duration + 1e-9, 0.005)
    P = np.array([arm.chain_points(np.asarray(traj.at_time(float(x))[0])) for x in ts])
    speed = np.linalg.norm(np.diff(P, axis=0), axis=2).max() / 0.005
    assert speed <= ctl.control.max_point_speed * 1.05
    vel = np.array([traj.at_time(float(x))[1] for x in ts])
    assert np.all(np.abs(vel) <= ctl.limits.velocity * (1 + 1e-6))


def test_no_retreat_without_something_inside_the_margin(arm8):
    sc, ctl = arm8
    arm = sc.arm
    q = np.asarray(ctl.planner.start(sc.path.point(sc.path.start)).q, float)
    st = _State(q, np.zeros(arm.nv), np.zeros(arm.nv))
    assert ctl.retreat.plan(st, SensedModel(sc.sensor)) is None
    far = SensedModel(sc.sensor)
    far.add_sphere(arm.chain_points(q)[-1] + np.array([0.0, 0.0, 0.2]), 0.04)
    assert ctl.retreat.plan(st, far) is None


def test_the_probed_gradients_are_those_of_every_joint_against_the_whole_model(arm8):
    """FastRetreat._probed measures the links and spheres near each other and probes only the joints that move
    those links: its clearances and gradients equal central differences of the Pinocchio chain against the whole
    model over every joint (the joints past the near links' get 0)."""
    sc, ctl = arm8
    arm, rules = sc.arm, ctl.rules
    q = np.asarray(ctl.planner.start(sc.path.point(sc.path.start)).q, float)
    pts = arm.chain_points(q)
    model = SensedModel(sc.sensor)
    model.add_sphere(0.5 * (pts[2] + pts[3]) - np.array([0.0, 0.0, 0.012 + 0.03 + arm.link_radius]), 0.03)
    model.add_sphere(pts[-1] + np.array([0.0, 0.0, 0.5]), 0.05)  # far from every link
    s0, k0, g_s, g_k = ctl.retreat._probed(q, model)
    now = rules.pose_clearance(q, model)
    assert s0 == pytest.approx(now.sensed, abs=1e-9) and k0 == pytest.approx(now.known, abs=1e-9)
    # the probed joints: the base and the pitch joints up to the last link within twice the margin of a sphere's
    near = np.flatnonzero((model.link_clearances(pts, arm.link_radius) < 2 * ctl.settings.margin).any(axis=1))
    m = int(near[-1]) + 2
    assert m < arm.nq  # some joints are not probed
    eps = 1e-3
    for j in range(arm.nq):
        e = np.zeros(arm.nq)
        e[j] = eps
        up, down = rules.pose_clearance(q + e, model), rules.pose_clearance(q - e, model)
        assert g_s[j] == pytest.approx((up.sensed - down.sensed) / (2 * eps), abs=1e-6)
        if j < m:
            assert g_k[j] == pytest.approx((up.known - down.known) / (2 * eps), abs=1e-6)
    assert np.all(g_s[m:] == 0.0) and np.all(g_k[m:] == 0.0) and np.any(np.abs(g_s[:m]) > 1e-3)
