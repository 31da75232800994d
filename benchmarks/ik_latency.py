"""IK latency along a moving target: the project's solvers against Pinocchio DLS and pink, interleaved.

For N = 4, 8, 16, 32, 64 links (1 m arm) the target moves along an arc with
a radial wobble (so every joint moves). At every target, each solver in
turn (the order rotates from target to target) solves it warm-started from
its own previous solution, and its wall time is recorded: the solvers share
the machine's state target by target, so a noisy neighbour hurts them all
alike. Every solver must reach a tip error below 1e-6 m:

* ``structured`` (the default of :class:`planner.ik.PolynomialIK` for the
  square system): O(N) Newton on the chain-on-curve system, numba-compiled,
  one Pinocchio pass to check; IPOPT fallback;
* ``newton``: CasADi's generic rootfinder on the same square system;
* ``ipopt``: the interior-point NLP;
* ``pinocchio DLS``: damped least squares on the tip position, step 1,
  ``dq = J^T (J J^T + lambda^2 I)^-1 e`` with ``lambda = 1e-6``, Pinocchio's
  frame Jacobian, until ``|e| < 1e-6`` m (at most 100 steps);
* ``pink + daqp``: pink's QP IK (frame task on the tip position, joint
  position and velocity limits, ``dt = 1`` s) iterated until ``|e| < 1e-6`` m
  (at most 100 steps). Needs the ``bench`` extra (``pip install -e '.[bench]'``).

Every other solver is timed in its own pass over the same targets,
interleaved target by target with the default (the order alternating), and
its ``ratio`` is taken against the default's median in that pass; both
start every pass from the same solution of the first target. A third solver
in the same loop is not neutral: measured between pink steps (1-2 ms of
Python and QP setup) or CasADi solves, every solver runs with its working
set evicted, 15-30 us slower at N = 4 and up to 100 us next to IPOPT, which
compresses every ratio toward 1 by an amount that depends on the third
solver, not on the two compared. The default's own row (its median, p99
and the growth with N) comes from a first pass where it runs alone; its
success and accuracy are over every pass.

The peers do not enforce the polynomial shape: they solve an easier problem.
Prints medians and p99s (us), ``p99 / median``, and ``ratio`` = solver median
/ the default's median in its pass (how many times slower than the default), with the
acceptance checks of the IK speed targets; writes JSON (``--json OUT``, default
``results/benchmarks/ik_latency.json``).

**Clearance section** (``--no-clearance`` skips it): the clearance problem of the planner (the curve
through one critical point plus one free coefficient, 8 sensed-sphere slots, the floor and base, margin
0.032 m) along the same targets. At every target the critical point lies 0-1 cm above the free parabola's
chain at 40 % of its X and three spheres of radius 3 cm lie 7-8 cm above it at 60-80 %, so the free shape
breaks the margin and the constraints bind. The default (:mod:`planner.ik.clearance`, the structured
SQP, IPOPT its last resort) and IPOPT alone solve the same cases, each warm-started from its own previous
answer (the chain of the free parabola where it has none), interleaved target by target. Every answer
is checked (tip 1e-6 m, every sphere and floor clearance >= margin - 1e-7 m, the joint limits): a
success is a checked answer. Prints medians and p99 (us), success, and ``ratio`` = IPOPT's median / the
default's; the rows go to the JSON's ``clearance_rows``.

Run: ``python benchmarks/ik_latency.py [--steps 600] [--links 4 8 16 32 64] [--quick] [--json OUT] [--markdown]``
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import subprocess
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

import robots
from planner.ik import PolynomialIK, ReferenceIK
from planner.model.geometry import segment_distances
from planner.model.known import KnownGeometry
from planner.runs.results import format_table, results_dir

TOL = 1e-6  # m, tip error every solver must reach
DEFAULT = "structured (default)"


def targets_for(arm, steps: int) -> np.ndarray:
    """``steps`` targets (world, m) along an arc of +-60 degrees with radial and vertical wobble."""
    R = arm.reach
    t = np.linspace(0, 1, steps)
    az = np.deg2rad(-60 + 120 * t)
    rad = 0.65 * R + 0.05 * R * np.sin(6 * np.pi * t)
    z = arm.shoulder_height - 0.15 * R + 0.03 * R * np.cos(4 * np.pi * t)
    return np.stack([rad * np.cos(az), rad * np.sin(az), z], axis=1)


class Polyshape:
    """A :class:`PolynomialIK` (or :class:`ReferenceIK`) warm-started from its previous answer."""

    def __init__(self, solver, warm: bool = True):
        self.solver, self.warm, self.q = solver, warm, None

    def step(self, target):
        if not self.warm and hasattr(self.solver, "reset"):
            self.solver.reset()
        r = self.solver.solve(target, (), q_init=self.q if self.warm else None)
        if r.success and self.warm:
            self.q = r.q
        return r.success, r.ee_error


class PinocchioDLS:
    """Damped least squares on the tip position with Pinocchio, step 1 (module docstring)."""

    def __init__(self, arm, q0, damping=1e-6, max_iter=100):
        self.model = pin.Model(arm.model)
        self.data = self.model.createData()
        self.fid = self.model.getFrameId(arm.tip_frame)
        self.q = np.array(q0, dtype=float)
        self.lam2I = damping**2 * np.eye(3)
        self.max_iter = max_iter

    def step(self, target):
        model, data, fid, q = self.model, self.data, self.fid, self.q
        for _ in range(self.max_iter + 1):
            J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
            e = target - data.oMf[fid].translation
            err = float(np.sqrt(e @ e))
            if err < TOL:
                self.q = q
                return True, err
            q = pin.integrate(model, q, J.T @ np.linalg.solve(J @ J.T + self.lam2I, e))
        return False, err


class Pink:
    """pink's QP IK with daqp, iterated to the tolerance (module docstring)."""

    def __init__(self, arm, q0, max_iter=100):
        import pink  # noqa: F401  (optional bench extra)
        from pink import Configuration, solve_ik
        from pink.tasks import FrameTask

        self.model = pin.Model(arm.model)
        self.data = self.model.createData()
        self.conf = Configuration(self.model, self.data, np.array(q0, dtype=float))
        self.task = FrameTask(arm.tip_frame, position_cost=1.0, orientation_cost=0.0)
        self.solve_ik = solve_ik
        self.tip = arm.tip_frame
        self.max_iter = max_iter

    def step(self, target):
        self.task.set_target(pin.SE3(np.eye(3), np.asarray(target, dtype=float)))
        conf = self.conf
        for _ in range(self.max_iter + 1):
            e = target - conf.get_transform_frame_to_world(self.tip).translation
            err = float(np.sqrt(e @ e))
            if err < TOL:
                return True, err
            v = self.solve_ik(conf, [self.task], 1.0, solver="daqp", damping=1e-12, safety_break=False)
            conf.integrate_inplace(v, 1.0)
        return False, err


