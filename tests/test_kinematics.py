"""CasADi forward kinematics against Pinocchio's own, to 1e-10."""

import numpy as np
import pinocchio as pin
import pytest

import robots
from planner.model.kinematics import SymbolicKinematics, chain_points_function

ARMS = [("nlink", n) for n in (2, 4, 16, 64)] + [("erd", n) for n in ("panda", "ur5", "kinova")]


def _arm(kind, name):
    return robots.nlink_arm(name) if kind == "nlink" else robots.load(name)


@pytest.mark.parametrize("kind, name", ARMS, ids=[str(a[1]) for a in ARMS])
def test_every_frame_and_joint_matches_pinocchio(kind, name):
    arm = _arm(kind, name)
    model = arm.model
    kin = SymbolicKinematics(model)
    names = [f.name for f in model.frames]
    frames = kin.frames_function(names)
    pose = kin.frame_pose_function(arm.tip_frame)
    rng = np.random.default_rng(42)
    for _ in range(20):
        if model.nq == model.nv:
            q = rng.uniform(-np.pi, np.pi, model.nq)
        else:
            q = pin.randomConfiguration(model, -np.pi * np.ones(model.nq), np.pi * np.ones(model.nq))
        pin.framesForwardKinematics(model, arm.data, q)
        ref_frames = np.array([arm.data.oMf[i].translation for i in range(len(names))]).T
        ref_joints = np.array([arm.data.oMi[i].translation for i in range(1, model.njoints)]).T
        np.testing.assert_allclose(np.array(frames(q)), ref_frames, atol=1e-10, rtol=0)
        np.testing.assert_allclose(np.array(kin.fk_joints(q)), ref_joints, atol=1e-10, rtol=0)
        R, p = pose(q)
        M = arm.data.oMf[model.getFrameId(arm.tip_frame)]
        np.testing.assert_allclose(np.array(R), M.rotation, atol=1e-10, rtol=0)
        np.testing.assert_allclose(np.array(p).ravel(), M.translation, atol=1e-10, rtol=0)


def test_chain_points_function_matches_arm_chain_points():
    arm = robots.nlink_arm(8)
    f = chain_points_function(SymbolicKinematics(arm.model))
    q = np.random.default_rng(0).uniform(-1, 1, arm.nq)
    np.testing.assert_allclose(np.array(f(q)).T, arm.chain_points(q), atol=1e-12)


def test_jacobian_matches_pinocchio():
    """The CasADi derivative of the tip position is Pinocchio's frame Jacobian."""
    import casadi as ca

    arm = robots.nlink_arm(6)
    kin = SymbolicKinematics(arm.model)
    _, p = kin.frame_placement("tip")
    J = ca.Function("J", [kin.q], [ca.jacobian(p, kin.q)])
    q = np.random.default_rng(1).uniform(-1, 1, arm.nq)
    fid = arm.model.getFrameId("tip")
    pin.computeJointJacobians(arm.model, arm.data, q)
    pin.framesForwardKinematics(arm.model, arm.data, q)
    Jp = pin.getFrameJacobian(arm.model, arm.data, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
    np.testing.assert_allclose(np.array(J(q)), Jp, atol=1e-10)


def test_unknown_frame():
    kin = SymbolicKinematics(robots.nlink_arm(2).model)
    with pytest.raises(KeyError):
        kin.frame_placement("nope")
