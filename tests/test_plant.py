"""The plants: perfect tracking, and the MuJoCo arm built from the same URDF as the Pinocchio model."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import robots
from planner.core.errors import InvalidSetting
from planner.model.obstacles import Box, Capsule, Column, Sphere, Wall
from planner.planning.controller import Controller
from planner.planning.settings import ControlSettings
from planner.runs.closed_loop import simulate
from planner.world.echoes import TimedEchoSimulator
from planner.world.moving import CrossingSphere
from planner.world.scenario import paper_column
from planner.world.truth import World

mujoco = pytest.importorskip("mujoco")
from planner.world.plant import MujocoPlant, PerfectPlant  # noqa: E402

Q0 = np.array([0.0, -0.6, 0.5, 0.4, 0.3])  # every link above the floor


@pytest.fixture(scope="module")
def arm():
    return robots.nlink_arm(4)


def _hold(q):
    z = np.zeros_like(q)
    return lambda t: (q, z, z)


def _sine(q0, amp=0.2, w=2.0):
    n = len(q0)
    return lambda t: (q0 + amp * np.sin(w * t), amp * w * np.cos(w * t) * np.ones(n),
                      -amp * w * w * np.sin(w * t) * np.ones(n))


def test_perfect_plant_is_on_its_reference_with_the_reference_torque(arm):
    p = PerfectPlant(arm)
    p.reset(Q0)
    ref = _sine(Q0)
    st = p.advance(0.37, ref)
    q, dq, ddq = ref(0.37)
    np.testing.assert_array_equal(st.q, q)
    np.testing.assert_allclose(st.tau, pin.rnea(arm.model, arm.data, q, dq, ddq))
    assert st.tracking_error == 0.0 and st.contacts == 0


def test_the_mujoco_arm_is_the_pinocchio_arm(arm):
    p = MujocoPlant(arm, World([], (), None))
    p.reset(Q0)
    dq = np.array([0.3, 0.6, -0.4, 0.5, 0.2])
    p.data.qvel[:] = dq
    mujoco.mj_forward(p.model, p.data)
    M = np.zeros((arm.nv, arm.nv))
    mujoco.mj_fullM(p.model, p.data, M)
    Mp = pin.crba(arm.model, arm.data, Q0)
    np.testing.assert_allclose(M, np.triu(Mp) + np.triu(Mp, 1).T, atol=1e-12)
    np.testing.assert_allclose(p.data.qfrc_bias, pin.rnea(arm.model, arm.data, Q0, dq, np.zeros(arm.nv)), atol=1e-10)


def test_holds_against_gravity_and_tracks_a_smooth_reference(arm):
    p = MujocoPlant(arm, World([], (), 0.0))
    p.reset(Q0)
    for k in range(1, 51):
        st = p.advance(0.02 * k, _hold(Q0))
    assert st.tracking_error < 1e-9 and st.saturated == 0
    np.testing.assert_allclose(st.tau, pin.computeGeneralizedGravity(arm.model, arm.data, Q0), atol=1e-6)
    # started on the reference (position and velocity), it stays on it within a fraction of a mrad
    ref = _sine(Q0)
    p = MujocoPlant(arm, World([], (), None))  # (the sine takes the tip below the floor's height)
    p.reset(Q0)
    p.data.qvel[:] = ref(0.0)[1]
    errs = [p.advance(0.01 * k, ref).tracking_error for k in range(1, 201)]
    assert max(errs) < 1e-3


def test_without_enough_torque_the_arm_sags_and_says_so(arm):
    g = np.abs(pin.computeGeneralizedGravity(arm.model, arm.data, Q0))
    weak = np.maximum(0.3 * g, 1e-3)
    p = MujocoPlant(arm, World([], (), None), torque_limit=weak)
    p.reset(Q0)
    st = p.advance(0.3, _hold(Q0))
    assert st.saturated > 0 and st.tracking_error > 0.05
    assert np.all(np.abs(st.tau) <= weak + 1e-12)


def _across_link_2(arm):
    """The middle of link 2 at ``Q0`` and the unit normal to it in the arm's vertical plane (m)."""
    pts = arm.chain_points(Q0)
    c = 0.5 * (pts[1] + pts[2])
    u = (pts[2] - pts[1]) / np.linalg.norm(pts[2] - pts[1])
    return c, np.array([-u[2], 0.0, u[0]])  # u turned 90 degrees up in the x-z plane


