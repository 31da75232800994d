"""The oracle: how much of the task path any planner could complete on the true scene (issue 21).

The planner knows only its echoes and its declared geometry; the oracle is given the truth (coal distances
to the real obstacles, the scene's floor, and the arm's own base), and keeps the planner's own rules
against it: every waypoint it reaches has the tip on the target (to :data:`TIP_TOL`) and keeps ``margin``
(m); every motion it makes keeps ``transit_margin`` (m) less :data:`planner.planning.rules.SEGMENT_TOL`,
checked continuously (:func:`planner.model.sweep.sweep` with the collision model's levers,
:func:`planner.evaluation.metrics.lever_arms`). It is not restricted to the polynomial family: any
configuration with the tip on the target is a candidate. It never steers the planner; it is the baseline
of the evaluation (``completed_fraction`` of a planner over the oracle's).

Along the waypoints ``k = 0 .. M-1`` (:func:`oracle_path`), from the configuration held:

1. **a step**: the tip IK (:func:`tip_ik`, damped least squares on the tip position) warm-started from
   the held configuration, pushed clear in the tip's null space when it keeps less than ``margin``
   (:func:`push`); taken when its pose keeps ``margin`` and the straight motion to it keeps
   ``transit_margin``;
2. **a straight reconfiguration**: else the candidates of waypoint ``k`` (:func:`candidates`: the tip IK from
   the held configuration, the family's cold starts, :data:`PERTURBED` perturbations of them and
   :data:`UNIFORM` uniform draws in the joint box, seeded; each pushed clear; the safe ones, nearest first),
   the first whose
   straight motion keeps ``transit_margin``;
3. **a search**: else an OMPL search (:func:`planner.planning.recovery.search_motion`) to the candidates of
   waypoint ``k`` (a quarter of the time), then to those of the waypoints ``k + 1, k + 2, k + 4, k + 8 ...``
   and the last (the rest of the time): the waypoints it skips are not reached;
4. when even that finds nothing within ``seconds``, no waypoint after ``k`` is reached (the reason says so).

Before its first waypoint the oracle holds no configuration: it starts at the first waypoint with a safe
candidate. Like the recovery, its searches are not reproducible to the bit (OMPL's seed is per process).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from planner.core.errors import InvalidSetting
from planner.evaluation.metrics import lever_arms
from planner.evaluation.scoring import (
    detection_scores,
    segment_clearances,
    true_clearance,
)
from planner.model.geometry import links_segment_distance, point_segment_distances
from planner.model.sweep import sweep
from planner.planning.path_planner import reconfiguration_starts
from planner.planning.recovery import DEFAULT_PLANNER, search_motion
from planner.planning.rules import SEGMENT_TOL
from planner.world.scenario import Scenario

#: the tip IK's tolerance on the tip position, m
TIP_TOL = 1e-6
#: the tip IK's iterations and damping (m; the damping of ``J J^T + lambda^2 I``)
TIP_ITERATIONS, TIP_DAMPING = 200, 1e-3
#: the tip IK's largest joint step per iteration, rad (near a singular pose the damped step is large)
TIP_MAX_STEP = 0.3
#: the candidates of a waypoint: perturbations of the held configuration and the cold starts (rad, standard
#: deviation) and uniform draws in the joint box
PERTURBED, PERTURB_STD, UNIFORM = 6, 0.4, 6
#: the clearance ascent of a candidate that keeps less than the margin (:func:`push`): iterations, the largest
#: joint change per iteration (rad), and how far beyond the margin (m) the links are pushed from what is near
PUSH_ITERATIONS, PUSH_STEP, PUSH_BAND = 40, 0.05, 0.02
#: two candidates closer than this (rad, every joint) are one
DISTINCT = 1e-3


@dataclass(frozen=True)
class OraclePath:
    """What the oracle reached along the path.

    Attributes:
        s, targets: the waypoints' path parameters and tip targets (M,), (M, 3) m.
        q: (M, nq) the configuration at each waypoint (rad): reached, or the one held (NaN before the start).
        reached: (M,) the tip on the target in a pose that keeps ``margin``, by motions that keep
            ``transit_margin``.
        motion: (K, nq) every configuration the arm passes through, in order (the vertices of its joint-space
            polyline: the reached waypoints and the searches' intermediate vertices).
        searches: one dict per OMPL search (waypoint, goals, found, reached waypoint, time, reason).
        time_s: the oracle's wall time, s.
        margin, transit_margin: what its poses and its motions keep from the truth, m.
        reason: why it stopped short of the last waypoint ("" when it reached it).
    """

    s: np.ndarray
    targets: np.ndarray
    q: np.ndarray
    reached: np.ndarray
    motion: np.ndarray
    searches: tuple[dict, ...]
    time_s: float
    margin: float
    transit_margin: float
    reason: str = ""

    @property
    def completed_fraction(self) -> float:
        """The fraction of waypoints reached."""
        return float(np.mean(self.reached)) if len(self.reached) else 0.0


def tip_ik(arm, target, q0, *, tol: float = TIP_TOL, iterations: int = TIP_ITERATIONS) -> np.ndarray | None:
    """A configuration (rad) with the tip at ``target`` (m, to ``tol``) from ``q0``: damped least squares on
    the tip position, ``dq = J^T (J J^T + lambda^2 I)^-1 e`` with the tip's world-aligned translational
    Jacobian ``J`` (3, nv), scaled down to at most :data:`TIP_MAX_STEP` rad per joint and clipped to the position
    limits; None when it does not converge."""
    model, data = arm.model, arm.data
    fid = arm.frame_id(arm.tip_frame)
    lo, hi = np.asarray(arm.limits.lower, float), np.asarray(arm.limits.upper, float)
    q = np.clip(np.asarray(q0, float).copy(), lo, hi)
    target = np.asarray(target, float)
    lam2 = TIP_DAMPING ** 2
    for _ in range(iterations):
        pin.forwardKinematics(model, data, q)
        e = target - pin.updateFramePlacement(model, data, fid).translation
        if float(np.linalg.norm(e)) <= tol:
            return q
        J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
        dq = J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(3), e)
        big = float(np.max(np.abs(dq)))
        q = np.clip(q + (dq * (TIP_MAX_STEP / big) if big > TIP_MAX_STEP else dq), lo, hi)
    pin.forwardKinematics(model, data, q)
    e = target - pin.updateFramePlacement(model, data, fid).translation
    return q if float(np.linalg.norm(e)) <= tol else None


def _tip_jacobian(arm, q) -> np.ndarray:
    fid = arm.frame_id(arm.tip_frame)
    return pin.computeFrameJacobian(arm.model, arm.data, np.asarray(q, float), fid, pin.LOCAL_WORLD_ALIGNED)[:3]


def push(arm, truth: _Truth, target, q, margin: float) -> np.ndarray | None:
    """Clearance ascent in the tip's null space: from ``q`` (rad, tip at ``target``), steps of at most
    :data:`PUSH_STEP` rad along the repulsion (:meth:`_Truth.repulsion`, band ``margin + PUSH_BAND``)
    projected on the null space of the tip Jacobian (``(I - J^T (J J^T + lambda^2 I)^-1 J) g``), each followed by
    :func:`tip_ik` back onto the target; the first configuration that keeps ``margin`` (m), or None within
    :data:`PUSH_ITERATIONS`."""
    lo, hi = np.asarray(arm.limits.lower, float), np.asarray(arm.limits.upper, float)
    band = margin + PUSH_BAND
    for _ in range(PUSH_ITERATIONS):
        if truth.clearance(q) >= margin:
            return q
        g = truth.repulsion(q, band)
        J = _tip_jacobian(arm, q)
        ng = g - J.T @ np.linalg.solve(J @ J.T + TIP_DAMPING ** 2 * np.eye(3), J @ g)
        size = float(np.max(np.abs(ng)))
        if not size > 1e-12:
            return None
        q = tip_ik(arm, target, np.clip(q + PUSH_STEP * ng / size, lo, hi))
        if q is None:
            return None
    return q if truth.clearance(q) >= margin else None


class _Truth:
    """The oracle's checks against the truth: a pose's excess over a need, a straight motion's continuous
    check."""

    def __init__(self, scenario: Scenario):
        self.arm, self.world = scenario.arm, scenario.world
        self.base = scenario.known.base_segment(scenario.arm.shoulder_height)
        self.base_radius = scenario.known.base_radius
        self.lever = lever_arms(scenario.arm)
        if self.lever is None:
            raise InvalidSetting(f"the oracle needs a collision model with a lever bound; {scenario.arm.name} has none")
        self.evaluations = 0
        self.scene_geoms = [o.coal_geometry() for o in self.world.static]
        self.request = coal.DistanceRequest()
        self.request.enable_signed_distance = True

    def clearance(self, q) -> float:
        """The true clearance (m) of the arm at ``q``, and of its links to its own base (the planner keeps that
        too, from its known geometry)."""
        self.evaluations += 1
        c = self.world.clearance(self.arm, q)
        if self.base is not None:
            P = self.arm.chain_points(q)
            c = min(c, self.arm_base(P))
        return c

    def arm_base(self, P) -> float:
        d = min(float(point_segment_distances(P[1:2], *self.base)[0]), links_segment_distance(P[1:], *self.base))
        return d - self.base_radius - self.arm.link_radius

    def repulsion(self, q, band: float) -> np.ndarray:
        """A joint direction (nv,) that moves the links away from whatever is within ``band`` (m) of them:
        ``sum_pairs (band - d) J_p^T n`` over the obstacle-link pairs at signed distance ``d < band`` (``p`` the
        link's witness point, ``J_p`` its translational Jacobian, ``n`` the unit direction that increases
        ``d``: coal's normal reversed) and the chain points after the shoulder within ``band`` of the floor (``n``
        up)."""
        arm, model, data = self.arm, self.arm.model, self.arm.data
        q = np.asarray(q, float)
        arm.update_collision(q)
        pin.computeJointJacobians(model, data, q)
        g = np.zeros(model.nv)
        gm, gd = arm.collision_model, arm.collision_data

        def point_jacobian(joint: int, p: np.ndarray) -> np.ndarray:
            J = pin.getJointJacobian(model, data, joint, pin.LOCAL_WORLD_ALIGNED)
            r = p - data.oMi[joint].translation
            return J[:3] - pin.skew(r) @ J[3:]

        for geom, M in self.scene_geoms:
            tf_o = coal.Transform3s(M.rotation, M.translation)
            for j, go in enumerate(gm.geometryObjects):
                oMg = gd.oMg[j]
                res = coal.DistanceResult()
                d = coal.distance(go.geometry, coal.Transform3s(oMg.rotation, oMg.translation), geom, tf_o,
                                  self.request, res)
                if d < band:
                    p = np.asarray(res.getNearestPoint1(), float)
                    g += (band - d) * point_jacobian(int(go.parentJoint), p).T @ (-np.asarray(res.normal, float))
        floor = self.world.floor_z
        if floor is not None:  # the chain points after the shoulder (Arm.chain_points), the tip last
            tip = pin.updateFramePlacement(model, data, arm.frame_id(arm.tip_frame)).translation
            parent = model.frames[arm.frame_id(arm.tip_frame)].parentJoint
            points = [(j, data.oMi[j].translation) for j in range(3, model.njoints)] + [(parent, tip)]
            for joint, p in points:
                z = float(p[2]) - floor - arm.link_radius
                if z < band:
                    g += (band - z) * point_jacobian(joint, np.asarray(p, float))[2]
        return g

    def excess(self, need: float):
        return lambda q: self.clearance(q) - need

    def motion_keeps(self, qa, qb, need: float) -> bool:
        return sweep(self.excess(need), qa, qb, self.lever, resolution=SEGMENT_TOL).holds


def candidates(arm, truth: _Truth, target, q_held, margin: float, rng: np.random.Generator) -> list[np.ndarray]:
    """The safe configurations (rad) with the tip at ``target`` (m) that the oracle tries (module docstring,
    step 2), nearest to ``q_held`` first (None: no configuration held)."""
    lo, hi = np.asarray(arm.limits.lower, float), np.asarray(arm.limits.upper, float)
    base = reconfiguration_starts(arm, target)
    if q_held is not None:
        base.insert(0, np.asarray(q_held, float))
    seeds = list(base)
    for _ in range(PERTURBED):
        b = base[int(rng.integers(len(base)))]
        seeds.append(np.clip(b + rng.normal(0.0, PERTURB_STD, arm.nq), lo, hi))
    seeds.extend(rng.uniform(lo, hi, (UNIFORM, arm.nq)))
    out: list[np.ndarray] = []
    for q0 in seeds:
        q = tip_ik(arm, target, q0)
        if q is not None and truth.clearance(q) < margin:
            q = push(arm, truth, target, q, margin)
        if q is None or any(np.max(np.abs(q - c)) < DISTINCT for c in out):
            continue
        out.append(q)
    if q_held is not None:
        out.sort(key=lambda c: float(np.max(np.abs(c - q_held))))
    return out


def _ahead(k: int, m: int) -> list[int]:
    """The waypoints after ``k`` a search may reach: ``k + 1, k + 2, k + 4, ...`` and the last (of ``m``)."""
    out, d = [], 1
    while k + d < m:
        out.append(k + d)
        d *= 2
    if m - 1 > k and out[-1] != m - 1:
        out.append(m - 1)
    return out


def oracle_path(scenario: Scenario, n_waypoints: int | None = None, *, seconds: float = 2.0,
                planner: str = DEFAULT_PLANNER, seed: int = 0, margin: float | None = None,
                transit_margin: float | None = None) -> OraclePath:
    """The oracle along ``scenario``'s path (module docstring): ``n_waypoints`` (default the scenario's),
    ``seconds`` per waypoint's search, ``margin`` and ``transit_margin`` (m; default the scenario's
    settings), ``seed`` for its candidates' draws."""
    if not (math.isfinite(seconds) and seconds > 0):
        raise InvalidSetting(f"the oracle's search time must be a positive number of s, got {seconds!r}")
    t0 = time.perf_counter()
    arm, st = scenario.arm, scenario.settings
    margin = st.margin if margin is None else float(margin)
    transit = min(margin, st.transit_margin if transit_margin is None else float(transit_margin))
    truth = _Truth(scenario)
    s, targets = scenario.path.samples(int(n_waypoints or scenario.n_waypoints))
    m = len(s)
    lo, hi = np.asarray(arm.limits.lower, float), np.asarray(arm.limits.upper, float)
    rng = np.random.default_rng(seed)
    q = np.full((m, arm.nq), np.nan)
    reached = np.zeros(m, bool)
    motion: list[np.ndarray] = []
    searches: list[dict] = []
    held = None
    reason = ""
    cache: dict[int, list[np.ndarray]] = {}

    def cands(k):
        if k not in cache:
            cache[k] = candidates(arm, truth, targets[k], held, margin, rng)
        return cache[k]

    k = 0
    while k < m:
        if held is None:  # the start: the nearest safe candidate of this waypoint to the family's start
            c = cands(k)
            if c:
                held = c[0]
                q[k], reached[k] = held, True
                motion.append(held)
            k += 1
            continue
        step = tip_ik(arm, targets[k], held)
        if step is not None and truth.clearance(step) < margin:
            step = push(arm, truth, targets[k], step, margin)
        if step is not None and truth.motion_keeps(held, step, transit):
            held = step
            q[k], reached[k] = held, True
            motion.append(held)
            k += 1
            continue
        cache.pop(k, None)  # the candidates nearest to what is held now
        straight = next((c for c in cands(k) if truth.motion_keeps(held, c, transit)), None)
        if straight is not None:
            held = straight
            q[k], reached[k] = held, True
            motion.append(held)
            k += 1
            continue
        goal_at, path, why = _search(truth, lo, hi, held, k, [k], cands, transit, 0.25 * seconds, planner, searches)
        if path is None:
            goal_at, path, why = _search(truth, lo, hi, held, k, _ahead(k, m), cands, transit, 0.75 * seconds,
                                         planner, searches)
        if path is None:
            q[k:] = held
            reason = f"waypoint {k}: {why}"
            break
        q[k:goal_at] = held
        motion.extend(path[1:])
        held = path[-1]
        q[goal_at], reached[goal_at] = held, True
        k = goal_at + 1
    return OraclePath(s=s, targets=targets, q=q, reached=reached,
                      motion=np.array(motion) if motion else np.zeros((0, arm.nq)), searches=tuple(searches),
                      time_s=time.perf_counter() - t0, margin=margin, transit_margin=transit, reason=reason)


