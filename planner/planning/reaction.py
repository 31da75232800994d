"""The reaction budget: how fast an obstacle may approach for the controller to stop in time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.planning.controller import Controller


@dataclass(frozen=True)
class ReactionBudget:
    """The fastest obstacle the controller is specified for (m, s, m/s).

    An obstacle is seen once inside ``detection_range`` of a triplet (echoes farther than the model range
    are not kept). Until the arm reacts, ``reaction_s`` passes: the obstacle may enter just after its
    sensor fired (one worst-case cycle until the next firing, one more until that reading's line is out),
    then up to one IK period and one control period. Meanwhile the arm keeps its nominal speed
    ``arm_speed``; then it brakes within its limits in ``stop_s`` over at most ``stop_distance``. Both close
    the gap, and the margin must remain:

        v_max = (detection_range - margin - arm_speed reaction_s - stop_distance) / (reaction_s + stop_s)

    The controller is declared for obstacles up to ``declared_speed`` (its sensed spheres grow at that rate);
    the bound is the smaller of the two. Obstacles faster are *out of spec*. After the stop an obstacle that keeps coming at the
    arm must be evaded: the arm's own speed bounds that (not a guarantee: joint limits, the floor and other
    obstacles can leave no way out), so the runs report contacts at rest separately.
    """

    detection_range: float
    margin: float
    declared_speed: float
    sensing_cycle_s: float
    reaction_s: float
    arm_speed: float
    stop_s: float
    stop_distance: float

    @property
    def stopping_speed(self) -> float:
        """The formula's ``v_max``, m/s."""
        v = (self.detection_range - self.margin - self.arm_speed * self.reaction_s - self.stop_distance) / \
            (self.reaction_s + self.stop_s)
        return max(0.0, float(v))

    @property
    def max_obstacle_speed(self) -> float:
        """The in-spec bound, m/s: the stopping speed, and no more than the speed the controller is declared for
        (its sensed spheres grow at that rate)."""
        return min(self.stopping_speed, float(self.declared_speed))

    def in_spec(self, obstacle_speed: float) -> bool:
        return obstacle_speed <= self.max_obstacle_speed

    def as_dict(self) -> dict:
        d = {k: float(getattr(self, k)) for k in ("detection_range", "margin", "declared_speed", "sensing_cycle_s",
                                                  "reaction_s", "arm_speed", "stop_s", "stop_distance")}
        d["stopping_speed"] = self.stopping_speed
        d["max_obstacle_speed"] = self.max_obstacle_speed
        return d

    def __str__(self) -> str:
        return (f"reaction budget: obstacles up to {self.max_obstacle_speed:.3f} m/s are in spec "
                f"(stopping bound {self.stopping_speed:.3f} m/s, declared {self.declared_speed:.3f} m/s; "
                f"seen within {self.detection_range:.2f} m, worst sensing cycle {self.sensing_cycle_s * 1e3:.0f} ms, "
                f"reaction {self.reaction_s * 1e3:.0f} ms, arm at {self.arm_speed:.2f} m/s stops in "
                f"{self.stop_s * 1e3:.0f} ms over {self.stop_distance * 100:.1f} cm, margin {self.margin * 100:.0f} cm)")


def reaction_budget(controller: Controller, n_samples: int = 61) -> ReactionBudget:
    """The :class:`ReactionBudget` of ``controller`` on its path.

    The nominal motion is the free-space IK along the path at the nominal rate. ``arm_speed`` is the larger of
    its fastest chain point's speed and ``max_point_speed`` (every commanded motion keeps it); the stop is braking every joint from its fastest nominal speed
    (:meth:`ControlLimits.stopping`), its distance the sum over joints of braking angle times the joint's
    lever (its distance to the farthest chain point).
    """
    arm, path, c = controller.arm, controller.path, controller.control
    free = controller.planner.solvers.get("free", 0)
    s = np.linspace(path.start, path.stop, n_samples)
    dt = abs(float(s[1] - s[0])) / controller.rate
    qs, q = [], None
    for si in s:
        target = np.asarray(path.point(si), float)
        r = free.solve(target, (), q_init=q if q is not None else controller.planner.start(target).q)
        if r.success:
            q = r.q
            qs.append(q)
    qs = np.array(qs)
    pts = np.array([arm.chain_points(x) for x in qs])
    nominal = float(np.max(np.linalg.norm(np.diff(pts, axis=0), axis=2)) / dt)
    # every commanded motion keeps its chain points below max_point_speed (transitions and evasions too)
    arm_speed = max(nominal, float(c.max_point_speed))
    qd = np.max(np.abs(np.diff(qs, axis=0)), axis=0) / dt
    stop_s, theta = controller.limits.stopping(qd)
    lever = np.array([arm.reach if j == 0 else float(np.sum(arm.link_lengths[j - 1:])) for j in range(arm.nv)])
    cycle = controller.timing.worst_cycle_s
    reaction = 2 * cycle + c.ik_period + c.period
    return ReactionBudget(controller.settings.model_range, controller.settings.margin, c.obstacle_speed, cycle,
                          reaction, arm_speed, stop_s, float(np.sum(theta * lever)))
