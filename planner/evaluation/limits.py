"""Joint-limit checks: the one rule every evaluation applies, offline (a trajectory on a fine grid) and closed
loop (the executed motion, one row per control period).

A sample ``x_kj`` of a limited quantity (velocity rad/s, acceleration rad/s^2, jerk rad/s^3, effort N m) with
limit ``L_j`` violates it when

    |x_kj| > L_j (1 + rtol) + atol

and a position ``q_kj`` (rad) when it leaves ``[lower_j - rtol s_j, upper_j + rtol s_j]`` with
``s_j = max(1, |lower_j|, |upper_j|)`` for finite limits (1 otherwise): the tolerances absorb the rounding of
the integrators and solvers, nothing more. The closed loop has no jerk of its own: it is the finite difference
of the executed acceleration over one period, ``(ddq_{k+1} - ddq_k) / dt``, checked with the looser
:data:`JERK_RTOL` and :data:`JERK_ATOL` that differencing needs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: relative tolerance of the limit checks
LIMIT_RTOL = 1e-6
#: absolute tolerance of the closed loop's velocity and acceleration checks (rad/s, rad/s^2)
LIMIT_ATOL = 1e-9
#: tolerances of the closed loop's finite-difference jerk (relative; rad/s^3)
JERK_RTOL = 1e-3
JERK_ATOL = 1e-6


def exceeds(x: np.ndarray, limit: np.ndarray, rtol: float = LIMIT_RTOL, atol: float = 0.0) -> np.ndarray:
    """Mask of the samples ``x`` ((K, n), or (n,)) above the per-joint ``limit`` (n,): ``|x| > limit (1 + rtol)
    + atol`` (module docstring)."""
    return np.abs(np.asarray(x, float)) > np.asarray(limit, float) * (1 + rtol) + atol


def outside(q: np.ndarray, lower: np.ndarray, upper: np.ndarray, rtol: float = LIMIT_RTOL) -> tuple[np.ndarray, np.ndarray]:
    """Masks ``(below, above)`` of the positions ``q`` ((K, n), rad) outside ``[lower, upper]`` by more than
    ``rtol`` times each joint's span (module docstring)."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    finite = np.isfinite(lower) & np.isfinite(upper)
    span = np.where(finite, np.maximum(1.0, np.maximum(np.abs(np.where(finite, lower, 0.0)),
                                                       np.abs(np.where(finite, upper, 0.0)))), 1.0)
    q = np.asarray(q, float)
    return q < lower - rtol * span, q > upper + rtol * span


def limit_violations(traj, limits, tau: np.ndarray | None = None, rtol: float = LIMIT_RTOL) -> list[str]:
    """One message per joint and limit that ``traj`` (a :class:`planner.model.trajectory.Trajectory`) exceeds
    (:func:`outside`, :func:`exceeds` with ``atol = 0``), e.g. ``"velocity joint 2: 3.1 > 2"``; ``tau`` (K, nv),
    N m, adds the effort limit."""
    out: list[str] = []
    lower, upper = np.asarray(limits.lower, float), np.asarray(limits.upper, float)
    below, above = outside(traj.q, lower, upper, rtol)
    for j in range(traj.nq):
        if np.any(below[:, j]):
            out.append(f"position joint {j}: {traj.q[:, j].min():.6g} < {lower[j]:.6g}")
        if np.any(above[:, j]):
            out.append(f"position joint {j}: {traj.q[:, j].max():.6g} > {upper[j]:.6g}")
    checks = [("velocity", traj.qd, limits.velocity), ("acceleration", traj.qdd, limits.acceleration),
              ("jerk", traj.qddd, limits.jerk)]
    if tau is not None:
        checks.append(("effort", tau, limits.effort))
    for name, x, lim in checks:
        peak = np.max(np.abs(x), axis=0)
        lim = np.asarray(lim, float)
        for j in np.flatnonzero(np.any(exceeds(x, lim, rtol), axis=0)):
            out.append(f"{name} joint {j}: {peak[j]:.6g} > {lim[j]:.6g}")
    return out


@dataclass(frozen=True)
class PeriodLimits:
    """The limit check of an executed motion, one row per control period (module docstring).

    Attributes:
        violated: (T,) periods whose velocity, acceleration or jerk exceeds its limit.
        velocity_ratio, acceleration_ratio, jerk_ratio: the largest ``|x| / L`` over periods and joints
            (0 for no period).
    """

    violated: np.ndarray
    velocity_ratio: float
    acceleration_ratio: float
    jerk_ratio: float


def period_limits(dq: np.ndarray, ddq: np.ndarray, dt, limits) -> PeriodLimits:
    """:class:`PeriodLimits` of the executed velocity ``dq`` and acceleration ``ddq`` ((T, nv), rad/s and
    rad/s^2, one row every ``dt`` s; or ``dt`` a (T - 1,) array: the time from each row to the next, s, for rows
    with a gap between them) against ``limits`` (``velocity``, ``acceleration``, ``jerk``); the jerk of period
    ``k >= 1`` is ``(ddq_k - ddq_{k-1}) / dt`` (``dt[k - 1]``)."""
    dq, ddq = np.asarray(dq, float), np.asarray(ddq, float)
    v_bad = np.any(exceeds(dq, limits.velocity, LIMIT_RTOL, LIMIT_ATOL), axis=1)
    a_bad = np.any(exceeds(ddq, limits.acceleration, LIMIT_RTOL, LIMIT_ATOL), axis=1)
    step = np.asarray(dt, float)
    step = step.reshape(-1, 1) if step.ndim == 1 else step
    jerk = np.diff(ddq, axis=0) / step if len(ddq) > 1 else np.zeros((0, ddq.shape[1] if ddq.ndim == 2 else 0))
    j_bad = np.concatenate([[False], np.any(exceeds(jerk, limits.jerk, JERK_RTOL, JERK_ATOL), axis=1)])[:len(dq)]

    def ratio(x, lim) -> float:
        return float(np.max(np.abs(x) / np.asarray(lim, float))) if len(x) else 0.0

    return PeriodLimits(v_bad | a_bad | j_bad, ratio(dq, limits.velocity), ratio(ddq, limits.acceleration),
                        ratio(jerk, limits.jerk))
