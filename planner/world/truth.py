"""The truth of a closed-loop run: the obstacles, the moving obstacles and the world's own floor.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from planner.model.obstacles import Scene
from robots.arm import Arm
from planner.core.errors import InvalidType


class World:
    """The truth of a run in time: static obstacles and moving ones, each with its known trajectory.

    Only the simulator (:class:`TimedEchoSimulator`) and the scorer read it; a controller never does.
    """

    def __init__(self, static: Sequence = (), moving: Sequence = (), floor_z: float | None = 0.0):
        self.static = list(static.obstacles if isinstance(static, Scene) else static)
        self.moving = list(moving)
        for m in self.moving:
            if not (hasattr(m, "at") and hasattr(m, "max_speed")):
                raise InvalidType(f"a moving obstacle needs at(t) and max_speed, got {m!r}")
        self.floor_z = floor_z
        self._static_scene = Scene(self.static)

    @property
    def max_speed(self) -> float:
        """Fastest obstacle point of the world, m/s (0 for a static world)."""
        return max((m.max_speed for m in self.moving), default=0.0)

    def obstacles_at(self, t: float) -> list:
        """Where every obstacle is at time ``t`` (s); absent ones are left out."""
        return self.static + [o for o in (m.at(t) for m in self.moving) if o is not None]

    def clearance(self, arm: Arm, q: np.ndarray, t: float) -> float:
        """True clearance (m, negative when penetrating) of the arm at ``q`` at time ``t``: coal against every
        obstacle where it is at ``t``, and the floor plane."""
        d = self._static_scene.min_distance(arm, q)
        now = [o for o in (m.at(t) for m in self.moving) if o is not None]
        if now:
            d = min(d, Scene(now).min_distance(arm, q))
        if self.floor_z is not None:
            d = min(d, float(np.min(arm.chain_points(q)[1:, 2]) - self.floor_z - arm.link_radius))
        return float(d)