def _search(truth, lo, hi, held, k, waypoints, cands, need, seconds, planner, searches):
    """One OMPL search from ``held`` to the candidates of ``waypoints``: ``(waypoint reached, path, why not)``."""
    goals, owner = [], []
    for w in waypoints:
        for c in cands(w):
            goals.append(c)
            owner.append(w)
    if not goals:
        why = f"no safe configuration with the tip on waypoint(s) {waypoints[0]}..{waypoints[-1]}"
        searches.append({"waypoint": k, "goals": 0, "found": False, "reached": -1, "time_s": 0.0, "reason": why})
        return -1, None, why
    found = search_motion(truth.excess(need), truth.lever, lo, hi, held, goals, resolution=SEGMENT_TOL,
                          time_limit=seconds, planner=planner)
    at = owner[found.goal] if found.found else -1
    searches.append({"waypoint": k, "goals": len(goals), "found": found.found, "reached": at,
                     "time_s": found.time_s, "reason": found.reason})
    return at, (found.path if found.found else None), found.reason


def score_oracle(scenario: Scenario, oracle: OraclePath) -> dict:
    """The scorer's columns for the oracle (:func:`planner.evaluation.scoring.score`'s names where they apply;
    lengths in m): its reached waypoints and every edge of its motion scored against the truth, independently
    of its own checks."""
    c = true_clearance(scenario, oracle.q)
    ok = oracle.reached
    collide = np.nan_to_num(c, nan=np.inf) < 0.0
    seg_collides, seg_least, seg_bound = segment_clearances(scenario, oracle.motion)
    fin = np.isfinite(seg_least)
    return {"n_waypoints": int(len(c)), "colliding_waypoints": int(np.sum(collide & ok)),
            "silent_collisions": int(np.sum(collide & ok)), "colliding_segments": int(np.sum(seg_collides)),
            "silent_segment_collisions": int(np.sum(seg_collides)),
            "min_segment_clearance_m": float(np.min(seg_least[fin])) if np.any(fin) else float("nan"),
            "min_segment_bound_m": float(np.min(seg_bound[fin])) if np.any(fin) else float("nan"),
            "min_true_clearance_ok_m": float(np.nanmin(c[ok])) if np.any(ok) else float("nan"),
            "completed_fraction": oracle.completed_fraction,
            "oracle_searches": len(oracle.searches), "oracle_reason": oracle.reason, **detection_scores(scenario),
            "runtime_s": float(oracle.time_s)}


__all__ = ["OraclePath", "candidates", "oracle_path", "score_oracle", "tip_ik"]
