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
segments of the planner's reconfigurations are scored too, sampled every
``max_step / 4`` (:func:`planner.planning.rules.linear_segment`; ``colliding_transits``).

Every motion between two consecutive waypoints (the straight joint-space step the arm takes from one row
of ``planned.q`` to the next; a frozen row holds the arm, so it does not move) is scored continuously
(:func:`segment_clearances`): conservative advancement (:func:`planner.model.sweep.sweep`) with the collision
model's lever bound (:func:`planner.evaluation.metrics.lever_arms`) checks the true clearance wherever the
links can have moved :data:`SEGMENT_RESOLUTION_M` (1 mm) since the last checked pose, or sooner. A
**colliding segment** has a checked pose below 0 (so it does penetrate); in a segment that does not, no pose
penetrates by more than 1 mm. ``min_segment_bound_m`` is a lower bound of the true clearance over every
motion, between the checked poses too. :func:`score` is the one scoring function of every evaluation (the
random-scene experiment and the studies). Every score marks the scene when it holds an obstacle below the
layout's detection limit (:func:`detection_scores`, :mod:`planner.evaluation.detection`).
"""

from __future__ import annotations

import numpy as np

from planner.evaluation.detection import below_limit
from planner.evaluation.limits import period_limits
from planner.evaluation.metrics import lever_arms
from planner.model.sweep import sweep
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

#: the scorer's resolution along a motion: the largest link motion (m) between two checked poses where the
#: true clearance is below it
SEGMENT_RESOLUTION_M = 1e-3


def segment_clearances(scenario: Scenario, q: np.ndarray, *, world: World | None = None, t: float = 0.0,
                       resolution: float = SEGMENT_RESOLUTION_M) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each motion between consecutive rows of ``q`` (rad) scored continuously (module docstring):
    ``(collides, least, bound)``, each (M - 1,): a checked pose below 0 (bool), the smallest checked true
    clearance (m) and a lower bound of it at every pose of the motion (m); False and NaN where an end is NaN
    (a failed waypoint) or the model has no lever bound."""
    world = world if world is not None else scenario.world
    arm = scenario.arm
    q = np.atleast_2d(q)
    n = max(len(q) - 1, 0)
    collides, least, bound = np.zeros(n, bool), np.full(n, np.nan), np.full(n, np.nan)
    lever = lever_arms(arm)
    if lever is None:
        return collides, least, bound
    for i in range(n):
        qa, qb = q[i], q[i + 1]
        if not (np.all(np.isfinite(qa)) and np.all(np.isfinite(qb))):
            continue
        sw = sweep(lambda x: world.clearance(arm, x, t), qa, qb, lever, resolution=resolution,
                   stop_at_failure=False)
        collides[i], least[i], bound[i] = not sw.holds, sw.least, sw.bound
    return collides, least, bound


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
    seg_collides, seg_least, seg_bound = segment_clearances(scenario, planned.q)
    seg_fin = np.isfinite(seg_least)
    return {
        "n_waypoints": int(len(c)),
        "colliding_waypoints": int(np.sum(collide)),
        "silent_collisions": int(np.sum(collide & ok)),
        "colliding_segments": int(np.sum(seg_collides)),
        "silent_segment_collisions": int(np.sum(seg_collides & ok[1:])),
        "min_segment_clearance_m": float(np.min(seg_least[seg_fin])) if np.any(seg_fin) else float("nan"),
        "min_segment_bound_m": float(np.min(seg_bound[seg_fin])) if np.any(seg_fin) else float("nan"),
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
        **detection_scores(scenario),
        "runtime_s": float(runtime_s),
    }


def detection_scores(scenario) -> dict:
    """``sub_limit_obstacles``: the scene's obstacles narrower than the detection limit of their kind
    (:func:`planner.evaluation.detection.below_limit`); ``below_detection_limit``: any. The sensors may miss such
    an obstacle, so its collisions are reported apart (``planner study summary --by mode,below_detection_limit``)."""
    n = len(below_limit(scenario.scene.obstacles))
    return {"sub_limit_obstacles": n, "below_detection_limit": bool(n)}


