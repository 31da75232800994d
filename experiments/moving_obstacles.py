"""Moving obstacles through the reactive controller on the real clock, scored against the true moving geometry.

The study ``experiments/studies/moving_obstacles.toml`` (closed-loop tasks) on the study engine
(:func:`planner.runs.study.run_study`, Dask). Every run is the obstacles of
:func:`planner.world.scenes.random_moving` of one kind (a sphere crossing the arm's way, a rod swinging as a
pendulum across it, a box sliding into it, a sphere coming in between two triplets' look directions, a sphere
or box dropping onto it from above, two of the first three at once; ``--kinds chase``: a sphere that chases the
arm's tip, not in the spec's grid) at a top speed from ``--speeds``, for N in ``--links`` (1 m reach, the
closed loop's all-round sensor layout with its tip cap, :data:`robots.layout.ALL_ROUND_TIP`, the floor known),
and the paper's semicircle task followed by
:class:`planner.planning.controller.Controller` in ``clearance`` mode every 10 ms on the ``--clock`` (``wall``:
real time; ``lockstep``: the clock waits while the controller computes), sensing through
:class:`planner.world.echoes.TimedEchoSimulator` (the firmware's timing: three sensors in turn, each waiting for
its echo or its time-out). Tracking is perfect (the arm is where it is commanded). Scored by
:func:`planner.evaluation.scoring.score_closed_loop` with coal at every control period.

The reaction budget (:func:`planner.planning.reaction.reaction_budget`) is printed and, with the detection
limit (:data:`planner.world.scenes.DETECTABLE_SIZE`), splits the runs: an obstacle faster or smaller is *out of
spec*, scored separately.

Writes ``results/moving_obstacles/metrics.json`` (:func:`planner.runs.study.report.closed_loop_metrics`:
``n_runs``, ``in_spec_runs``, ``collisions_in_spec``, ``collisions_out_of_spec`` (runs that collided),
``contacts_at_rest_in_spec``, ``deadline_misses``, ``step_time_ms`` (``p99.9``, ``max``),
``planner_latency_ms`` (``median``, ``p99``, ``max``), ``limit_violations``, ``freezes``, ``completion``, overall,
``by_kind``, ``by_n_links`` and ``by_kind_and_n_links``; the budget, the clock and a table by kind, speed and N),
the study's table (``part-*.parquet``, written as runs finish), ``runs.csv`` (one row per run), ``clearance.png``
(true clearance against time, every run) and ``joints.png`` (the joint trajectories of one run per kind with the
statuses shaded) and the 3D replays of one in-spec run per kind, the closest call the controller survived (the
smallest true clearance without a collision): ``replay.html`` (the first kind, a crossing sphere),
``replay_<kind>.html`` for the others (:func:`planner.viz.replay.replay_closed_loop`: the obstacles where they
are at every moment, the sensed model, the critical points and the controller's status over time; needs the
``viewer`` extra).

A wall-clock run needs two cores to itself (its fast loop and its planner worker): the local cluster has
``cores / 2`` workers by default (:func:`planner.runs.study.tasks.workers_for`; ``--workers 1`` on 2 cores).

Run: ``python experiments/moving_obstacles.py [--clock wall|lockstep] [--seeds 6] [--speeds 0.05 0.1 0.2]
[--links 4 8 16] [--kinds ...] [--workers N] [--scheduler ADDRESS] [--recovery S] [--quick] [--out DIR]``
(``--recovery S``: every run without the global recovery and with it, ``by_recovery`` in the metrics; the default grid,
the spec's: 6 kinds x 3 speeds x 3 N x 6 seeds = 324 runs, 216 in spec). ``--quick``: one seed, every kind at
0.1 m/s, N = 4, 12 s runs, on the lock-step clock unless ``--clock`` says otherwise.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import fields, replace
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from planner.core.errors import SolverError
from planner.planning.reaction import ReactionBudget
from planner.runs import study
from planner.runs.results import format_table, results_dir, write_metrics
from planner.runs.study.report import closed_loop_groups, closed_loop_metrics
from planner.runs.study.tasks import CLOCKS, PLANTS, workers_for
from planner.viz import replay as viz
from planner.world.scenes import MOVING_KINDS, random_moving_scenario

#: the study this experiment runs
SPEC_FILE = Path(__file__).resolve().parent / "studies" / "moving_obstacles.toml"
#: the quick setting: one seed, every kind at 0.1 m/s (in spec), N = 4, runs of 12 s (the obstacles meet the
#: arm within 1-8.5 s), lock-step
QUICK = {"seeds": 1, "speeds": (0.1,), "links": (4,), "duration_limit_s": 12.0, "clock": "lockstep"}
STATUS_SHADES = {"avoiding": "tab:blue", "freezing": "tab:orange", "frozen": "tab:red", "resuming": "tab:green"}


def spec_for(seeds=None, speeds=None, links=None, *, kinds=None, clock: str | None = None,
             duration_limit_s: float | None = None, plant: str | None = None,
             recovery: float | None = None) -> study.StudySpec:
    """The study of ``SPEC_FILE`` over ``seeds`` (a count: ``0 .. seeds - 1``; or the seeds), ``kinds``,
    ``speeds`` (m/s) and ``links`` on ``clock`` with runs of at most ``duration_limit_s`` (s); None: the spec's.
    ``recovery`` (s): every run twice, without the global recovery and with it (that search time)."""
    base = study.load_spec(SPEC_FILE)
    grid = dict(base.grid)
    if recovery:
        grid["recovery_s"] = [0.0, float(recovery)]
    for name, values, kind in (("obstacle", kinds, str), ("speed", speeds, float), ("n_links", links, int)):
        if values is not None:
            grid[name] = [kind(v) for v in values]
    fixed = dict(base.fixed)
    if clock is not None:
        fixed["clock"] = clock
    if plant is not None:
        fixed["plant"] = plant
    if duration_limit_s is not None:
        fixed["duration_limit_s"] = float(duration_limit_s)
    if seeds is not None:
        seeds = tuple(range(seeds)) if isinstance(seeds, int) else tuple(int(x) for x in seeds)
    return replace(base, seeds=base.seeds if seeds is None else seeds, grid=grid, fixed=fixed)


class _Runs:
    """What the figures and the replays need of the runs, kept as they arrive (the table keeps only rows):
    every run's clearance trace (every fifth period), the first in-spec run of each kind in the grid's order
    (``joints.png``) and the closest call of each kind (the replays; ties: the first in that order)."""

    def __init__(self, kinds, speeds, links):
        self.kinds = list(kinds)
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
        """kind -> (row, run): the first in-spec run of each kind, in the grid's order of kinds."""
        return {k: self._first[k][1:] for k in self.kinds if k in self._first}

    def picks(self) -> dict:
        """kind -> (row, run): the closest call of each kind, in the grid's order of kinds."""
        return {k: self._closest[k][1:] for k in self.kinds if k in self._closest}


