"""``timestep`` (paper remedy 1): keep the waypoints, lengthen the time steps until the limits hold.

The motion is the same representation as ``raw`` (:func:`~planner.smoothing.raw.servo_spline`,
the clamped C2 cubic spline through the waypoints), but the knot times
``T_0 < ... < T_{M-1}`` are chosen so that every joint keeps
``|qd| <= v_max`` and ``|qdd| <= a_max``. The waypoint sequence is kept:
the spline passes through every IK waypoint.

Peaks are known in closed form. On segment ``i`` (length ``h_i``) a joint is
``q = c0 u^3 + c1 u^2 + c2 u + c3`` for ``u in [0, h_i]``, so

* ``qdd = 6 c0 u + 2 c1`` is linear: its peak is at an end of the segment;
* ``qd = 3 c0 u^2 + 2 c1 u + c2`` is quadratic: its peak is at an end or at
  the vertex ``u* = -c1 / (3 c0)`` (when inside), with value ``c2 - c1^2 / (3 c0)``.

Iteration: with ``r_i = max_j max(|qd|_peak / v_max, sqrt(|qdd|_peak / a_max))``
on segment ``i``, every segment with ``r_i > 1`` is lengthened by the factor
``r_i (1 + growth)`` (a velocity scales with ``1/h``, an acceleration with
``1/h^2``); the spline is refitted, and this repeats. Lengthening a segment
changes its neighbours' curvature too, so a violation spreads the
lengthening over a few steps around a transition. If the local iteration has
not converged after ``max_iter`` rounds, every step is multiplied by
``max_i r_i``: the clamped spline commutes with a uniform time scaling
``t -> c t`` (the scaled spline is again C2, clamped and interpolating, hence
the unique such spline), which divides every velocity by ``c`` and every
acceleration by ``c^2``, so the limits then hold by construction. The sampled
trajectory is finally checked against the limits.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.interpolate import CubicSpline

from planner.smoothing.raw import check_inputs, reject_options, servo_spline
from planner.model.trajectory import Trajectory, Waypoints
from robots.arm import JointLimits
from planner.core.errors import InvalidSetting, SolverError


def segment_peaks(cs: CubicSpline) -> tuple[np.ndarray, np.ndarray]:
    """Exact per-segment peaks ``(max |qd|, max |qdd|)``, each (M-1, nq), of a cubic PPoly."""
    c0, c1, c2 = cs.c[0], cs.c[1], cs.c[2]
    h = np.diff(cs.x)[:, None]
    v_start = np.abs(c2)
    v_end = np.abs(3 * c0 * h**2 + 2 * c1 * h + c2)
    with np.errstate(divide="ignore", invalid="ignore"):
        u_star = np.where(c0 != 0, -c1 / (3 * c0), -1.0)
        v_vertex = np.where((u_star > 0) & (u_star < h), np.abs(c2 - c1**2 / (3 * c0)), 0.0)
    v_peak = np.maximum(np.maximum(v_start, v_end), np.nan_to_num(v_vertex))
    a_peak = np.maximum(np.abs(2 * c1), np.abs(6 * c0 * h + 2 * c1))
    return v_peak, a_peak


def _ratios(cs: CubicSpline, limits: JointLimits) -> np.ndarray:
    v_peak, a_peak = segment_peaks(cs)
    rv = v_peak / np.asarray(limits.velocity)[None, :]
    ra = np.sqrt(a_peak / np.asarray(limits.acceleration)[None, :])
    return np.max(np.maximum(rv, ra), axis=1)


def smooth(
    waypoints: Waypoints,
    limits: JointLimits,
    *,
    dt_sample: float = 1e-3,
    max_iter: int = 300,
    growth: float = 0.02,
    **options,
) -> Trajectory:
    """Retime the waypoints so that the joint velocity and acceleration limits hold.

    Args:
        max_iter: rounds of local lengthening before the uniform fallback.
        growth: extra relative lengthening of a violating segment per round.

    ``info``: ``added_time_s`` (duration minus the nominal duration),
    ``nominal_duration_s``, ``iterations``, ``uniform_fallback`` (bool),
    ``max_step_s``, ``stretched_steps`` (how many steps were lengthened),
    ``peak_velocity_ratio`` and ``peak_acceleration_ratio`` (sampled
    peak / limit, both <= 1).
    """
    check_inputs(waypoints, limits, dt_sample)
    reject_options("timestep", options)
    if max_iter < 0 or growth < 0:
        raise InvalidSetting("max_iter and growth must be >= 0")
    start = time.perf_counter()
    q = waypoints.q
    h_nominal = np.diff(waypoints.t)
    h = h_nominal.copy()
    fallback = False
    iterations = 0
    while True:
        times = waypoints.t[0] + np.concatenate([[0.0], np.cumsum(h)])
        cs = servo_spline(times, q)
        r = _ratios(cs, limits)
        if np.max(r) <= 1.0:
            break
        if iterations >= max_iter:
            # uniform time scaling: provably within the limits (module docstring)
            h = h * np.max(r) * (1 + 1e-12)
            fallback = True
            times = waypoints.t[0] + np.concatenate([[0.0], np.cumsum(h)])
            cs = servo_spline(times, q)
            break
        h = np.where(r > 1.0, h * r * (1.0 + growth), h)
        iterations += 1
    elapsed = time.perf_counter() - start
    nominal = float(waypoints.t[-1] - waypoints.t[0])
    traj = Trajectory.from_ppoly(cs, dt_sample, method="timestep", compute_time_s=elapsed)
    vr = float(np.max(np.abs(traj.qd) / limits.velocity))
    ar = float(np.max(np.abs(traj.qdd) / limits.acceleration))
    if vr > 1 + 1e-9 or ar > 1 + 1e-9:  # cannot happen if the closed-form peaks are right
        raise SolverError(f"timestep: sampled trajectory exceeds the limits (velocity x{vr:.6g}, acceleration x{ar:.6g})")
    info = {
        "nominal_duration_s": nominal,
        "added_time_s": traj.duration - nominal,
        "iterations": iterations,
        "uniform_fallback": fallback,
        "max_step_s": float(np.max(h)),
        "stretched_steps": int(np.sum(h > h_nominal * (1 + 1e-12))),
        "peak_velocity_ratio": vr,
        "peak_acceleration_ratio": ar,
    }
    return Trajectory(t=traj.t, q=traj.q, qd=traj.qd, qdd=traj.qdd, qddd=traj.qddd, method="timestep",
                      compute_time_s=elapsed, info=info, pp=cs)
