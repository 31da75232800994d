"""Write the measured tables of ``docs/results.md`` from the JSON the experiments and benchmarks leave.

Every number in ``docs/`` is the output of a named command: an experiment (``planner experiment NAME``
writes ``results/NAME/metrics.json``) or a benchmark (``python benchmarks/NAME.py --json
results/benchmarks/NAME.json``), turned into Markdown here. Each table sits between two markers of
``docs/results.md``::

    <!-- BEGIN generated: NAME -->
    ...
    <!-- END generated: NAME -->

and is headed by the command that produced its input, the input's path and the machine conditions the JSON
records (commit, load average, workers, ...), when it records them. A section whose input is missing is left
as it is, so a partial ``results/`` folder updates only its own tables.

Run: ``python docs/generate.py [--results results] [--doc docs/results.md] [--check]`` (``make docs``).
``--check`` writes nothing and exits 1 when a table of ``--doc`` differs from what the given results make
(``docs/results.md`` is stale), 2 when no input is found or a marker is missing.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

DOCS = Path(__file__).resolve().parent
#: keys of a JSON document that describe the machine and the run rather than the measurement
CONDITIONS = ("commit", "machine", "platform", "python", "cpu_count", "load_average", "load_average_before",
              "load_average_after", "core_speed_s_before", "core_speed_s_after", "core_speed_s_quiet", "workers")
#: the planner modes, the rows of a per-mode table
MODES = ("free", "paper", "clearance", "relaxed")


@dataclass(frozen=True)
class Table:
    """One Markdown table: a title, its columns and its rows (dicts keyed by column)."""

    title: str
    columns: tuple[str, ...]
    rows: tuple[dict, ...]


@dataclass(frozen=True)
class Section:
    """A generated block of ``docs/results.md``.

    Attributes:
        name: the marker name.
        source: the input, relative to the results folder.
        command: the command that writes ``source`` (``--quick`` is added when the JSON says it ran quick).
        parts: functions of the JSON document returning its tables and the top-level keys they used.
        rest: the title of a last table, of every scalar entry no part used (None: none).
    """

    name: str
    source: str
    command: str
    parts: tuple[Callable[[object], tuple[list[Table], set[str]]], ...] = ()
    rest: str | None = None


def cell(value) -> str:
    """A table cell: floats to 4 significant digits, ``null`` (NaN in the run) as ``n/a``."""
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return format(value, ".4g")
    return str(value).replace("|", "\\|")


def flatten(d: dict, prefix: str = "") -> dict:
    """The scalar entries of a nested dict, with dotted keys (lists are left out)."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        elif not isinstance(v, list):
            out[key] = v
    return out


def _columns(rows: Iterable[dict]) -> tuple[str, ...]:
    cols: dict[str, None] = {}
    for r in rows:
        cols.update(dict.fromkeys(r))
    return tuple(cols)


def rows_at(key: str, title: str):
    """The list of records at ``key`` (``""``: the document itself), one table row each."""
    def part(doc):
        found = doc if key == "" else doc.get(key)
        if not isinstance(found, list) or not found:
            return [], {key}
        rows = tuple(flatten(r) for r in found if isinstance(r, dict))
        return [Table(title, _columns(rows), rows)], {key}
    return part


def _records(found: dict, labels: tuple[str, ...], head: dict) -> list[dict]:
    """One row per leaf record of a dict nested ``len(labels)`` deep, its keys in the columns ``labels``."""
    rows = []
    for k, v in found.items():
        if not isinstance(v, dict):
            continue
        row = {**head, labels[0]: k}
        rows += _records(v, labels[1:], row) if len(labels) > 1 else [{**row, **flatten(v)}]
    return rows


def keyed_at(key: str, labels: str | tuple[str, ...], title: str):
    """The dict of records at ``key`` (nested one level per label): one row per record, keyed by ``labels``."""
    def part(doc):
        found = doc.get(key)
        if not isinstance(found, dict) or not found:
            return [], {key}
        rows = tuple(_records(found, (labels,) if isinstance(labels, str) else labels, {}))
        return [Table(title, _columns(rows), rows)], {key}
    return part


def by_mode(title: str):
    """Every top-level entry that maps the planner modes to scalars, as one row per mode."""
    def part(doc):
        used = {k for k, v in doc.items() if isinstance(v, dict) and v and set(v) <= set(MODES)
                and all(not isinstance(x, (dict, list)) for x in v.values())}
        modes = [m for m in MODES if any(m in doc[k] for k in used)]
        rows = tuple({"mode": m, **{k: doc[k].get(m) for k in sorted(used, key=list(doc).index)}} for m in modes)
        return ([Table(title, _columns(rows), rows)] if rows else []), used
    return part


