"""Every smoothing method on the paper's column scenario and on the two-obstacle scenario.

Waypoints: the IK plan in mode ``clearance`` (through the critical points as
in the paper, plus a hard link-obstacle margin), so the waypoints are
collision-free and the rows compare what the *smoothing* does; the paper
scenario is also compared on its paper-mode waypoints (label
``paper_semicircle_column/paper-ik``), which collide with the column
whatever the smoothing, because the IK path itself does. Nominal timing:
0.05 s per degree of base angle (9 s for the semicircle). ``trajopt`` gets
the arm, the path, every sphere sensed along the run, the known floor and base and the scenario's margin. See
:mod:`planner.runs.comparison`.

Writes ``results/compare_smoothing/``: ``comparison.json`` (one row per
scenario and method), ``comparison.csv``, ``metrics.json`` (the raw/method
spike ratios, trajopt build vs solve time, violations, ...), the trajectories
(``trajectories/*.npz``) and per scenario ``joints_*.png``,
``ee_paths_*.png``, ``metrics_*.png``; prints the table and the ratios.

Run: ``python experiments/compare_smoothing.py [--quick]``.
"""

from __future__ import annotations

import json
from pathlib import Path

from planner.runs import comparison as cmp
from planner.world.scenario import paper_column, two_obstacles
from planner.viz import replay as viz
from planner.runs.results import experiment_args, results_dir, write_metrics
from planner.model.trajectory import Trajectory

# quick: 4 deg steps (the same 9 s nominal duration) and a coarse trajopt; full: the scenarios' 181 waypoints
# (1 deg steps) and trajopt's default 60 knots
QUICK = dict(n_waypoints=46, trajopt_options={"n_knots": 30})
FULL = dict(n_waypoints=None, trajopt_options=None)


def run(out_dir: Path | None = None, quick: bool = False) -> dict:
    out = results_dir("compare_smoothing", out_dir)
    scenarios = [paper_column(), two_obstacles()]
    metrics = cmp.run_comparison(scenarios, out, paper_ik=[scenarios[0].name], **(QUICK if quick else FULL))
    metrics["quick"] = quick
    write_metrics(out, metrics)
    s0, method = scenarios[0], "ruckig"  # one replay: the paper scenario, smoothed by Ruckig
    traj = out / "trajectories" / f"{cmp.file_label(s0.name)}__{method}.npz"
    if traj.exists():
        viz.replay_trajectory(out, s0.arm, Trajectory.from_npz(traj), title=f"{s0.name}: {method}",
                              scene=viz.ReplayScene.of_scenario(s0))
    rows = json.loads((out / "comparison.json").read_text())
    cmp.print_report(rows, metrics["ratios_raw_over_method"], metrics["failures"])
    print(f"results written to {out}")
    return metrics


if __name__ == "__main__":
    args = experiment_args(__doc__)
    run(out_dir=args.out, quick=args.quick)