def make_solvers(arm, q0, with_reference: bool, with_cold: bool) -> dict:
    solvers = {
        DEFAULT: Polyshape(PolynomialIK(arm)),
        "newton (CasADi rootfinder)": Polyshape(PolynomialIK(arm, solver="newton")),
        "ipopt": Polyshape(PolynomialIK(arm, solver="ipopt")),
        "pinocchio DLS": PinocchioDLS(arm, q0),
    }
    try:
        solvers["pink + daqp"] = Pink(arm, q0)
    except ImportError as exc:
        print(f"pink skipped ({exc}); install the bench extra: pip install -e '.[bench]'")
    if with_cold:
        solvers["ipopt (cold)"] = Polyshape(PolynomialIK(arm, solver="ipopt"), warm=False)
    if with_reference:
        solvers["reference"] = Polyshape(ReferenceIK(arm))
    return solvers


def run_links(n: int, steps: int, with_reference: bool, with_cold: bool) -> list[dict]:
    arm = robots.nlink_arm(n, total_length=1.0)
    targets = targets_for(arm, steps)
    first = PolynomialIK(arm).solve(targets[0]).raise_on_failure()
    solvers = make_solvers(arm, first.q, with_reference, with_cold)
    names = list(solvers)
    times: dict[str, np.ndarray] = {}
    ok = {k: [] for k in names}
    err = {k: [] for k in names}
    pass_default = {}
    for other in [None] + names[1:]:  # the default alone, then one pass per solver interleaved with it
        pair = [DEFAULT] if other is None else [DEFAULT, other]
        for s in (solvers[k] for k in pair):  # every pass starts from the same solution of the first target
            if isinstance(s, Polyshape) and s.warm:
                s.q = first.q
        t_pair = {k: np.empty(steps) for k in pair}
        gc.collect()
        for i, p in enumerate(targets):
            for j in range(len(pair)):  # alternate the order target by target
                name = pair[(i + j) % len(pair)]
                t0 = time.perf_counter()
                good, e = solvers[name].step(p)
                t_pair[name][i] = time.perf_counter() - t0
                ok[name].append(good)
                err[name].append(e)
        if other is None:
            times[DEFAULT] = t_pair[DEFAULT]  # the default's own row: measured alone
        else:
            times[other] = t_pair[other]
        pass_default[other] = float(np.median(t_pair[DEFAULT]))
    rows = []
    for name in names:
        us = 1e6 * times[name]
        good = np.array(ok[name], bool)
        e = np.array(err[name])
        med, p99 = float(np.median(us)), float(np.percentile(us, 99))
        base = pass_default[None if name == DEFAULT else name]
        rows.append({"N": n, "solver": name, "median_us": med, "p99_us": p99, "p99/median": p99 / med,
                     "ratio": med / (1e6 * base), "default_median_us_in_pass": 1e6 * base,
                     "success": float(np.mean(good)),
                     "max_tip_error_m": float(np.max(e[good])) if good.any() else float("inf"),
                     "samples": len(us)})
    return rows


