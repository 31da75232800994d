"""Results of the polynomial-shape IK and the checks every solver shares.

Every solver's answer is checked independently of the solver with
Pinocchio's forward kinematics before it is reported as a success:

* end-effector error ``|p_tip(q) - p*|`` (m) at most ``ee_tolerance``;
* shape residual ``max_j |Z_j - P(X_j)|`` (m) over every pitch-joint origin
  and the tip, in the arm plane of ``q0``, at most ``shape_tolerance``;
* critical-point residual ``max_i |Z_ci - P(X_ci)|`` (m), same tolerance;
* joint position limits, and ``X_j`` strictly increasing along the chain.

**Critical points off the arm plane.** The curve lives in the vertical arm
plane of the target's azimuth; a critical point is used through its
in-plane coordinates, i.e. projected into that plane (docs/design.md section 2).
Sensed points are off the plane by up to about 0.2 m on the paper's 1 m arm
(the column seen from the side as the base turns). The projection is stated,
not silent: :func:`critical_off_plane` gives the distances, ``planner ik``
prints them, and :func:`validate_inputs` refuses a critical point farther
from the plane than the chain's reach (:data:`OFF_PLANE_TOLERANCE_REACHES`
reaches): no configuration in that plane can come near it, so the
constraint it would impose is meaningless.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner.core.enums import StrEnum
from planner.core.jit import jit
from planner.ik.chain_newton import critical_residual, horner
from planner.model.shape import ConfigurationPolynomial, out_of_plane
from robots.arm import Arm
from planner.core.errors import InvalidSetting, SolverError


class IKReason(StrEnum):
    """Why an IK answer is what it is (:attr:`IKResult.reason`); each member equals its string value."""

    OK = "ok"
    #: the target is farther from the shoulder than the chain's reach
    OUT_OF_REACH = "out_of_reach"
    #: the target is on the base axis: the arm plane is undefined
    ABOVE_BASE = "above_base"
    #: the target is closer to the base axis than the polynomial shape can follow
    TOO_CLOSE_TO_BASE = "too_close_to_base"
    #: the numerical solver did not converge
    SOLVER_FAILED = "solver_failed"
    #: the reference method found no root (degenerate interpolation nodes, no curve through them)
    NO_ROOT = "no_root"
    #: the solver converged but the independent check failed (``IKResult.violations`` says which)
    CONSTRAINT_VIOLATION = "constraint_violation"
    #: the planner found no safe start configuration (:class:`planner.planning.path_planner.PathPlanner`)
    UNREACHABLE = "unreachable"
    #: not solved: the planner froze the arm at this waypoint (:class:`planner.planning.path_planner.PathPlanner`)
    FROZEN = "frozen"


class IKError(SolverError):
    """Raised by :meth:`IKResult.raise_on_failure` for a failed solve."""

    def __init__(self, result: "IKResult"):
        super().__init__(f"IK failed ({result.reason}): {result.message}")
        self.result = result


@dataclass(frozen=True)
class IKResult:
    """Answer of a polynomial-shape IK solve.

    Attributes:
        q: joint configuration, rad (``nq``); the solver's last iterate on failure.
        coefficients: ``(a0, ..., am)`` of the configuration polynomial, lowest order first.
        degree: ``m``.
        success: every check of the module docstring holds.
        message: human-readable outcome.
        reason: an :class:`IKReason`: ``"ok"``, or the failure kind: ``"out_of_reach"``,
            ``"too_close_to_base"``, ``"above_base"``, ``"solver_failed"``,
            ``"no_root"``, ``"constraint_violation"`` (the planner adds ``"unreachable"``
            and ``"frozen"``). It equals its string value.
        ee_error: tip position error, m.
        shape_residual: max vertical distance of a joint origin/tip to the polynomial, m.
        critical_residual: max vertical distance of a critical point to the polynomial, m.
        solve_time: wall time of the solve, s.
        iterations: solver iterations (root-search evaluations for the reference IK).
        violations: failed checks, empty on success.
    """

    q: np.ndarray
    coefficients: np.ndarray
    degree: int
    success: bool
    message: str
    reason: IKReason
    ee_error: float
    shape_residual: float
    critical_residual: float
    solve_time: float
    iterations: int = 0
    violations: tuple[str, ...] = field(default_factory=tuple)

    @property
    def polynomial(self) -> ConfigurationPolynomial:
        return ConfigurationPolynomial(self.coefficients)

    @classmethod
    def success_of(cls, q: np.ndarray, coefficients: np.ndarray, degree: int, message: str, ee_error: float,
                   shape_residual: float, critical_residual: float, solve_time: float,
                   iterations: int) -> "IKResult":
        """A successful result, built without the frozen dataclass's per-field ``object.__setattr__``.

        Equal to ``IKResult(..., success=True, reason=IKReason.OK, violations=())``
        (the dataclass validates nothing); a control loop builds one per
        step, where the generated ``__init__`` costs a few microseconds.
        """
        r = object.__new__(cls)
        r.__dict__.update(q=q, coefficients=coefficients, degree=degree, success=True, message=message,
                          reason=IKReason.OK, ee_error=ee_error, shape_residual=shape_residual, critical_residual=critical_residual,
                          solve_time=solve_time, iterations=iterations, violations=())
        return r

    def raise_on_failure(self) -> "IKResult":
        if not self.success:
            raise IKError(self)
        return self


def failure(arm: Arm, degree: int, reason: IKReason | str, message: str, q: np.ndarray | None = None,
            solve_time: float = 0.0) -> IKResult:
    """An unsuccessful result that carries no configuration worth using.

    ``reason``: an :class:`IKReason` or its value (ValueError for any other string).
    """
    reason = IKReason(reason)
    return IKResult(
        q=np.full(arm.nq, np.nan) if q is None else np.asarray(q, dtype=float),
        coefficients=np.full(degree + 1, np.nan),
        degree=degree,
        success=False,
        message=message,
        reason=reason,
        ee_error=float("inf"),
        shape_residual=float("inf"),
        critical_residual=float("inf"),
        solve_time=solve_time,
        violations=(reason,),
    )


#: Largest distance of a critical point from the arm plane, in units of the chain's reach.
OFF_PLANE_TOLERANCE_REACHES = 1.0


def critical_off_plane(target, critical_points) -> np.ndarray:
    """Signed distances (m) of critical points ``(k, 3)`` from the arm plane of ``target``'s azimuth."""
    t = np.asarray(target, dtype=float)
    c = np.asarray(critical_points, dtype=float).reshape(-1, 3)
    return out_of_plane(c, float(np.arctan2(t[1], t[0])))


