"""trajopt: build time and solve time, interpreted against compiled derivatives, in one run.

The problem: the Fig. 6-like jumping waypoints of the smoothing tests
(``tests/smoothing/smoothing_cases.paper_waypoints``) on the 4-link arm,
the semicircle task path, one spherical obstacle next to link 2 with a 0.03 m
clearance, clearance at 2 interior instants per knot interval (the
comparison's setting), ``--knots`` knots. For each mode (CasADi's
virtual machine; the NLP's functions and derivatives compiled with the
system C compiler) it measures, in a fresh cache directory:

* ``build``: the first construction of the :class:`TrajectoryOptimizer`
  (symbolic graph, ``nlpsol``, and for the compiled mode code generation and
  the C compiler), written to the cache;
* ``load``: a second construction, read back from the cache (what every
  later run pays);
* ``solve``: ``--repeats`` solves of the same problem (median), and the
  share of IPOPT's wall time spent evaluating the Hessian and Jacobian.

Ratios are interpreted / compiled.

Then, interpreted, the comparison's own problems (``--sensed``, default on): the clearance-mode waypoints
of both demo scenes at their 181 waypoints, trajopt given every sphere the planner sensed along the run and
the known floor and base, as ``planner.runs.comparison`` gives them: build (a fresh cache), solve, the
selection rounds, the spheres given and the bound per link, the clearance kept from all of them at the
constrained instants, and the true clearance (certified between samples) of the result.

Run: ``python benchmarks/trajopt.py [--knots 60] [--repeats 3] [--no-sensed] [--json OUT]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "smoothing"))

import robots  # noqa: E402
from planner.evaluation import metrics as mt  # noqa: E402
from planner.model.obstacles import Sphere  # noqa: E402
from planner.planning.solvers import SolverCache  # noqa: E402
from planner.runs import comparison as cmp  # noqa: E402
from planner.world.scenario import paper_column, two_obstacles  # noqa: E402
from planner.model.paths import SemicirclePath  # noqa: E402
from planner.smoothing import trajopt  # noqa: E402
from planner.smoothing.trajopt_cache import c_compiler  # noqa: E402
from smoothing_cases import paper_waypoints  # noqa: E402


def problem():
    arm = robots.nlink_arm(4)
    wp = paper_waypoints()
    tip = arm.tip_position(wp.q[0])
    path = SemicirclePath(float(np.hypot(tip[0], tip[1])), float(tip[2]))
    pts = arm.chain_points(wp.q[len(wp.q) // 2])
    sphere = Sphere(tuple(float(c) for c in 0.5 * (pts[1] + pts[2]) + [0.0, 0.0, 0.10]), 0.05)
    return arm, wp, path, sphere


def measure(compiled: bool, knots: int, repeats: int) -> dict:
    arm, wp, path, sphere = problem()
    kw = dict(n_knots=knots, n_obstacles=1, clearance_subsamples=2, max_degree=3, compiled=compiled,
              check_at=(wp.s[0],))
    t0 = time.perf_counter()
    built = trajopt.TrajectoryOptimizer(arm, path, **kw)
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    opt = trajopt.TrajectoryOptimizer(arm, path, **kw)
    load = time.perf_counter() - t0
    solves, evals, iters = [], [], []
    for _ in range(repeats):
        tr = opt.solve(wp, arm.limits, obstacles=[sphere], clearance=0.03)
        st = opt.solver.stats()
        solves.append(tr.info["solve_time_s"])
        evals.append((st.get("t_wall_nlp_hess_l", 0.0) + st.get("t_wall_nlp_jac_g", 0.0)) / tr.info["solve_time_s"])
        iters.append(tr.info["iterations"])
    return {"mode": "compiled" if opt.compiled else "interpreted", "requested_compiled": compiled,
            "build_s": build, "load_s": load, "loaded": opt.loaded, "solve_median_s": float(np.median(solves)),
            "solves_s": solves, "hess_jac_share": float(np.median(evals)), "iterations": iters,
            "objective": tr.info["objective"], "compile_error": built.compile_error,
            "n_variables": opt.n_variables, "n_constraints": opt.n_constraints}


def measure_sensed(knots: int) -> list[dict]:
    """trajopt on the comparison's clearance-mode waypoints of both demo scenes (module docstring)."""
    rows = []
    for scen in (paper_column(), two_obstacles()):
        planned, wp = cmp.plan_waypoints(scen, "clearance", scen.n_waypoints, solvers=SolverCache.for_scenario(scen))
        opts = cmp.method_options("trajopt", scen, {"n_knots": knots}, planned)
        t0 = time.perf_counter()
        tr = trajopt.smooth(wp, scen.arm.limits, **opts)
        total = time.perf_counter() - t0
        m = mt.evaluate(tr, scen.arm, scen.path, scen.scene, floor_z=scen.floor_z, sensed=planned.all_sensed_spheres)
        i = tr.info
        rows.append({"scenario": scen.name, "spheres_given": i["obstacles_given"],
                     "spheres_per_link": i["spheres_per_link"], "build_s": i["build_time_s"],
                     "solve_s": i["solve_time_s"], "total_s": total, "rounds": i["selection_rounds"],
                     "iterations": i["iterations"], "n_constraints": i["n_constraints"],
                     "model_clearance_m": i["all_obstacles_clearance_min_m"],
                     "true_clearance_bound_m": m.min_clearance_bound_m, "margin_m": scen.margin})
        print(f"{scen.name} done", flush=True)
    return rows


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--knots", type=int, default=trajopt.DEFAULT_KNOTS)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None, help="write the numbers to this JSON file")
    ap.add_argument("--no-sensed", dest="sensed", action="store_false",
                    help="skip the demo scenes with everything sensed (about a minute)")
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="trajopt-bench-cache-") as cache:
        os.environ["POLYSHAPE_CACHE_DIR"] = cache  # real builds, not an earlier run's cache
        for compiled in (False, True):
            if compiled and c_compiler() is None:
                print("no C compiler: compiled mode skipped")
                continue
            rows.append(measure(compiled, args.knots, args.repeats))
            print(f"{rows[-1]['mode']} done", flush=True)
        sensed = measure_sensed(args.knots) if args.sensed else []
    print(f"\ntrajopt, {args.knots} knots, {rows[0]['n_variables']} variables, {rows[0]['n_constraints']} constraints")
    print(f"{'mode':12s} {'build s':>8s} {'load s':>7s} {'solve s (median)':>17s} {'hess+jac share':>15s} iterations")
    for r in rows:
        print(f"{r['mode']:12s} {r['build_s']:8.2f} {r['load_s']:7.2f} {r['solve_median_s']:17.2f} "
              f"{r['hess_jac_share']:15.0%} {r['iterations']}")
    if len(rows) == 2 and rows[1]["mode"] == "compiled":
        i, c = rows
        print(f"\ninterpreted / compiled: solve {i['solve_median_s'] / c['solve_median_s']:.2f}x, "
              f"load {i['load_s'] / c['load_s']:.2f}x, first build {i['build_s'] / c['build_s']:.2f}x; "
              f"objectives differ by {abs(i['objective'] - c['objective']):.2g}")
    if sensed:
        print(f"\nthe comparison's problems, interpreted, {args.knots} knots: everything sensed along the run")
        print(f"{'scenario':26s} {'spheres':>7s} {'per link':>8s} {'build s':>8s} {'solve s':>8s} {'rounds':>6s} "
              f"{'iters':>5s} {'model clear m':>13s} {'true bound m':>12s} {'margin':>6s}")
        for r in sensed:
            print(f"{r['scenario']:26s} {r['spheres_given']:7d} {r['spheres_per_link']:8d} {r['build_s']:8.2f} "
                  f"{r['solve_s']:8.2f} {r['rounds']:6d} {r['iterations']:5d} {r['model_clearance_m']:13.4f} "
                  f"{r['true_clearance_bound_m']:12.4f} {r['margin_m']:6.3f}")
    out = {"knots": args.knots, "repeats": args.repeats, "rows": rows, "sensed": sensed}
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
