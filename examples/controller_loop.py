"""Drive the reactive controller by hand, one control period at a time, against a simulated world.

``Controller.step(t, q_measured, readings)`` is what a real arm runs every period (10 ms): it takes the
time (s), the measured configuration (rad) and the triplet readings that arrived since the last step,
and returns a command (position, velocity, acceleration for the next period) with a status. Here the
world is the paper's column (``World``), the boards are simulated in time (``TimedEchoSimulator``:
three sensors in turn, each waiting for its echo) and tracking is perfect: the arm is where it was
commanded. The controller never sees the world, only the readings.

The loop by hand is lock-step: the simulated clock stands still while the controller computes
(``wait=True``: the planning a step asks for is done before it returns), so the run is the same on any
machine. At the end, two seconds of the same on the wall clock (``simulate(..., clock="wall")``, a
real-time scheduler: the world moves while the controller computes, a step that returns after the next
period is a deadline miss) print how the controller kept the clock.

Run: ``python examples/controller_loop.py``
"""

import numpy as np

from planner import Controller, PolynomialIK, TimedEchoSimulator, World, paper_column, simulate

scenario = paper_column()
controller = Controller.for_scenario(scenario)  # clearance mode, the scenario's sensors and known floor
world = World(scenario.obstacles, floor_z=0.0)  # the truth: only the simulator and the scorer read it
boards = TimedEchoSimulator(world, scenario.arm, rng=np.random.default_rng(0))

# start at rest on the path's first point (the free-space IK there)
q0 = PolynomialIK(scenario.arm).solve(scenario.path.point(scenario.path.start)).q
q = q0
period = controller.control.period
last = None
for i in range(int(6.0 / period)):  # six simulated seconds: past the column
    t = i * period
    readings = boards.poll(t, q)  # the lines the boards finished sending by t
    command = controller.step(t, q, readings, wait=True)  # lock-step: the clock waits for the step
    q = command.q  # perfect tracking
    if command.status != last or i % 50 == 0:
        clearance = world.clearance(scenario.arm, q, t)
        print(f"t = {t:5.2f} s  {command.status:9s}  path at {np.degrees(command.s):6.1f} deg  "
              f"critical points {command.n_critical}  true clearance {clearance:+.3f} m  {command.reason}")
        last = command.status
controller.close()

# the wall clock: a fresh controller and boards, two real seconds
with Controller.for_scenario(scenario) as live:
    run = simulate(live, world, TimedEchoSimulator(world, scenario.arm, rng=np.random.default_rng(0)), q0,
                   duration=2.0, clock="wall")
info = run.info
print(f"wall clock: {info['deadline_misses']} deadline miss(es) in {info['steps']} steps, "
      f"step {info['step_time_ms']['median']:.2f} ms median / {info['step_time_ms']['max']:.1f} ms max, "
      f"min true clearance {np.min(run.true_clearance):+.3f} m")
