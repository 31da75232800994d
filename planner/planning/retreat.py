"""The fast loop's own retreat: a held arm moves away from what it senses while the planner's answer is late.

The planner worker answers an arm held with something inside the margin with an evasion
(:meth:`planner.planning.worker.Planning.evade`). When that answer is late (the worker is slow, or a request's
answer is overdue), the arm would stand while an obstacle that keeps coming reaches it: every collision left
in the wall-clock runs of ``experiments/moving_obstacles.py`` was a held arm reached so. :class:`FastRetreat` is
the move the fast loop makes then, at a bounded cost (no IK, no NLP, no search, no unbounded loop):

1. One batched pass of the planar chain's closed form (:meth:`planner.planning.horizon.HorizonCheck._chains`)
   at ``q`` and at ``q +- eps e_j`` (``eps`` = 1 mrad, every joint ``j`` that moves a link near a sphere) gives
   the sensed clearance ``c_s`` (to the sensed model, m; the links and spheres within twice the margin of each
   other at ``q``) and the known clearance ``c_k`` (to the declared geometry, m) there, and their gradients
   ``g_s``, ``g_k`` (m/rad) by central differences: the same quantities as the planner's evasion
   (:meth:`FastRetreat._probed`).
2. The directions are ``g_s`` and, where the two pull against each other (``g_s . g_k < 0``), ``g_s`` less its
   component along ``g_k`` (an obstacle coming down onto an arm near the floor is left sideways, not into the
   floor). Each is tried at ``q + f max_step d / |d|_inf`` (f = 1, 1/2, 1/4; within the joint limits), all in one
   second batched pass; the poses that raise ``c_s`` and keep the safe-segment need
   (:meth:`planner.planning.rules.Rules.segment_need`: ``transit_margin``, or no less than now) are ordered by
   the ``c_s`` they reach.
3. For at most :data:`ATTEMPTS` of them: one Ruckig trajectory from the arm's state to the pose at rest, its
   velocity limits scaled down (at most :data:`SPEED_ROUNDS` times) while a chain point sampled every 20 ms
   (at most :data:`SPEED_SAMPLES` samples) would be faster than ``max_point_speed``, from
   :data:`HINT_GROWTH` times the last retreat's scale (at most 1); the controller then checks it
   over the whole move with the fast loop's own reaction-horizon check before it follows it.

A retreat is a step up the sensed clearance, as the planner's evasion is; it is not the planner's whole search
(no max-min step between two spheres, fewer candidate steps): when the gradient leads into another sphere, no
candidate raises the clearance and the arm holds as before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import ruckig

from planner.planning.horizon import HorizonCheck, _sensed_near_kernel, sensed_clearances
from planner.planning.ascent import ascent_directions
from planner.planning.rules import PoseClearance, Rules
from planner.planning.settings import ControlLimits, ControlSettings
from planner.planning.worker import new_ruckig, ruckig_to
from planner.sensing.model import SensedModel

#: central-difference step of the clearance gradients, rad
EPS = 1e-3
#: fractions of ``max_step`` tried along each direction
FRACTIONS = (1.0, 0.5, 0.25)
#: candidate poses whose Ruckig trajectory is built (the best first)
ATTEMPTS = 2
#: times a trajectory's velocity limits are scaled down for ``max_point_speed``
SPEED_ROUNDS = 3
#: samples of a trajectory's chain points for its point speed (every 20 ms)
SPEED_SAMPLES = 16
#: a retreat's first velocity scale is this times the last retreat's (at most 1)
HINT_GROWTH = 1.25


@dataclass(frozen=True)
class RetreatMove:
    """A retreat (module docstring).

    Attributes:
        goal: the pose it moves to, rad (reached at rest).
        trajectory: the Ruckig trajectory from the arm's state to ``goal`` (time from its start, s).
        scale: the velocity limits' scale it was planned with.
        sensed_now, sensed_goal: the sensed clearance at the start and at ``goal``, m.
        known_now: the known clearance at the start, m.
    """

    goal: np.ndarray
    trajectory: ruckig.Trajectory
    scale: float
    sensed_now: float
    sensed_goal: float
    known_now: float


class FastRetreat:
    """The fast loop's retreat of one arm (module docstring).

    Args:
        horizon: the controller's reaction-horizon check (its chain, known geometry and arm);
        rules: the planner's rules (their ``margin`` and safe-segment need); control: the controller's
            (``max_point_speed``); limits: the Ruckig limits; max_step: the planner's trust region, rad.
    """

    def __init__(self, horizon: HorizonCheck, rules: Rules, control: ControlSettings, limits: ControlLimits,
                 max_step: float):
        self.horizon, self.rules, self.control, self.limits = horizon, rules, control, limits
        self.settings = rules.settings
        self.arm = horizon.arm
        self.max_step = float(max_step)
        self._otg, self._inp = new_ruckig(limits)
        self._scale_hint = 1.0 / HINT_GROWTH
        self._lower = np.asarray(self.arm.limits.lower, float)
        self._upper = np.asarray(self.arm.limits.upper, float)

    def _clearances(self, Q: np.ndarray, model: SensedModel) -> tuple[np.ndarray, np.ndarray]:
        """The sensed and known clearances (m) of the poses ``Q`` (S, nq): one batched pass. A sensed clearance
        beyond twice the margin may be +inf."""
        P, K = self.horizon._chains(Q)
        S = sensed_clearances(model, P, self.arm.link_radius, 2.0 * self.settings.margin)
        return S, K

    def _probed(self, q: np.ndarray, model: SensedModel) -> tuple[float, float, np.ndarray, np.ndarray] | None:
        """The sensed and known clearances (m) at ``q`` and their gradients (m/rad) by central differences
        (``q +- EPS e_j``): ``(c_s, c_k, g_s, g_k)``; None when no link is within twice the margin of a sphere.

        The sensed part is measured between the spheres and the run of links ``lo..hi`` within twice the margin of
        each other at ``q`` alone (a probe moves no link point more than ``EPS`` times the chain's largest lever,
        1 mm a metre of reach: no other pair comes within the margin there, so the smallest clearance below the
        margin is the same), and only the joints that move those links are probed (the base and the pitch joints
        up to ``hi + 1``; the others move only links farther than that from every sphere: their ``g_s`` is 0, and
        ``g_k`` is kept to the same joints, the only ones a step along ``g_s`` turns)."""
        reach = 2.0 * self.settings.margin
        pairs = model.link_clearances(self.horizon.chain.points(q[None, :])[0], self.arm.link_radius) < reach
        if not np.any(pairs):
            return None
        spheres, links = np.any(pairs, axis=0), np.flatnonzero(np.any(pairs, axis=1))
        lo, hi = int(links[0]), int(links[-1])
        nq = len(q)
        m = min(nq, hi + 2)
        probe = np.zeros((1 + 2 * m, nq))
        probe[1:m + 1, :m] = EPS * np.eye(m)
        probe[m + 1:, :m] = -EPS * np.eye(m)
        P, K = self.horizon._chains(q[None, :] + probe)
        S = np.full(len(P), np.inf)
        _sensed_near_kernel(np.ascontiguousarray(P[:, lo:hi + 2]),
                            np.ascontiguousarray(model.centres[spheres], dtype=float),
                            np.ascontiguousarray(model.effective_radii()[spheres], dtype=float),
                            float(self.arm.link_radius), reach, S)
        g_s, g_k = np.zeros(nq), np.zeros(nq)
        g_s[:m] = (S[1:m + 1] - S[m + 1:]) / (2 * EPS)
        g_k[:m] = (K[1:m + 1] - K[m + 1:]) / (2 * EPS)
        return float(S[0]), float(K[0]), g_s, g_k

    def plan(self, st, model: SensedModel | None) -> RetreatMove | None:
        """A retreat from the state ``st`` (``q, dq, ddq``: rad, rad/s, rad/s^2) away from ``model``; None when
        nothing sensed is inside the margin, or no candidate raises the sensed clearance and keeps the need, or
        Ruckig has no trajectory to one."""
        if model is None or len(model) == 0:
            return None
        q = np.asarray(st.q, float)
        probed = self._probed(q, model)
        if probed is None:
            return None
        s0, k0, g_s, g_k = probed
        if not s0 < self.settings.margin:
            return None
        if not np.all(np.isfinite(g_s)) or float(np.max(np.abs(g_s))) < 1e-9:
            return None
        directions = ascent_directions(g_s, g_k)
        poses = np.array([np.clip(q + f * self.max_step * d / np.max(np.abs(d)), self._lower, self._upper)
                          for d in directions for f in FRACTIONS])
        Sc, Kc = self._clearances(poses, model)
        need = self.rules.need_from(PoseClearance(s0, k0))
        good = np.flatnonzero((Sc > s0 + 1e-4) & (Sc >= need.sensed) & (Kc >= need.known))
        order = good[np.argsort(-Sc[good], kind="stable")]
        for i in order[:ATTEMPTS]:
            found = self._trajectory(st, poses[i])
            if found is not None:
                return RetreatMove(poses[i].copy(), found[0], found[1], s0, float(Sc[i]), k0)
        return None

    def _trajectory(self, st, goal: np.ndarray) -> tuple[ruckig.Trajectory, float] | None:
        """Ruckig from ``st`` to ``goal`` at rest, every sampled chain point below ``max_point_speed`` (m/s):
        ``(trajectory, velocity scale)``; None when Ruckig has none, or none below it within the rounds (unless the
        arm is already as fast as the scale allows: Ruckig brings it down from there)."""
        vmax = self.limits.velocity
        floor = float(np.max(np.abs(st.dq) / vmax))
        v0 = np.zeros(len(goal))
        # from a little above the last retreat's scale (the next is much like it: one or two calculations)
        scale, traj = max(floor, min(1.0, HINT_GROWTH * self._scale_hint)), None
        for _ in range(SPEED_ROUNDS + 1):
            traj = ruckig_to(self._otg, self._inp, st, goal, v0, scale, vmax)
            if traj is None:
                return None
            over = self._point_speed(traj) / self.control.max_point_speed
            if over <= 1.02 or scale <= floor + 1e-9:
                self._scale_hint = scale
                return traj, scale
            scale = max(floor, scale * 0.95 / over)
        self._scale_hint = scale
        return None

    def _point_speed(self, traj: ruckig.Trajectory) -> float:
        """The fastest chain point (m/s) of ``traj``, its chain points sampled every 20 ms (at most
        :data:`SPEED_SAMPLES` samples, evenly over its duration)."""
        n = min(SPEED_SAMPLES, max(3, int(math.ceil(traj.duration / 0.02)) + 1))
        ts = np.linspace(0.0, max(traj.duration, 1e-6), n)
        Q = np.array([traj.at_time(float(x))[0] for x in ts])
        P = self.horizon.chain.points(Q)
        return float(np.max(np.linalg.norm(np.diff(P, axis=0), axis=2)) / (ts[1] - ts[0]))


__all__ = ["ATTEMPTS", "EPS", "FastRetreat", "RetreatMove"]
