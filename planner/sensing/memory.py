"""Critical points per sensed obstacle: created, followed, held and released from the sensors alone.

The paper creates a critical point, the midpoint of the triplet origin ``O``
and the located obstacle point ``P``, when ``|OP|`` falls below a threshold,
and drops it when the obstacle recedes. Which obstacle a point belongs to is
not known to a real arm: here the located points (trilaterated or saturated
readings, world frame) are **clustered**: a point within ``cluster_radius``
(m) of a point of an existing cluster joins it, otherwise it starts a new one.
One cluster is one sensed obstacle and has at most one critical point.

Per sensing step and cluster, the observation with the smallest ``|OP|``
speaks for it:

* **create**: an inactive cluster becomes active when an observation from a
  triplet looking along the motion (``may_create``) has ``|OP| < create_below``;
* **follow**: an active cluster seen with ``|OP| <= release_above`` takes the
  new critical point;
* **hold**: otherwise an active cluster keeps its last critical point (world
  frame; the obstacles are taken as static between readings);
* **release**: an active cluster is released only when the arm is *past* it:
  every point of the cluster lies behind the arm plane (against the motion)
  by more than its uncertainty ``u``, and every link is farther than
  ``release_above + u`` from every point of the cluster. The release looks at
  all the cluster's points, not at the last noisy one, so one noisy reading
  cannot release it early.

Three more release rules serve other users of the same memory:

* *the paper's* (``release="paper"``, the planner's ``paper`` mode): a
  critical point exists while a triplet looking along the motion senses its
  obstacle within ``release_above`` (the hysteresis: created below
  ``create_below``, kept up to ``release_above``); triplets looking back
  neither keep nor move it. Seen farther, it is released; not seen (the
  avoiding motion takes the sensors off it), it is held until its point ``P``
  lies more than ``release_above`` behind the arm plane, the distance a
  triplet looking back would measure. On the paper's column this gives the
  paper's R2, about -20 to +20 degrees (Fig. 5);
* *no arm* (``chain_points=None``: a triplet on a bench, ``planner sense``):
  released when the triplet that holds it reports its obstacle farther than
  ``release_above``, somewhere else, or nothing at all (a partial or rejected
  reading holds it);
* *stale* (``forget_after`` set, the reactive controller's moving world): a
  located point older than ``forget_after`` seconds is dropped, and a cluster
  left without points is released.

``u`` is the location uncertainty of a trilaterated point at the creation
range (m): the lateral coordinates come from range differences over the
baseline ``2d``, so ``u = 3 sqrt(2) sigma create_below / (2 d) + tick``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner.model.geometry import segment_distances
from planner.sensing.readings import TripletObservation, TripletStatus
from planner.core.validation import positive_real
from planner.core.errors import InvalidSetting


@dataclass(frozen=True)
class ActivePoint:
    """An active critical point of one sensed obstacle (cluster)."""

    obstacle: int  # cluster id
    critical_world: np.ndarray
    p_world: np.ndarray
    distance: float
    frame: str
    seen: bool  # measured at this step (False: held)


def _held(a: ActivePoint) -> ActivePoint:
    """``a`` kept where it was, not measured at this step."""
    return ActivePoint(a.obstacle, a.critical_world, a.p_world, a.distance, a.frame, False)


@dataclass
class _Cluster:
    id: int
    points: np.ndarray  # (n, 3) located points, m
    active: ActivePoint | None = None
    last_seen: int = 0
    stamps: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (n,) time of each point, s


#: the release rules of :class:`CriticalPointMemory` (module docstring)
RELEASE_RULES = ("past", "paper")


@dataclass
class CriticalPointMemory:
    """Clusters of located points and their critical points (module docstring).

    Attributes:
        create_below, release_above: thresholds on ``|OP|``, m.
        uncertainty: ``u``, m.
        cluster_radius: m.
        max_points: points kept per cluster (the newest).
        forget_after: seconds after which a located point is dropped (None: never).
        release: the release rule, one of :data:`RELEASE_RULES` (module docstring): ``"past"`` (the arm past
            every point of the obstacle) or ``"paper"`` (no triplet looking along the motion senses it within
            ``release_above``, and it is not ahead of the arm plane by more than that).
    """

    create_below: float
    release_above: float
    uncertainty: float = 0.0
    cluster_radius: float = 0.12
    max_points: int = 400
    forget_after: float | None = None
    release: str = "past"
    clusters: list[_Cluster] = field(default_factory=list)
    _next: int = 0
    _step: int = 0
    _now: float = 0.0

    def __post_init__(self):
        self.create_below = positive_real("create_below", self.create_below, unit="m")
        self.release_above = positive_real("release_above", self.release_above, unit="m")
        if not self.release_above >= self.create_below:
            raise InvalidSetting(f"release_above ({self.release_above:g} m) must be >= create_below "
                                 f"({self.create_below:g} m): the hysteresis")
        if self.release not in RELEASE_RULES:
            raise InvalidSetting(f"release must be one of {RELEASE_RULES}, got {self.release!r}")
        if self.uncertainty < 0 or self.cluster_radius <= 0:
            raise InvalidSetting("uncertainty must be >= 0 and cluster_radius > 0")
        if self.forget_after is not None and not (math.isfinite(self.forget_after) and self.forget_after > 0):
            raise InvalidSetting(f"forget_after must be a positive number of seconds or None, got {self.forget_after!r}")

    def _assign(self, p: np.ndarray) -> _Cluster:
        best, best_d = None, math.inf
        for c in self.clusters:
            d = float(np.min(np.linalg.norm(c.points - p, axis=1)))
            if d < best_d:
                best, best_d = c, d
        if best is not None and best_d <= self.cluster_radius:
            best.points = np.vstack([best.points, p])[-self.max_points:]
            best.stamps = np.append(best.stamps, self._now)[-self.max_points:]
            return best
        c = _Cluster(self._next, p[None, :].copy(), stamps=np.array([self._now]))
        self._next += 1
        self.clusters.append(c)
        return c

    def update(self, observations, may_create, chain_points: np.ndarray | None, q0: float = 0.0,
               link_radius: float = 0.0, approach_sign: float = 1.0, t: float | None = None) -> list[ActivePoint]:
        """Feed one sensing step.

        Args:
            observations: the step's :class:`TripletObservation` s.
            may_create: ``may_create(frame) -> bool``: does this triplet look along the motion?
            chain_points: (N+1, 3) chain points of the pose the readings were taken at, m (None: no arm,
                the bench rule whatever ``release`` says).
            q0: azimuth of that pose, rad.
            link_radius: m.
            approach_sign: +1 when the base angle increases along the path, -1 otherwise.
            t: time of the step, s (stamps the located points; default the previous time).

        Returns:
            The active critical points, ordered by cluster id.
        """
        self._step += 1
        if t is not None:
            self._now = max(self._now, float(t))
        if self.forget_after is not None and self.clusters:
            kept, limit = [], self._now - self.forget_after
            for c in self.clusters:
                if len(c.stamps) and c.stamps[0] >= limit:  # the stamps only grow: every point is fresh
                    kept.append(c)
                    continue
                fresh = c.stamps >= limit
                c.points, c.stamps = c.points[fresh], c.stamps[fresh]
                if len(c.points):
                    kept.append(c)
            self.clusters = kept
        paper = self.release == "paper" and chain_points is not None
        best: dict[int, TripletObservation] = {}
        for o in observations:
            if o.status not in (TripletStatus.LOCATED, TripletStatus.SATURATED) or o.p_world is None:
                continue
            c = self._assign(o.p_world)
            c.last_seen = self._step
            if (c.active is None or paper) and not may_create(o.frame):
                continue  # only a triplet looking along the motion creates (and, by the paper's rule, keeps)
            if c.id not in best or o.distance < best[c.id].distance:
                best[c.id] = o
        if not self.clusters:
            return []
        sign = 1.0 if approach_sign >= 0 else -1.0
        n_plane = np.array([-math.sin(q0), math.cos(q0), 0.0])
        # frames whose reading this step says where their obstacle is, or that there is none
        reporting = {o.frame for o in observations
                     if o.status in (TripletStatus.NO_ECHO, TripletStatus.LOCATED, TripletStatus.SATURATED)}
        for c in self.clusters:
            o = best.get(c.id)
            if c.active is None:
                if o is not None and may_create(o.frame) and o.distance < self.create_below:
                    c.active = ActivePoint(c.id, o.critical_world, o.p_world.copy(), o.distance, o.frame, True)
                continue
            if o is not None and o.distance <= self.release_above:
                c.active = ActivePoint(c.id, o.critical_world, o.p_world.copy(), o.distance, o.frame, True)
                continue
            if chain_points is None:
                # no arm: its triplet sees it beyond release_above, elsewhere, or nothing
                if c.active.frame in reporting:
                    c.active = None
                else:
                    c.active = _held(c.active)
                continue
            if paper:
                # the paper's rule: seen beyond release_above by a triplet looking along the motion, or, unseen,
                # its point ``P`` more than release_above behind the arm plane
                if o is not None or -sign * float(c.active.p_world @ n_plane) > self.release_above:
                    c.active = None
                else:
                    c.active = _held(c.active)
                continue
            a, b = chain_points[:-1], chain_points[1:]
            behind = -sign * (c.points @ n_plane)
            near = float(np.min(segment_distances(a, b, c.points))) - link_radius
            if np.all(behind > self.uncertainty) and near > self.release_above + self.uncertainty:
                c.active = None
            else:
                c.active = _held(c.active)
        return [c.active for c in sorted(self.clusters, key=lambda c: c.id) if c.active is not None]

    def reset(self) -> None:
        self.clusters.clear()
        self._next = 0
        self._step = 0