def _finite(a: np.ndarray) -> bool:
    """Every entry finite (``math.isfinite`` over the values: for the few numbers of an IK call this
    is several times cheaper than a NumPy ufunc and its reduction)."""
    return all(map(math.isfinite, a.ravel().tolist()))


def validate_inputs(arm: Arm, target, critical_points, q_init, n_critical: int | None = None):
    """Check shapes and finiteness; returns ``(target (3,), critical (k, 3), q_init or None)``.

    Raises:
        ValueError: wrong shapes, NaN or inf, a critical-point count the
            solver was not built for, or a critical point farther than
            ``OFF_PLANE_TOLERANCE_REACHES * arm.reach`` (m) from the arm plane
            of the target (see the module docstring).
    """
    if not arm.is_planar_chain:
        raise InvalidSetting(f"polynomial-shape IK needs an N-link planar arm, got {arm.name}")
    t = np.asarray(target, dtype=float)
    if t.shape != (3,):
        raise InvalidSetting(f"target must have shape (3,), got {t.shape}")
    if not _finite(t):
        raise InvalidSetting(f"target must be finite, got {t}")
    if critical_points is None or (isinstance(critical_points, (tuple, list)) and not critical_points):
        c = np.zeros((0, 3))
    else:
        c = np.asarray(critical_points, dtype=float)
        c = c.reshape(-1, 3) if c.size else np.zeros((0, 3))
        if c.ndim != 2 or c.shape[1] != 3:
            raise InvalidSetting(f"critical_points must have shape (k, 3), got {c.shape}")
        if not _finite(c):
            raise InvalidSetting("critical points must be finite")
    if n_critical is not None and c.shape[0] != n_critical:
        raise InvalidSetting(f"this solver was built for {n_critical} critical point(s), got {c.shape[0]}")
    if len(c) and np.hypot(t[0], t[1]) >= 1e-9:  # on the base axis the plane is undefined (reachability says so)
        off = np.abs(critical_off_plane(t, c))
        limit = OFF_PLANE_TOLERANCE_REACHES * arm.reach
        if np.max(off) > limit:
            i = int(np.argmax(off))
            raise InvalidSetting(f"critical point {i} {c[i].tolist()} is {off[i]:.4g} m from the arm plane of the target, "
                             f"more than the reach {limit:.4g} m: it cannot constrain the arm")
    qi = None
    if q_init is not None:
        qi = np.asarray(q_init, dtype=float)
        if qi.shape != (arm.nq,):
            raise InvalidSetting(f"q_init must have shape ({arm.nq},), got {qi.shape}")
        if not _finite(qi):
            raise InvalidSetting("q_init must be finite")
    return t, c, qi


def reachability(arm: Arm, target: np.ndarray, min_radius: float,
                 reach: float | None = None) -> tuple[IKReason, str] | None:
    """``(reason, message)`` when the target cannot be reached by a polynomial shape, else None.

    * on the base axis (horizontal distance below 1e-9 m): the arm plane is undefined;
    * farther from the shoulder than the chain's reach;
    * horizontal distance below ``min_radius`` (m): the graph ``Z(X)`` would
      have to be steeper than the chain can follow.

    ``reach`` (m) defaults to ``arm.reach``; a solver called in a loop passes it precomputed.
    """
    x, y, z = np.asarray(target, dtype=float).tolist()
    rho = math.hypot(x, y)
    dist = math.hypot(x, y, z - arm.shoulder_height)
    if rho < 1e-9:
        where = "above" if target[2] >= arm.shoulder_height else "below"
        return IKReason.ABOVE_BASE, (f"target is straight {where} the base (horizontal distance {rho:.3g} m): "
                              "the arm plane is undefined")
    reach = arm.reach if reach is None else reach
    if dist > reach * (1 + 1e-12):
        return IKReason.OUT_OF_REACH, f"target is out of reach: {dist:.4f} m from the shoulder, reach {reach:.4f} m"
    if rho < min_radius:
        return IKReason.TOO_CLOSE_TO_BASE, (f"target is too close to the base: horizontal distance {rho:.4f} m "
                                     f"< minimum {min_radius:.4f} m")
    return None


