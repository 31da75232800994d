"""``toppra``: time-optimal path parameterisation (TOPP-RA) of the waypoint path.

Geometric path. The waypoints are joined by the cubic spline ``q(s)``
(``toppra.SplineInterpolator``, not-a-knot ends) over a path parameter that
is the cumulative, velocity-limit-weighted chord length

    s_0 = 0,   s_i = s_{i-1} + || (q_i - q_{i-1}) / v_max ||_2     (unit: s at full speed)

(chord-length parameterisation keeps a cubic spline from ringing badly
after a joint jump, where a uniform parameter would make it overshoot).

Time parameterisation. TOPP-RA finds the fastest ``s(t)``, from rest to
rest, such that at every gridpoint ``s_g``

    |q'(s) sd| <= f v_max,     |q'(s) sdd + q''(s) sd^2| <= f a_max,

with ``f <= 1`` a safety factor, and, given the ``arm``, the joint torques of Pinocchio's inverse dynamics

    |RNEA(q(s), q'(s) sd, q'(s) sdd + q''(s) sd^2)| <= f tau_max                         (N m)

(``tau_max``: the URDF's efforts, or ``torque_limit``; toppra's ``JointTorqueConstraint``, collocated at the
gridpoints). ``toppra``'s ``ParametrizeSpline`` then
fits a C2 cubic spline in time through the gridpoint positions; that spline
(a ``PPoly``) is kept as the trajectory's exact representation, so
``qd, qdd`` and the jerk ``qddd`` (piecewise constant, rad/s^3) are its
exact derivatives. The limits are imposed at gridpoints only, so between
them the samples may exceed the limits slightly: every sample on the
``dt_sample`` grid is checked, and on a violation the problem is solved
again with ``f`` reduced by the violation ratio (times 0.98) and 1.5 times
as many gridpoints, up to ``max_attempts`` times (then RuntimeError).

**Why it is not jerk-limited.** TOPP-RA's unknowns are the squared path speed ``x = sd^2`` at the gridpoints
and its slope ``u = sdd``; velocity, acceleration and torque are linear in ``(x, u)`` at a gridpoint, which
is what makes the problem a sequence of small LPs, solved forwards and backwards once. The jerk involves the
derivative of ``sdd`` along the path, a third state the method does not have: a time-optimal solution is
bang-bang in ``sdd`` and switches between its bounds from one gridpoint to the next. So the acceleration,
and with it the torque (``M(q) qdd + ...``), may jump at every switch, and the torque *rate* is limited
only by the grid spacing; the time spline through the gridpoints smooths the jumps into large finite jerks.
Bounding the torque (``arm``) caps the torque's size, not its rate. A jerk-limited retiming needs a
third-order method (``ruckig``, ``trajopt``).
"""

from __future__ import annotations

import contextlib
import logging
import math
import time

import numpy as np
import pinocchio as pin
from scipy.interpolate import PPoly
import toppra  # the toppra package (absolute import; this module is planner.smoothing.toppra)
import toppra.algorithm
import toppra.constraint

from planner.smoothing.raw import check_inputs, reject_options
from planner.model.trajectory import Trajectory, Waypoints
from robots.arm import JointLimits
from planner.core.errors import InvalidSetting, SolverError

#: relative tolerance of the sample check
LIMIT_RTOL = 1e-9


@contextlib.contextmanager
def quiet_toppra(level: int = logging.ERROR):
    """Within the block, toppra logs only at ``level`` and above, unless the application set the level of
    the ``toppra`` logger itself; the level is restored on exit.

    toppra warns about every numerical hiccup of a solve (an uncontrollable grid point, a retried forward
    pass) that :func:`smooth` handles itself (it re-solves, or raises with toppra's return code). Nothing is
    changed at import: an application that wants toppra's messages sets ``logging.getLogger("toppra")``'s
    level, and this leaves it alone.
    """
    logger = logging.getLogger("toppra")
    if logger.level != logging.NOTSET:
        yield
        return
    logger.setLevel(level)
    try:
        yield
    finally:
        logger.setLevel(logging.NOTSET)


def path_parameter(q: np.ndarray, vmax: np.ndarray) -> np.ndarray:
    """Cumulative weighted chord length ``s_i`` (see module docstring), strictly increasing."""
    steps = np.linalg.norm(np.diff(q, axis=0) / vmax[None, :], axis=1)
    floor = 1e-9 * max(float(np.sum(steps)), 1e-9)
    return np.concatenate([[0.0], np.cumsum(np.maximum(steps, floor))])


def gridpoints_on(ss: np.ndarray, n: int) -> np.ndarray:
    """About ``n`` gridpoints: every waypoint parameter, each waypoint interval split evenly.

    Interval ``i`` gets ``max(1, round(n ds_i / s_end))`` equal sub-intervals, so
    no two gridpoints are much closer than the interval they split (a union of
    a uniform grid with the waypoints would create near-duplicates, and the
    time spline through near-duplicate gridpoints has huge jerk).
    """
    ds = np.diff(ss)
    parts = np.maximum(1, np.round(n * ds / ss[-1]).astype(int))
    pieces = [ss[i] + ds[i] * np.arange(parts[i]) / parts[i] for i in range(len(ds))]
    return np.concatenate(pieces + [ss[-1:]])


