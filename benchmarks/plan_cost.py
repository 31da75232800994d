"""Offline planning cost per waypoint: clearance mode against paper mode on the same scene, in one run.

The scene is the paper's column (:func:`planner.world.scenario.paper_column`'s obstacle: radius 4 cm, 0.40 m
from the base axis at azimuth 0, hanging from z = 0.48 m) on the N-link arm of 1 m reach with the default
sensor layout, for N = 4, 16 and 32, the paper's semicircle in ``--waypoints`` waypoints. The IK solvers come
from the scene's shared cache (:meth:`planner.planning.solvers.SolverCache.for_scenario`, built once, warm
starts reset for each plan), as a study or the CLI plans a scene again: building them (CasADi NLPs, about
30 ms each) is set-up, not a cost per waypoint. Each mode plans the scene once untimed (building its solvers,
loading compiled code), then ``--repeats`` times, paper and clearance alternating so that both share the
machine's state; a plan's time is the whole of :func:`planner.runs.offline.plan` (the simulated echoes, the
sensing, the IK, the checks), divided by the waypoints. Prints per N and mode the median ms per waypoint, the completed fraction and freezes of the plan,
and ``ratio`` = clearance / paper (issue 19's target: at most 1.5 at every N); writes JSON with ``--json``.

Run: ``python benchmarks/plan_cost.py [--links 4 16 32] [--waypoints 91] [--repeats 3] [--json OUT]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import time
from pathlib import Path

import numpy as np

from planner.model.obstacles import Column
from planner.planning.solvers import SolverCache
from planner.runs.offline import plan
from planner.runs.results import format_table
from planner.world.scenario import make_scenario

TARGET = 1.5  # clearance / paper, per waypoint
MODES = ("paper", "clearance")


def run(n: int, waypoints: int, repeats: int) -> list[dict]:
    """The rows of N = n (module docstring)."""
    scene = make_scenario((Column(0.40, 0.0, 0.04, 0.48, 1.2, name="column"),), n_links=n,
                          name=f"column_N{n}", n_waypoints=waypoints)
    plans = {m: plan(scene, m, solvers=SolverCache.for_scenario(scene)) for m in MODES}  # untimed: set-up
    times: dict[str, list[float]] = {m: [] for m in MODES}
    for i in range(repeats):
        for m in (MODES if i % 2 == 0 else MODES[::-1]):
            t0 = time.perf_counter()
            plans[m] = plan(scene, m, solvers=SolverCache.for_scenario(scene))
            times[m].append((time.perf_counter() - t0) / waypoints)
    base = float(np.median(times["paper"]))
    rows = []
    for m in MODES:
        med = float(np.median(times[m]))
        p = plans[m]
        rows.append({"N": n, "mode": m, "ms_per_waypoint": 1e3 * med, "ratio_to_paper": med / base,
                     "completed_fraction": float(p.completed_fraction), "freezes": int(p.freezes),
                     "repeats": repeats})
    return rows


def acceptance(rows: list[dict]) -> list[str]:
    """Issue 19's offline target on this run's rows."""
    out = []
    for r in rows:
        if r["mode"] == "clearance":
            ok = r["ratio_to_paper"] <= TARGET
            out.append(f"N={r['N']}: clearance {r['ratio_to_paper']:.2f} x paper's cost per waypoint "
                       f"(need <= {TARGET}): {'PASS' if ok else 'FAIL'}")
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--links", type=int, nargs="+", default=[4, 16, 32], help="N (default 4 16 32)")
    ap.add_argument("--waypoints", type=int, default=91, help="waypoints of the semicircle (default 91)")
    ap.add_argument("--repeats", type=int, default=3, help="timed plans per mode (default 3)")
    ap.add_argument("--json", default=None, help="also write the rows and checks as JSON")
    args = ap.parse_args(argv)
    load_before = list(os.getloadavg())
    rows = []
    for n in args.links:
        rows += run(n, args.waypoints, args.repeats)
        print(f"N={n} done", flush=True)
    print(format_table(rows))
    checks = acceptance(rows)
    print("\nacceptance:\n  " + "\n  ".join(checks))
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).resolve().parents[1],
                            capture_output=True, text=True).stdout.strip()
    payload = {"commit": commit, "cpu_count": os.cpu_count(), "load_average_before": load_before,
               "load_average_after": list(os.getloadavg()), "waypoints": args.waypoints, "repeats": args.repeats,
               "rows": rows, "acceptance": checks}
    if args.json:
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(payload, indent=2))
        print(f"written to {out}")
    return payload


if __name__ == "__main__":
    main()
