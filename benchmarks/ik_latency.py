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

Run: ``python benchmarks/ik_latency.py [--steps 600] [--links 4 8 16 32 64] [--quick] [--json OUT] [--markdown]``
"""

from __future__ import annotations

import argparse
import gc
import json
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

import robots
from planner.ik import PolynomialIK, ReferenceIK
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
    args = ap.parse_args(argv)
    links = args.links or ([4, 16, 64] if args.quick else [4, 8, 16, 32, 64])
    steps = args.steps or (100 if args.quick else 600)
    rows = []
    for n in links:
        rows += run_links(n, steps, args.reference, args.cold)
        print(f"N={n} done", flush=True)
    print()
    print(format_table(rows, ["N", "solver", "median_us", "p99_us", "p99/median", "ratio",
                              "default_median_us_in_pass", "success", "max_tip_error_m"], ".3g"))
    if args.markdown:
        print("\n| N | solver | median us | p99 us | p99/median | ratio to default | default median us in the pass "
              "| success | max tip error m |")
        print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for r in rows:
            print(f"| {r['N']} | {r['solver']} | {r['median_us']:.3g} | {r['p99_us']:.3g} | {r['p99/median']:.2f} "
                  f"| {r['ratio']:.3g} | {r['default_median_us_in_pass']:.3g} | {r['success']:.3g} "
                  f"| {r['max_tip_error_m']:.2g} |")
    checks = acceptance(rows)
    if checks:
        print("\nacceptance:\n  " + "\n  ".join(checks))
    out = Path(args.json) if args.json else results_dir("benchmarks", args.out) / "ik_latency.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    payload = {"steps": steps, "links": links, "tolerance_m": TOL, "rows": rows, "acceptance": checks}
    out.write_text(json.dumps(payload, indent=2))
    print(f"\nwritten to {out}")
    return payload


if __name__ == "__main__":
    main()
