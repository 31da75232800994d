"""Command-line interface: ``planner ik``, ``experiment``, ``study``, ``view``, ``sense`` and ``run``.

Degrees appear only here (and in plots); the library works in SI units. Options are spelled as the library
names what they set (``--n-links`` is ``robots.nlink_arm(n_links=...)``); ``--port`` is always a serial
device (``planner view`` serves on ``--http-port``).

Exit status (the CLI's contract, :mod:`planner.cli.contract`):

* 0: success;
* 1: the requested computation ran and failed (IK infeasible, no valid frame read);
* 2: usage error or invalid setting (bad option, impossible physical value,
  missing file, port that cannot be opened): one line on stderr, no traceback.

``--debug`` (before the command) shows the traceback of any error instead.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import importlib.util
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

import numpy as np

import robots
from planner.cli.contract import EXIT_FAILED, EXIT_OK, PROG, CliParser, renamed, run
from planner.cli.run import add_run_parser
from planner.cli.sense import add_sense_parser
from planner.core.errors import InvalidSetting, MissingFile
from planner.core.version import __version__
from planner.ik import PolynomialIK, ReferenceIK
from planner.ik.result import critical_off_plane
from planner.runs import study
from planner.runs.results import REPO_ROOT, format_table
from planner.runs.reuse import reusing_plans
from planner.viz import replay as viz

__all__ = ["DEMO", "EXPERIMENTS_DIR", "build_parser", "experiment_path", "main", "run", "run_experiment"]


def _experiments_package() -> str | None:
    """``planner.experiments`` when installed (``experiments/`` is shipped as that subpackage), else None."""
    try:
        importlib.import_module("planner.experiments")
    except ImportError:
        return None
    return "planner.experiments"


_PACKAGE = _experiments_package()
#: where the experiment scripts are: the installed subpackage, or ``experiments/`` of the source checkout
EXPERIMENTS_DIR = (Path(importlib.import_module(_PACKAGE).__file__).parent if _PACKAGE
                   else REPO_ROOT / "experiments")
#: what `planner experiment demo` (and `make demo`) runs, in order
DEMO = ["semicircle_free", "paper_semicircle_column", "two_obstacles", "compare_smoothing"]
#: the demo as two jobs of about equal length for a 2-core machine (``--jobs 2``, the default on >= 2 cores): the
#: smoothing comparison's parts (``NAME:PART``) beside the experiments that plan the same scenarios (a process
#: plans a scenario once for all its experiments, :func:`planner.runs.reuse.reusing_plans`), gathered when both
#: jobs have ended (the experiment's ``finish``)
DEMO_JOBS = (("paper_semicircle_column", "compare_smoothing:paper_semicircle_column"),
             ("semicircle_free", "two_obstacles", "compare_smoothing:two_obstacles",
              "compare_smoothing:paper_semicircle_column/paper-ik"))


def split_part(name: str) -> tuple[str, str | None]:
    """``"NAME:PART"`` as ``("NAME", "PART")``, a plain ``"NAME"`` as ``("NAME", None)``."""
    base, sep, part = name.partition(":")
    return base, (part if sep else None)


def _experiment_names() -> list[str]:
    return sorted(p.stem for p in EXPERIMENTS_DIR.glob("*.py") if not p.stem.startswith("_"))


def experiment_path(name: str) -> Path:
    """``experiments/<name>.py`` for one of the names :func:`_experiment_names` lists.

    Only those names are accepted (no paths, no ``..``): the CLI never runs a
    file outside ``experiments/``.

    Raises:
        InvalidSetting: any other name.
    """
    names = _experiment_names()
    if name not in names:
        raise InvalidSetting(f"unknown experiment {name!r}; available: {', '.join(names)}")
    return EXPERIMENTS_DIR / f"{name}.py"


def experiment_module(name: str):
    """The module of ``experiments/<name>.py`` (:func:`experiment_path` checks the name), imported once."""
    path = experiment_path(name)
    if _PACKAGE:
        module = importlib.import_module(f"{_PACKAGE}.{name}")
    elif getattr(sys.modules.get(f"experiments.{name}"), "__file__", None) == str(path):
        module = sys.modules[f"experiments.{name}"]
    else:
        spec = importlib.util.spec_from_file_location(f"experiments.{name}", path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # picklable functions (process pools)
        spec.loader.exec_module(module)
    return module


def experiment_parts(name: str) -> tuple[str, ...]:
    """The parts an experiment can run one at a time (its ``PARTS``; none for most)."""
    return tuple(getattr(experiment_module(name), "PARTS", ()))


def check_experiment(name: str) -> None:
    """Refuse an unknown ``NAME`` or ``NAME:PART`` (:class:`InvalidSetting`) before anything runs."""
    base, part = split_part(name)
    experiment_path(base)
    if part is not None and part not in experiment_parts(base):
        parts = experiment_parts(base)
        raise InvalidSetting(f"experiment {base!r} has no part {part!r}; "
                             + (f"its parts: {', '.join(parts)}" if parts else "it is not made of parts"))


def run_experiment(name: str, quick: bool = False, out_dir: Path | None = None):
    """Import ``experiments/<name>.py`` and call its ``run`` (for ``NAME:PART``: its ``run_part``, which writes
    the part only; the experiment's ``finish`` gathers its parts); ``SystemExit`` for an unknown name.

    ``out_dir`` is the result folder (default ``./results/<name>``, relative to the working directory).
    """
    base, part = split_part(name)
    try:
        check_experiment(name)
    except InvalidSetting as exc:
        raise SystemExit(str(exc)) from None
    module = experiment_module(base)
    if part is not None:
        return module.run_part(part, out_dir=out_dir, quick=quick)
    return module.run(out_dir=out_dir, quick=quick)


def _cmd_ik(args) -> int:
    # every check lives in the library (arm builder, solvers, validate_inputs): a ValueError is exit 2
    arm = robots.nlink_arm(args.n_links, total_length=args.total_length)
    crit = np.asarray(args.critical_point, dtype=float).reshape(-1, 3) if args.critical_point else np.zeros((0, 3))
    if args.solver == "reference":
        solver = ReferenceIK(arm)
    else:
        solver = PolynomialIK(arm, n_critical=len(crit), solver=args.solver)
    r = solver.solve(np.array(args.target, dtype=float), crit)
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
        print(f"critical-point residual: {r.critical_residual:.3e} m (in the arm plane)")
        off = np.abs(critical_off_plane(args.target, crit))
        print(f"critical points off the arm plane (projected into it): max {np.max(off):.3e} m")
    print(f"solve time: {1e3 * r.solve_time:.3f} ms ({r.iterations} iterations)")
    return 0 if r.success else 1


def _cmd_experiment(args) -> int:
    if args.name == ["list"]:
        print("\n".join(_experiment_names()))
        return 0
    if len(args.name) > 1 and any(n in ("demo", "all", "list") for n in args.name):
        raise InvalidSetting("'demo', 'all' and 'list' stand alone; several experiment names may be given")
    name = args.name[0]
    names = DEMO if name == "demo" else (_experiment_names() if name == "all" else list(args.name))
    for n in names:
        check_experiment(n)  # refuse an unknown name before running anything
    jobs = (min(2, os.cpu_count() or 1) if args.jobs is None else args.jobs) if name == "demo" else 1
    if jobs > 1:
        return _run_jobs(DEMO_JOBS, args)
    with reusing_plans():  # experiments that plan the same scenario in the same mode plan it once
        for n in names:
            # --out is the result folder of one experiment, the parent of one folder each for several
            out = None if args.out is None else (args.out if len(names) == 1 else args.out / split_part(n)[0])
            run_experiment(n, quick=args.quick, out_dir=out)
    return 0


def _run_jobs(groups, args) -> int:
    """The demo as concurrent ``planner experiment A B ...`` processes, one per group of :data:`DEMO_JOBS`;
    each one's output is printed whole when it ends (in the order they end); then every experiment run in
    parts is gathered here (its ``finish``); exit 1 if a job or a gathering failed."""
    parent = Path(args.out) if args.out else Path("results")

    def command(group) -> list[str]:  # --out: the experiment's folder for one, their parent for several
        out = parent / split_part(group[0])[0] if len(group) == 1 else parent
        return ([sys.executable, "-m", "planner.cli", "experiment", *group, "--jobs", "1", "--out", str(out)]
                + (["--quick"] if args.quick else []))

    procs = [(g, subprocess.Popen(command(g), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
             for g in groups]
    print(f"demo: {len(procs)} jobs at once: " + " | ".join(" + ".join(g) for g, _ in procs), flush=True)
    in_parts = list(dict.fromkeys(split_part(n)[0] for g in groups for n in g if split_part(n)[1] is not None))
    modules = {name: experiment_module(name) for name in in_parts}  # imported while the jobs run
    with ThreadPoolExecutor(len(procs)) as pool:
        futures = {pool.submit(p.communicate): g for g, p in procs}
        for fut in as_completed(futures):
            text = fut.result()[0]
            print(text, end="" if text.endswith("\n") else "\n", flush=True)
    failed = [f"{' + '.join(g)} (exit {p.returncode})" for g, p in procs if p.returncode != 0]
    if failed:
        print(f"{PROG}: demo job(s) failed: {', '.join(failed)}", file=sys.stderr)
        return EXIT_FAILED
    for name, module in modules.items():
        module.finish(out_dir=parent / name, quick=args.quick)
    return EXIT_OK


def _cmd_study(args) -> int:
    """``planner study run SPEC`` (exit 1 when a task errored or timed out) and ``planner study summary DIR``."""
    if args.study_command == "run":
        path = Path(args.spec)
        if not path.is_file():
            raise MissingFile(f"study spec {str(path)!r} does not exist")
        spec = study.load_spec(path)
        rep = study.run_study(spec, args.out, scheduler=args.scheduler, workers=args.workers, limit=args.limit,
                              retry_failed=args.retry_failed, flush_every=args.flush_every,
                              progress=not args.no_progress)
        print(f"study {spec.name}: ran {rep.n_run} task(s) ({rep.n_ok} ok, {rep.n_error} error, {rep.n_timeout} "
              f"timeout), skipped {rep.n_skipped} already done, wall time {rep.wall_time_s:.1f} s "
              f"on {rep.workers} worker(s); table in {rep.out_dir}")
        _smoothing_report(rep.out_dir, spec.name, f"planner study run {args.spec}")
        if rep.n_error or rep.n_timeout:
            print(f"{PROG}: {rep.n_error + rep.n_timeout} task(s) failed (recorded with their error in "
                  f"{rep.out_dir})", file=sys.stderr)
            return EXIT_FAILED
        return EXIT_OK
    df = study.load_results(args.dir)
    if args.report:
        _smoothing_report(args.dir, Path(args.dir).name, f"planner study summary {args.dir} --report", df)
    if args.vs_oracle:  # every variant against the oracle, scene by scene (issue 21)
        rows = study.oracle_comparison(df)
        if args.markdown:
            import pandas as pd

            print(study.format_markdown(pd.DataFrame(rows)))
        else:
            print(format_table(rows, floatfmt=".3g"))
        return EXIT_OK
    by = [c for c in args.by.split(",") if c] if args.by is not None else None
    table = study.summarise(df, by)
    if args.markdown:
        print(study.format_markdown(table))
    else:
        print(format_table(table.to_dict("records"), floatfmt=".3g"))
    return EXIT_OK


def _smoothing_report(directory, title: str, command: str, df=None) -> None:
    """A smoothing study's report (README.md, smoothing.json, smoothing.png) into ``directory``, when its table
    compares smoothing methods (:func:`planner.runs.study.smoothing.is_smoothing_table`)."""
    df = study.load_results(directory) if df is None else df
    if study.is_smoothing_table(df) and (df["status"] == "ok").any():
        path = study.write_smoothing_report(df, directory, title=title, command=command)
        print(f"smoothing report: {path} (and smoothing.png, smoothing.json)")


def _add_study_parser(sub) -> None:
    p = sub.add_parser("study", help="scene studies on Dask: 'run SPEC.toml' or 'summary DIR'")
    ssub = p.add_subparsers(dest="study_command", required=True)
    r = ssub.add_parser("run", help="run a study spec (TOML); a rerun skips the tasks already done")
    r.add_argument("spec", help="study spec (TOML), e.g. experiments/studies/n_noise_mode.toml")
    r.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="address of an existing Dask scheduler (tcp://HOST:8786); default: a local cluster")
    r.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local worker processes, one thread each (default: one per core)")
    r.add_argument("--limit", type=int, default=None, metavar="N", help="run only the first N tasks of the spec")
    r.add_argument("--out", type=Path, default=None, metavar="DIR", help="results directory (default results/<study>/)")
    r.add_argument("--retry-failed", action="store_true", help="also rerun tasks recorded as error or timeout")
    r.add_argument("--flush-every", type=int, default=8, metavar="K",
                   help="finished tasks per Parquet part file (default 8; at most K tasks are redone after a kill)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    s = ssub.add_parser("summary", help="rates and quantiles of a study table, grouped by parameters")
    s.add_argument("dir", type=Path, help="the study's results directory")
    s.add_argument("--by", default=None, metavar="P1,P2",
                   help="comma-separated parameters to group by (default: those that vary; '' for none)")
    s.add_argument("--markdown", action="store_true", help="print a Markdown table")
    s.add_argument("--report", action="store_true",
                   help="also write a smoothing study's report into DIR (README.md, smoothing.png, smoothing.json)")
    s.add_argument("--vs-oracle", action="store_true",
                   help="every planner variant against the oracle on the same scenes (a table with mode = 'oracle')")
    p.set_defaults(func=_cmd_study)


def _cmd_view(args) -> int:
    html = viz.find_replay(args.path, args.file)
    if args.screenshot is not None:
        print(viz.screenshot(html, args.screenshot, t=args.time, width=args.size[0], height=args.size[1]))
        return 0
    if args.print_only:
        print(html.resolve().as_uri())
        return 0
    if not 0 <= args.http_port <= 65535:
        raise InvalidSetting(f"--http-port must be in 0..65535, got {args.http_port}")
    return viz.serve(html, port=args.http_port, open_browser=not args.no_browser)


def build_parser() -> argparse.ArgumentParser:
    parser = CliParser(
        prog=PROG,
        description=__doc__.splitlines()[0],
        epilog="exit status: 0 success; 1 the computation ran and failed (IK infeasible, no valid frame); "
        "2 usage error or invalid setting (one line on stderr; --debug shows the traceback)",
    )
    parser.add_argument("--version", action="version", version=f"planner {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("ik", help="solve the polynomial-shape IK for one target")
    p.add_argument("--n-links", type=int, default=4, help="number of links N (default 4)")
    p.add_argument("--total-length", type=float, default=None, help="the arm's reach in m (default 0.25 m per link)")
    p.add_argument("--target", type=float, nargs=3, required=True, metavar=("X", "Y", "Z"), help="target in m")
    p.add_argument("--critical-point", type=float, nargs=3, action="append", metavar=("X", "Y", "Z"),
                   help="a critical point in m (repeatable: the solver's critical_points)")
    p.add_argument("--solver", choices=["structured", "ipopt", "newton", "reference"], default="structured")
    renamed(p, {"--links": "--n-links", "--length": "--total-length", "--critical": "--critical-point"})
    p.set_defaults(func=_cmd_ik)

    p = sub.add_parser("experiment", help="run experiment scripts (NAME [NAME ...], 'demo', 'all' or 'list')")
    p.add_argument("name", nargs="+")
    p.add_argument("--quick", action="store_true", help="fewer waypoints/trials")
    p.add_argument("--out", type=Path, default=None,
                   help="result folder (default ./results/NAME; for several: the parent of one folder each)")
    p.add_argument("--jobs", type=int, default=None, choices=(1, 2),
                   help="demo only: 2 runs it as two concurrent processes (the default on a machine with 2 cores "
                        "or more), 1 in one process, in order")
    p.set_defaults(func=_cmd_experiment)

    _add_study_parser(sub)

    p = sub.add_parser("view", help="open the 3D replay of a result folder (served on localhost)")
    p.add_argument("path", type=Path, help="a result folder (results/NAME) or a replay .html file")
    p.add_argument("--file", default=None, help="replay file in the folder (default replay.html)")
    p.add_argument("--http-port", type=int, default=0, help="HTTP port on 127.0.0.1 (default: a free one)")
    p.add_argument("--no-browser", action="store_true", help="serve and print the URL, do not open a browser")
    p.add_argument("--print-only", action="store_true", help="print the replay's file:// URL and exit")
    p.add_argument("--screenshot", type=Path, default=None, metavar="PNG",
                   help="write a still with headless chromium instead (see --time, --size)")
    p.add_argument("--time", type=float, default=None, help="animation time of the still, s")
    p.add_argument("--size", type=int, nargs=2, default=(800, 600), metavar=("W", "H"), help="still size, px")
    renamed(p, {"--port": "--http-port"})  # --port is a serial device everywhere
    p.set_defaults(func=_cmd_view)

    add_run_parser(sub)
    add_sense_parser(sub)
    return parser


@functools.lru_cache(maxsize=1)
def _parser() -> argparse.ArgumentParser:
    """The parser, built once per process (parsing does not change it; building it costs ~5 ms)."""
    return build_parser()


def main(argv: list[str] | None = None) -> int:
    """``planner`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    return run(_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
