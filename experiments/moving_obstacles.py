"""Moving obstacles through the reactive controller: seeded runs, scored against the true moving geometry.

The study ``experiments/studies/moving_obstacles.toml`` (closed-loop tasks) on the study engine
(:func:`planner.runs.study.run_study`, Dask). Every run is one obstacle of
:func:`planner.world.scenes.random_moving` (a sphere crossing the arm's way, a rod swinging as a
pendulum across it, a box sliding into it) at a top speed from ``--speeds``, for N in ``--links``
(1 m reach, the default sensor layout, the floor known), and the paper's semicircle task followed by
:class:`planner.planning.controller.Controller` in ``clearance`` mode every 10 ms, sensing through
:class:`planner.world.echoes.TimedEchoSimulator` (the firmware's timing: three sensors in turn, each
waiting for its echo or its time-out). Tracking is perfect (the arm is where it is commanded). Scored
by :func:`planner.evaluation.scoring.score_closed_loop` with coal at every control period.

The reaction budget (:func:`planner.planning.reaction.reaction_budget`) is printed and splits the runs:
an obstacle faster than it is *out of spec*, scored separately.

Writes ``results/moving_obstacles/metrics.json`` (``n_runs``, ``in_spec_runs``, ``collisions_in_spec``,
``collisions_out_of_spec`` (runs that collided), ``contacts_at_rest_in_spec``, ``limit_violations``,
``freezes``, ``completion_rate``, ``step_time_ms`` (``median``, ``p99``, ``max``), the budget, and a
table by kind, speed and N), the study's table (``part-*.parquet``, written as runs finish),
``runs.csv`` (one row per run), ``clearance.png`` (true clearance against time, every run) and
``joints.png`` (the joint trajectories of one run per kind with the statuses shaded) and the 3D replays
of one in-spec run per kind, the closest call the controller survived (the smallest true clearance
without a collision): ``replay.html`` (the first kind, a crossing sphere), ``replay_<kind>.html`` for
the others (:func:`planner.viz.replay.replay_closed_loop`: the obstacle where it is at every moment,
the sensed model, the critical points and the controller's status over time; needs the ``viewer``
extra).

Run: ``python experiments/moving_obstacles.py [--seeds 9] [--speeds 0.05 0.1 0.2 0.4] [--links 4 8]
[--workers 2] [--scheduler ADDRESS] [--quick] [--out DIR]`` (the default grid: 3 kinds x 4 speeds x 2 N x
9 seeds = 216 runs).
"""

from __future__ import annotations

import argparse
import itertools
import sys
from dataclasses import fields, replace
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from planner.planning.reaction import ReactionBudget
from planner.runs import study
from planner.runs.results import format_table, results_dir, write_metrics
from planner.viz import replay as viz
from planner.world.scenes import MOVING_KINDS, random_moving_scenario

#: the study this experiment runs
SPEC_FILE = Path(__file__).resolve().parent / "studies" / "moving_obstacles.toml"
#: the quick setting: one seed, a slow and a fast obstacle of every kind, N = 4
QUICK = {"seeds": 1, "speeds": (0.05, 0.4), "links": (4,)}
STATUS_SHADES = {"avoiding": "tab:blue", "freezing": "tab:orange", "frozen": "tab:red", "resuming": "tab:green"}


def spec_for(seeds: int = 9, speeds=(0.05, 0.1, 0.2, 0.4), links=(4, 8)) -> study.StudySpec:
    """The study of ``SPEC_FILE`` over seeds ``0 .. seeds - 1``, every kind, ``speeds`` (m/s) and ``links``."""
    base = study.load_spec(SPEC_FILE)
    return replace(base, seeds=tuple(range(seeds)),
                   grid={**base.grid, "speed": [float(v) for v in speeds], "n_links": [int(n) for n in links]})


class _Runs:
    """What the figures and the replays need of the runs, kept as they arrive (the table keeps only rows):
    every run's clearance trace (every fifth period), the first in-spec run of each kind in the grid's order
    (``joints.png``) and the closest call of each kind (the replays; ties: the first in that order)."""

    def __init__(self, speeds, links):
        self.speeds, self.links = [float(v) for v in speeds], [int(n) for n in links]
        self.traces: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._first: dict[str, tuple] = {}
        self._closest: dict[str, tuple] = {}

    def _order(self, row: dict) -> tuple:
        return self.links.index(int(row["n_links"])), self.speeds.index(float(row["speed"])), int(row["seed"])

    def __call__(self, outcome: study.TaskOutcome) -> None:
        row, run = outcome.row, outcome.artifact
        if run is None:
            return
        self.traces[row["task_id"]] = (run.t[::5].copy(), run.true_clearance[::5].copy())
        if not row["in_spec"]:
            return
        kind, order = row["obstacle"], self._order(row)
        if kind not in self._first or order < self._first[kind][0]:
            self._first[kind] = (order, row, run)
        key = (row["min_true_clearance_m"], order)
        if not row["collided"] and (kind not in self._closest or key < self._closest[kind][0]):
            self._closest[kind] = (key, row, run)

    def examples(self) -> dict:
        """kind -> (row, run): the first in-spec run of each kind, in :data:`MOVING_KINDS` order."""
        return {k: self._first[k][1:] for k in MOVING_KINDS if k in self._first}

    def picks(self) -> dict:
        """kind -> (row, run): the closest call of each kind, in :data:`MOVING_KINDS` order."""
        return {k: self._closest[k][1:] for k in MOVING_KINDS if k in self._closest}


