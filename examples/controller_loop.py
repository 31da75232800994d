"""Drive the reactive controller by hand, one control period at a time, against a simulated world.

``Controller.step(t, q_measured, readings)`` is what a real arm runs every period (10 ms): it takes the
time (s), the measured configuration (rad) and the triplet readings that arrived since the last step,
and returns a command (position, velocity, acceleration for the next period) with a status. Here the
world is the paper's column (``World``), the boards are simulated in time (``TimedEchoSimulator``:
three sensors in turn, each waiting for its echo) and tracking is perfect: the arm is where it was
commanded. The controller never sees the world, only the readings.

Run: ``python examples/controller_loop.py``
"""

import numpy as np

from planner import Controller, PolynomialIK, TimedEchoSimulator, World, paper_column

scenario = paper_column()
controller = Controller.for_scenario(scenario)  # clearance mode, the scenario's sensors and known floor
world = World(scenario.obstacles, floor_z=0.0)  # the truth: only the simulator and the scorer read it
boards = TimedEchoSimulator(world, scenario.arm, rng=np.random.default_rng(0))

# start at rest on the path's first point (the free-space IK there)
q = PolynomialIK(scenario.arm).solve(scenario.path.point(scenario.path.start)).q
period = controller.control.period
last = None
for i in range(int(6.0 / period)):  # six simulated seconds: past the column
    t = i * period
    readings = boards.poll(t, q)  # the lines the boards finished sending by t
    command = controller.step(t, q, readings)
    q = command.q  # perfect tracking
    if command.status != last or i % 50 == 0:
        clearance = world.clearance(scenario.arm, q, t)
        print(f"t = {t:5.2f} s  {command.status:9s}  path at {np.degrees(command.s):6.1f} deg  "
              f"critical points {command.n_critical}  true clearance {clearance:+.3f} m  {command.reason}")
        last = command.status
