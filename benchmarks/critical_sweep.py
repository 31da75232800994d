"""Random critical-point cases: the default solver succeeds wherever IPOPT does, cold and warm from unrelated answers.

Each case is a ground-truth chain on a random polynomial through one or two
critical points (``tests.conftest.random_polynomial_chain``), solved by the
default solver (structured Newton with IPOPT as the fallback and the
neutral-start retry of :meth:`planner.ik.PolynomialIK.solve`), by CasADi's
Newton rootfinder (IPOPT fallback) and by IPOPT alone, either

* ``cold``: every solver reset before every case (no warm start), or
* ``reused``: the solvers kept across cases, each warm-started from its own
  previous answer (an unrelated configuration: the hardest start).

Prints the success counts, the cases IPOPT solved from either start and the
default did not (must be none), how often the fallback ran, and the median
solve times.

With ``--json FILE``, writes every run's counts and medians (``runs``) with the commit and the machine's load
average before and after.

Run: ``python benchmarks/critical_sweep.py [--cases 2000] [--seed 0] [--links 4] [--start cold reused]
[--json FILE]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import robots  # noqa: E402
from planner.ik import PolynomialIK  # noqa: E402
from tests.conftest import random_polynomial_chain  # noqa: E402


def sweep(arm, cases: int, seed: int = 0, start: str = "cold") -> dict:
    """``cases`` random cases (module docstring), ``start`` ``"cold"`` or ``"reused"``."""
    rng = np.random.default_rng(seed)
    solvers = {k: {s: PolynomialIK(arm, n_critical=k, solver=s) for s in ("structured", "newton", "ipopt")}
               for k in (1, 2)}
    ok = {s: 0 for s in ("structured", "newton", "ipopt")}
    times = {s: [] for s in ok}
    fallbacks = 0
    ipopt_only, newton_missed = [], []
    for i in range(cases):
        k = 1 + i % 2
        _, _, target, crit = random_polynomial_chain(arm, k, rng)
        res = {}
        for name, ik in solvers[k].items():
            if start == "cold":
                ik.reset()
            r = ik.solve(target, crit)
            res[name] = r
            ok[name] += r.success
            times[name].append(r.solve_time)
        fallbacks += "IPOPT fallback" in res["structured"].message
        if start == "reused" and not res["structured"].success and not res["ipopt"].success:
            # IPOPT from the other start: cold
            cold = solvers[k]["ipopt"]
            cold.reset()
            res["ipopt"] = cold.solve(target, crit)
        if res["ipopt"].success and not res["structured"].success:
            ipopt_only.append((i, target.tolist(), crit.tolist(), res["structured"].message))
        if res["ipopt"].success and not res["newton"].success:
            newton_missed.append((i, res["newton"].message))
    return {"cases": cases, "start": start, **ok, "ipopt_only": len(ipopt_only), "ipopt_only_cases": ipopt_only,
            "newton_missed": len(newton_missed), "newton_missed_cases": newton_missed,
            "structured_fallbacks": fallbacks,
            "median_ms": {s: 1e3 * float(np.median(t)) for s, t in times.items()}}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--links", type=int, nargs="+", default=[4])
    ap.add_argument("--start", nargs="+", default=["cold", "reused"], choices=["cold", "reused"])
    ap.add_argument("--json", type=Path, default=None, help="write the runs and the conditions here")
    args = ap.parse_args(argv)
    load_before = list(os.getloadavg())
    outs = []
    for n in args.links:
        for start in args.start:
            out = sweep(robots.nlink_arm(n), args.cases, args.seed, start)
            out["N"] = n
            outs.append(out)
            print(f"{out['cases']} {start} cases at N={n} (k = 1 and 2 alternating)")
            for s in ("structured", "newton", "ipopt"):
                print(f"  {s:10s} success {out[s]:5d}  median {out['median_ms'][s]:.3f} ms")
            print(f"  structured fell back to IPOPT in {out['structured_fallbacks']} cases")
            print(f"  cases IPOPT solved (from either start) and the default did not: {out['ipopt_only']} (must be 0)")
            print(f"  cases IPOPT solved and newton did not: {out['newton_missed']}")
    if args.json is not None:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).resolve().parents[1],
                                capture_output=True, text=True).stdout.strip()
        rows = [{"N": o["N"], "start": o["start"], "cases": o["cases"],
                 **{f"{s}_success": o[s] for s in ("structured", "newton", "ipopt")},
                 "ipopt_only": o["ipopt_only"], "newton_missed": o["newton_missed"],
                 "structured_fallbacks": o["structured_fallbacks"],
                 **{f"{s}_median_ms": o["median_ms"][s] for s in ("structured", "newton", "ipopt")}} for o in outs]
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"commit": commit, "cpu_count": os.cpu_count(),
                                         "load_average_before": load_before,
                                         "load_average_after": list(os.getloadavg()), "seed": args.seed,
                                         "runs": rows}, indent=1))
        print(f"written to {args.json}")
    return outs[0] if len(outs) == 1 else {"runs": outs}


if __name__ == "__main__":
    main()