def budget_of(row: dict) -> ReactionBudget:
    """The reaction budget a closed-loop row was scored with (its ``budget_*`` columns)."""
    return ReactionBudget(**{f.name: float(row[f"budget_{f.name}"]) for f in fields(ReactionBudget)})


def summarise(rows: list[dict], budget) -> dict:
    ins = [r for r in rows if r["in_spec"]]
    outs = [r for r in rows if not r["in_spec"]]
    groups = []
    for (kind, speed, n), g in itertools.groupby(sorted(rows, key=lambda r: (r["kind"], r["speed"], r["n_links"])),
                                                 key=lambda r: (r["kind"], r["speed"], r["n_links"])):
        g = list(g)
        groups.append({"kind": kind, "speed": speed, "n_links": n, "in_spec": g[0]["in_spec"], "runs": len(g),
                       "collided": sum(r["collided"] for r in g),
                       "at_rest": sum(r["contact_at_rest_periods"] > 0 for r in g),
                       "min_clearance_m": round(min(r["min_true_clearance_m"] for r in g), 4),
                       "completed": sum(r["done"] for r in g),
                       "freezes": sum(r["freezes"] for r in g),
                       "median_time_s": round(float(np.nanmedian([r["time_to_complete_s"] for r in g]))
                                              if any(r["done"] for r in g) else float("nan"), 2)})
    return {
        "n_runs": len(rows),
        "in_spec_runs": len(ins),
        "collisions_in_spec": int(sum(r["collided"] for r in ins)),
        "collisions_out_of_spec": int(sum(r["collided"] for r in outs)),
        "contacts_at_rest_in_spec": int(sum(r["contact_at_rest_periods"] > 0 for r in ins)),
        "limit_violations": int(sum(r["limit_violations"] for r in rows)),
        "freezes": int(sum(r["freezes"] for r in rows)),
        "completion_rate": float(np.mean([r["done"] for r in rows])) if rows else float("nan"),
        "min_true_clearance_in_spec_m": float(min((r["min_true_clearance_m"] for r in ins), default=float("nan"))),
        "tracking_error_max_m": float(max((r["tracking_error_max_m"] for r in rows), default=float("nan"))),
        "step_time_ms": {"median": float(np.median([r["step_ms_median"] for r in rows])) if rows else float("nan"),
                         "p99": float(np.max([r["step_ms_p99"] for r in rows])) if rows else float("nan"),
                         "max": float(np.max([r["step_ms_max"] for r in rows])) if rows else float("nan")},
        "reaction_budget": budget.as_dict(),
        "by_group": groups,
    }


def figures(rows: list[dict], examples: dict, out: Path) -> None:
    fig, axes = plt.subplots(1, len(MOVING_KINDS), figsize=(14, 4), sharey=True)
    for ax, kind in zip(axes, MOVING_KINDS):
        for r in rows:
            if r["kind"] == kind and "_trace" in r:
                t, c = r["_trace"]
                ax.plot(t, 100 * c, lw=0.6, color="tab:blue" if r["in_spec"] else "tab:red", alpha=0.5)
        ax.axhline(0, color="k", lw=0.8)
        ax.set_title(f"{kind} (blue: in spec, red: out of spec)")
        ax.set_xlabel("t [s]")
    axes[0].set_ylabel("true clearance [cm]")
    axes[0].set_ylim(-10, 30)
    fig.tight_layout()
    fig.savefig(out / "clearance.png", dpi=110)
    plt.close(fig)
    if not examples:
        return
    fig, axes = plt.subplots(len(examples), 1, figsize=(11, 3.2 * len(examples)), squeeze=False)
    for ax, (kind, (row, run)) in zip(axes[:, 0], examples.items()):
        for j in range(run.q.shape[1]):
            ax.plot(run.t, run.q[:, j], lw=1.0, label=f"q{j}")
        st = np.array(run.status)
        for name, color in STATUS_SHADES.items():
            on = st == name
            edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(int), [0]])))
            for a, b in zip(edges[::2], edges[1::2]):
                ax.axvspan(run.t[a], run.t[min(b, len(run.t) - 1)], color=color, alpha=0.15, lw=0)
        ax.set_title(f"{kind} at {row['speed']} m/s, N = {row['n_links']}, seed {row['seed']}: "
                     f"min clearance {100 * row['min_true_clearance_m']:.1f} cm "
                     "(shaded: blue avoiding, orange freezing, red frozen, green resuming)")
        ax.set_ylabel("joint angle [rad]")
    axes[-1, 0].set_xlabel("t [s]")
    axes[0, 0].legend(ncol=6, fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "joints.png", dpi=110)
    plt.close(fig)