@jit
def solution_residuals(pts, q, coef, target, crit, h, lo, hi, limit_tol):
    """The residuals of :func:`check_solution` in one compiled pass over Pinocchio's chain points ``pts``
    (N+1, 3), m: ``(ee_error, shape_residual, critical_residual, plane_error, joints outside the limits,
    X strictly increasing)``. In the plane of ``q0 = q[0]``: ``X = cos q0 x + sin q0 y``, ``Z = z - h``, the
    residual ``Z - P(X)`` (:func:`planner.ik.chain_newton.horner`, coefficients lowest first), the plane error ``|-sin q0 x + cos q0 y|``."""
    c0 = math.cos(q[0])
    s0 = math.sin(q[0])
    n = pts.shape[0]
    ee = math.sqrt((pts[n - 1, 0] - target[0]) ** 2 + (pts[n - 1, 1] - target[1]) ** 2
                   + (pts[n - 1, 2] - target[2]) ** 2)
    shape = 0.0
    plane = 0.0
    increasing = True
    xprev = 0.0
    for j in range(n):
        x = c0 * pts[j, 0] + s0 * pts[j, 1]
        p, _ = horner(coef, x)
        shape = max(shape, abs(pts[j, 2] - h - p))
        plane = max(plane, abs(-s0 * pts[j, 0] + c0 * pts[j, 1]))
        if j > 0 and not (x - xprev > 0.0):
            increasing = False
        xprev = x
    crit_res = critical_residual(coef, crit, c0, s0, h)
    bad = 0
    for j in range(q.shape[0]):
        if q[j] < lo[j] - limit_tol or q[j] > hi[j] + limit_tol:
            bad += 1
    return ee, shape, crit_res, plane, bad, increasing


def check_solution(arm: Arm, q: np.ndarray, coefficients: np.ndarray, target: np.ndarray,
                   critical: np.ndarray, *, ee_tolerance: float, shape_tolerance: float,
                   limit_tolerance: float = 1e-9,
                   pts: np.ndarray | None = None) -> tuple[float, float, float, tuple[str, ...]]:
    """Independent Pinocchio check of a candidate; returns ``(ee_error, shape_residual, critical_residual, violations)``.

    ``pts`` (N+1, 3), m: the chain points of ``q`` when the caller has them from Pinocchio already
    (:meth:`robots.arm.Arm.chain_points`)."""
    poly = ConfigurationPolynomial(coefficients)  # refuses non-finite coefficients
    q = np.ascontiguousarray(q, dtype=float)
    pts = arm.chain_points(q) if pts is None else pts
    crit = np.ascontiguousarray(np.asarray(critical, dtype=float).reshape(-1, 3))
    lo, hi = arm.limits.lower, arm.limits.upper
    ee_error, shape_res, crit_res, plane_err, bad, increasing = solution_residuals(
        pts, q, poly.coefficients, np.asarray(target, dtype=float), crit, float(arm.shoulder_height), lo, hi,
        float(limit_tolerance))
    if not (ee_error <= ee_tolerance and shape_res <= shape_tolerance and crit_res <= shape_tolerance
            and plane_err <= shape_tolerance and bad == 0 and increasing):
        return ee_error, shape_res, crit_res, _violations(q, lo, hi, limit_tolerance, ee_error, shape_res, crit_res,
                                                          plane_err, increasing, ee_tolerance, shape_tolerance)
    return ee_error, shape_res, crit_res, ()


def _violations(q, lo, hi, limit_tolerance, ee_error, shape_res, crit_res, plane_err, increasing, ee_tolerance,
                shape_tolerance) -> tuple[str, ...]:
    """The words of :func:`check_solution`'s violations (NaN residuals are violations)."""
    v: list[str] = []
    if not ee_error <= ee_tolerance:
        v.append(f"end-effector error {ee_error:.3g} m > {ee_tolerance:g} m")
    if not shape_res <= shape_tolerance:
        v.append(f"shape residual {shape_res:.3g} m > {shape_tolerance:g} m")
    if not crit_res <= shape_tolerance:
        v.append(f"critical-point residual {crit_res:.3g} m > {shape_tolerance:g} m")
    if not plane_err <= shape_tolerance:
        v.append(f"chain leaves the arm plane by {plane_err:.3g} m")
    bad = np.where((q < lo - limit_tolerance) | (q > hi + limit_tolerance))[0]
    for j in bad:
        v.append(f"joint {j} at {q[j]:.4f} rad outside [{lo[j]:.4f}, {hi[j]:.4f}]")
    if not increasing:
        v.append("joint X coordinates are not strictly increasing along the chain")
    return tuple(v)
