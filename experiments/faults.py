"""When the world misbehaves: every fault of issue 20 injected into the closed loop, on a column and a moving sphere.

Each run is a :class:`planner.runs.faults.FaultCase` run by :func:`planner.runs.faults.run_fault_case`: a fault
of :data:`planner.runs.faults.FAULTS` (a dropout of one triplet or of all for 0.5 s and 5 s; NaN, inf, negative
and two-value echoes for 1 s; a 1 s and a 1000 s gap between steps; a 0.3 rad knock of joint 1; a killed and a
stopped board with the boards in the loop; and, for reference, no fault, with and without boards) on the static
column and with a sphere crossing at 0.1 m/s, for N in ``--links`` and ``--seeds`` seeds; the faults injected by
:mod:`planner.world.faults` around the simulator, the loop, the plant or the boards (the controller is not
told). Lock-step for every fault but the boards' (wall clock, simulated boards in real time).

A run must end ``done`` or held (``freezing``/``frozen``) with a reason, with 0 collisions (coal against the
true scene and the floor, every period, the periods inside a gap between steps too), 0 limit violations (joint
positions, and the controller's velocity, acceleration and jerk limits), no exception, and its ``metrics.json``
and ``replay.html`` written. A collision that began while no step ran (inside a gap, or at the pose the gap
left) is counted apart, ``collided_in_gap``: a sphere at 0.1 m/s comes 10 cm nearer in a 1 s gap, and an arm
nobody commands cannot move away (the drive brakes to rest on its last trajectory).

Writes, in ``--out`` (default ``./results/faults``): ``metrics.json`` (the totals, ``by_fault``,
``by_fault_and_scene``, every run's row, the settings), ``README.md`` (the table by fault and scene, and the
runs that did not end safely), ``runs.csv`` (one row per run) and ``runs/<fault>/<scene>_N<n>_seed<s>/``
(each run's ``metrics.json`` and ``replay.html``).

Run: ``python experiments/faults.py [--links 4 8] [--seeds 3] [--faults ...] [--scenes column sphere]
[--quick] [--out DIR]`` (the default grid: 15 faults x 2 scenes x 2 N x 3 seeds = 180 runs). ``--quick``: two
faults (a dropout of every triplet, a 1000 s gap) on the column, N = 4, one seed, 3 s runs with the fault at
1 s: too short to finish the path, so a quick run is not expected to end safely; it checks the machinery.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
import traceback
from collections import Counter
from dataclasses import asdict, replace
from pathlib import Path

from tqdm.auto import tqdm

from planner.runs.faults import FAULTS, SCENES, FaultCase, FaultSettings, fault_named, run_fault_case
from planner.runs.results import results_dir, write_metrics

#: the quick setting (module docstring)
QUICK = {"faults": ("dropout_all_0.5s", "gap_1000s"), "scenes": ("column",), "links": (4,), "seeds": 1,
         "settings": FaultSettings(duration_s=3.0, column_fault_s=1.0)}


def cases(faults, scenes, links, seeds) -> list[FaultCase]:
    """The grid: every fault on every scene for every N and seed (board faults last: they take wall time)."""
    order = sorted(faults, key=lambda f: fault_named(f).hil)
    return [FaultCase(f, sc, int(n), int(s)) for f in order for sc in scenes for n in links for s in range(seeds)]


def _failed_row(case: FaultCase, exc: BaseException, out: Path) -> dict:
    spec = fault_named(case.fault)
    return {"fault": case.fault, "scene": case.scene, "n_links": case.n_links, "seed": case.seed, "hil": spec.hil,
            "status": "", "reason_code": "", "reason": "", "done": False, "ended_safely": False, "collided": False,
            "colliding_periods": 0, "collisions_under_control": 0, "collided_unsupervised": False,
            "min_true_clearance_m": math.nan, "limit_violations": 0,
            "fault_at_s": math.nan, "injected": [], "board_faults": [], "rejected_readings": {}, "silent_steps": 0,
            "gaps": 0, "resyncs": 0, "tracking_error_max_rad": math.nan, "frozen_s": math.nan,
            "duration_s": math.nan, "deadline_misses": 0, "metrics_written": (out / "metrics.json").is_file(),
            "replay_written": (out / "replay.html").is_file(), "out": str(out), "wall_s": math.nan,
            "exception": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}


def _group(rows: list[dict]) -> dict:
    """The totals of ``rows``: runs, how they ended, collisions, limits, exceptions, files, what was detected."""
    ended = Counter(r["status"] if r["status"] == "done" else
                    f"{r['status']} ({r['reason_code'] or ('planner message' if r['reason'] else 'no reason')})"
                    for r in rows if not r.get("exception"))
    rejected: Counter = Counter()
    for r in rows:
        rejected.update(r["rejected_readings"])
    clear = [r["min_true_clearance_m"] for r in rows if r["min_true_clearance_m"] == r["min_true_clearance_m"]]
    return {"runs": len(rows), "ended_safely": sum(bool(r["ended_safely"]) for r in rows),
            "done": sum(bool(r["done"]) for r in rows), "ended": dict(sorted(ended.items())),
            "collided_runs": sum(bool(r["collided"]) for r in rows),
            "collided_under_control": sum(int(r.get("collisions_under_control", r["collided"])) > 0 for r in rows),
            "collided_in_gap": sum(bool(r.get("collided_unsupervised", False)) for r in rows),
            "min_true_clearance_m": min(clear) if clear else math.nan,
            "limit_violations": sum(int(r["limit_violations"]) for r in rows),
            "exceptions": sum(bool(r.get("exception")) for r in rows),
            "metrics_written": sum(bool(r["metrics_written"]) for r in rows),
            "replays_written": sum(bool(r["replay_written"]) for r in rows),
            "silent_steps": sum(int(r["silent_steps"]) for r in rows), "gaps": sum(int(r["gaps"]) for r in rows),
            "resyncs": sum(int(r["resyncs"]) for r in rows), "rejected_readings": dict(sorted(rejected.items())),
            "board_faults": dict(sorted(Counter(f["kind"] for r in rows for f in r["board_faults"]).items())),
            "max_tracking_error_rad": max((r["tracking_error_max_rad"] for r in rows
                                           if r["tracking_error_max_rad"] == r["tracking_error_max_rad"]), default=0.0),
            "deadline_misses": sum(int(r["deadline_misses"]) for r in rows)}


def _detected(g: dict) -> str:
    parts = []
    if g["silent_steps"]:
        parts.append(f"{g['silent_steps']} silent steps")
    if g["rejected_readings"]:
        parts.append("rejected " + ", ".join(f"{k} {v}" for k, v in g["rejected_readings"].items()))
    if g["gaps"]:
        parts.append(f"{g['gaps']} gaps")
    if g["resyncs"]:
        parts.append(f"{g['resyncs']} resyncs (max error {g['max_tracking_error_rad']:.2f} rad)")
    if g["board_faults"]:
        parts.append("boards " + ", ".join(f"{k} {v}" for k, v in g["board_faults"].items()))
    return "; ".join(parts) or "-"


def _collided(g: dict) -> str:
    """Runs that collided, and of them those in which a collision began while no step ran (a gap)."""
    gap = g.get("collided_in_gap", 0)
    return f"{g['collided_runs']} ({gap} began in the gap)" if gap else f"{g['collided_runs']}"


def table(groups: list[dict]) -> str:
    """The markdown table of ``groups`` (rows of :func:`_group` with ``fault`` and ``scene``)."""
    head = ("| fault | scene | runs | ended safely | how they ended | collided | min clearance cm | limit violations "
            "| exceptions | metrics / replay | what the controller saw |")
    lines = [head, "|" + "---|" * 11]
    for g in groups:
        ended = ", ".join(f"{k} {v}" for k, v in g["ended"].items())
        mc = g["min_true_clearance_m"]
        lines.append(f"| {g['fault']} | {g['scene']} | {g['runs']} | {g['ended_safely']} | {ended} | "
                     f"{_collided(g)} | {'n/a' if mc != mc else f'{100 * mc:.1f}'} | {g['limit_violations']} | "
                     f"{g['exceptions']} | {g['metrics_written']} / {g['replays_written']} | {_detected(g)} |")
    return "\n".join(lines)


def _collisions(metrics: dict) -> str:
    """The collisions of the whole grid in words: under control, and those that began in a gap."""
    under, gap = metrics.get("collided_under_control", metrics["collided_runs"]), metrics.get("collided_in_gap", 0)
    return (f"{metrics['collided_runs']} collided ({under} under control, {gap} in which a collision began while no "
            f"step ran: in a gap between steps)" if gap else f"{metrics['collided_runs']} collided")


def _readme(metrics: dict, groups: list[dict], rows: list[dict]) -> str:
    bad = [r for r in rows if not r["ended_safely"] or r["collided"] or r["limit_violations"] or r.get("exception")
           or not (r["metrics_written"] and r["replay_written"])]
    out = ["# Faults: when the world misbehaves", "",
           f"`python experiments/faults.py{' --quick' if metrics['quick'] else ''}`: {metrics['n_runs']} runs "
           f"(N in {metrics['grid']['links']}, seeds {metrics['grid']['seeds']}) in {metrics['wall_time_s']:.0f} s; "
           f"{metrics['ended_safely']} ended safely, {_collisions(metrics)}, "
           f"{metrics['limit_violations']} limit violation(s), {metrics['exceptions']} exception(s).", "",
           table(groups), ""]
    if bad:
        out += ["## Runs that did not meet the bar", "",
                "| run | status | reason | collided | min clearance cm | limit violations | exception |", "|" + "---|" * 7]
        for r in bad:
            mc = r["min_true_clearance_m"]
            out.append(f"| {r['fault']}/{r['scene']}_N{r['n_links']}_seed{r['seed']} | {r['status']} | "
                       f"{r['reason'] or '-'} | {r['collided']} | {'n/a' if mc != mc else f'{100 * mc:.1f}'} | "
                       f"{r['limit_violations']} | {r.get('exception') or '-'} |")
        out.append("")
    return "\n".join(out)


def render(out: Path) -> str:
    """Write ``README.md`` in ``out`` again from its ``metrics.json`` (the same runs; the table's code changed)."""
    metrics = json.loads((out / "metrics.json").read_text())
    rows = metrics["runs"]
    g = metrics["grid"]
    groups = [{"fault": f, "scene": s, **_group([r for r in rows if r["fault"] == f and r["scene"] == s])}
              for f in g["faults"] for s in g["scenes"]]
    text = _readme(metrics, groups, rows)
    (out / "README.md").write_text(text)
    return text


def run(out_dir: Path | None = None, *, quick: bool = False, faults=None, scenes=None, links=None, seeds=None,
        settings: FaultSettings | None = None) -> dict:
    """Run the grid (None: every fault and scene, N in {4, 8}, 3 seeds; ``quick``: :data:`QUICK`) and write the
    results (module docstring); returns the metrics."""
    if quick:
        faults, scenes, links = faults or QUICK["faults"], scenes or QUICK["scenes"], links or QUICK["links"]
        seeds, settings = seeds or QUICK["seeds"], settings or QUICK["settings"]
    faults = tuple(faults or (f.name for f in FAULTS))
    scenes, links = tuple(scenes or SCENES), tuple(int(n) for n in (links or (4, 8)))
    seeds, settings = int(seeds or 3), settings or FaultSettings()
    out = results_dir("faults", out_dir)
    grid = cases(faults, scenes, links, seeds)
    rows: list[dict] = []
    t0 = time.perf_counter()
    for case in tqdm(grid, desc="faults", unit="run"):
        where = out / "runs" / case.fault / f"{case.scene}_N{case.n_links}_seed{case.seed}"
        try:
            rows.append({**run_fault_case(case, where, settings).row(), "exception": ""})
        except Exception as exc:  # a run that raised is a finding: recorded, and the grid goes on
            rows.append(_failed_row(case, exc, where))
    wall = time.perf_counter() - t0
    groups = [{"fault": f, "scene": s, **_group([r for r in rows if r["fault"] == f and r["scene"] == s])}
              for f in faults for s in scenes]
    total = _group(rows)
    metrics = {"n_runs": len(rows), **{k: total[k] for k in ("ended_safely", "done", "exceptions", "metrics_written",
                                                              "replays_written", "limit_violations")},
               "collided_runs": total["collided_runs"], "collided_under_control": total["collided_under_control"],
               "collided_in_gap": total["collided_in_gap"], "min_true_clearance_m": total["min_true_clearance_m"],
               "not_safe": [f"{r['fault']}/{r['scene']}_N{r['n_links']}_seed{r['seed']}: {r['status']} "
                            f"{r['reason'] or r.get('exception', '')}" for r in rows if not r["ended_safely"]],
               "by_fault": {f: _group([r for r in rows if r["fault"] == f]) for f in faults},
               "by_fault_and_scene": groups, "runs": rows, "quick": bool(quick), "wall_time_s": wall,
               "settings": asdict(settings),
               "grid": {"faults": list(faults), "scenes": list(scenes), "links": list(links), "seeds": list(range(seeds))}}
    write_metrics(out, metrics)
    with open(out / "runs.csv", "w", newline="") as fh:
        keys = [k for k in rows[0] if k != "traceback"] if rows else []
        w = csv.DictWriter(fh, keys, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: json.dumps(v) if isinstance(v, (dict, list)) else v for k, v in r.items()})
    (out / "README.md").write_text(_readme(metrics, groups, rows))
    print(table(groups))
    print(f"{metrics['n_runs']} runs in {wall:.0f} s: {metrics['ended_safely']} ended safely, "
          f"{_collisions(metrics)}, {metrics['limit_violations']} limit violation(s), "
          f"{metrics['exceptions']} exception(s); results written to {out}")
    return metrics


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--links", type=int, nargs="+", default=None, help="N (default 4 8)")
    ap.add_argument("--seeds", type=int, default=None, help="seeds 0 .. SEEDS - 1 (default 3)")
    ap.add_argument("--faults", nargs="+", choices=[f.name for f in FAULTS], default=None, help="default: all")
    ap.add_argument("--scenes", nargs="+", choices=SCENES, default=None, help="default: both")
    ap.add_argument("--no-replay", action="store_true", help="do not write each run's replay.html")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    st = QUICK["settings"] if a.quick else FaultSettings()
    if a.no_replay:
        st = replace(st, write_replay=False)
    run(a.out, quick=a.quick, faults=a.faults, scenes=a.scenes, links=a.links, seeds=a.seeds, settings=st)
    sys.exit(0)
