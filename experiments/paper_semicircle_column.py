"""The paper's column scenario (Figs. 4-8): a semicircle past a column hanging from the ceiling.

The 4-link arm follows the semicircle (radius 0.7 m, height 0.15 m, base
angle -90 -> +90 deg) past a column at azimuth 0 that the free-space
parabola would hit. The default sensor layout's triplets sense it;
trilaterated critical points switch the IK from the parabola to the cubic
(:mod:`planner.planning.path_planner`). Runs the modes ``free``, ``paper``, ``clearance``
and ``relaxed`` with echo sensing, from the sensors alone (the scene is the
simulator's and the scorer's); linearises the paper-mode profile by eqs. 3-4
(:mod:`planner.runs.reproduction`); writes ``results/paper_semicircle_column/``
(metrics.json, profiles.npz, PNG figures).

**Closed loop.** The same scenario is then run through the reactive
controller (:class:`planner.planning.controller.Controller`, clearance mode, 10 ms
period, the firmware's sensing timing) and compared with the offline
clearance plan: ``metrics.json`` gains ``closed_loop`` (its scores) and
``offline_vs_closed_loop`` (minimum true clearance, completion, freezes),
and ``closed_loop.png`` is written. The loop runs **lock-step**
(:func:`planner.runs.closed_loop.simulate` with ``clock="lockstep"``: the
clock stands still while the controller computes), so its documented
numbers reproduce on any machine; ``planner run`` shows the same scenario on
the wall clock.

Run: ``python experiments/paper_semicircle_column.py [--quick]``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from planner.viz import plotting
from planner.world.scenario import Scenario, paper_column
from planner.runs.closed_loop import simulate
from planner.planning.controller import Controller
from planner.planning.reaction import reaction_budget
from planner.evaluation.scoring import score_closed_loop
from planner.runs.reproduction import reproduce
from planner.runs.results import experiment_args, format_table, results_dir, write_metrics
from planner.world.echoes import TimedEchoSimulator
from planner.world.truth import World
from planner.planning.solvers import SolverCache


def closed_loop(scen: Scenario, seed: int = 0, duration: float = 30.0):
    """The scenario through the reactive controller: ``(run, scores, budget)``."""
    ctl = Controller.for_scenario(scen, solvers=SolverCache.for_scenario(scen))
    world = World(scen.obstacles)
    sim = TimedEchoSimulator(world, scen.arm, scen.triplets, scen.sensor, np.random.default_rng(seed))
    q0 = ctl.planner.start(scen.path.point(scen.path.start)).q
    run = simulate(ctl, world, sim, q0, duration=duration, clock="lockstep", progress="closed loop")
    budget = reaction_budget(ctl)
    return run, score_closed_loop(run, scen.arm, ctl.limits, budget=budget), budget


def run(out_dir: Path | None = None, quick: bool = False) -> dict:
    scen = paper_column()
    metrics = reproduce(scen, out_dir, quick)
    out = results_dir(scen.name, out_dir)
    loop, scores, budget = closed_loop(scen)
    plotting.save(plotting.closed_loop(loop, title="paper column, closed loop (clearance mode)"),
                  out / "closed_loop.png")
    metrics["closed_loop"] = {**scores, "reaction_budget": budget.as_dict()}
    rows = [{"run": "offline plan (clearance)", "min_true_clearance_m": metrics["min_clearance_m"]["clearance"],
             "completed": metrics["completed_fraction"]["clearance"], "freezes": metrics["freezes"]["clearance"],
             "limit_violations": "n/a (waypoints)"},
            {"run": "closed loop (controller)", "min_true_clearance_m": scores["min_true_clearance_m"],
             "completed": float(scores["done"]), "freezes": scores["freezes"],
             "limit_violations": scores["limit_violations"]}]
    metrics["offline_vs_closed_loop"] = rows
    write_metrics(out, metrics)
    print(format_table(rows))
    return metrics


if __name__ == "__main__":
    args = experiment_args(__doc__)
    run(out_dir=args.out, quick=args.quick)