def counts_at(key: str, label: str, title: str):
    """The dict of records at ``key``: one row per record, keyed by ``label``; a record's dicts of counts (how the
    runs ended, by reason) as one cell each, ``name count, ...``."""
    def part(doc):
        found = doc.get(key)
        if not isinstance(found, dict) or not found:
            return [], {key}
        rows = tuple({label: k, **{f: (", ".join(f"{a} {b}" for a, b in v.items()) or "-") if isinstance(v, dict)
                                   else v for f, v in rec.items() if not isinstance(v, list)}}
                     for k, rec in found.items() if isinstance(rec, dict))
        return [Table(title, _columns(rows), rows)], {key}
    return part


def lines_at(key: str, title: str):
    """A list of strings at ``key`` (acceptance lines), one row each."""
    def part(doc):
        found = doc.get(key)
        if not isinstance(found, list) or not found:
            return [], {key}
        return [Table(title, (title,), tuple({title: str(x)} for x in found))], {key}
    return part


_EXPERIMENT = "planner experiment {}"
_STATUSES = "waypoint statuses per mode"
_BENCH = "python benchmarks/{0}.py --json results/benchmarks/{0}.json"

SECTIONS = (
    Section("semicircle_free", "semicircle_free/metrics.json", _EXPERIMENT.format("semicircle_free"),
            rest="the free semicircle: NLP IK against the reference IK"),
    Section("paper_semicircle_column", "paper_semicircle_column/metrics.json",
            _EXPERIMENT.format("paper_semicircle_column"),
            (by_mode("per planner mode (true clearance in m)"), keyed_at("status_counts", "mode", _STATUSES),
             rows_at("offline_vs_closed_loop", "offline plan and closed loop")),
            rest="the rest of metrics.json"),
    Section("two_obstacles", "two_obstacles/metrics.json", _EXPERIMENT.format("two_obstacles"),
            (by_mode("per planner mode (true clearance in m)"), keyed_at("status_counts", "mode", _STATUSES)),
            rest="the rest of metrics.json"),
    Section("compare_smoothing", "compare_smoothing/comparison.json", _EXPERIMENT.format("compare_smoothing"),
            (rows_at("", "every smoothing method on every scenario (SI units: rad, s, N m, m)"),)),
    Section("compare_smoothing_ratios", "compare_smoothing/metrics.json", _EXPERIMENT.format("compare_smoothing"),
            (keyed_at("ratios_raw_over_method", ("scenario", "method"),
                      "spikes: raw / method (> 1: raw is higher)"),),
            rest="settings of the comparison"),
    Section("smoothing_study", "smoothing/smoothing.json",
            "planner study run experiments/studies/smoothing.toml --workers 2",
            (lines_at("statements", "who wins where (median, 10-90 % over the scenes)"),
             rows_at("table_paired", "per method over the scenes every method smoothed: median [10th, 90th "
                                     "percentile]; * collides or leaves a limit somewhere"),
             rows_at("table", "per method over every scene it smoothed")),
            rest="the study"),
    Section("random_scenes", "random_scenes/metrics.json",
            "python experiments/random_scenes.py --scenes 300 --workers 2",
            (keyed_at("by_mode", "mode", "per mode, scored against the true scene and the floor"),), rest="the run"),
    Section("moving_obstacles", "moving_obstacles/metrics.json", "python experiments/moving_obstacles.py",
            (keyed_at("by_kind", "kind", "per obstacle kind"), keyed_at("by_n_links", "N", "per N"),
             rows_at("by_group", "per obstacle kind, speed and N")), rest="over all runs"),
    Section("faults", "faults/metrics.json", "python experiments/faults.py",
            (counts_at("by_fault", "fault", "per fault, over both scenes, every N and seed"),
             lines_at("not_safe", "the runs that did not end done or held with a reason")),
            rest="over all runs"),
    Section("sensing_accuracy", "sensing_accuracy/metrics.json", _EXPERIMENT.format("sensing_accuracy"),
            rest="trilateration accuracy and saturation"),
    Section("demo_time", "benchmarks/demo_time.json", _BENCH.format("demo_time"),
            (keyed_at("runs", "run", "wall time of the demo after set-up (s)"),)),
    Section("ik_latency", "benchmarks/ik_latency.json", "python benchmarks/ik_latency.py",
            (rows_at("rows", "IK latency per solver and N (us)"),
             rows_at("clearance_rows", "the clearance problem: the structured SQP against IPOPT on the same cases "
                                       "(us)"),
             lines_at("acceptance", "acceptance")),
            rest="settings"),
    Section("critical_sweep", "benchmarks/critical_sweep.json",
            "python benchmarks/critical_sweep.py --links 4 16 --json results/benchmarks/critical_sweep.json",
            (rows_at("runs", "random critical-point cases: successes, the cases IPOPT solved and the default did "
                             "not, median solve times"),), rest="settings"),
    Section("plan_cost", "benchmarks/plan_cost.json", _BENCH.format("plan_cost"),
            (rows_at("rows", "offline planning cost per waypoint, clearance against paper mode (ms)"),
             lines_at("acceptance", "acceptance")), rest="settings"),
    Section("control_cycle", "benchmarks/control_cycle.json", _BENCH.format("control_cycle"),
            (rows_at("rows", "control-step latency (ms)"),
             rows_at("peer_ratios", "the fast step's median and p99 over the QP velocity peer's (same run; < 1: "
                                    "the fast step is quicker)")), rest="settings"),
    Section("test_time", "benchmarks/test_time.json", _BENCH.format("test_time"),
            (rows_at("slowest_files", "the slowest test files (setup, call and teardown summed, s)"),
             lines_at("slowest", "the slowest tests")), rest="the run (wall and test times in s)"),
)


