"""The structured solver's Pinocchio side: the chain structure it assumes, and the one-pass check of an answer.

:func:`chain_lengths` reads the link lengths ``L_j`` (m) from the Pinocchio
model after checking that the model is the planar chain the Newton kernels
of :mod:`planner.ik.chain_newton` assume. :func:`pinocchio_check` is the
honest check of a candidate ``x = (q, a)``: from one Pinocchio joint-Jacobian
pass at ``q`` it measures the tip error, how far every joint and the tip lie
from the curve ``Z = P(X)``, the critical-point residual, the plane and axis
errors, the joint limits and the smallest ``X`` step, so that Pinocchio, not
the kernels' own arithmetic, decides whether an answer is accepted.
"""

from __future__ import annotations

import math

import numpy as np

from planner.core.errors import InvalidSetting
from planner.ik.chain_buffer import offsets
from planner.ik.chain_newton import critical_residual, horner
from planner.core.jit import jit
from robots.arm import Arm


@jit
def pinocchio_check(J, tip, target, crit, buf):
    """Residuals of the candidate ``x = (q, a)`` in ``buf`` from one Pinocchio pass.

    ``J`` (6, N+1) is Pinocchio's world-frame joint Jacobian ``data.J`` after
    ``computeJointJacobians`` at ``q``: column ``j`` of pitch joint ``j``
    (axis ``w``, origin ``p``) is ``(v, w) = (p x w, w)``. In the plane of
    ``q0 = q[0]``, with ``e_X = (cos q0, sin q0, 0)`` and ``w = (-sin q0,
    cos q0, 0)``, ``p x w = X e_z - z e_X``, so the joint origin is
    ``X = v_z``, ``Z = -v . e_X - h`` (m); the component of ``p`` along the
    axis is not visible in ``J`` (the model's structure, checked by
    :func:`chain_lengths`, has none), the axis directions are. ``tip`` is
    Pinocchio's tip-frame position (m).

    Fills the checks slot of ``buf`` with ``(ee_error, shape_residual,
    critical_residual, plane_error, axis_error, limit_violations, dx_min)``:
    tip error (m); max ``|Z - P(X)|`` over the shoulder, the joints and the
    tip (m); the same over the critical points projected into the plane (m);
    the tip's distance from the plane (m); the largest deviation of a pitch
    axis from the plane normal (1); the number of joints outside ``[lower -
    tol, upper + tol]`` (rad); the smallest ``X_j - X_{j-1}`` (m). Then the
    acceptance flag (slot 19): 1.0 when ``ee_error <= ee_tolerance``, the shape,
    critical and plane errors ``<= shape_tolerance`` (m), the axis error ``<=
    1e-9``, no joint outside its limits and ``dx_min >= delta - 1e-12`` (m).
    """
    nq = J.shape[1]
    n = nq - 1
    o_L, o_lo, o_hi, o_ql, o_x, o_w, total = offsets(n, crit.shape[0])
    x = buf[o_x:o_w]
    coef = x[nq:]
    h = buf[0]
    limit_tol = buf[4]
    c0 = math.cos(x[0])
    s0 = math.sin(x[0])
    ee = math.sqrt((tip[0] - target[0]) ** 2 + (tip[1] - target[1]) ** 2 + (tip[2] - target[2]) ** 2)
    shape = 0.0
    axis = 0.0
    dxmin = math.inf
    xprev = 0.0
    for j in range(1, n + 1):
        xj = J[2, j]
        z = -(c0 * J[0, j] + s0 * J[1, j]) - h
        pv, _ = horner(coef, xj)
        shape = max(shape, abs(z - pv))
        if j > 1:
            dxmin = min(dxmin, xj - xprev)
        xprev = xj
        axis = max(axis, abs(c0 * J[3, j] + s0 * J[4, j]), abs(J[5, j]), abs(-s0 * J[3, j] + c0 * J[4, j] - 1.0))
    xt = c0 * tip[0] + s0 * tip[1]
    zt = tip[2] - h
    pv, _ = horner(coef, xt)
    shape = max(shape, abs(zt - pv))
    dxmin = min(dxmin, xt - xprev)
    plane = abs(-s0 * tip[0] + c0 * tip[1])
    crit_res = critical_residual(coef, crit, c0, s0, h)
    bad = 0
    for j in range(nq):
        if x[j] < buf[o_lo + j] - limit_tol or x[j] > buf[o_hi + j] + limit_tol:
            bad += 1
    buf[9] = ee
    buf[10] = shape
    buf[11] = crit_res
    buf[12] = plane
    buf[13] = axis
    buf[14] = bad
    buf[15] = dxmin
    tol = buf[18]
    accepted = (ee <= buf[17] and shape <= tol and crit_res <= tol and plane <= tol and axis <= 1e-9 and bad == 0
                and dxmin >= buf[3] - 1e-12)
    buf[19] = 1.0 if accepted else 0.0


def chain_lengths(arm: Arm) -> np.ndarray:
    """Link lengths (m) read from the Pinocchio model, after checking the structure the solver assumes.

    The structure: joint 1 revolute about world +Z at the origin; joints
    2..N+1 revolute about their local +Y, the first at ``(0, 0, h)`` with
    ``h = arm.shoulder_height``, each next one at ``(L_j, 0, 0)`` in the
    previous joint's frame without rotation; the tip frame at ``(L_N, 0, 0)``
    on the last joint.

    Raises:
        ValueError: the model is not such a chain.
    """
    model = arm.model
    if not arm.is_planar_chain or model.njoints < 3 or model.nq != model.nv:
        raise InvalidSetting(f"{arm.name} is not a planar N-link chain")
    kinds = [model.joints[i].shortname() for i in range(1, model.njoints)]
    if kinds[0] != "JointModelRZ" or any(k != "JointModelRY" for k in kinds[1:]):
        raise InvalidSetting(f"{arm.name}: joint types {kinds} are not RZ followed by RY")
    eye = np.eye(3)
    M = model.jointPlacements[1]
    if not (np.allclose(M.rotation, eye, atol=1e-14) and np.allclose(M.translation, 0.0, atol=1e-14)):
        raise InvalidSetting("base joint is not at the world origin")
    M = model.jointPlacements[2]
    if not (np.allclose(M.rotation, eye, atol=1e-14)
            and np.allclose(M.translation, [0.0, 0.0, arm.shoulder_height], atol=1e-14)):
        raise InvalidSetting("shoulder is not on the base axis at shoulder_height")
    lengths = []
    for i in range(3, model.njoints):
        if model.parents[i] != i - 1:
            raise InvalidSetting("joints are not a serial chain")
        M = model.jointPlacements[i]
        t = np.asarray(M.translation)
        if not (np.allclose(M.rotation, eye, atol=1e-14) and abs(t[1]) < 1e-14 and abs(t[2]) < 1e-14 and t[0] > 0):
            raise InvalidSetting(f"joint {i} is not placed along the previous link's +X")
        lengths.append(float(t[0]))
    f = model.frames[arm.frame_id(arm.tip_frame)]
    t = np.asarray(f.placement.translation)
    if (f.parentJoint != model.njoints - 1 or not np.allclose(f.placement.rotation, eye, atol=1e-14)
            or abs(t[1]) > 1e-14 or abs(t[2]) > 1e-14 or t[0] <= 0):
        raise InvalidSetting("tip frame is not on the last link's +X")
    lengths.append(float(t[0]))
    L = np.array(lengths)
    if arm.link_lengths is not None and not np.allclose(L, arm.link_lengths, rtol=0, atol=1e-12):
        raise InvalidSetting("arm.link_lengths disagree with the Pinocchio model")
    return L
