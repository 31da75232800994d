"""The global recovery's planners against each other, and against the method alone, on scenes where the
polynomial family freezes: completed fraction, freezes, plan time and the closest motion to the true scene.

The scenes: hand-built ones whose obstacles the planner is also given as known geometry (a doorway of two
posts 13 cm apart, a rod at 45 degrees, two crossed rods; the N-link arm of 8 links) and seeded random scenes
(echo sensing only). Each is planned in clearance mode without the recovery and with it, once per OMPL planner
of :data:`planner.planning.recovery.PLANNERS` (RRTConnect, RRT*), all in this one run. A plan time depends
on the machine; the completed fraction with RRT* depends on it too (it improves its answer until the time
limit, RRTConnect stops at its first).

Run: ``python benchmarks/recovery.py [--seeds 6 21 ...] [--seconds 2] [--json OUT]``
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np

from planner.evaluation.scoring import score
from planner.model.known import KnownGeometry
from planner.model.obstacles import Capsule, Column
from planner.planning.recovery import PLANNERS
from planner.runs.offline import plan
from planner.world.scenario import make_scenario
from planner.world.scenes import random_scenario

#: the hand-built scenes (the obstacles are also the planner's known geometry)
HAND = {
    "doorway": [Column(0.55, 0.0, 0.02, 0.0, 0.45), Column(0.72, 0.0, 0.02, 0.0, 0.45)],
    "rod_45deg": [Capsule((0.3, -0.25, 0.0), (0.9, 0.35, 0.6), 0.02)],
    "crossed_rods": [Capsule((0.35, -0.3, 0.05), (0.35, 0.3, 0.65), 0.015),
                     Capsule((0.5, 0.3, 0.05), (0.5, -0.3, 0.65), 0.015)],
}


def scenes(seeds):
    for name, obs in HAND.items():
        yield name, make_scenario(obs, n_links=8, name=name, known=KnownGeometry(mapped=tuple(obs)), n_waypoints=61)
    for seed in seeds:
        yield f"random_{seed}", random_scenario(seed, n_waypoints=61)[0]


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="*", default=[6, 10, 13], help="random scenes (default: 6 10 13, three that freeze)")
    ap.add_argument("--seconds", type=float, default=2.0, help="the recovery's time per search, s")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    rows = []
    for name, s in scenes(args.seeds):
        for variant in ("none", *PLANNERS):
            st = s.settings if variant == "none" else dataclasses.replace(
                s.settings, recovery_seconds=args.seconds, recovery_planner=variant)
            sv = dataclasses.replace(s, settings=st)
            t0 = time.perf_counter()
            p = plan(sv, "clearance")
            wall = time.perf_counter() - t0
            sc = score(sv, p)
            rows.append({"scene": name, "n_links": s.arm.n_links, "recovery": variant,
                         "completed": sc["completed_fraction"], "freezes": sc["freezes"],
                         "recovering": int(sum(x == "recovering" for x in p.status)),
                         "colliding_segments": sc["colliding_segments"],
                         "min_segment_clearance_m": sc["min_segment_clearance_m"], "plan_s": wall})
            r = rows[-1]
            print(f"{name:14s} N={r['n_links']:2d} {variant:10s} completed {r['completed']:.3f} freezes {r['freezes']} "
                  f"recovering {r['recovering']:2d} colliding segments {r['colliding_segments']} "
                  f"closest {r['min_segment_clearance_m']:.4f} m  plan {wall:.1f} s", flush=True)
    out = {"rows": rows, "seconds": args.seconds, "load_average_before": os.getloadavg()}
    for variant in ("none", *PLANNERS):
        sel = [r for r in rows if r["recovery"] == variant]
        out[f"mean_completed.{variant}"] = float(np.mean([r["completed"] for r in sel]))
        out[f"median_plan_s.{variant}"] = float(np.median([r["plan_s"] for r in sel]))
        print(f"{variant:10s}: mean completed {out[f'mean_completed.{variant}']:.3f}, "
              f"median plan {out[f'median_plan_s.{variant}']:.1f} s, "
              f"colliding segments {sum(r['colliding_segments'] for r in sel)}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