def budget_of(row: dict) -> ReactionBudget:
    """The reaction budget a closed-loop row was scored with (its ``budget_*`` columns)."""
    return ReactionBudget(**{f.name: float(row[f"budget_{f.name}"]) for f in fields(ReactionBudget)})


def figures(rows: list[dict], examples: dict, kinds, out: Path) -> None:
    ncol = min(3, len(kinds))
    nrow = -(-len(kinds) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(14, 4 * nrow), sharey=True, squeeze=False)
    for ax in axes.flat[len(kinds):]:
        ax.set_visible(False)
    for ax, kind in zip(axes.flat, kinds):
        for r in rows:
            if r["obstacle"] == kind and "_trace" in r:
                t, c = r["_trace"]
                ax.plot(t, 100 * c, lw=0.6, color="tab:blue" if r["in_spec"] else "tab:red", alpha=0.5)
        ax.axhline(0, color="k", lw=0.8)
        ax.set_title(f"{kind} (blue: in spec, red: out of spec)")
        ax.set_xlabel("t [s]")
    for ax in axes[:, 0]:
        ax.set_ylabel("true clearance [cm]")
        ax.set_ylim(-10, 30)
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
        sc, _, world = random_moving_scenario(int(row["seed"]), kind, float(row["speed"]), int(row["n_links"]),
                                              directions=tuple(str(row["directions"]).split("+")))
        world.retrace(sc.arm, r.t, r.q)  # an obstacle that moved with the arm moves as it did in that run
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
    """``runs.csv`` (one row per run: kind, speed, N, seed, clock, status, the scores) and the rows as dicts."""
    first = ["obstacle", "speed", "n_links", "seed", "clock", "status", "error"]
    scores = [c for c in study.score_columns(df) if not c.startswith("budget_")]
    df[[*first, *scores, "wall_s"]].rename(columns={"obstacle": "kind"}).to_csv(out / "runs.csv", index=False)
    return df.to_dict("records")


