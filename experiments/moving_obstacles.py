"""Moving obstacles through the reactive controller: seeded runs, scored against the true moving geometry.

Every run is one obstacle of :func:`planner.world.scenes.random_moving` (a sphere
crossing the arm's way, a rod swinging as a pendulum across it, a box sliding
into it) at a top speed from ``--speeds``, for N in ``--links`` (1 m reach,
the default sensor layout, the floor known), and the paper's semicircle task
followed by :class:`planner.planning.controller.Controller` in ``clearance`` mode every
10 ms, sensing through :class:`planner.world.echoes.TimedEchoSimulator` (the
firmware's timing: three sensors in turn, each waiting for its echo or its
time-out). Tracking is perfect (the arm is where it is commanded). Scored by
:func:`planner.evaluation.scoring.score_closed_loop` with coal at every control
period.

The reaction budget (:func:`planner.planning.reaction.reaction_budget`) is printed and
splits the runs: an obstacle faster than it is *out of spec*, scored
separately.

Writes ``results/moving_obstacles/metrics.json`` (``n_runs``, ``in_spec_runs``,
``collisions_in_spec``, ``collisions_out_of_spec`` (runs that collided),
``contacts_at_rest_in_spec``, ``limit_violations``, ``freezes``,
``completion_rate``, ``step_time_ms`` (``median``, ``p99``, ``max``), the budget,
and a table by kind, speed and N), ``runs.csv`` (one row per run, written as
they finish), ``clearance.png`` (true clearance against time, every run) and
``joints.png`` (the joint trajectories of one run per kind with the statuses
shaded) and the 3D replays of one in-spec run per kind, the closest call the controller survived (the
smallest true clearance without a collision): ``replay.html`` (the first kind, a crossing sphere),
``replay_<kind>.html`` for the others (:func:`planner.viz.replay.replay_closed_loop`: the obstacle where it is at
every moment, the sensed model, the critical points and the controller's status over time; needs the
``viewer`` extra).

Run: ``python experiments/moving_obstacles.py [--seeds 9] [--speeds 0.05 0.1 0.2 0.4] [--links 4 8]
[--workers 2] [--quick] [--out DIR]`` (the default grid: 3 kinds x 4 speeds x 2 N x 9 seeds = 216 runs).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from planner.runs.closed_loop import simulate
from planner.planning.controller import Controller
from planner.planning.reaction import reaction_budget
from planner.evaluation.scoring import score_closed_loop
from planner.runs.results import format_table, results_dir, write_metrics
from planner.world.scenario import make_scenario
from planner.runs.offline import solver_cache
from planner.world.scenes import MOVING_KINDS, random_moving
from planner.world.echoes import TimedEchoSimulator

DURATION_S = 25.0
_CACHE: dict = {}


def _setup(n_links: int):
    """The scenario and its solvers, built once per worker and N."""
    if n_links not in _CACHE:
        sc = make_scenario(n_links=n_links)
        _CACHE[n_links] = (sc, solver_cache(sc))
    return _CACHE[n_links]


def controller_for(n_links: int) -> Controller:
    sc, cache = _setup(n_links)
    return Controller(sc.arm, sc.path, settings=sc.settings, known=sc.known, sensor=sc.sensor, solvers=cache)


def run_one(task: tuple[str, float, int, int], keep_run: bool = False) -> dict:
    """One seeded run ``(kind, speed, N, seed)``: the score row (and the run itself with ``keep_run``)."""
    kind, speed, n_links, seed = task
    sc, _ = _setup(n_links)
    ctl = controller_for(n_links)
    budget = reaction_budget(ctl)
    spec, world = random_moving(seed, kind, speed, n_links)
    sim = TimedEchoSimulator(world, sc.arm, sc.triplets, sc.sensor, np.random.default_rng(seed))
    q0 = ctl.planner._start(sc.path.point(sc.path.start)).q
    t0 = time.perf_counter()
    run = simulate(ctl, world, sim, q0, duration=DURATION_S)
    row = {"kind": kind, "speed": speed, "n_links": n_links, "seed": seed, "meet_deg": round(spec.meet_deg, 2),
           **score_closed_loop(run, sc.arm, ctl.limits, obstacle_speed=world.max_speed, budget=budget),
           "wall_s": time.perf_counter() - t0}
    if keep_run:
        row["_run"] = run
    return row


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


STATUS_SHADES = {"avoiding": "tab:blue", "freezing": "tab:orange", "frozen": "tab:red", "resuming": "tab:green"}


def figures(rows: list[dict], examples: dict, out: Path) -> None:
    import matplotlib.pyplot as plt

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
    from planner.viz import replay as viz

    paths = []
    for j, (kind, (row, r)) in enumerate(picks.items()):
        sc, _ = _setup(row["n_links"])
        _, world = random_moving(row["seed"], kind, row["speed"], row["n_links"])
        title = (f"moving {kind} at {row['speed']} m/s, N = {row['n_links']}, seed {row['seed']}: "
                 f"min clearance {100 * row['min_true_clearance_m']:.1f} cm")
        # the world's obstacles: the moving obstacle where it is at every frame
        p = viz.replay_closed_loop(out, sc.arm, r, world=world, scene=viz.ReplayScene.of_scenario(sc), title=title,
                                   filename="replay.html" if j == 0 else f"replay_{kind}.html")
        if p is None:  # no meshcat
            break
        paths.append(p)
    return paths


def _closer_call(row: dict, best: dict | None) -> bool:
    """``row`` is a better replay than ``best``: in spec, no collision, a smaller true clearance."""
    if not row["in_spec"] or row["collided"]:
        return False
    return best is None or row["min_true_clearance_m"] < best["min_true_clearance_m"]


def _task_row(task):
    row = run_one(task, keep_run=True)
    run = row.pop("_run")
    row["_trace"] = (run.t[::5].copy(), run.true_clearance[::5].copy())
    return row, run


def run(out_dir: Path | None = None, *, seeds: int = 9, speeds=(0.05, 0.1, 0.2, 0.4), links=(4, 8),
        workers: int = 2, quick: bool = False) -> dict:
    if quick:
        seeds, speeds, links = 1, (0.05, 0.4), (4,)
    out = results_dir("moving_obstacles", out_dir)
    tasks = [(k, float(v), int(n), int(s)) for n in links for k in MOVING_KINDS for v in speeds for s in range(seeds)]
    budget = reaction_budget(controller_for(int(links[0])))
    print(budget, flush=True)
    from tqdm.auto import tqdm

    csv_path = out / "runs.csv"
    csv_path.unlink(missing_ok=True)
    rows: list[dict] = []
    examples: dict = {}
    picks: dict = {}  # kind -> (row, run) of its replay
    t0 = time.perf_counter()

    def keep(row, r):
        plain = {k: v for k, v in row.items() if not k.startswith("_")}
        new = not csv_path.exists()
        with open(csv_path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(plain))
            if new:
                w.writeheader()
            w.writerow(plain)
        rows.append(row)
        if row["kind"] not in examples and row["in_spec"]:
            examples[row["kind"]] = (row, r)
        best = picks.get(row["kind"])
        if _closer_call(row, best[0] if best else None):
            picks[row["kind"]] = (row, r)

    if workers > 1:
        with ProcessPoolExecutor(workers) as ex:
            for row, r in tqdm(ex.map(_task_row, tasks), total=len(tasks), desc="moving obstacles"):
                keep(row, r)
    else:
        for task in tqdm(tasks, desc="moving obstacles"):
            keep(*_task_row(task))
    metrics = summarise(rows, budget)
    metrics.update({"wall_time_s": time.perf_counter() - t0, "workers": workers, "duration_limit_s": DURATION_S,
                    "grid": {"kinds": list(MOVING_KINDS), "speeds": list(speeds), "links": list(links),
                             "seeds": seeds}})
    write_metrics(out, metrics)
    figures(rows, examples, out)
    replays({k: picks[k] for k in MOVING_KINDS if k in picks}, out)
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
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    run(a.out, seeds=a.seeds, speeds=tuple(a.speeds), links=tuple(a.links), workers=a.workers, quick=a.quick)
    sys.exit(0)