CLEARANCE_MARGIN = 0.032  # m, the planner's margin + nlp_buffer


def clearance_cases(arm, targets: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per target: ``(target, critical point (1, 3), spheres (4, 8))`` (module docstring), m."""
    free = PolynomialIK(arm)
    cases, q = [], None
    for p in targets:
        r = free.solve(p, (), q_init=q)
        q = r.q
        pts = arm.chain_points(r.q)
        az = float(np.arctan2(p[1], p[0]))
        c, s = np.cos(az), np.sin(az)
        X = c * pts[:, 0] + s * pts[:, 1]

        def at(xf, dz):
            return np.array([c * xf * X[-1], s * xf * X[-1], np.interp(xf * X[-1], X, pts[:, 2]) + dz])

        crit = at(0.4, 0.005)[None, :]
        sph = np.zeros((4, 8))
        sph[:3] = 1e3
        for m, (xf, dz) in enumerate(((0.6, 0.07), (0.7, 0.075), (0.8, 0.08))):
            sph[:3, m] = at(xf, dz)
            sph[3, m] = 0.03
        cases.append((p, crit, sph))
    return cases


def checked(arm, known, r, target, sph) -> bool:
    """A success whose answer holds every constraint of the clearance problem (module docstring)."""
    if not r.success or np.linalg.norm(arm.chain_points(r.q)[-1] - target) > TOL:
        return False
    pts = arm.chain_points(r.q)
    d = segment_distances(pts[:-1], pts[1:], sph[:3].T) - sph[3][None, :] - arm.link_radius
    floor = known.chain_clearance(pts, arm.link_radius, arm.shoulder_height)["floor"]
    return (d.min() >= CLEARANCE_MARGIN - 1e-7 and floor >= CLEARANCE_MARGIN - 1e-7
            and np.all(r.q >= arm.limits.lower - 1e-9) and np.all(r.q <= arm.limits.upper + 1e-9))


def run_clearance(n: int, steps: int) -> list[dict]:
    """The clearance section for N = n (module docstring)."""
    arm = robots.nlink_arm(n, total_length=1.0)
    known = KnownGeometry()
    kw = dict(n_critical=1, n_spheres=8, known=known, clearance=CLEARANCE_MARGIN,
              solver_options={"ipopt.max_iter": 60})
    solvers = {"clearance: structured SQP (default)": PolynomialIK(arm, **kw),
               "clearance: ipopt": PolynomialIK(arm, solver="ipopt", **kw)}
    cases = clearance_cases(arm, targets_for(arm, steps))
    start = PolynomialIK(arm).solve(cases[0][0]).q
    q = {k: start for k in solvers}
    t = {k: np.empty(len(cases)) for k in solvers}
    ok = {k: np.zeros(len(cases), bool) for k in solvers}
    fallbacks = 0
    names = list(solvers)
    gc.collect()
    for i, (p, crit, sph) in enumerate(cases):
        for j in range(2):
            name = names[(i + j) % 2]
            t0 = time.perf_counter()
            r = solvers[name].solve(p, crit, q_init=q[name], spheres=sph)
            t[name][i] = time.perf_counter() - t0
            ok[name][i] = checked(arm, known, r, p, sph)
            if ok[name][i]:
                q[name] = r.q
            if name == names[0]:
                fallbacks += "IPOPT fallback" in r.message
    base = float(np.median(t[names[0]]))
    rows = []
    for name in names:
        us = 1e6 * t[name]
        rows.append({"N": n, "solver": name, "median_us": float(np.median(us)),
                     "p99_us": float(np.percentile(us, 99)), "ratio_to_default": float(np.median(t[name])) / base,
                     "success": float(np.mean(ok[name])), "ipopt_fallbacks": fallbacks if name == names[0] else 0,
                     "solved_by_ipopt_not_default": int(np.sum(ok[names[1]] & ~ok[names[0]])),
                     "samples": len(us)})
    return rows


def clearance_acceptance(rows: list[dict]) -> list[str]:
    """The clearance criteria of issue 19 on this run's rows."""
    by = {(r["N"], r["solver"]): r for r in rows}
    lines = []
    for n in sorted({r["N"] for r in rows}):
        d, i = by[(n, "clearance: structured SQP (default)")], by[(n, "clearance: ipopt")]
        lines.append(f"N={n}: clearance default median {d['median_us']:.0f} us (need <= 1000), p99 "
                     f"{d['p99_us']:.0f} us (need <= 5000): "
                     f"{'PASS' if d['median_us'] <= 1000 and d['p99_us'] <= 5000 else 'FAIL'}")
        lines.append(f"N={n}: clearance default {i['ratio_to_default']:.1f}x faster than IPOPT (need >= 20): "
                     f"{'PASS' if i['ratio_to_default'] >= 20 else 'FAIL'}")
        lines.append(f"N={n}: clearance success default {d['success']:.3f} vs IPOPT {i['success']:.3f}, "
                     f"cases only IPOPT solved {d['solved_by_ipopt_not_default']} (need 0): "
                     f"{'PASS' if d['solved_by_ipopt_not_default'] == 0 else 'FAIL'}")
    return lines


def acceptance(rows: list[dict]) -> list[str]:
    """The speed criteria, evaluated on this run's rows."""
    by = {(r["N"], r["solver"]): r for r in rows}
    lines = []
    for n in (4, 16, 64):
        d = by.get((n, DEFAULT))
        if d is None:
            continue
        for peer, need in (("pinocchio DLS", 2.0), ("pink + daqp", 3.0)):
            if (n, peer) in by:
                r = by[(n, peer)]["ratio"]  # against the default's median in the same interleaved pass
                lines.append(f"N={n}: default {r:.2f}x faster than {peer} (need >= {need:g}): "
                             f"{'PASS' if r >= need else 'FAIL'}")
        lines.append(f"N={n}: default p99/median {d['p99/median']:.2f} (need <= 3): "
                     f"{'PASS' if d['p99/median'] <= 3 else 'FAIL'}")
    if (8, DEFAULT) in by and (64, DEFAULT) in by:
        g = by[(64, DEFAULT)]["median_us"] / by[(8, DEFAULT)]["median_us"]
        lines.append(f"default median N=64 / N=8: {g:.2f} (need <= 2): {'PASS' if g <= 2 else 'FAIL'}")
    return lines


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--links", type=int, nargs="+", default=None, help="default 4 8 16 32 64")
    ap.add_argument("--steps", type=int, default=None, help="targets per N (default 600, --quick 100)")
    ap.add_argument("--quick", action="store_true", help="N = 4 16 64 and 100 targets")
    ap.add_argument("--reference", action="store_true", help="also time the reference IK (slow)")
    ap.add_argument("--cold", action="store_true", help="also time IPOPT started cold at every target")
    ap.add_argument("--json", default=None, help="output JSON file (default results/benchmarks/ik_latency.json)")
    ap.add_argument("--out", default=None, help="output folder for ik_latency.json (alternative to --json)")
    ap.add_argument("--markdown", action="store_true", help="also print the table as Markdown (the README's)")
    ap.add_argument("--no-clearance", action="store_true", help="skip the clearance section")
    ap.add_argument("--clearance-only", action="store_true", help="only the clearance section")
    args = ap.parse_args(argv)
    links = args.links or ([4, 16, 64] if args.quick else [4, 8, 16, 32, 64])
    steps = args.steps or (100 if args.quick else 600)
    load_before = list(os.getloadavg())
    rows, crows = [], []
    for n in links:
        if not args.clearance_only:
            rows += run_links(n, steps, args.reference, args.cold)
        if not args.no_clearance:
            crows += run_clearance(n, steps)
        print(f"N={n} done", flush=True)
    print()
    if rows:
        print(format_table(rows, ["N", "solver", "median_us", "p99_us", "p99/median", "ratio",
                                  "default_median_us_in_pass", "success", "max_tip_error_m"], ".3g"))
    if crows:
        print("\nclearance problem (same cases, each warm from its own answer):")
        print(format_table(crows, ["N", "solver", "median_us", "p99_us", "ratio_to_default", "success",
                                   "ipopt_fallbacks", "solved_by_ipopt_not_default"], ".3g"))
    if args.markdown:
        print("\n| N | solver | median us | p99 us | p99/median | ratio to default | default median us in the pass "
              "| success | max tip error m |")
        print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for r in rows:
            print(f"| {r['N']} | {r['solver']} | {r['median_us']:.3g} | {r['p99_us']:.3g} | {r['p99/median']:.2f} "
                  f"| {r['ratio']:.3g} | {r['default_median_us_in_pass']:.3g} | {r['success']:.3g} "
                  f"| {r['max_tip_error_m']:.2g} |")
    checks = acceptance(rows) + clearance_acceptance(crows)
    if checks:
        print("\nacceptance:\n  " + "\n  ".join(checks))
    out = Path(args.json) if args.json else results_dir("benchmarks", args.out) / "ik_latency.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).resolve().parents[1],
                            capture_output=True, text=True).stdout.strip()
    payload = {"commit": commit, "cpu_count": os.cpu_count(), "load_average_before": load_before,
               "load_average_after": list(os.getloadavg()), "steps": steps, "links": links, "tolerance_m": TOL,
               "rows": rows, "clearance_rows": crows, "acceptance": checks}
    out.write_text(json.dumps(payload, indent=2))
    print(f"\nwritten to {out}")
    return payload


if __name__ == "__main__":
    main()
