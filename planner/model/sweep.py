"""Clearance along a joint-space motion, certified between the poses checked (conservative advancement).

Along the straight joint-space motion ``q(s) = q_a + s (q_b - q_a)``, ``s`` in ``[0, 1]``, every point of the
arm moves at most ``V ds`` when ``s`` advances by ``ds``, with

    V = sum_j |q_b,j - q_a,j| lever_j      (m per unit of s)

and ``lever_j`` (m/rad) a bound on the distance from joint ``j``'s axis to any point it carries
(:func:`chain_levers` for the links of a planar N-link chain; :func:`planner.evaluation.metrics.lever_arms`
for a collision model). A clearance (a distance, or a minimum of distances, from the moving links to fixed
geometry) is 1-Lipschitz in the points' positions, so it changes by at most ``V ds`` too.

:func:`sweep` walks the motion by conservative advancement: from a checked pose whose clearance exceeds what
the motion must keep by ``e`` (m), the next checked pose is where the points have moved ``max(e, resolution)``
(m). Every pose between two checked poses then keeps the required clearance less ``resolution``, as soon as
every checked pose keeps it: the check is continuous, at ``resolution`` (m of point motion), and costs at most
``V / resolution + 1`` evaluations (far fewer away from obstacles, where ``e`` is large).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from planner.core.errors import InvalidSetting


def chain_levers(arm) -> np.ndarray:
    """Per joint of a planar N-link arm (base yaw, then the pitch joints), a bound (m/rad) on the speed of any
    point of its links' centre polyline (:meth:`robots.arm.Arm.chain_points`): the base joint carries
    everything within the arm's reach of its axis, pitch joint ``j`` the links from link ``j - 1`` on (their
    lengths summed: the triangle inequality along the chain)."""
    lengths = np.asarray(arm.link_lengths, float)
    out = np.empty(len(lengths) + 1)
    out[0] = float(np.sum(lengths))
    out[1:] = np.cumsum(lengths[::-1])[::-1]
    return out


@dataclass(frozen=True)
class Sweep:
    """What :func:`sweep` found along a motion.

    Attributes:
        holds: every checked pose keeps the excess >= 0, so every pose of the motion keeps it >= -resolution.
        least: the smallest excess at a checked pose (m).
        bound: a lower bound of the excess at every pose of the motion, between the checked poses too (m).
        at: the motion parameter ``s`` of ``least``.
        evaluations: poses checked.
    """

    holds: bool
    least: float
    bound: float
    at: float
    evaluations: int


def sweep(excess: Callable[[np.ndarray], float], qa, qb, lever: np.ndarray, *, resolution: float,
          stop_at_failure: bool = True, max_evaluations: int = 100_000) -> Sweep:
    """Conservative advancement along ``qa -> qb`` (rad) (module docstring).

    Args:
        excess: ``q -> `` the clearance at ``q`` less what the motion must keep (m), 1-Lipschitz in the points'
            positions (a minimum of such clearances is).
        lever: per joint, m/rad (:func:`chain_levers`).
        resolution: the largest point motion (m) between two checked poses where the excess is below it.
        stop_at_failure: stop at the first checked pose whose excess is below 0 (the motion fails); else walk
            to the end (the scorer wants the whole motion's least and bound).
        max_evaluations: a guard against a motion whose ``V / resolution`` is absurd.

    Raises:
        InvalidSetting: ``resolution`` not positive, or shapes that do not match.
    """
    qa, qb = np.asarray(qa, float), np.asarray(qb, float)
    lever = np.asarray(lever, float)
    if not (math.isfinite(resolution) and resolution > 0):
        raise InvalidSetting(f"a sweep's resolution must be a positive number of m, got {resolution!r}")
    if qa.shape != qb.shape or qa.shape != lever.shape:
        raise InvalidSetting(f"sweep: q_a {qa.shape}, q_b {qb.shape} and lever {lever.shape} must match")
    dq = qb - qa
    speed = float(np.abs(dq) @ lever)  # m per unit of s
    s, prev_e, prev_s = 0.0, None, 0.0
    least, at, bound, n, holds = math.inf, 0.0, math.inf, 0, True
    while True:
        e = float(excess(qa + s * dq))
        n += 1
        if e < least:
            least, at = e, s
        if prev_e is not None:
            bound = min(bound, (prev_e + e - speed * (s - prev_s)) / 2)
        if e < 0:
            holds = False
            if stop_at_failure:
                return Sweep(False, least, min(bound, e), at, n)
        if s >= 1.0 or speed == 0.0:
            bound = min(bound, e)
            break
        if n >= max_evaluations:
            raise InvalidSetting(f"sweep: more than {max_evaluations} poses at a resolution of {resolution} m "
                                 f"for a motion of {speed:.3g} m")
        prev_e, prev_s = e, s
        s = min(1.0, s + max(e, resolution) / speed)
    return Sweep(holds, least, bound, at, n)
