"""Smoothing of IK joint waypoints into joint trajectories, one module per method.

Every method has the signature

    smooth(waypoints: Waypoints, limits: JointLimits, *, dt_sample: float = 1e-3, **options) -> Trajectory

* ``raw``: the waypoints at the nominal step (the reference with the spikes);
* ``timestep``: paper remedy 1, longer steps where the limits demand;
* ``linearise``: paper remedy 2 (eqs. 3-4), linear profiles in obstacle regions;
* ``ruckig``: Ruckig tracking the waypoint stream online (jerk-limited);
* ``toppra``: time-optimal path parameterisation;
* ``trajopt``: whole-trajectory CasADi/IPOPT optimisation (minimum jerk, tip on
  the task path, soft configuration polynomial, hard clearance and limits);
  it needs the keyword options ``arm`` and ``path``.
"""

from __future__ import annotations

from collections.abc import Callable

from planner.smoothing import linearise, raw, ruckig, timestep, toppra, trajopt
from planner.trajectory import Trajectory, Waypoints
from robots.arm import JointLimits

METHODS: dict[str, Callable[..., Trajectory]] = {
    "raw": raw.smooth,
    "timestep": timestep.smooth,
    "linearise": linearise.smooth,
    "ruckig": ruckig.smooth,
    "toppra": toppra.smooth,
    "trajopt": trajopt.smooth,
}


def smooth(name: str, waypoints: Waypoints, limits: JointLimits, **kw) -> Trajectory:
    """Run the method ``name`` of :data:`METHODS`."""
    try:
        method = METHODS[name]
    except KeyError:
        raise ValueError(f"unknown smoothing method {name!r}; available: {sorted(METHODS)}") from None
    return method(waypoints, limits, **kw)


__all__ = ["METHODS", "smooth", "raw", "timestep", "linearise", "ruckig", "toppra", "trajopt"]
