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

The comparison is made of parts (:data:`PARTS`) that can run in separate processes
(``planner experiment compare_smoothing:PART``, then the gathering :func:`finish`; ``planner experiment
demo`` does so), each writing ``parts/<part>.json`` beside its figures.

Run: ``python experiments/compare_smoothing.py [--quick]``.
"""

from __future__ import annotations

import json
from pathlib import Path

from planner.core.errors import InvalidSetting
from planner.runs import comparison as cmp
from planner.world.scenario import paper_column, two_obstacles
from planner.viz import replay as viz
from planner.runs.results import experiment_args, results_dir, write_metrics
from planner.model.trajectory import Trajectory

# quick: 4 deg steps (the same 9 s nominal duration) and a coarse trajopt (30 knots, so clearance at 3 instants
# per knot interval: with 2, the two-obstacle waypoints of the faster clearance SQP had trajopt pass 7 mm into a
# sensed sphere between instants); full: the scenarios' 181 waypoints (1 deg steps) and trajopt's default 60 knots
QUICK = dict(n_waypoints=46, trajopt_options={"n_knots": 30, "clearance_subsamples": 3})
FULL = dict(n_waypoints=None, trajopt_options=None)


#: the comparison's parts (:func:`planner.runs.comparison.units`), in table order: ``planner experiment
#: compare_smoothing:PART`` runs one (``planner experiment demo`` runs them beside the other experiments)
PARTS = ("paper_semicircle_column", "paper_semicircle_column" + cmp.PAPER_IK_SUFFIX, "two_obstacles")
#: the part whose Ruckig trajectory is replayed in 3D
REPLAY = ("paper_semicircle_column", "ruckig")


def _units() -> dict[str, cmp.Unit]:
    scenarios = [paper_column(), two_obstacles()]
    return {u.label: u for u in cmp.units(scenarios, paper_ik=[scenarios[0].name])}


def _settings(quick: bool) -> dict:
    return QUICK if quick else FULL


def run_part(part: str, out_dir: Path | None = None, quick: bool = False) -> None:
    """One part (one scenario's waypoints of one IK mode, every method): trajectories, figures and
    ``parts/<part>.json`` in the results folder; :func:`finish` gathers the parts into the table."""
    units = _units()
    if part not in units:
        raise InvalidSetting(f"compare_smoothing has no part {part!r}; its parts: {', '.join(units)}")
    out = results_dir("compare_smoothing", out_dir)
    cmp.run_unit(units[part], out, **_settings(quick))
    label, method = REPLAY
    traj = out / "trajectories" / f"{cmp.file_label(label)}__{method}.npz"
    if part == label and traj.exists():
        s0 = units[part].scenario
        viz.replay_trajectory(out, s0.arm, Trajectory.from_npz(traj), title=f"{s0.name}: {method}",
                              scene=viz.ReplayScene.of_scenario(s0))
    print(f"compare_smoothing: part {part} written to {out}")


def finish(out_dir: Path | None = None, quick: bool = False) -> dict:
    """Gather every part (:data:`PARTS`, each written by :func:`run_part` with the same ``quick``) into
    ``comparison.json``, ``comparison.csv`` and ``metrics.json``, and print the report."""
    out = results_dir("compare_smoothing", out_dir)
    metrics = cmp.collect(out, PARTS)
    if metrics["settings"] != cmp.unit_settings(**_settings(quick)):
        raise InvalidSetting(f"the parts in {out} were not computed with quick={quick}")
    metrics["quick"] = quick
    write_metrics(out, metrics)
    rows = json.loads((out / "comparison.json").read_text())
    cmp.print_report(rows, metrics["ratios_raw_over_method"], metrics["failures"])
    print(f"results written to {out}")
    return metrics


def run(out_dir: Path | None = None, quick: bool = False) -> dict:
    for part in PARTS:
        run_part(part, out_dir, quick)
    return finish(out_dir, quick)


if __name__ == "__main__":
    args = experiment_args(__doc__)
    run(out_dir=args.out, quick=args.quick)
