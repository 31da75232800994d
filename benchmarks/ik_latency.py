"""IK latency along a moving target: warm-started solvers against a cold-start IPOPT baseline.

For N = 4, 8, 16, 32, 64 links the target moves along an arc with a radial
wobble (so every joint moves); at every step each solver is warm-started
from its previous solution. The baseline, measured in the same run on the
same targets, is IPOPT started cold (arc initial guess, no multipliers).
Prints medians, p99s and ratios (baseline median / solver median), and
writes ``results/benchmarks/ik_latency.json``.

Run: ``python benchmarks/ik_latency.py [--steps 80] [--links 4 8 16 32 64]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import robots
from planner.ik import PolynomialIK, ReferenceIK
from planner.results import format_table, results_dir, write_metrics


def targets_for(arm, steps: int) -> np.ndarray:
    R = arm.reach
    t = np.linspace(0, 1, steps)
    az = np.deg2rad(-60 + 120 * t)
    rad = 0.65 * R + 0.05 * R * np.sin(6 * np.pi * t)
    z = arm.shoulder_height - 0.15 * R + 0.03 * R * np.cos(4 * np.pi * t)
    return np.stack([rad * np.cos(az), rad * np.sin(az), z], axis=1)


def timed(solve, targets, warm: bool, reset=None):
    times, ok = [], []
    q = None
    for p in targets:
        if reset is not None:
            reset()
        t0 = time.perf_counter()
        r = solve(p, (), q_init=q if warm else None)
        times.append(time.perf_counter() - t0)
        ok.append(r.success)
        if warm and r.success:
            q = r.q
    return 1e3 * np.array(times), float(np.mean(ok))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--links", type=int, nargs="+", default=[4, 8, 16, 32, 64])
    ap.add_argument("--steps", type=int, default=80)
    ap.add_argument("--out", default=None, help="output folder (default results/benchmarks)")
    args = ap.parse_args(argv)
    rows = []
    for n in args.links:
        arm = robots.nlink_arm(n, total_length=1.0)
        targets = targets_for(arm, args.steps)
        cold = PolynomialIK(arm)
        base_ms, base_ok = timed(cold.solve, targets, warm=False, reset=cold.reset)
        solvers = {
            "ipopt (warm)": PolynomialIK(arm),
            "newton (warm)": PolynomialIK(arm, solver="newton"),
            "reference (warm)": ReferenceIK(arm),
        }
        rows.append({"N": n, "solver": "ipopt (cold, baseline)", "median_ms": float(np.median(base_ms)),
                     "p99_ms": float(np.percentile(base_ms, 99)), "speedup_vs_cold": 1.0, "success": base_ok})
        for name, s in solvers.items():
            ms, ok = timed(s.solve, targets, warm=True)
            rows.append({"N": n, "solver": name, "median_ms": float(np.median(ms)),
                         "p99_ms": float(np.percentile(ms, 99)),
                         "speedup_vs_cold": float(np.median(base_ms) / np.median(ms)), "success": ok})
        print(f"N={n} done", flush=True)
    print()
    print(format_table(rows, ["N", "solver", "median_ms", "p99_ms", "speedup_vs_cold", "success"], ".3g"))
    out = results_dir("benchmarks", args.out)
    write_metrics(out, {"steps": args.steps, "rows": rows}, "ik_latency.json")
    print(f"\nwritten to {out / 'ik_latency.json'}")
    return {"rows": rows}


if __name__ == "__main__":
    main()
