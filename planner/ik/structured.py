"""Structured O(N) Newton solver for the square polynomial-shape IK system: the solver class.

:class:`StructuredNewton` is built once per ``(arm, k)`` and solves the
square system of :mod:`planner.ik.polynomial` (``extra_degree = 0``, no
clearance obstacles) by the O(N) Newton iteration on the chain-on-curve form
of :mod:`planner.ik.chain_newton` (the maths, in m and rad), then checks the
answer with one Pinocchio pass (:mod:`planner.ik.chain_check`). Its state is
one flat float64 buffer (:mod:`planner.ik.chain_buffer`), so a solve
allocates nothing but its result.

Two entry points share one compiled kernel, :func:`solve_kernel`:
:meth:`StructuredNewton.solve` (the validating path: a :class:`Candidate`
with the reasons of a rejection) and :meth:`StructuredNewton.solve_admitted`
(the control loop's fast path: :func:`admit_and_solve` runs the admission
checks and the kernel in one compiled call; bit for bit the same answer).

Nothing here minimises the NLP's continuity objective, and the inequalities
(``X_j - X_{j-1} >= delta`` m, joint limits) are only checked. The caller
falls back to the interior-point NLP whenever the sweep breaks down (a
vanishing pivot: a link circle tangent to the curve), the iteration does not
converge, an inequality fails, or the Pinocchio check rejects the answer.

The kernels are compiled with numba when it is importable
(:mod:`planner.core.jit`; ``POLYSHAPE_NO_NUMBA=1`` forces the interpreted
path, identical results, slower).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from planner.ik.chain_buffer import offsets
from planner.ik.chain_check import chain_lengths, pinocchio_check
from planner.ik.chain_newton import (CONVERGED, NOT_ADMITTED, STATUS_TEXT, chain_angles, chain_start, fit_start,
                                     newton_chain)
from planner.core.jit import jit
from robots.arm import Arm


@jit
def solve_kernel(q_start, target, crit, buf):
    """One structured solve: start, Newton, angles, all in one call.

    ``q_start`` (N+1,) rad; ``target`` (3,) and ``crit`` (k, 3) world, m;
    ``buf`` the flat buffer (layout above). Writes ``x = (q, a)`` and
    ``info = (status, iterations, residual, dx_min)`` into ``buf``. When
    ``q_start`` equals the last converged ``q`` exactly, its chain (still in
    the work area) is reused instead of recomputed.
    """
    n = (q_start.shape[0] - 1)
    K = crit.shape[0] + 2
    o_L, o_lo, o_hi, o_ql, o_x, o_w, total = offsets(n, crit.shape[0])
    L = buf[o_L:o_lo]
    q_last = buf[o_ql:o_x]
    x = buf[o_x:o_w]
    h = buf[0]
    o = o_w
    nodes = buf[o:o + 2 * K].reshape((2, K))
    xn, zn = nodes[0], nodes[1]
    o += 2 * K
    family = buf[o:o + 2 * (K + 1)].reshape((2, K + 1))
    I, Nc = family[0], family[1]
    o += 2 * (K + 1)
    work = buf[o:o + K * (K + 1)].reshape((K, K + 1))
    o += K * (K + 1)
    chain = buf[o:o + 6 * (n + 1)].reshape((6, n + 1))  # X, Z, P, dP, Nv, Xt
    X, Z, P, dP, Nv, Xt = chain[0], chain[1], chain[2], chain[3], chain[4], chain[5]
    o += 6 * (n + 1)
    links = buf[o:o + 3 * n].reshape((3, n))  # c, alpha, beta
    c, alpha, beta = links[0], links[1], links[2]
    q0 = math.atan2(target[1], target[0])
    c0 = math.cos(q0)
    s0 = math.sin(q0)
    xstar = c0 * target[0] + s0 * target[1]
    xn[0] = 0.0
    zn[0] = 0.0
    xn[1] = xstar
    zn[1] = target[2] - h
    for i in range(crit.shape[0]):
        xn[2 + i] = c0 * crit[i, 0] + s0 * crit[i, 1]
        zn[2 + i] = crit[i, 2] - h
    same = buf[16] == 1.0
    if same:
        for j in range(1, n + 1):
            if q_start[j] != q_last[j]:
                same = False
                break
    if same:  # X, Z hold the chain of q_last (Z = P(X) of the last solve): rescale X only
        s = fit_start(xstar, xn, zn, X, Z, I, Nc, work)
    else:
        s = chain_start(q_start, L, xstar, xn, zn, X, Z, I, Nc, work)
    coef = x[n + 1:]
    status, it, s, res = newton_chain(L, xstar, xn, zn, X, s, buf[1], int(buf[2]), I, Nc, work, P, dP, Nv, c,
                                      alpha, beta, Xt, coef)
    dxmin = -math.inf
    buf[16] = 0.0
    if status == CONVERGED:
        dxmin = chain_angles(X, P, q0, x[:n + 1])
        for j in range(n + 1):
            q_last[j] = x[j]
            Z[j] = P[j]
        buf[16] = 1.0
    buf[5] = status
    buf[6] = it
    buf[7] = res
    buf[8] = dxmin


@jit
def admit_and_solve(q_start, target, crit, buf, reach, min_radius, off_plane_limit):
    """:func:`solve_kernel` behind the admission checks of the validating path, in one compiled call.

    Admitted when every entry of ``q_start`` (rad), ``target`` and ``crit``
    (world, m) is finite, the target's horizontal distance is at least
    ``max(min_radius, 1e-9)`` (m), its distance from the shoulder at most
    ``reach (1 + 1e-12)`` (m), and every critical point within
    ``off_plane_limit`` (m) of the target's arm plane: exactly the inputs
    that :func:`planner.ik.result.validate_inputs` accepts and
    :func:`planner.ik.result.reachability` passes. Anything else sets the
    status ``NOT_ADMITTED`` and leaves the chain untouched, so that the
    caller takes the validating path, which raises or explains.
    """
    buf[5] = NOT_ADMITTED
    for j in range(q_start.shape[0]):
        if not math.isfinite(q_start[j]):
            return
    for i in range(3):
        if not math.isfinite(target[i]):
            return
    rho = math.hypot(target[0], target[1])
    if rho < 1e-9 or rho < min_radius:
        return
    dz = target[2] - buf[0]
    if math.sqrt(rho * rho + dz * dz) > reach * (1.0 + 1e-12):
        return
    c0 = target[0] / rho
    s0 = target[1] / rho
    for i in range(crit.shape[0]):
        for j in range(3):
            if not math.isfinite(crit[i, j]):
                return
        if abs(-s0 * crit[i, 0] + c0 * crit[i, 1]) > off_plane_limit:
            return
    solve_kernel(q_start, target, crit, buf)


class Candidate:
    """What a structured solve produced: configuration, coefficients and the Pinocchio check values.

    Attributes: ``x`` = ``(q, a)`` (rad, then the coefficients lowest first),
    ``q`` and ``coefficients`` views of it, ``status`` (a
    :data:`STATUS_TEXT` key), ``iterations`` (Newton steps), ``residual``
    (max link-length error, m), and from the Pinocchio check ``ee_error``,
    ``shape_residual``, ``critical_residual`` (m) and ``problems`` (empty when
    every check passes).
    """

    __slots__ = ("x", "q", "coefficients", "status", "iterations", "residual", "ee_error", "shape_residual",
                 "critical_residual", "problems")

    def __init__(self, x, nq, status, iterations, residual):
        self.x, self.q, self.coefficients = x, x[:nq], x[nq:]
        self.status, self.iterations, self.residual = status, iterations, residual
        self.ee_error = self.shape_residual = self.critical_residual = math.inf
        self.problems: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return self.status == CONVERGED and not self.problems


class BufferSlot:
    """A float attribute of :class:`StructuredNewton` kept in slot ``index`` of its buffer, where the kernels
    read it."""

    def __init__(self, index: int, doc: str):
        self.index, self.__doc__ = index, doc

    def __get__(self, obj, objtype=None):
        return self if obj is None else float(obj._buf[self.index])

    def __set__(self, obj, value: float) -> None:
        obj._buf[self.index] = float(value)


_NDARRAY, _F8, _S1, _S2 = np.ndarray, np.dtype(np.float64), (8,), (24, 8)


class StructuredNewton:
    """Build once per ``(arm, k)``: the O(N) Newton solve of the module docstring and its Pinocchio check.

    Args:
        arm: an N-link planar arm (:func:`robots.nlink_arm`); its structure is
            checked by :func:`chain_lengths`.
        n_critical: number ``k`` of critical points.
        delta: minimum ``X_j - X_{j-1}`` along the chain, m.
        ee_tolerance, shape_tolerance: thresholds of the Pinocchio check, m.
        tol: Newton convergence threshold on the link-length residual, m.
        max_iter: Newton iterations before giving up.
        limit_tolerance: slack on the joint limits in the check, rad.

    Raises:
        ValueError: the arm is not the chain the solver assumes.
    """

    def __init__(self, arm: Arm, n_critical: int, *, delta: float, ee_tolerance: float = 1e-6,
                 shape_tolerance: float = 1e-6, tol: float = 1e-13, max_iter: int = 40,
                 limit_tolerance: float = 1e-9):
        self.arm = arm
        self.L = chain_lengths(arm)
        self.n_critical = int(n_critical)
        self.delta, self.tol, self.max_iter = float(delta), float(tol), int(max_iter)
        self.limit_tolerance = limit_tolerance
        self.h = float(arm.shoulder_height)
        self.nq = len(self.L) + 1
        n = len(self.L)
        o_L, o_lo, o_hi, o_ql, o_x, o_w, total = offsets(n, self.n_critical)
        self._buf = buf = np.zeros(total)
        buf[:5] = (self.h, self.tol, self.max_iter, self.delta, self.limit_tolerance)
        self.ee_tolerance, self.shape_tolerance = ee_tolerance, shape_tolerance
        buf[o_L:o_lo] = self.L
        buf[o_lo:o_hi] = arm.limits.lower
        buf[o_hi:o_ql] = arm.limits.upper
        self._x = buf[o_x:o_w]
        self._q_shape, self._crit_shape = (self.nq,), (self.n_critical, 3)
        self._model = arm.model
        self._data = arm.model.createData()
        self._tip_id = arm.frame_id(arm.tip_frame)
        # compile (numba) once, here, on a stretched chain
        self.solve(np.array([0.7 * self.L.sum(), 0.0, self.h]), np.zeros((self.n_critical, 3)), np.zeros(self.nq))

    def solve(self, target: np.ndarray, crit: np.ndarray, q_start: np.ndarray) -> Candidate:
        """Newton from the chain of ``q_start`` (rad) to ``target`` (3,) through ``crit`` (k, 3), world, m.

        Returns a :class:`Candidate`; ``candidate.ok`` only when Newton
        converged, the inequalities hold and the Pinocchio check passes.
        """
        solve_kernel(q_start, target, crit, self._buf)
        status, it, res, dxmin = self._buf[5:9].tolist()
        cand = Candidate(self._x.copy(), self.nq, int(status), int(it), res)
        if status != CONVERGED:
            cand.problems = (f"structured Newton: {STATUS_TEXT[int(status)]}",)
            return cand
        if dxmin < self.delta:
            cand.problems = (f"structured Newton: X step {dxmin:.3g} m < delta {self.delta:.3g} m",)
            return cand
        return self.check(cand, target, crit)

    def solve_admitted(self, target: np.ndarray, crit: np.ndarray, q_start: np.ndarray, reach: float,
                       min_radius: float, off_plane_limit: float) -> tuple[np.ndarray, float, float, float, int] | None:
        """The whole accepted solve in two compiled calls and one Pinocchio pass, or None.

        For a control loop: ``target`` (3,), ``crit`` (k, 3) and ``q_start``
        (N+1,) must be C-contiguous float64 arrays (else None, at once). The
        inputs go through the admission checks of :func:`admit_and_solve`,
        then the Newton solve and :func:`pinocchio_check`. Returns ``(x,
        ee_error, shape_residual, critical_residual, iterations)`` with ``x =
        (q, a)`` a fresh array, only when every check of :meth:`check` passes;
        None whenever anything is not admitted or rejected (the caller then
        takes the validating path, which solves again and explains).
        """
        # identity and tuple comparisons: a few hundred ns where dtype equality and flags cost microseconds
        if not (type(target) is _NDARRAY and type(crit) is _NDARRAY and type(q_start) is _NDARRAY
                and target.dtype is _F8 and crit.dtype is _F8 and q_start.dtype is _F8
                and target.strides == _S1 and q_start.strides == _S1 and q_start.shape == self._q_shape
                and crit.shape == self._crit_shape and (crit.strides == _S2 or not self.n_critical)):
            return None
        buf = self._buf
        admit_and_solve(q_start, target, crit, buf, reach, min_radius, off_plane_limit)
        if buf[5] != CONVERGED or buf[8] < self.delta:
            return None
        model, data, x = self._model, self._data, self._x
        pin.computeJointJacobians(model, data, x[:self.nq])
        pinocchio_check(data.J, pin.updateFramePlacement(model, data, self._tip_id).translation, target, crit, buf)
        if buf[19] == 1.0:  # accepted (the thresholds of :func:`pinocchio_check`)
            it, _, _, ee, shape, crit_res = buf[6:12].tolist()
            return x.copy(), ee, shape, crit_res, int(it)
        return None

    ee_tolerance = BufferSlot(17, "Largest accepted tip error of the Pinocchio check, m.")
    shape_tolerance = BufferSlot(18, "Largest accepted shape, critical-point and plane error of the Pinocchio check, m.")

    def check(self, cand: Candidate, target: np.ndarray, crit: np.ndarray) -> Candidate:
        """The honest check: one Pinocchio pass at ``cand.q``; fills the residuals and ``problems``."""
        model, data = self._model, self._data
        pin.computeJointJacobians(model, data, cand.q)
        tip = pin.updateFramePlacement(model, data, self._tip_id).translation
        self._x[:] = cand.x
        pinocchio_check(data.J, tip, target, crit, self._buf)
        ee, shape, crit_res, plane, axis, bad, dxmin = self._buf[9:16].tolist()
        cand.ee_error, cand.shape_residual, cand.critical_residual = ee, shape, crit_res
        if self._buf[19] == 1.0:  # accepted
            return cand
        v = []
        if ee > self.ee_tolerance:
            v.append(f"end-effector error {ee:.3g} m > {self.ee_tolerance:g} m")
        if shape > self.shape_tolerance:
            v.append(f"shape residual {shape:.3g} m > {self.shape_tolerance:g} m")
        if crit_res > self.shape_tolerance:
            v.append(f"critical-point residual {crit_res:.3g} m > {self.shape_tolerance:g} m")
        if plane > self.shape_tolerance or axis > 1e-9:
            v.append(f"chain leaves the arm plane (tip {plane:.3g} m, axes {axis:.3g})")
        if bad:
            v.append(f"{int(bad)} joint(s) outside their limits")
        if dxmin < self.delta - 1e-12:
            v.append(f"X step {dxmin:.3g} m < delta {self.delta:.3g} m")
        cand.problems = tuple(v)
        return cand
