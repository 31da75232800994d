"""Symbolic forward kinematics for CasADi, derived from a Pinocchio model.

``pinocchio.casadi`` is not in the PyPI wheels, so the expressions are built
here from the model itself: for every joint ``i`` with parent ``lambda(i)``

    oMi = oM_lambda(i) * jointPlacements[i] * M_J(q_i)

where ``M_J`` is the joint's motion (a rotation ``R_axis(q)`` for revolute
joints, ``(c, s)`` encoded rotations for unbounded revolute joints, a
translation ``axis * q`` for prismatic joints), and every frame ``f`` is

    oMf = oMi[parentJoint(f)] * f.placement.

Pinocchio stays the single source of truth: the only inputs are its joint
placements, joint types and axes and frame placements, and the test suite
checks the result against ``pinocchio.framesForwardKinematics``.
Positions are in m, configurations in the model's units (rad, m).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
import pinocchio as pin
from planner.core.errors import UnknownName

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def _rotation(axis: np.ndarray, c, s) -> ca.SX:
    """Rodrigues' rotation about unit ``axis`` with cos ``c`` and sin ``s``."""
    x, y, z = (float(v) for v in axis)
    t = 1 - c
    return ca.vertcat(
        ca.horzcat(c + x * x * t, x * y * t - z * s, x * z * t + y * s),
        ca.horzcat(y * x * t + z * s, c + y * y * t, y * z * t - x * s),
        ca.horzcat(z * x * t - y * s, z * y * t + x * s, c + z * z * t),
    )


def _axis_rotation(name: str, c, s) -> ca.SX:
    """Exact (no spurious terms) rotation about a principal axis."""
    one, zero = 1, 0
    if name == "X":
        rows = [(one, zero, zero), (zero, c, -s), (zero, s, c)]
    elif name == "Y":
        rows = [(c, zero, s), (zero, one, zero), (-s, zero, c)]
    else:
        rows = [(c, -s, zero), (s, c, zero), (zero, zero, one)]
    return ca.vertcat(*[ca.horzcat(*r) for r in rows])


@dataclass(frozen=True)
class _Placement:
    """An SE3 as CasADi expressions: rotation ``R`` (3x3) and translation ``p`` (3x1)."""

    R: ca.SX
    p: ca.SX

    def __mul__(self, other: "_Placement") -> "_Placement":
        return _Placement(self.R @ other.R, self.p + self.R @ other.p)

    @staticmethod
    def constant(M: pin.SE3) -> "_Placement":
        return _Placement(ca.SX(np.asarray(M.rotation)), ca.SX(np.asarray(M.translation).reshape(3, 1)))

    def act(self, point: np.ndarray) -> ca.SX:
        return self.p + self.R @ ca.SX(np.asarray(point, dtype=float).reshape(3, 1))


def _joint_motion(jmodel, qj: ca.SX) -> _Placement:
    """Placement produced by one joint at its configuration slice ``qj``."""
    kind = jmodel.shortname()
    eye = ca.SX.eye(3)
    zero = ca.SX.zeros(3, 1)
    if kind in ("JointModelRX", "JointModelRY", "JointModelRZ"):
        return _Placement(_axis_rotation(kind[-1], ca.cos(qj[0]), ca.sin(qj[0])), zero)
    if kind in ("JointModelRUBX", "JointModelRUBY", "JointModelRUBZ"):
        # unbounded revolute: q = (cos theta, sin theta)
        return _Placement(_axis_rotation(kind[-1], qj[0], qj[1]), zero)
    if kind == "JointModelRevoluteUnaligned":
        axis = np.asarray(jmodel.extract().axis, dtype=float)
        return _Placement(_rotation(axis, ca.cos(qj[0]), ca.sin(qj[0])), zero)
    if kind == "JointModelRevoluteUnboundedUnaligned":
        axis = np.asarray(jmodel.extract().axis, dtype=float)
        return _Placement(_rotation(axis, qj[0], qj[1]), zero)
    if kind in ("JointModelPX", "JointModelPY", "JointModelPZ"):
        return _Placement(eye, ca.SX(np.array(_AXES[kind[-1]]).reshape(3, 1)) * qj[0])
    if kind == "JointModelPrismaticUnaligned":
        axis = np.asarray(jmodel.extract().axis, dtype=float).reshape(3, 1)
        return _Placement(eye, ca.SX(axis) * qj[0])
    raise NotImplementedError(
        f"symbolic kinematics do not support joint type {kind}; "
        "supported: revolute (aligned, unaligned, unbounded) and prismatic joints"
    )


