"""The scorer: what really happened, measured against the true scene (the planner never sees it).

For every waypoint the **true clearance** is the smallest signed distance
(m, negative when penetrating) between the arm's collision capsules and

* every obstacle of the scene (coal, exact), and
* the floor plane ``z = floor_z`` of the scenario's known geometry
  (``min_j z_j - r_link`` over the joints and the tip: the links are
  straight capsules).

A waypoint **collides** when its true clearance is below 0; a collision is
**silent** when the planner called that waypoint ``ok``. The joint-space
segments of the planner's reconfigurations are scored too, sampled every
``max_step / 4`` (``colliding_transits``). :func:`score` is the
one scoring function of every evaluation (the random-scene experiment and the
studies).
"""

from __future__ import annotations

import numpy as np


def true_clearance(scenario, q: np.ndarray) -> np.ndarray:
    """True clearance per configuration row of ``q`` (m); NaN for NaN rows."""
    scene, arm = scenario.scene, scenario.arm
    floor = scenario.known.floor_z if scenario.known is not None else None
    out = np.full(len(q), np.nan)
    for i, qi in enumerate(np.atleast_2d(q)):
        if not np.all(np.isfinite(qi)):
            continue
        d = scene.min_distance(arm, qi)
        if floor is not None:
            d = min(d, float(np.min(arm.chain_points(qi)[1:, 2]) - floor - arm.link_radius))
        out[i] = d
    return out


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
            n = max(2, int(np.ceil(np.max(np.abs(qb - qa)) / (0.25 * planned.max_step))) + 1)
            f = np.linspace(0.0, 1.0, n)[:, None]
            transit.append(float(np.nanmin(true_clearance(scenario, (1 - f) * qa + f * qb))))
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
