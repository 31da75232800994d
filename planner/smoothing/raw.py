"""``raw``: the IK waypoints streamed at their nominal time step, the reference with its spikes.

Representation (what a position-controlled servo stream through the
waypoints does): the C2 cubic spline ``q(t)`` through ``(t_i, q_i)`` with
clamped ends ``qd(t_0) = qd(t_{M-1}) = 0`` (the arm starts and ends at rest,
like every other method). ``qd, qdd, qddd`` are its exact derivatives
(``qddd`` is piecewise constant, rad/s^3). A joint jump ``Dq`` over one
nominal step ``dt`` therefore shows as a velocity of order ``Dq/dt``, an
acceleration of order ``Dq/dt^2`` and a jerk of order ``Dq/dt^3``; the
spline also rings (overshoots) for a few steps either side of a jump, which
is part of what such a stream does to the joints.

A linear interpolation was not chosen because its acceleration is a train of
Dirac impulses whose sampled peak depends only on the sampling step, not on
the motion; the cubic spline's peaks are properties of the waypoint timing.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.interpolate import CubicSpline

from planner.model.trajectory import Trajectory, Waypoints
from robots.arm import JointLimits
from planner.core.errors import InvalidSetting


def check_inputs(waypoints: Waypoints, limits: JointLimits, dt_sample: float) -> None:
    """Raise ValueError unless the waypoints, the limits and ``dt_sample`` fit together."""
    if not isinstance(waypoints, Waypoints):
        raise InvalidSetting(f"waypoints must be a planner.model.trajectory.Waypoints, got {type(waypoints).__name__}")
    if len(limits.velocity) != waypoints.nq:
        raise InvalidSetting(f"limits have {len(limits.velocity)} joints but the waypoints have {waypoints.nq}")
    if not (np.isfinite(dt_sample) and dt_sample > 0):
        raise InvalidSetting(f"dt_sample must be positive, got {dt_sample}")
    if dt_sample > waypoints.dt:
        raise InvalidSetting(f"dt_sample ({dt_sample} s) must not exceed the nominal step ({waypoints.dt} s)")


def reject_options(method: str, options: dict) -> None:
    if options:
        raise InvalidSetting(f"{method}: unknown option(s) {sorted(options)}")


#: end conditions of :func:`servo_spline`: at rest (clamped) or free (not-a-knot)
ENDS = {"rest": "clamped", "free": "not-a-knot"}


def servo_spline(times: np.ndarray, q: np.ndarray, ends: str = "rest") -> CubicSpline:
    """The C2 cubic spline through ``(times_i, q_i)``; ``ends="rest"``: zero velocity at both ends.

    ``ends="free"`` uses not-a-knot ends instead: no start/stop acceleration
    spike, but the stream then starts and stops at a non-zero velocity.
    """
    if ends not in ENDS:
        raise InvalidSetting(f"ends must be one of {sorted(ENDS)}, got {ends!r}")
    return CubicSpline(np.asarray(times, dtype=float), np.asarray(q, dtype=float), axis=0,
                       bc_type=ENDS[ends], extrapolate=False)


def smooth(waypoints: Waypoints, limits: JointLimits, *, dt_sample: float = 1e-3, ends: str = "rest",
           **options) -> Trajectory:
    """The waypoints at their nominal times through :func:`servo_spline`, sampled every ``dt_sample`` s.

    ``limits`` are not used to shape the motion (only checked for size):
    this is the unsmoothed reference. With the default ``ends="rest"`` the
    first and last nominal steps also show a start/stop acceleration of
    order ``v_stream / dt`` (the base joint, typically).
    """
    check_inputs(waypoints, limits, dt_sample)
    reject_options("raw", options)
    start = time.perf_counter()
    pp = servo_spline(waypoints.t, waypoints.q, ends)
    elapsed = time.perf_counter() - start
    return Trajectory.from_ppoly(pp, dt_sample, method="raw", compute_time_s=elapsed,
                                 info={"nominal_dt_s": waypoints.dt, "n_waypoints": waypoints.n, "ends": ends})