def replays(picks: dict, out: Path) -> list[Path]:
    """The 3D replays of ``picks`` (kind -> (row, run)): ``replay.html`` for the first, ``replay_<kind>.html``."""
    paths = []
    for j, (kind, (row, r)) in enumerate(picks.items()):
        sc, _, world = random_moving_scenario(int(row["seed"]), kind, float(row["speed"]), int(row["n_links"]))
        title = (f"moving {kind} at {row['speed']} m/s, N = {row['n_links']}, seed {row['seed']}: "
                 f"min clearance {100 * row['min_true_clearance_m']:.1f} cm")
        # the world's obstacles: the moving obstacle where it is at every frame
        p = viz.replay_closed_loop(out, sc.arm, r, world=world, scene=viz.ReplayScene.of_scenario(sc), title=title,
                                   filename="replay.html" if j == 0 else f"replay_{kind}.html")
        if p is None:  # no meshcat
            break
        paths.append(p)
    return paths


def _write_runs(df, out: Path) -> list[dict]:
    """``runs.csv`` (one row per run: kind, speed, N, seed, status, the scores) and the rows as dicts."""
    df = df.rename(columns={"obstacle": "kind"})
    first = ["kind", "speed", "n_links", "seed", "status", "error"]
    scores = [c for c in study.score_columns(df) if c != "kind" and not c.startswith("budget_")]
    df[[*first, *scores, "wall_s"]].to_csv(out / "runs.csv", index=False)
    return df.to_dict("records")


def run(out_dir: Path | None = None, *, seeds: int = 9, speeds=(0.05, 0.1, 0.2, 0.4), links=(4, 8),
        workers: int = 2, quick: bool = False, scheduler: str | None = None) -> dict:
    """Run the study afresh (``quick``: :data:`QUICK`) on a local cluster of ``workers`` processes or on the
    cluster of ``scheduler``; write the metrics, the table, ``runs.csv``, the figures and the replays."""
    if quick:
        seeds, speeds, links = QUICK["seeds"], QUICK["speeds"], QUICK["links"]
    spec = spec_for(seeds, speeds, links)
    out = results_dir("moving_obstacles", out_dir)
    keep = _Runs(speeds, links)
    rep = study.run_study(spec, out, scheduler=scheduler, workers=None if scheduler else workers, fresh=True,
                          on_result=keep)
    table = study.load_results(out)
    ok = table[table["status"] == "ok"]
    rows = [{**r, "_trace": keep.traces[r["task_id"]]} for r in _write_runs(ok, out)]
    budget = budget_of(next(r for r in rows if r["n_links"] == int(links[0])))
    print(budget, flush=True)
    metrics = summarise(rows, budget)
    metrics.update({"wall_time_s": rep.wall_time_s, "workers": rep.workers,
                    "duration_limit_s": float(spec.fixed["duration_limit_s"]), "failed_runs": len(table) - len(ok),
                    "grid": {"kinds": list(MOVING_KINDS), "speeds": list(speeds), "links": list(links),
                             "seeds": seeds}})
    write_metrics(out, metrics)
    figures(rows, keep.examples(), out)
    replays(keep.picks(), out)
    print(format_table(metrics["by_group"]))
    print({k: metrics[k] for k in ("n_runs", "in_spec_runs", "collisions_in_spec", "collisions_out_of_spec",
                                   "contacts_at_rest_in_spec", "limit_violations", "freezes", "completion_rate")})
    print(f"results written to {out}")
    return metrics


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=9)
    ap.add_argument("--speeds", type=float, nargs="+", default=[0.05, 0.1, 0.2, 0.4])
    ap.add_argument("--links", type=int, nargs="+", default=[4, 8])
    ap.add_argument("--workers", type=int, default=2, help="local Dask worker processes")
    ap.add_argument("--scheduler", default=None, help="address of a running Dask scheduler instead")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    run(a.out, seeds=a.seeds, speeds=tuple(a.speeds), links=tuple(a.links), workers=a.workers, quick=a.quick,
        scheduler=a.scheduler)
    sys.exit(0)
