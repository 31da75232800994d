"""The scorer: what really happened, measured against the true scene (the planner never sees it).

For every waypoint the **true clearance** is the smallest signed distance
(m, negative when penetrating) between the arm's collision capsules and
the truth (:func:`planner.world.truth.true_clearance`, the one
implementation):

* every obstacle of the scene (coal, exact), and
* the floor plane ``z = floor_z`` of the *scene* (``Scenario.floor_z``, or a
  :class:`~planner.world.truth.World`'s own floor), not of the planner's known
  geometry: a planner told there is no floor is scored against the real one
  (``min_j z_j - r_link`` over the joints and the tip: the links are
  straight capsules).

A waypoint **collides** when its true clearance is below 0; a collision is
**silent** when the planner called that waypoint ``ok``. The joint-space
segments of the planner's reconfigurations are scored too, sampled as the
planner checks them (:func:`planner.planning.rules.linear_segment`, every
``max_step / 4``; ``colliding_transits``). :func:`score` is the
one scoring function of every evaluation (the random-scene experiment and the
studies).
"""

from __future__ import annotations

import numpy as np

from planner.evaluation.limits import period_limits
from planner.planning.rules import linear_segment
from planner.world.scenario import Scenario
from planner.world.truth import World


def true_clearance(scenario: Scenario, q: np.ndarray, *, world: World | None = None, t: float = 0.0) -> np.ndarray:
    """True clearance (m) per configuration row of ``q`` (rad) of ``scenario.arm`` against ``world`` at time
    ``t`` (s), by default the scenario's own truth (:attr:`Scenario.world`: its obstacles and its floor); NaN
    for NaN rows."""
    world = world if world is not None else scenario.world
    q = np.atleast_2d(q)
    out = np.full(len(q), np.nan)
    for i, qi in enumerate(q):
        if np.all(np.isfinite(qi)):
            out[i] = world.clearance(scenario.arm, qi, t)
    return out


#: the scorer's true clearance per waypoint (the name the comparison and the reproduction use)
clearance_along = true_clearance


def score(scenario, planned, runtime_s: float = float("nan")) -> dict:
    """Scores of one planned run (module docstring); lengths in m."""
    c = true_clearance(scenario, planned.q)
    ok = planned.success
    collide = np.nan_to_num(c, nan=np.inf) < 0.0
    fin = np.isfinite(c)
    transit = [np.inf]
    for j in planned.jumps:
        if j.reconfiguration:
            qa, qb = planned.q[j.index - 1], planned.q[j.index]
            back = j.index - 1
            while back > 0 and planned.status[back] != "ok":
                back -= 1
            qa = planned.q[back]
            transit.append(float(np.nanmin(true_clearance(scenario, linear_segment(qa, qb, planned.max_step)))))
    return {
        "n_waypoints": int(len(c)),
        "colliding_waypoints": int(np.sum(collide)),
        "silent_collisions": int(np.sum(collide & ok)),
        "min_true_clearance_m": float(np.min(c[fin])) if np.any(fin) else float("nan"),
        "min_true_clearance_ok_m": float(np.min(c[fin & ok])) if np.any(fin & ok) else float("nan"),
        "completed_fraction": float(np.mean(ok)),
        "frozen_waypoints": int(np.sum(planned.frozen)),
        "freezes": int(planned.freezes),
        "failed_waypoints": int(sum(s == "failed" for s in planned.status)),
        "jumps": len(planned.jumps),
        "reconfigurations": int(sum(j.reconfiguration for j in planned.jumps)),
        "colliding_transits": int(sum(t < 0 for t in transit)),
        "min_transit_clearance_m": float(min(transit)),
        "max_critical": int(np.max(planned.n_critical)) if len(planned.n_critical) else 0,
        "runtime_s": float(runtime_s),
    }


def score_closed_loop(run, arm, limits, *, obstacle_speed: float = 0.0, budget=None, path=None) -> dict:
    """Scores of one closed-loop run (:class:`planner.runs.closed_loop.ClosedLoopRun`); lengths in m, times in s.

    * collisions: control periods with true clearance below 0 (coal against where every obstacle is at that
      time, and the floor); ``contact_at_rest``: of those, periods with the arm at rest (every joint below
      1e-3 rad/s): an obstacle that came at a stopped arm;
    * limit violations: periods whose executed velocity or acceleration exceeds the limit (relative 1e-6), or
      whose jerk (finite difference of the executed acceleration over the time to the previous row: one period,
      or a gap between steps) exceeds it (relative 1e-3):
      :func:`planner.evaluation.limits.period_limits`;
    * tracking error: distance of the tip from the path point of the controller's own path parameter;
    * control-step time: the controller's wall time per step that ran (median, p99, max; ms).
    """
    c = np.asarray(run.true_clearance, float)
    collide = c < 0.0
    rest = np.max(np.abs(run.dq), axis=1) <= 1e-3 if len(run.dq) else np.zeros(0, bool)
    # the jerk over the time between rows (one period, or longer across a gap between steps)
    spacing = np.diff(np.asarray(run.t, float)) if len(run.t) > 1 else run.dt
    lim = period_limits(np.reshape(run.dq, (-1, arm.nv)), np.reshape(run.ddq, (-1, arm.nv)), spacing, limits)
    tips = np.array([arm.chain_points(q)[-1] for q in run.q])
    err = np.linalg.norm(tips - run.targets, axis=1) if len(tips) else np.zeros(0)
    st = np.asarray(run.step_s, float) * 1e3
    st = st[np.isfinite(st)]  # no step at a period a late step overran (wall clock)
    done = run.done
    return {
        "periods": int(len(c)),
        "duration_s": float(run.t[-1] + run.dt) if len(run.t) else 0.0,
        "done": bool(done),
        "time_to_complete_s": float(run.t[-1] + run.dt) if done else float("nan"),
        "collided": bool(np.any(collide)),
        "colliding_periods": int(np.sum(collide)),
        "contact_at_rest_periods": int(np.sum(collide & rest)),
        "min_true_clearance_m": float(np.min(c)) if len(c) else float("nan"),
        "freezes": int(run.freezes),
        "frozen_s": float(np.sum([s in ("freezing", "frozen") for s in run.status]) * run.dt),
        "limit_violations": int(np.sum(lim.violated)),
        "max_velocity_ratio": lim.velocity_ratio,
        "max_acceleration_ratio": lim.acceleration_ratio,
        "max_jerk_ratio": lim.jerk_ratio,
        "tracking_error_max_m": float(np.max(err)) if len(err) else float("nan"),
        "tracking_error_median_m": float(np.median(err)) if len(err) else float("nan"),
        "step_ms_median": float(np.median(st)) if len(st) else float("nan"),
        "step_ms_p99": float(np.percentile(st, 99)) if len(st) else float("nan"),
        "step_ms_max": float(np.max(st)) if len(st) else float("nan"),
        "readings": int(run.n_readings),
        "obstacle_speed": float(obstacle_speed),
        "in_spec": bool(budget.in_spec(obstacle_speed)) if budget is not None else True,
    }