def run(out_dir: Path | None = None, *, seeds=None, speeds=None, links=None, kinds=None,
        clock: str | None = None, workers: int | None = None, quick: bool = False, scheduler: str | None = None,
        duration_limit_s: float | None = None, plant: str | None = None, recovery: float | None = None) -> dict:
    """Run the study afresh (None: the spec's seeds, speeds, N, kinds and clock; ``quick``: :data:`QUICK`, on
    the lock-step clock unless ``clock`` is given) on a local cluster of ``workers`` processes (default:
    :func:`planner.runs.study.tasks.workers_for` the clock) or on the cluster of ``scheduler``; write the
    metrics, the table, ``runs.csv``, the figures and the replays."""
    if quick:
        seeds, speeds, links = QUICK["seeds"], QUICK["speeds"], QUICK["links"]
        duration_limit_s = QUICK["duration_limit_s"] if duration_limit_s is None else duration_limit_s
        clock = QUICK["clock"] if clock is None else clock
    spec = spec_for(seeds, speeds, links, kinds=kinds, clock=clock, duration_limit_s=duration_limit_s, plant=plant,
                    recovery=recovery)
    kinds, speeds, links = spec.grid["obstacle"], spec.grid["speed"], spec.grid["n_links"]
    clock = spec.fixed["clock"]
    if scheduler is None and workers is None:
        workers = workers_for(clock)
    out = results_dir("moving_obstacles", out_dir)
    keep = _Runs(kinds, speeds, links)
    print(f"{spec.n_tasks} runs on the {clock} clock"
          + ("" if scheduler else f", {workers} local worker{'s' * (workers != 1)}"), flush=True)
    rep = study.run_study(spec, out, scheduler=scheduler, workers=None if scheduler else workers, fresh=True,
                          on_result=keep)
    table = study.load_results(out)
    ok = table[table["status"] == "ok"]
    if not len(ok):
        errors = sorted({str(e) for e in table["error"] if isinstance(e, str) and e})
        raise SolverError(f"no run of the {len(table)} finished ok; their errors: " + "; ".join(errors[:5]))
    rows = [{**r, "_trace": keep.traces[r["task_id"]]} for r in _write_runs(ok, out)]
    first = next((r for r in rows if r["n_links"] == int(links[0])), rows[0] if rows else None)
    budget = budget_of(first) if first is not None else None
    print(budget, flush=True)
    metrics = {"n_runs": len(rows), **closed_loop_metrics(rows), "clock": clock,
               "plant": spec.fixed.get("plant", "perfect"),
               "tracking_error_max_rad": max((float(r.get("tracking_error_max_rad", 0.0)) for r in rows), default=0.0),
               "plant_contact_periods": int(sum(int(r.get("plant_contact_periods", 0)) for r in rows)),
               "reaction_budget": budget.as_dict() if budget is not None else None,
               "by_group": closed_loop_groups(rows)}
    if recovery:  # the same runs without the recovery and with it
        metrics["by_recovery"] = {f"{v:g}": closed_loop_metrics([r for r in rows if float(r["recovery_s"]) == v])
                                  for v in spec.grid["recovery_s"]}
        for v, m in metrics["by_recovery"].items():
            print(f"recovery {v} s: completion {m['completion']:.3f} of {m['runs']} runs, collisions in spec "
                  f"{m['collisions_in_spec']}, freezes {m['freezes']}")
    metrics.update({"quick": bool(quick), "wall_time_s": rep.wall_time_s, "workers": rep.workers,
                    "duration_limit_s": float(spec.fixed["duration_limit_s"]), "failed_runs": len(table) - len(ok),
                    "grid": {"kinds": list(kinds), "speeds": list(speeds), "links": list(links),
                             "seeds": list(spec.seeds)}})
    write_metrics(out, metrics)
    figures(rows, keep.examples(), kinds, out)
    replays(keep.picks(), out)
    print(format_table(metrics["by_group"]))
    print({k: metrics[k] for k in ("n_runs", "in_spec_runs", "collisions_in_spec", "collisions_out_of_spec",
                                   "contacts_at_rest_in_spec", "deadline_misses", "step_time_ms", "limit_violations",
                                   "freezes", "completion")})
    print(f"results written to {out}")
    return metrics


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clock", choices=CLOCKS, default=None, help="the closed loop's clock (default: wall; "
                    "--quick: lockstep)")
    ap.add_argument("--seeds", type=int, default=None, help="seeds 0 .. SEEDS - 1 (default: the spec's)")
    ap.add_argument("--speeds", type=float, nargs="+", default=None, help="m/s (default: the spec's)")
    ap.add_argument("--links", type=int, nargs="+", default=None, help="N (default: the spec's)")
    ap.add_argument("--kinds", nargs="+", choices=MOVING_KINDS, default=None, help="default: the spec's")
    ap.add_argument("--workers", type=int, default=None,
                    help="local Dask worker processes (default: cores / 2 on the wall clock, cores on lockstep)")
    ap.add_argument("--scheduler", default=None, help="address of a running Dask scheduler instead")
    ap.add_argument("--plant", choices=PLANTS, default=None,
                    help="the arm the commands drive: perfect (default) or mujoco (gravity, inertia, torque limits)")
    ap.add_argument("--recovery", type=float, default=None, metavar="S",
                    help="every run twice, without the global recovery and with S s of search (metrics: by_recovery)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    run(a.out, seeds=a.seeds, speeds=a.speeds, links=a.links, kinds=a.kinds, clock=a.clock, workers=a.workers,
        quick=a.quick, scheduler=a.scheduler, plant=a.plant, recovery=a.recovery)
    sys.exit(0)
