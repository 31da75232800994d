"""Synthetic IK waypoints like the paper's Fig. 6 for robots.nlink_arm(4).

The base sweeps the semicircle smoothly (s = q0 from -90 to +90 degrees);
the four pitch joints are constant in R1 and R3 and take other values in
R2 (|s| < 20 degrees, region 1, obstacle azimuth 0), so they jump at the two
transitions.
"""

from __future__ import annotations

import numpy as np

from planner.model.trajectory import Waypoints

Q_FREE = np.array([0.3, 0.4, 0.3, 0.2])
Q_OBSTACLE = np.array([-0.1, 0.8, 0.1, 0.5])


def paper_waypoints(
    jump: np.ndarray | None = None,
    *,
    n: int = 91,
    dt: float = 0.05,
    half_width_deg: float = 20.0,
    wobble: float = 0.1,
) -> Waypoints:
    """Fig. 6-like waypoints; ``jump`` (4,) = R2 pitch values minus R1 values, rad."""
    s = np.linspace(-np.pi / 2, np.pi / 2, n)
    region = np.where(np.abs(s) < np.deg2rad(half_width_deg), 1, 0)
    jump = Q_OBSTACLE - Q_FREE if jump is None else np.asarray(jump, dtype=float)
    q = np.zeros((n, 5))
    q[:, 0] = s
    inside = Q_FREE + jump + wobble * np.sin(s)[:, None]
    q[:, 1:] = np.where(region[:, None] == 1, inside, Q_FREE)
    return Waypoints.uniform(q, dt, s, region, {1: 0.0})


def assert_mean_value_consistent(t, x, xd, slack, label=""):
    """Finite differences of ``x`` agree with ``xd`` by the mean value theorem.

    On each interval the slope ``(x[k+1]-x[k])/h`` is the mean of ``xd``
    over the interval, so it must lie between ``xd[k]`` and ``xd[k+1]``
    whenever xd is monotone there (this includes a jump of xd). Where xd has
    an extremum inside the interval, the mean can exceed both ends by at most
    ``h L / 4`` with ``L`` the bound of xd's own rate: that is ``slack``.
    """
    slope = np.diff(x, axis=0) / np.diff(t)[:, None]
    lo = np.minimum(xd[:-1], xd[1:])
    hi = np.maximum(xd[:-1], xd[1:])
    excess = np.maximum(lo - slope, slope - hi)
    scale = max(float(np.max(np.abs(xd))), 1e-12)
    tol = slack + 1e-9 * scale
    assert np.max(excess) <= tol, f"{label}: excess {np.max(excess):.3g} > tolerance {tol:.3g}"


def assert_trajectory_consistent(traj):
    """q/qd, qd/qdd, qdd/qddd pairwise (see :func:`assert_mean_value_consistent`).

    Slack for (x, xd): ``h max|xdd| / 4`` with xdd the next derivative
    (+ 1e-9 relative); for (qdd, qddd), whose jerk is piecewise constant
    or a per-interval mean, no slack beyond 1e-9 relative.
    """
    h = float(np.max(np.diff(traj.t)))
    lip = 1.000001 * h / 4
    assert_mean_value_consistent(traj.t, traj.q, traj.qd, lip * np.max(np.abs(traj.qdd)), f"{traj.method} q/qd")
    assert_mean_value_consistent(traj.t, traj.qd, traj.qdd, lip * np.max(np.abs(traj.qddd)), f"{traj.method} qd/qdd")
    assert_mean_value_consistent(traj.t, traj.qdd, traj.qddd, 0.0, f"{traj.method} qdd/qddd")