def markdown(table: Table) -> str:
    head = [f"*{table.title}*", "", "| " + " | ".join(table.columns) + " |",
            "|" + "---|" * len(table.columns)]
    return "\n".join(head + ["| " + " | ".join(cell(r.get(c)) for c in table.columns) + " |" for r in table.rows])


def render(section: Section, doc) -> str:
    """The block of ``section`` for its JSON document ``doc``."""
    quick = isinstance(doc, dict) and doc.get("quick") is True
    command = section.command + (" --quick" if quick and "--quick" not in section.command else "")
    conditions = {k: doc[k] for k in CONDITIONS if k in doc} if isinstance(doc, dict) else {}
    shown = ", ".join(f"{k} {cell(v) if not isinstance(v, list) else ' / '.join(cell(x) for x in v)}"
                      for k, v in conditions.items())
    out = [f"Command: `{command}` (input: `results/{section.source}`).",
           f"Machine conditions: {shown if shown else 'not recorded in the JSON'}."]
    used = set(CONDITIONS) | {"quick"}
    for part in section.parts:
        tables, keys = part(doc)
        used |= keys
        out += [markdown(t) for t in tables]
    flat = flatten({k: v for k, v in doc.items() if k not in used}) if isinstance(doc, dict) else {}
    if section.rest is not None and flat:
        out.append(markdown(Table(section.rest, ("metric", "value"),
                                  tuple({"metric": k, "value": v} for k, v in flat.items()))))
    return "\n\n".join(out)


def _marker(name: str) -> re.Pattern:
    return re.compile(rf"(<!-- BEGIN generated: {re.escape(name)} -->\n)(.*?)(<!-- END generated: {re.escape(name)} -->)",
                      re.S)


def generate(results: Path, text: str) -> tuple[str, list[str], list[str]]:
    """``(new text, sections generated, sections whose marker is missing)`` of a results document ``text``."""
    done, missing = [], []
    for section in SECTIONS:
        path = results / section.source
        pattern = _marker(section.name)
        if not pattern.search(text):
            missing.append(section.name)
            continue
        if not path.is_file():
            continue
        block = render(section, json.loads(path.read_text()))
        text = pattern.sub(lambda m: m.group(1) + block + "\n" + m.group(3), text)
        done.append(section.name)
    return text, done, missing


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=Path("results"), help="the results folder (default results)")
    ap.add_argument("--doc", type=Path, default=DOCS / "results.md", help="the document (default docs/results.md)")
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 when the document is stale")
    args = ap.parse_args(argv)
    old = args.doc.read_text()
    new, done, missing = generate(args.results, old)
    if missing:
        print(f"generate: {args.doc} has no markers for {', '.join(missing)}", file=sys.stderr)
        return 2
    if not done:
        print(f"generate: no results under {args.results} (run `make demo` first)", file=sys.stderr)
        return 2
    if args.check:
        stale = [n for n in done if _marker(n).search(old).group(2) != _marker(n).search(new).group(2)]
        print(f"generate: {args.doc} is {'stale in ' + ', '.join(stale) if stale else 'up to date'} "
              f"(checked {', '.join(done)})")
        return 1 if stale else 0
    args.doc.write_text(new)
    print(f"generate: wrote {', '.join(done)} into {args.doc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
