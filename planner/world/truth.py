"""The truth of a run: the obstacles, the moving obstacles and the world's own floor.

The truth is read by the simulators (:mod:`planner.world.echoes`) and the scorer
(:mod:`planner.evaluation.scoring`), never by the planner or the controller (docs/design.md section 2b).
Its floor is the scene's, not what the planner is told (:class:`planner.model.known.KnownGeometry`): a
planner told there is no floor is still scored against the real one.

**True clearance** (:func:`true_clearance`, the one implementation): the smallest signed distance (m,
negative when penetrating) between the arm's collision capsules and

* every obstacle, exactly (coal, :meth:`planner.model.obstacles.Scene.min_distance`), and
* the floor plane ``z = floor_z``: ``min_j z_j - r_link`` over the joints and the tip (the links are
  straight capsules of radius ``r_link`` between them, so their lowest point is at a joint).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from planner.core.errors import InvalidSetting, InvalidType
from planner.model.obstacles import Scene
from robots.arm import Arm


def floor_clearance(arm: Arm, q: np.ndarray, floor_z: float | None) -> float:
    """Signed clearance (m) of the arm at ``q`` (rad) to the floor plane ``z = floor_z`` (m): ``min_j z_j -
    floor_z - r_link`` over the chain points after the base (inf without a floor)."""
    if floor_z is None:
        return math.inf
    return float(np.min(arm.chain_points(q)[1:, 2]) - floor_z - arm.link_radius)


def true_clearance(arm: Arm, q: np.ndarray, scene, floor_z: float | None) -> float:
    """True clearance (m) of the arm at ``q`` (rad): the smaller of ``scene.min_distance(arm, q)`` (any object
    with that method, e.g. a :class:`planner.model.obstacles.Scene`; None: no obstacle) and
    :func:`floor_clearance` (module docstring)."""
    d = math.inf if scene is None else float(scene.min_distance(arm, q))
    return min(d, floor_clearance(arm, q, floor_z))


def check_floor(floor_z: float | None) -> float | None:
    """``floor_z`` as a float (m), or None (no floor); :class:`InvalidSetting` when not finite."""
    if floor_z is None:
        return None
    if not (isinstance(floor_z, (int, float)) and math.isfinite(floor_z)):
        raise InvalidSetting(f"the true floor's height must be a finite number of m or None, got {floor_z!r}")
    return float(floor_z)


class World:
    """The truth of a run in time: static obstacles, moving ones (each with its known trajectory) and the floor.

    Args:
        static: obstacles (or a :class:`Scene`) that stay where they are.
        moving: objects with ``at(t)`` (the obstacle at time ``t`` s, or None when absent) and ``max_speed``
            (m/s), e.g. :mod:`planner.world.moving`.
        floor_z: the height of the world's floor plane, m (None: no floor); default z = 0.
    """

    def __init__(self, static: Sequence = (), moving: Sequence = (), floor_z: float | None = 0.0):
        self.static = list(static.obstacles if isinstance(static, Scene) else static)
        self.moving = list(moving)
        for m in self.moving:
            if not (hasattr(m, "at") and hasattr(m, "max_speed")):
                raise InvalidType(f"a moving obstacle needs at(t) and max_speed, got {m!r}")
        self.floor_z = check_floor(floor_z)
        self._static_scene = Scene(self.static)

    @property
    def max_speed(self) -> float:
        """Fastest obstacle point of the world, m/s (0 for a static world)."""
        return max((m.max_speed for m in self.moving), default=0.0)

    @property
    def reactive(self) -> bool:
        """Does an obstacle of the world move with the arm (one with ``follow``, e.g.
        :class:`planner.world.moving.ChasingSphere`)? Then the closed loop calls :meth:`advance` every period."""
        return any(getattr(m, "reactive", False) for m in self.moving)

    def advance(self, t: float, arm: Arm, q: np.ndarray) -> None:
        """The world at time ``t`` (s) with the arm at ``q`` (rad): every obstacle that moves with the arm
        (``follow(t, chain_points)``) moves on to ``t``. The simulators call it before reading the world at ``t``,
        in increasing ``t``; a world without such obstacles ignores it."""
        followers = [m for m in self.moving if getattr(m, "reactive", False)]
        if followers:
            pts = arm.chain_points(np.asarray(q, float))
            for m in followers:
                m.follow(t, pts)

    def retrace(self, arm: Arm, times, qs) -> None:
        """Move the obstacles that move with the arm as they moved in a recorded run (every period's time, s, and
        the arm's pose there, rad: a :class:`planner.runs.closed_loop.ClosedLoopRun`'s ``t`` and ``q``): each is
        reset and advanced along the record, which is what the closed loop fed it. A fresh world of the same seed
        then replays that run's motion."""
        for m in self.moving:
            if getattr(m, "reactive", False):
                m.reset()
        qs = np.reshape(np.asarray(qs, float), (len(times), -1))
        for t, q in zip(times, qs):
            self.advance(float(t), arm, q)

    def obstacles_at(self, t: float) -> list:
        """Where every obstacle is at time ``t`` (s); absent ones are left out."""
        return self.static + self._moving_at(t)

    def _moving_at(self, t: float) -> list:
        return [o for o in (m.at(t) for m in self.moving) if o is not None]

    def clearance(self, arm: Arm, q: np.ndarray, t: float = 0.0) -> float:
        """:func:`true_clearance` (m) of the arm at ``q`` at time ``t`` (s): every obstacle where it is at ``t``,
        and the floor."""
        d = true_clearance(arm, q, self._static_scene, self.floor_z)
        now = self._moving_at(t)
        return min(d, Scene(now).min_distance(arm, q)) if now else d