Y = np.array([0.0, 1.0, 0.0])


@pytest.mark.parametrize("make", [
    lambda c, n, s: Sphere(tuple(c + s * n), 0.05),
    lambda c, n, s: Column(*(c + s * Y)[:2], 0.04, 0.0, 2.0),
    lambda c, n, s: Box(tuple(c + s * n), (0.05, 0.05, 0.05)),
    lambda c, n, s: Capsule(tuple(c + s * n + 0.1 * Y), tuple(c + s * n - 0.1 * Y), 0.03),
    lambda c, n, s: Wall(tuple(c + s * n), tuple(-n)),
], ids=["sphere", "column", "box", "capsule", "wall"])
def test_contacts_agree_with_coal(arm, make):
    """Each obstacle kind slid across link 2: MuJoCo reports a contact exactly where coal says the arm
    penetrates it (placements within 2 mm of touching left out: MuJoCo's contact margin), and both happen."""
    c, n = _across_link_2(arm)
    seen = set()
    for s in np.linspace(-0.02, 0.14, 17):
        world = World([make(c, n, s)], (), None)
        d = world.clearance(arm, Q0)
        if abs(d) < 2e-3:
            continue
        p = MujocoPlant(arm, world)
        p.reset(Q0)
        st = p.advance(0.002, _hold(Q0))
        assert (st.contacts > 0) == (d < 0), (s, d, st.contacts)
        seen.add(bool(d < 0))
    assert seen == {True, False}


def test_a_moving_obstacle_is_where_the_world_says(arm):
    c, n = _across_link_2(arm)
    # a sphere coming at link 2 along its normal at 0.5 m/s: its surface 0.1 m away at t = 0, touching at 0.2 s
    mover = CrossingSphere(tuple(c + (0.02 + 0.05 + 0.1) * n), tuple(-0.5 * n), 0.05)
    world = World([], [mover], None)
    p = MujocoPlant(arm, world)
    p.reset(Q0)
    before = p.advance(0.15, _hold(Q0))
    assert before.contacts == 0 and world.clearance(arm, Q0, 0.15) > 0
    hit = max(p.advance(0.15 + 0.01 * k, _hold(Q0)).contacts for k in range(1, 11))
    assert hit > 0 and world.clearance(arm, Q0, 0.25) < 0


def test_bad_settings_are_refused(arm):
    for kw in ({"timestep": 0.0}, {"bandwidth": -1.0}, {"damping": float("nan")}, {"torque_limit": np.ones(2)}):
        with pytest.raises(InvalidSetting):
            MujocoPlant(arm, World([], (), None), **kw)
    with pytest.raises(InvalidSetting, match="before reset"):
        MujocoPlant(arm, World([], (), None)).advance(0.1, _hold(Q0))


def test_closed_loops_drive_a_plant():
    """simulate(plant=): a PerfectPlant gives the rows of perfect tracking exactly; the MuJoCo arm tracks the
    same commands within a few mrad, touches nothing, and the run says so."""
    sc = paper_column()
    world = World(sc.obstacles)
    runs = {}
    for name in ("none", "perfect", "mujoco"):
        with Controller.for_scenario(sc, control=ControlSettings(worker="inline")) as ctl:
            q0 = ctl.planner.start(sc.path.point(sc.path.start)).q
            sim = TimedEchoSimulator(world, sc.arm, sc.triplets, sc.sensor, np.random.default_rng(0))
            plant = {"none": None, "perfect": PerfectPlant(sc.arm), "mujoco": MujocoPlant(sc.arm, world)}[name]
            runs[name] = simulate(ctl, world, sim, q0, duration=1.0, clock="lockstep", plant=plant)
    np.testing.assert_array_equal(runs["none"].q, runs["perfect"].q)
    assert runs["none"].status == runs["perfect"].status
    m = runs["mujoco"]
    assert m.info["plant"] == "mujoco" and m.plant == "mujoco" and runs["none"].info["plant"] == "perfect"
    assert 0 < m.info["tracking_error_rad"]["max"] < 5e-3 and m.info["plant_contact_periods"] == 0
    assert np.max(np.abs(m.q[-1] - m.q[0])) > 0.01  # it moved, on its own dynamics
