"""The world side of a run: the true scene and the echoes it sends back to the arm.

The planner never sees the scene (DESIGN.md section 2b). :class:`EchoSimulator`
holds it and turns the arm's configuration into the readings its triplets
would report (:class:`planner.sensing.readings.TripletReading`), with the
HC-SR04 model of :mod:`planner.sensing.echo` (cone, noise, quantised echo
time, time-outs). The scorer (:mod:`planner.evaluation`) uses the same scene
to measure true clearance afterwards.

A cheap, exact pre-filter skips the echo model for a sensor whose cone sector
(apex, axis, half-angle, out to the sensor's span) cannot reach an obstacle's
bounding sphere; it changes no reading.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from planner.obstacles import Scene
from planner.sensing.echo import EchoSensorModel, SensorTriplet, nearest_in_cone
from planner.sensing.readings import TripletReading
from robots.arm import Arm


def bounding_sphere(obstacle) -> tuple[np.ndarray, float] | None:
    """A sphere (centre, radius; m) containing ``obstacle`` (None when unbounded, e.g. a wall)."""
    try:
        A, B, r = obstacle.capsule()
    except (NotImplementedError, AttributeError):
        return None
    A, B = np.asarray(A, float), np.asarray(B, float)
    return 0.5 * (A + B), 0.5 * float(np.linalg.norm(B - A)) + float(r)


class EchoSimulator:
    """Fires an arm's triplets against a scene.

    Args:
        scene: a :class:`planner.obstacles.Scene` or a sequence of obstacles.
        arm: the arm carrying the triplet frames.
        frames: names of the triplet frames to fire (default: all of the arm's).
        sensor: the sensor model of every sensor.
        rng: noise source (None: noise-free, ranges rounded to the tick).
    """

    def __init__(self, scene, arm: Arm, frames: Sequence[str] | None = None, sensor: EchoSensorModel | None = None,
                 rng: np.random.Generator | None = None):
        self.obstacles = list(scene.obstacles if isinstance(scene, Scene) else scene)
        self.arm = arm
        self.sensor = sensor or EchoSensorModel()
        self.frames = tuple(frames if frames is not None else arm.sensor_frames)
        self.rng = rng
        self.triplets = [SensorTriplet.from_arm(arm, f, self.sensor) for f in self.frames]
        self._bounds = [bounding_sphere(o) for o in self.obstacles]
        self.n_fired = 0

    def _range(self, apex: np.ndarray, axis: np.ndarray) -> float:
        s = self.sensor
        best = math.inf
        for ob, bs in zip(self.obstacles, self._bounds):
            if bs is not None:
                v = bs[0] - apex
                dist = float(np.linalg.norm(v))
                if dist - bs[1] > min(s.max_range, best):
                    continue
                if dist > bs[1]:
                    ang = math.acos(max(-1.0, min(1.0, float(v @ axis) / dist)))
                    if ang - math.asin(min(1.0, bs[1] / dist)) > s.half_angle:
                        continue
            best = min(best, nearest_in_cone(ob, apex, axis, s.half_angle, max_range=s.max_range))
        return best

    def fire(self, q: np.ndarray, t: float = 0.0) -> list[TripletReading]:
        """The readings of every triplet with the arm at ``q`` (each sensor fired in turn, no cross-talk)."""
        out = []
        for tri in self.triplets:
            pl = self.arm.frame_placement(q, tri.frame)
            axis = pl.rotation[:, 0]
            echo = tuple(self.sensor.echo_time_us(self._range(apex, axis), self.rng)
                         for apex in tri.positions_world(pl))
            out.append(TripletReading(tri.frame, echo, t))  # type: ignore[arg-type]
            self.n_fired += 3
        return out