class SymbolicKinematics:
    """CasADi forward kinematics of a Pinocchio model.

    Build once per model; the ``casadi.Function`` objects are cheap to call
    and can be embedded in NLPs (they accept SX/MX arguments).

    Attributes:
        fk_joints: ``q (nq) -> (3, njoints-1)``: world origins of joints 1..njoints-1, m.
        nq: configuration size.
    """

    def __init__(self, model: pin.Model):
        self.model = model
        self.nq = model.nq
        self.q = ca.SX.sym("q", model.nq)
        self._oMi = self._joint_placements(self.q)
        self._frame_functions: dict[tuple[str, ...], ca.Function] = {}
        origins = ca.horzcat(*[M.p for M in self._oMi[1:]]) if model.njoints > 1 else ca.SX.zeros(3, 0)
        self.fk_joints = ca.Function("fk_joints", [self.q], [origins], ["q"], ["origins"])

    def _joint_placements(self, q: ca.SX) -> list[_Placement]:
        model = self.model
        oMi: list[_Placement] = [_Placement(ca.SX.eye(3), ca.SX.zeros(3, 1))]
        for i in range(1, model.njoints):
            jmodel = model.joints[i]
            qj = q[jmodel.idx_q : jmodel.idx_q + jmodel.nq]
            local = _Placement.constant(model.jointPlacements[i]) * _joint_motion(jmodel, qj)
            oMi.append(oMi[model.parents[i]] * local)
        return oMi

    def joint_placement(self, joint_id: int) -> tuple[ca.SX, ca.SX]:
        """``(R, p)`` expressions of joint ``joint_id`` in terms of :attr:`q`."""
        M = self._oMi[joint_id]
        return M.R, M.p

    def frame_placement(self, name: str) -> tuple[ca.SX, ca.SX]:
        """``(R, p)`` expressions of frame ``name`` in terms of :attr:`q`."""
        if not self.model.existFrame(name):
            raise UnknownName(f"model has no frame {name!r}")
        f = self.model.frames[self.model.getFrameId(name)]
        M = self._oMi[f.parentJoint] * _Placement.constant(f.placement)
        return M.R, M.p

    def frames_function(self, names: Sequence[str]) -> ca.Function:
        """``q -> (3, len(names))`` world positions of the named frames (cached)."""
        key = tuple(names)
        if key not in self._frame_functions:
            cols = [self.frame_placement(n)[1] for n in key]
            self._frame_functions[key] = ca.Function("fk_frames", [self.q], [ca.horzcat(*cols)], ["q"], ["positions"])
        return self._frame_functions[key]

    def frame_pose_function(self, name: str) -> ca.Function:
        """``q -> (R (3x3), p (3x1))`` of frame ``name``."""
        R, p = self.frame_placement(name)
        return ca.Function(f"pose_{name}", [self.q], [R, p], ["q"], ["R", "p"])


def chain_points_function(kin: SymbolicKinematics, tip_frame: str = "tip") -> ca.Function:
    """For the planar N-link arm: ``q -> (3, N+1)`` shoulder, pitch joints and tip, m.

    Column 0 is the shoulder (joint 2 in Pinocchio's numbering: joint 1 is
    the universe-attached base yaw), column N the tip.
    """
    cols = [kin.joint_placement(j)[1] for j in range(2, kin.model.njoints)]
    cols.append(kin.frame_placement(tip_frame)[1])
    return ca.Function("chain_points", [kin.q], [ca.horzcat(*cols)], ["q"], ["points"])
