"""A new obstacle shape: a beam lying askew across the arm's path, sensed by the echoes and scored.

An obstacle implements the ``Obstacle`` protocol: ``coal_geometry()`` (its coal shape and the shape
frame's world placement: the echo model and the scorer use it), ``capsule()`` (a capsule containing it,
``(A, B, r)`` in m: the IK's clearance constraints and the simulator's pre-filter use it) and ``name``.
Nothing else in the planner changes: the simulator fires the arm's triplets at the beam, the planner
sees only the echoes, and the scorer measures the true clearance (m) against the beam's box. The
paper's construction (``paper`` mode: the curve through the critical point) runs into the beam; the
clearance mode keeps its margin from what it sensed.

Run: ``python examples/custom_obstacle.py``
"""

import math
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from planner import Mode, Obstacle, make_scenario, plan, score


@dataclass(frozen=True)
class Beam:
    """A horizontal beam of square section: centre (m), length and width (m), heading ``yaw`` (rad)."""

    centre: tuple[float, float, float]
    length: float
    width: float
    yaw: float
    name: str = "beam"

    def coal_geometry(self):
        turn = pin.utils.rotate("z", self.yaw)  # the box's x axis along the beam
        return coal.Box(self.length, self.width, self.width), pin.SE3(turn, np.array(self.centre))

    def capsule(self):
        axis = 0.5 * self.length * np.array([math.cos(self.yaw), math.sin(self.yaw), 0.0])
        c = np.array(self.centre)
        return c - axis, c + axis, math.sqrt(0.5) * self.width  # the section's half diagonal


beam = Beam(centre=(0.42, 0.1, 0.5), length=0.5, width=0.06, yaw=math.radians(60.0))
assert isinstance(beam, Obstacle)  # the protocol is checked at run time

scenario = make_scenario([beam], name="beam", n_waypoints=61)  # the 4-link arm, 1 m reach
for mode in (Mode.PAPER, Mode.CLEARANCE):
    planned = plan(scenario, mode)
    scores = score(scenario, planned)
    print(f"{mode.value:9s}  sensed: {len(planned.sensed_spheres)} spheres in the model at the end, "
          f"at most {planned.n_critical.max()} critical points at once; scored: true clearance "
          f"{scores['min_true_clearance_m']:+.3f} m, {scores['colliding_waypoints']} colliding waypoints, "
          f"completed fraction {scores['completed_fraction']:.2f}")
