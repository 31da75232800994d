"""``linearise`` (paper remedy 2, eqs. 3-4): piecewise-linear joint profiles inside obstacle regions.

For every contiguous run ``first..last`` of region label ``k > 0`` three
knots are taken from the IK waypoints:

* entry knot ``e = first - 1``: the last waypoint before the run (free-space
  IK at the boundary); ``e = first`` when the run starts the path;
* obstacle knot ``o``: the in-run waypoint whose path parameter is nearest
  ``obstacle_s[k]`` (the obstacle's azimuth; the run's mid-parameter when
  the waypoints give none);
* exit knot ``x = last + 1``: the first waypoint after the run; ``x = last``
  when the run ends the path.

Every joint except the base (whose angle *is* the path parameter) is
replaced on ``first..last`` by the linear interpolation in the path
parameter ``s`` (rad) between the knots:

    theta(s) = theta_e + (theta_o - theta_e) (s - s_e) / (s_o - s_e)     s_e <= s <= s_o
    theta(s) = theta_o + (theta_x - theta_o) (s - s_o) / (s_x - s_o)     s_o <= s <= s_x

Note on the paper's print. Eqs. (3)-(4) read
``theta = (theta_obs - theta_-20)/20 * theta_o + theta_obs`` and
``theta = (theta_20 - theta_obs)/20 * theta_o + theta_obs``. With the
paper's numbers (obstacle at theta_o = 0, region from -20 to +20 degrees)
they are the formulas above: at theta_o = -20 eq. (3) gives
``-(theta_obs - theta_-20) + theta_obs = theta_-20`` and at theta_o = 20
eq. (4) gives ``theta_20``, so the print is consistent for that case (we
checked, against the suspicion of a sign error). They do not generalise as
printed: ``20`` stands for ``s_o - s_e`` (resp. ``s_x - s_o``) and
``theta_o`` for ``s - s_o``; an obstacle azimuth other than 0 or an
asymmetric region needs the general form above, which is what is
implemented (tests check both against each other on the paper's geometry).

The linearised waypoints are then timed like ``raw`` (nominal step, the
clamped cubic spline :func:`~planner.smoothing.raw.servo_spline`).
"""

from __future__ import annotations

import time

import numpy as np

from planner.smoothing.raw import check_inputs, reject_options, servo_spline
from planner.model.trajectory import Trajectory, Waypoints
from robots.arm import JointLimits
from planner.core.errors import InvalidSetting


def region_knots(waypoints: Waypoints) -> list[tuple[int, int, int, tuple[int, ...]]]:
    """``(k, first, last, knots)`` per obstacle run; ``knots`` = sorted unique (entry, obstacle, exit) indices."""
    out = []
    s = waypoints.s
    for k, first, last in waypoints.runs():
        entry = first - 1 if first > 0 else first
        exit_ = last + 1 if last < waypoints.n - 1 else last
        s_obs = waypoints.obstacle_parameter(k, first, last)
        obstacle = first + int(np.argmin(np.abs(s[first : last + 1] - s_obs)))
        out.append((k, first, last, tuple(sorted({entry, obstacle, exit_}))))
    return out


def linearise_profile(waypoints: Waypoints, *, base_joint: int = 0) -> np.ndarray:
    """The linearised joint profile, (M, nq) rad: waypoints.q with every obstacle run replaced.

    Column ``base_joint`` is returned unchanged. Raises ValueError when the
    path parameter is not strictly monotonic between a run's entry and exit
    knots (the interpolation in ``s`` would be ill-defined).
    """
    if not 0 <= base_joint < waypoints.nq:
        raise InvalidSetting(f"base_joint {base_joint} outside 0..{waypoints.nq - 1}")
    q = np.array(waypoints.q, copy=True)
    s = waypoints.s
    joints = [j for j in range(waypoints.nq) if j != base_joint]
    for k, first, last, knots in region_knots(waypoints):
        lo, hi = knots[0], knots[-1]
        ds = np.diff(s[lo : hi + 1])
        if not (np.all(ds > 0) or np.all(ds < 0)):
            raise InvalidSetting(f"region {k} (waypoints {first}..{last}): path parameter is not strictly monotonic")
        if len(knots) == 1:
            continue  # a single waypoint forming the whole path: nothing to interpolate
        ks = np.asarray(knots)
        sign = 1.0 if ds[0] > 0 else -1.0
        xp = sign * s[ks]
        x = sign * s[first : last + 1]
        for j in joints:
            q[first : last + 1, j] = np.interp(x, xp, waypoints.q[ks, j])
    return q


def smooth(
    waypoints: Waypoints,
    limits: JointLimits,
    *,
    dt_sample: float = 1e-3,
    base_joint: int = 0,
    ends: str = "rest",
    **options,
) -> Trajectory:
    """:func:`linearise_profile` timed at the nominal step (see module docstring).

    ``ends``: as for ``raw`` (``"rest"`` or ``"free"``).

    ``info``: ``knots`` (per run: region id, first, last and the knot
    indices), ``max_change_rad`` (largest change of any joint angle),
    ``nominal_dt_s``.
    """
    check_inputs(waypoints, limits, dt_sample)
    reject_options("linearise", options)
    start = time.perf_counter()
    q = linearise_profile(waypoints, base_joint=base_joint)
    pp = servo_spline(waypoints.t, q, ends)
    elapsed = time.perf_counter() - start
    info = {
        "knots": [{"region": k, "first": a, "last": b, "knots": list(kn)} for k, a, b, kn in region_knots(waypoints)],
        "max_change_rad": float(np.max(np.abs(q - waypoints.q))),
        "nominal_dt_s": waypoints.dt,
    }
    return Trajectory.from_ppoly(pp, dt_sample, method="linearise", compute_time_s=elapsed, info=info)