def _unsupervised_collisions(run, collide: np.ndarray) -> dict:
    """The collisions of ``run`` that began while no step ran, and those that began under control
    (:func:`score_closed_loop`); ``collide``: (T,) the rows' true clearance < 0."""
    t = np.asarray(run.t, float)
    gaps_t = tuple(getattr(run, "gap_t", ()))
    gaps_c = tuple(np.asarray(g, float) for g in getattr(run, "gap_true_clearance", ()))
    after = {}  # the first row after each gap -> whether the gap ended colliding
    periods, began, low = 0, 0, np.inf
    for ts, cs in zip(gaps_t, gaps_c):
        if not len(ts) or len(cs) != len(ts):
            continue
        k = int(np.searchsorted(t, ts[-1], side="right"))
        hit = cs < 0.0
        periods += int(np.sum(hit))
        began += int(np.sum(hit[1:] & ~hit[:-1]))
        low = min(low, float(np.min(cs)))
        after[k] = bool(hit[-1])
        if len(hit) and hit[0]:
            prev = k - 1
            began += 0 if 0 <= prev < len(collide) and collide[prev] else 1
    under = 0
    for k in np.flatnonzero(collide):
        if k in after:  # the pose the gap left; began inside the gap when the gap ended colliding
            began += 0 if after[k] else 1
        elif k == 0 or not collide[k - 1]:
            under += 1
    return {"periods": periods, "began": began, "under_control": under, "min": low}


def score_closed_loop(run, arm, limits, *, obstacle_speed: float = 0.0, budget=None, path=None) -> dict:
    """Scores of one closed-loop run (:class:`planner.runs.closed_loop.ClosedLoopRun`); lengths in m, times in s.

    * collisions: control periods with true clearance below 0 (coal against where every obstacle is at that
      time, and the floor); ``contact_at_rest``: of those, periods with the arm at rest (every joint below
      1e-3 rad/s): an obstacle that came at a stopped arm;
    * collisions in a gap between steps (``run.gap_true_clearance``, lock-step ``gaps``): the boundaries inside a
      gap are scored too (``unsupervised_colliding_periods``; ``collided`` and ``colliding_periods`` count them).
      A collision *began* where the true clearance first went below 0: ``collisions_under_control`` counts the
      beginnings at a row whose previous row was clear, and ``collided_unsupervised`` says one began while no step
      ran (inside a gap, or at the first row after one: the pose the drive left alone put there, before that
      step's command could act). No controller can keep something moving at ``v`` from an arm it does not
      command: after a gap of ``g`` s it may have come ``v g`` closer.
    * limit violations: periods whose executed velocity or acceleration exceeds the limit (relative 1e-6), or
      whose jerk (finite difference of the executed acceleration over the time to the previous row: one period,
      or a gap between steps) exceeds it (relative 1e-3):
      :func:`planner.evaluation.limits.period_limits`;
    * tracking error: distance of the tip from the path point of the controller's own path parameter;
    * control-step time: the controller's wall time per step that ran (median, p99, max; ms).
    """
    c = np.asarray(run.true_clearance, float)
    collide = c < 0.0
    unsupervised = _unsupervised_collisions(run, collide)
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
        "collided": bool(np.any(collide)) or unsupervised["periods"] > 0,
        "colliding_periods": int(np.sum(collide)) + unsupervised["periods"],
        "collisions_under_control": unsupervised["under_control"],
        "collided_unsupervised": unsupervised["began"] > 0,
        "unsupervised_colliding_periods": unsupervised["periods"],
        "contact_at_rest_periods": int(np.sum(collide & rest)),
        "min_true_clearance_m": float(min(np.min(c) if len(c) else np.inf, unsupervised["min"]))
        if len(c) or np.isfinite(unsupervised["min"]) else float("nan"),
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

