import numpy as np
import pinocchio as pin
import pytest

import robots
from robots.arm import JointLimits


def test_default_arm_is_the_papers():
    arm = robots.nlink_arm()
    assert arm.n_links == 4 and arm.nq == 5
    np.testing.assert_allclose(arm.link_lengths, 0.25)
    assert arm.reach == pytest.approx(1.0)
    assert [arm.model.names[j] for j in range(1, arm.model.njoints)] == ["base_yaw", "pitch_1", "pitch_2", "pitch_3", "pitch_4"]
    assert arm.model.existFrame("tip")
    # stretched arm: horizontal along +X at the shoulder height
    pts = arm.chain_points(np.zeros(5))
    np.testing.assert_allclose(pts[:, 0], [0, 0.25, 0.5, 0.75, 1.0], atol=1e-15)
    np.testing.assert_allclose(pts[:, 2], arm.shoulder_height)
    assert len(arm.collision_model.geometryObjects) == 4
    assert "<robot" in arm.urdf and "pitch_4" in arm.urdf


def test_base_turns_about_vertical_and_pitch_lowers_link():
    arm = robots.nlink_arm(3)
    q = np.zeros(arm.nq)
    q[0] = np.pi / 2
    np.testing.assert_allclose(arm.tip_position(q), [0, 0.75, arm.shoulder_height], atol=1e-12)
    q = np.zeros(arm.nq)
    q[1] = 0.3  # positive pitch turns the link down
    assert arm.chain_points(q)[1, 2] < arm.shoulder_height


def test_masses_inertias_and_limits_are_physical():
    arm = robots.nlink_arm(4, link_mass_per_m=2.0)
    for j in range(2, arm.model.njoints):
        I = arm.model.inertias[j]
        assert I.mass == pytest.approx(0.5)
        assert I.lever[0] == pytest.approx(0.125)
        # rod inertia about its centre across the rod: m L^2 / 12
        assert I.inertia[1, 1] == pytest.approx(0.5 * 0.25**2 / 12)
    lim = arm.limits
    assert np.all(lim.velocity > 0) and np.all(lim.acceleration > 0) and np.all(lim.jerk > 0)
    # effort of each pitch joint above the static torque holding the stretched arm
    q = np.zeros(arm.nq)
    tau = pin.rnea(arm.model, arm.data, q, np.zeros(arm.nv), np.zeros(arm.nv))
    assert np.all(np.abs(tau[1:]) < lim.effort[1:])


def test_link_lengths_per_link_and_64_links():
    arm = robots.nlink_arm(3, link_lengths=[0.3, 0.2, 0.1])
    np.testing.assert_allclose(arm.tip_position(np.zeros(4))[0], 0.6)
    big = robots.nlink_arm(64)
    assert big.nq == 65 and len(big.collision_model.geometryObjects) == 64


def test_sensor_triplet_frames_look_along_their_direction():
    triplets = [robots.SensorTripletFrame("t_up", 2, 0.1, "up"), robots.SensorTripletFrame("t_left", 3, 0.05, "left")]
    arm = robots.nlink_arm(4, triplets=triplets)
    assert set(arm.sensor_frames) == {"t_up", "t_left"}
    q = np.zeros(arm.nq)
    M = arm.frame_placement(q, "t_up")
    np.testing.assert_allclose(M.rotation[:, 0], [0, 0, 1], atol=1e-12)  # +X looks up
    np.testing.assert_allclose(M.translation, [0.35, 0, arm.shoulder_height + arm.link_radius], atol=1e-12)
    M = arm.frame_placement(q, "t_left")
    np.testing.assert_allclose(M.rotation[:, 0], [0, 1, 0], atol=1e-12)


def test_every_layout_names_its_triplets_one_way():
    """tri_<link>_<offset in mm>_<direction>, for the default layout and the coverage layout alike."""
    default = robots.nlink_arm(4)
    assert sorted(default.sensor_frames) == ["tri_1_125_up", "tri_2_125_up", "tri_3_125_up", "tri_4_125_up"]
    layout, _ = robots.coverage_layout([0.25] * 4)
    assert "tri_2_208_left" in {t.name for t in layout}
    for t in [*default.sensor_frames.values(), *layout]:
        assert t.name == robots.triplet_name(t.link, t.offset, t.direction) == f"tri_{t.link}_{round(t.offset * 1000)}_{t.direction}"
    with pytest.raises(ValueError, match="unique"):
        robots.nlink_arm(2, triplets=[robots.SensorTripletFrame.on_link(1, 0.1), robots.SensorTripletFrame.on_link(1, 0.1)])


@pytest.mark.parametrize("kwargs, match", [
    (dict(n_links=0), "n_links"),
    (dict(n_links=3, link_lengths=[0.1, 0.2]), "3 entries"),
    (dict(n_links=2, link_lengths=[0.1, -0.2]), "positive"),
    (dict(n_links=2, triplets=[robots.SensorTripletFrame("x", 5, 0.1)]), "outside"),
    (dict(n_links=2, triplets=[robots.SensorTripletFrame("x", 1, 0.1, "sideways")]), "direction"),
])
def test_bad_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        robots.nlink_arm(**kwargs)


def test_joint_limits_validation():
    with pytest.raises(ValueError, match="lower > upper"):
        JointLimits(np.ones(2), np.zeros(2), np.ones(2), np.ones(2), np.ones(2), np.ones(2))
    with pytest.raises(ValueError, match="length"):
        JointLimits(np.zeros(2), np.ones(2), np.ones(3), np.ones(2), np.ones(2), np.ones(2))


@pytest.mark.parametrize("name", ["panda", "ur5", "kinova"])
def test_catalogue_arms_load(name):
    arm = robots.load(name)
    assert isinstance(arm, robots.Arm)
    assert arm.model.existFrame(arm.tip_frame)
    assert len(arm.collision_model.geometryObjects) > 0
    assert len(arm.limits.velocity) == arm.nv
    assert not arm.is_planar_chain


def test_unknown_catalogue_arm():
    with pytest.raises(KeyError, match="known"):
        robots.load("r2d2")
