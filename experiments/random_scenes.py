"""Safety on scenes nobody tuned for: seeded random scenes, planned from the sensors alone, scored against the truth.

Each scene of :func:`planner.world.scenes.random_scenario` (one to three columns,
spheres, boxes, hanging panels or walls; N in {4, 8, 16}, 1 m reach; the
default sensor layout; the floor known) is planned in ``paper`` and
``clearance`` modes with echo sensing (noise seeded by the scene seed), then
scored by :func:`planner.evaluation.scoring.score` with coal against the true scene
and the floor: colliding waypoints, *silent* collisions (``ok`` but truly
colliding), minimum true clearance, freezes, completed fraction, runtime.

Writes ``results/random_scenes/metrics.json`` (per mode: ``n_scenes``,
``colliding_waypoints``, ``silent_collisions``, ``completed_fraction`` mean and
10th percentile, ``freezes``, ...), ``runs.csv`` (one row per scene and mode)
and ``random_scenes.png``.

Run: ``python experiments/random_scenes.py [--scenes 300] [--workers 2] [--waypoints 61] [--quick]``
(61 waypoints: 3 degree steps, so the continuity bound is 0.3 rad at 2 rad/s and 0.05 s per degree).
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from pathlib import Path

import numpy as np

from planner.runs.offline import plan, solver_cache
from planner.evaluation.scoring import score
from planner.runs.results import format_table, results_dir, write_metrics
from planner.world.scenes import random_scenario

MODES = ("paper", "clearance")


def run_scene(seed: int, n_waypoints: int = 61) -> list[dict]:
    """Plan and score one scene in every mode: one row per mode."""
    scen, spec = random_scenario(seed, n_waypoints=n_waypoints)  # plan() uses the scenario's n_waypoints
    cache = solver_cache(scen)
    rows = []
    for mode in MODES:
        t0 = time.perf_counter()
        p = plan(scen, mode, seed=seed, solvers=cache)
        rows.append({"seed": seed, "mode": mode, "n_links": spec.n_links, "kinds": "+".join(spec.kinds),
                     **score(scen, p, time.perf_counter() - t0)})
    return rows


def summarise(rows: list[dict]) -> dict:
    out = {}
    for mode in MODES:
        r = [x for x in rows if x["mode"] == mode]
        cf = np.array([x["completed_fraction"] for x in r])
        out[mode] = {
            "n_scenes": len(r),
            "colliding_waypoints": int(sum(x["colliding_waypoints"] for x in r)),
            "scenes_with_collision": int(sum(x["colliding_waypoints"] > 0 for x in r)),
            "silent_collisions": int(sum(x["silent_collisions"] for x in r)),
            "min_true_clearance_m": float(np.nanmin([x["min_true_clearance_m"] for x in r])),
            "completed_fraction": {"mean": float(cf.mean()), "p10": float(np.percentile(cf, 10))},
            "freezes": int(sum(x["freezes"] for x in r)),
            "scenes_with_freeze": int(sum(x["freezes"] > 0 for x in r)),
            "jumps": int(sum(x["jumps"] for x in r)),
            "reconfigurations": int(sum(x["reconfigurations"] for x in r)),
            "colliding_transits": int(sum(x["colliding_transits"] for x in r)),
            "runtime_s": {"median": float(np.median([x["runtime_s"] for x in r])),
                          "max": float(np.max([x["runtime_s"] for x in r]))},
        }
    return out


def figure(rows: list[dict], out: Path) -> None:
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    for mode, color in zip(MODES, ("tab:red", "tab:blue")):
        r = [x for x in rows if x["mode"] == mode]
        a.hist([1e3 * x["min_true_clearance_m"] for x in r], bins=40, alpha=0.5, color=color, label=mode)
        b.hist([x["completed_fraction"] for x in r], bins=20, alpha=0.5, color=color, label=mode)
    a.axvline(0, color="k", lw=0.8)
    a.set_xlabel("minimum true clearance per scene [mm] (< 0: collision)")
    b.set_xlabel("completed fraction of the path")
    for ax in (a, b):
        ax.set_ylabel("scenes")
        ax.legend()
    fig.suptitle(f"{len(rows) // len(MODES)} random scenes, echo sensing only")
    fig.tight_layout()
    fig.savefig(out / "random_scenes.png", dpi=110)
    plt.close(fig)


def run(out_dir: Path | None = None, quick: bool = False, n_scenes: int = 300, workers: int = 2,
        first_seed: int = 0, n_waypoints: int = 61) -> dict:
    n = 6 if quick else n_scenes
    out = results_dir("random_scenes", out_dir)
    seeds = list(range(first_seed, first_seed + n))
    rows: list[dict] = []
    t0 = time.perf_counter()
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover
        tqdm = None
    csv_path = out / "runs.csv"
    csv_path.unlink(missing_ok=True)

    def keep(r: list[dict]) -> None:  # rows are written as they arrive: an interrupted run keeps its scenes
        new = not csv_path.exists()
        with open(csv_path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(r[0]))
            if new:
                w.writeheader()
            w.writerows(r)
        rows.extend(r)

    job = partial(run_scene, n_waypoints=n_waypoints)
    if workers > 1:
        with ProcessPoolExecutor(workers) as ex:
            it = ex.map(job, seeds)
            for r in (tqdm(it, total=n, desc="random scenes") if tqdm else it):
                keep(r)
    else:
        for s in (tqdm(seeds, desc="random scenes") if tqdm else seeds):
            keep(job(s))
    metrics = {"n_scenes": n, "seeds": [seeds[0], seeds[-1]], "n_waypoints": n_waypoints, "workers": workers,
               "wall_time_s": time.perf_counter() - t0,
               "by_mode": summarise(rows)}
    write_metrics(out, metrics)
    figure(rows, out)
    table = [{"mode": m, **{k: (v if not isinstance(v, dict) else v.get("mean", v.get("median")))
                            for k, v in s.items()}} for m, s in metrics["by_mode"].items()]
    print(format_table(table))
    print(f"results written to {out}")
    return metrics


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=300)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--waypoints", type=int, default=61, help="waypoints along the semicircle (61: 3 deg steps)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    run(a.out, a.quick, a.scenes, a.workers, a.first_seed, a.waypoints)
    sys.exit(0)