def _torque_bound(arm, torque_limit, nq: int) -> np.ndarray | None:
    """``tau_max`` (N m) per joint, or None without an arm."""
    if arm is None:
        if torque_limit is not None:
            raise InvalidSetting("toppra: torque_limit needs the arm (its inverse dynamics)")
        return None
    tmax = np.asarray(arm.model.effortLimit if torque_limit is None else torque_limit, float)
    if tmax.shape != (nq,) or not np.all(np.isfinite(tmax)) or not np.all(tmax > 0):
        raise InvalidSetting(f"toppra: torque limits must be {nq} positive finite values in N m, got {tmax!r}")
    return tmax


def smooth(
    waypoints: Waypoints,
    limits: JointLimits,
    *,
    dt_sample: float = 1e-3,
    gridpoints: int | None = None,
    safety: float = 0.98,
    max_attempts: int = 8,
    arm=None,
    torque_limit: np.ndarray | None = None,
    **options,
) -> Trajectory:
    """Time-optimal retiming of the waypoint path (see module docstring).

    Args:
        gridpoints: about how many TOPP-RA gridpoints (default ``max(4 M, 200)``),
            see :func:`gridpoints_on`; the waypoints' own parameters are always included.
        safety: initial factor ``f`` on the velocity and acceleration limits.
        max_attempts: solves before giving up.
        arm: the arm (:class:`robots.arm.Arm`): with it the joint torques are bounded too (module docstring).
        torque_limit: per-joint torque bound, N m (default: the arm's efforts; needs ``arm``).

    ``info``: ``gridpoints``, ``safety_factor`` (the one that passed),
    ``attempts``, ``nominal_duration_s``, ``added_time_s`` (negative when
    faster than the nominal stream), ``peak_velocity_ratio``,
    ``peak_acceleration_ratio`` and, with an ``arm``, ``torque_limited`` and ``peak_torque_ratio`` (largest
    ``|tau_j| / tau_max_j`` over the samples, RNEA).
    """
    check_inputs(waypoints, limits, dt_sample)
    reject_options("toppra", options)
    if not 0 < safety <= 1:
        raise InvalidSetting(f"safety must lie in (0, 1], got {safety}")
    start = time.perf_counter()
    vmax = np.asarray(limits.velocity, dtype=float)
    amax = np.asarray(limits.acceleration, dtype=float)
    ss = path_parameter(waypoints.q, vmax)
    path = toppra.SplineInterpolator(ss, waypoints.q)
    n_grid = int(gridpoints) if gridpoints is not None else max(4 * waypoints.n, 200)
    if n_grid < 2:
        raise InvalidSetting("gridpoints must be >= 2")
    tmax = _torque_bound(arm, torque_limit, waypoints.q.shape[1])
    inv_dyn = None
    if tmax is not None:
        data = arm.model.createData()

        def inv_dyn(q, qd, qdd):
            return np.array(pin.rnea(arm.model, data, np.asarray(q, float), np.asarray(qd, float),
                                     np.asarray(qdd, float)))

    factor = float(safety)
    tr = math.nan
    for attempt in range(1, max_attempts + 1):
        grid = gridpoints_on(ss, n_grid)
        constraints = [
            toppra.constraint.JointVelocityConstraint(np.column_stack([-factor * vmax, factor * vmax])),
            toppra.constraint.JointAccelerationConstraint(np.column_stack([-factor * amax, factor * amax])),
        ]
        if inv_dyn is not None:
            constraints.append(toppra.constraint.JointTorqueConstraint(
                inv_dyn, np.column_stack([-factor * tmax, factor * tmax]), np.zeros(len(tmax))))
        with quiet_toppra():
            instance = toppra.algorithm.TOPPRA(constraints, path, gridpoints=grid, parametrizer="ParametrizeSpline")
            out = instance.compute_trajectory(0.0, 0.0)
        if out is None:
            raise SolverError(f"toppra: parameterisation failed ({instance.problem_data.return_code})")
        pp = out.cspl
        traj = Trajectory.from_ppoly(pp, dt_sample, method="toppra")
        vr = float(np.max(np.abs(traj.qd) / vmax))
        ar = float(np.max(np.abs(traj.qdd) / amax))
        if tmax is not None:
            tau = np.array([inv_dyn(q, qd, qdd) for q, qd, qdd in zip(traj.q, traj.qd, traj.qdd)])
            tr = float(np.max(np.abs(tau) / tmax))
        worst = max(vr, ar, tr if tmax is not None else 0.0)
        if worst <= 1 + LIMIT_RTOL:
            break
        factor *= 0.98 / worst
        n_grid = int(np.ceil(1.5 * n_grid))
    else:
        raise SolverError(
            f"toppra: samples still exceed the limits after {max_attempts} attempts "
            f"(velocity x{vr:.4g}, acceleration x{ar:.4g}, torque x{tr:.4g})"
        )
    elapsed = time.perf_counter() - start
    nominal = float(waypoints.t[-1] - waypoints.t[0])
    # toppra's time starts at 0: shift to the waypoints' first time stamp
    pp = PPoly(pp.c, pp.x + waypoints.t[0], extrapolate=False)
    t = traj.t + waypoints.t[0]
    info = {
        "gridpoints": len(grid),
        "safety_factor": factor,
        "attempts": attempt,
        "nominal_duration_s": nominal,
        "added_time_s": traj.duration - nominal,
        "peak_velocity_ratio": vr,
        "peak_acceleration_ratio": ar,
        "torque_limited": tmax is not None,
    }
    if tmax is not None:
        info["peak_torque_ratio"] = tr
    return Trajectory(t=t, q=traj.q, qd=traj.qd, qdd=traj.qdd, qddd=traj.qddd, method="toppra",
                      compute_time_s=elapsed, info=info, pp=pp)
