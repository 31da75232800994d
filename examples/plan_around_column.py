"""Plan the paper's column in clearance mode and print the score.

The 4-link arm (0.25 m links) follows the paper's semicircle (radius 0.7 m, 0.15 m high, base angle
-90 to +90 degrees) past a column hanging from the ceiling. The planner knows only its echoes and the
floor; the scorer measures the true clearance (m, negative when penetrating) against the real column.

Run: ``python examples/plan_around_column.py``
"""

from planner import Mode, paper_column, plan, score

scenario = paper_column(n_waypoints=61)  # 3 degrees between waypoints
planned = plan(scenario, Mode.CLEARANCE, seed=0)  # echo noise seeded

print(f"{scenario.name}: {len(planned.q)} waypoints, completed fraction {planned.completed_fraction:.2f}")
print(f"critical points at once: at most {planned.n_critical.max()}")
for name, value in score(scenario, planned).items():
    print(f"  {name:26s} {value}")
