"""Command-line interface: ``planner ik``, ``planner experiment``, ``planner sense``.

Degrees appear only here (and in plots); the library works in SI units.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

import numpy as np

from planner.results import REPO_ROOT

EXPERIMENTS_DIR = REPO_ROOT / "experiments"
#: what `planner experiment demo` (and `make demo`) runs, in order
DEMO = ["semicircle_free", "paper_semicircle_column", "two_obstacles", "compare_smoothing"]


def _experiment_names() -> list[str]:
    return sorted(p.stem for p in EXPERIMENTS_DIR.glob("*.py") if not p.stem.startswith("_"))


def run_experiment(name: str, quick: bool = False, out_dir: Path | None = None) -> dict:
    """Import ``experiments/<name>.py`` and call its ``run``."""
    path = EXPERIMENTS_DIR / f"{name}.py"
    if not path.exists():
        raise SystemExit(f"unknown experiment {name!r}; available: {', '.join(_experiment_names())}")
    spec = importlib.util.spec_from_file_location(f"experiments.{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.run(out_dir=out_dir, quick=quick)


def _cmd_ik(args) -> int:
    import robots
    from planner.ik import PolynomialIK, ReferenceIK

    arm = robots.nlink_arm(args.links, total_length=args.length)
    crit = np.asarray(args.critical, dtype=float).reshape(-1, 3) if args.critical else np.zeros((0, 3))
    if args.solver == "reference":
        solver = ReferenceIK(arm)
    else:
        solver = PolynomialIK(arm, n_critical=len(crit), solver=args.solver)
    try:
        r = solver.solve(np.array(args.target, dtype=float), crit)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    np.set_printoptions(precision=6, suppress=True)
    print(f"arm: {arm.n_links} links, reach {arm.reach:.3f} m; solver: {args.solver}")
    print(f"target: {np.array(args.target)} m; critical points: {len(crit)}")
    print(f"success: {r.success} ({r.message})")
    if np.all(np.isfinite(r.q)):
        print(f"q [deg]: {np.rad2deg(r.q)}")
        print(f"q [rad]: {r.q}")
        print(f"polynomial (a0..a{r.degree}): {r.coefficients}")
    print(f"end-effector error: {r.ee_error:.3e} m")
    print(f"shape residual: {r.shape_residual:.3e} m")
    if len(crit):
        print(f"critical-point residual: {r.critical_residual:.3e} m")
    print(f"solve time: {1e3 * r.solve_time:.3f} ms ({r.iterations} iterations)")
    return 0 if r.success else 1


def _cmd_experiment(args) -> int:
    if args.name == "list":
        print("\n".join(_experiment_names()))
        return 0
    names = DEMO if args.name == "demo" else (_experiment_names() if args.name == "all" else [args.name])
    for name in names:
        run_experiment(name, quick=args.quick)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="planner", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("ik", help="solve the polynomial-shape IK for one target")
    p.add_argument("--links", type=int, default=4, help="number of links N (default 4)")
    p.add_argument("--length", type=float, default=None, help="total arm length in m (default 0.25 m per link)")
    p.add_argument("--target", type=float, nargs=3, required=True, metavar=("X", "Y", "Z"), help="target in m")
    p.add_argument("--critical", type=float, nargs=3, action="append", metavar=("X", "Y", "Z"),
                   help="a critical point in m (repeatable)")
    p.add_argument("--solver", choices=["structured", "ipopt", "newton", "reference"], default="structured")
    p.set_defaults(func=_cmd_ik)

    p = sub.add_parser("experiment", help="run an experiment script (NAME, 'demo', 'all' or 'list')")
    p.add_argument("name")
    p.add_argument("--quick", action="store_true", help="fewer waypoints/trials")
    p.set_defaults(func=_cmd_experiment)

    try:
        from planner.sensing.cli import add_sense_parser
    except ImportError:  # pragma: no cover - sensing is part of the package
        pass
    else:
        add_sense_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
