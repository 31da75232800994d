"""Safety on scenes nobody tuned for: seeded random scenes, planned from the sensors alone, scored against the truth.

The study ``experiments/studies/random_scenes.toml`` on the study engine
(:func:`planner.runs.study.run_study`, Dask): each scene of
:func:`planner.world.scenes.random_scenario` (one to three columns, spheres,
boxes, hanging panels or walls; N drawn per scene from {4, 8, 16}, 1 m reach;
the default sensor layout; the floor known) is planned in ``paper`` and
``clearance`` modes with echo sensing (noise seeded by the scene seed), then
scored by :func:`planner.evaluation.scoring.score` with coal against the true
scene and its floor: colliding waypoints, *silent* collisions (``ok`` but truly
colliding), minimum true clearance, freezes, completed fraction, runtime. A
scene seed gives the same scene here as in any other study of the engine.

Writes ``results/random_scenes/metrics.json`` (per mode: ``n_scenes``,
``colliding_waypoints``, ``silent_collisions``, ``completed_fraction`` mean and
10th percentile, ``freezes``, ...), the study's table (``part-*.parquet``),
``runs.csv`` (one row per scene and mode) and ``random_scenes.png``.

Run: ``python experiments/random_scenes.py [--scenes 300] [--workers 2] [--scheduler ADDRESS] [--waypoints 61]
[--quick]`` (61 waypoints: 3 degree steps, so the continuity bound is 0.3 rad at 2 rad/s and 0.05 s per degree).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from planner.runs import study
from planner.runs.results import format_table, results_dir, write_metrics

MODES = ("paper", "clearance")
#: the study this experiment runs
SPEC_FILE = Path(__file__).resolve().parent / "studies" / "random_scenes.toml"


def spec_for(n_scenes: int = 300, first_seed: int = 0, n_waypoints: int = 61) -> study.StudySpec:
    """The study of ``SPEC_FILE`` over the seeds ``first_seed .. first_seed + n_scenes - 1``."""
    base = study.load_spec(SPEC_FILE)
    return replace(base, seeds=tuple(range(first_seed, first_seed + n_scenes)),
                   fixed={**base.fixed, "n_waypoints": n_waypoints})


def summarise(rows: list[dict]) -> dict:
    """Per mode, over the scenes planned without error: counts, sums, the clearance minimum (m), runtimes (s)."""
    out = {}
    for mode in MODES:
        r = [x for x in rows if x["mode"] == mode and x["status"] == "ok"]
        if not r:
            out[mode] = {"n_scenes": 0}
            continue
        cf = np.array([x["completed_fraction"] for x in r])
        out[mode] = {
            "n_scenes": len(r),
            "colliding_waypoints": int(sum(x["colliding_waypoints"] for x in r)),
            "scenes_with_collision": int(sum(x["colliding_waypoints"] > 0 for x in r)),
            "silent_collisions": int(sum(x["silent_collisions"] for x in r)),
            "colliding_segments": int(sum(x["colliding_segments"] for x in r)),
            "scenes_with_colliding_segment": int(sum(x["colliding_segments"] > 0 for x in r)),
            "silent_segment_collisions": int(sum(x["silent_segment_collisions"] for x in r)),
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
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    for mode, color in zip(MODES, ("tab:red", "tab:blue")):
        r = [x for x in rows if x["mode"] == mode and x["status"] == "ok"]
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
        first_seed: int = 0, n_waypoints: int = 61, scheduler: str | None = None) -> dict:
    """Run the study afresh (``quick``: 6 scenes) on a local cluster of ``workers`` processes or on the cluster
    of ``scheduler``; write the metrics, the table, ``runs.csv`` and the figure into ``out_dir``."""
    n = 6 if quick else n_scenes
    spec = spec_for(n, first_seed, n_waypoints)
    out = results_dir("random_scenes", out_dir)
    rep = study.run_study(spec, out, scheduler=scheduler, workers=None if scheduler else workers, fresh=True)
    df = study.load_results(out)
    keep = [c for c in ("seed", "mode", "n_links", "obstacles", "status", "error") if c in df.columns]
    df[keep + [c for c in study.score_columns(df) if c not in keep]].to_csv(out / "runs.csv", index=False)
    rows = df.to_dict("records")
    metrics = {"n_scenes": n, "seeds": [spec.seeds[0], spec.seeds[-1]], "n_waypoints": n_waypoints,
               "workers": rep.workers, "wall_time_s": rep.wall_time_s, "failed_tasks": rep.n_error + rep.n_timeout,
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
    ap.add_argument("--workers", type=int, default=2, help="local Dask worker processes")
    ap.add_argument("--scheduler", default=None, help="address of a running Dask scheduler instead")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--waypoints", type=int, default=61, help="waypoints along the semicircle (61: 3 deg steps)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    run(a.out, a.quick, a.scenes, a.workers, a.first_seed, a.waypoints, a.scheduler)
    sys.exit(0)
