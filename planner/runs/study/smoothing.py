"""The smoothing study's report: per method, the distributions over the scenes, who wins where, and a figure.

A study whose grid varies ``smoothing`` (``experiments/studies/smoothing.toml``) scores every method's
trajectory from the same reached waypoints of each scene (:func:`planner.runs.study.tasks.execute`,
``smooth_*``). :func:`smoothing_report` turns its table into

* a table per method (:data:`METRICS`: median and the 10th and 90th percentiles over the scenes whose
  smoothing succeeded, with the failure, collision and limit-violation rates),
* the winner of each metric, decided on the scenes every method smoothed (:func:`common_scenes`: the same
  scenes for every method, a paired comparison): the method with the best median (:data:`METRICS` says
  whether lower or higher is better), with the runner-up and the spread of both; a method that collides or
  leaves a limit in some of those scenes is named with those rates, never reported as a plain number, and
  then the best method that does neither is named too,
* ``smoothing.png``: box plots of every metric per method (log scale where the values span decades),
  methods that collide or leave a limit marked with ``*`` and a red edge,

and :func:`write_smoothing_report` writes ``README.md`` (the summary and the table), ``smoothing.json`` and the
figure into the study's directory. Lengths in m, times in s, jerk in rad/s^3, torque rate in N m/s.
"""

from __future__ import annotations

import json
import math
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from planner.core.errors import InvalidSetting
from planner.viz import plotting


@dataclass(frozen=True)
class Metric:
    """One score of a smoothed trajectory.

    Attributes:
        column: its column in the study table.
        label: its name in the report, with the unit.
        lower_is_better: True when a smaller value wins.
        log: drawn on a log scale, values below ``floor`` drawn at it.
    """

    column: str
    label: str
    lower_is_better: bool
    log: bool = False
    floor: float = 0.0


#: the metrics of the report, in order
METRICS = (
    Metric("smooth_peak_jerk_rad_s3", "peak jerk (rad/s^3)", True, True),
    Metric("smooth_peak_torque_rate_nm_s", "peak torque rate (N m/s)", True, True),
    Metric("smooth_ee_deviation_max_m", "max tip deviation from the path (m)", True, True, 1e-6),
    Metric("smooth_min_clearance_bound_m", "certified min clearance (m)", False),
    Metric("smooth_duration_s", "duration (s)", True),
    Metric("smooth_compute_time_s", "compute time (s)", True, True),
)
#: quantiles of each distribution
QUANTILES = {"p10": 0.1, "median": 0.5, "p90": 0.9}


@dataclass(frozen=True)
class MethodSummary:
    """One method over the scenes.

    Attributes:
        method: the smoothing method.
        scenes: tasks of the method (planned scenes).
        smoothed: of those, the ones whose smoothing succeeded.
        failed_rate: fraction of the planned scenes where the method failed (raised, or ran out of time).
        collision_rate: fraction of the smoothed ones whose certified clearance bound is below 0.
        violation_rate: fraction of the smoothed ones that leave a joint limit.
        stats: per metric column, ``{"p10", "median", "p90"}`` over the smoothed scenes.
        values: per metric column, the values (for the figure).
        failures: why it failed, by reason (:func:`failure_reason`), most frequent first.
    """

    method: str
    scenes: int
    smoothed: int
    failed_rate: float
    collision_rate: float
    violation_rate: float
    stats: dict
    values: dict
    failures: dict = field(default_factory=dict)

    @property
    def marked(self) -> bool:
        """It collides or leaves a limit in some scene."""
        return self.collision_rate > 0 or self.violation_rate > 0


def failure_reason(error: str) -> str:
    """The reason of a failed smoothing from its ``smooth_error``: IPOPT's status (``Maximum_WallTime_Exceeded``,
    ``Infeasible_Problem_Detected``, ...), ``time_limit`` (no selection round after the budget), else the error's
    class name."""
    m = re.search(r"IPOPT did not converge \(([A-Za-z_]+)", error or "")
    if m:
        return m.group(1)
    if "time limit reached" in (error or ""):
        return "time_limit"
    return (error or "unknown").split(":", 1)[0].strip() or "unknown"


def _quantiles(v: np.ndarray) -> dict:
    return {k: (float(np.quantile(v, q)) if len(v) else math.nan) for k, q in QUANTILES.items()}


def method_summaries(df) -> list[MethodSummary]:
    """Per method, its :class:`MethodSummary` from a study table with ``smoothing`` and ``smooth_status``."""
    for col in ("smoothing", "smooth_status"):
        if col not in df.columns:
            raise InvalidSetting(f"not a smoothing study table: no column {col!r}")
    out = []
    for method, g in df[df["status"] == "ok"].groupby("smoothing", sort=False):  # in the study's order
        done = g[g["smooth_status"] == "ok"]
        n = len(done)
        values = {m.column: done[m.column].dropna().to_numpy(float) for m in METRICS if m.column in done.columns}
        rate = (lambda col: float(np.mean(done[col].to_numpy(float) > 0)) if n and col in done.columns
                else math.nan)
        errors = g[g["smooth_status"] == "failed"]["smooth_error"] if "smooth_error" in g.columns else []
        failures = dict(Counter(failure_reason(str(e)) for e in errors).most_common())
        out.append(MethodSummary(str(method), len(g), n, float(np.mean(g["smooth_status"] == "failed")),
                                 rate("smooth_collides"), rate("smooth_violations"),
                                 {c: _quantiles(v) for c, v in values.items()}, values, failures))
    return out


def _fmt(x: float) -> str:
    return "n/a" if not np.isfinite(x) else f"{x:.3g}"


def common_scenes(df) -> list[int]:
    """The scene seeds whose planning succeeded and that every method smoothed (a paired comparison)."""
    ok = df[df["status"] == "ok"]
    methods = ok["smoothing"].nunique()
    done = ok[ok["smooth_status"] == "ok"].groupby("seed")["smoothing"].nunique()
    return sorted(int(s) for s, n in done.items() if n == methods)


def winners(summaries: list[MethodSummary]) -> list[dict]:
    """Per metric: every method with a value, best median first (ties: the study's order), each with its spread
    and its collision, violation and failure rates."""
    out = []
    for m in METRICS:
        cand = [s for s in summaries if np.isfinite(s.stats.get(m.column, {}).get("median", math.nan))]
        cand.sort(key=lambda s: s.stats[m.column]["median"] * (1 if m.lower_is_better else -1))
        out.append({"metric": m.label, "column": m.column, "lower_is_better": m.lower_is_better,
                    "ranking": [{"method": s.method, **s.stats[m.column], "violation_rate": s.violation_rate,
                                 "collision_rate": s.collision_rate, "failed_rate": s.failed_rate} for s in cand]})
    return out


def _said(e: dict) -> str:
    extra = []
    if e["collision_rate"] > 0:
        extra.append(f"collides in {100 * e['collision_rate']:.0f} % of these scenes")
    if e["violation_rate"] > 0:
        extra.append(f"leaves a limit in {100 * e['violation_rate']:.0f} %")
    if e["failed_rate"] > 0:
        extra.append(f"fails in {100 * e['failed_rate']:.0f} %")
    tail = f"; {', '.join(extra)}" if extra else ""
    return f"{e['method']} (median {_fmt(e['median'])}, 10-90 %: {_fmt(e['p10'])} to {_fmt(e['p90'])}{tail})"


def summary_lines(summaries: list[MethodSummary], everything: list[MethodSummary] | None = None) -> list[str]:
    """The README's statements: per metric who wins on ``summaries`` (the paired scenes), the runner-up (or who
    ties), both with their spread and marks, and, when the winner collides or leaves a limit somewhere, the best
    method that does neither; then, from ``everything`` (all scenes; default ``summaries``), who failed where
    and who collides."""
    everything = summaries if everything is None else everything
    lines = []
    for w in winners(summaries):
        r = w["ranking"]
        if not r:
            lines.append(f"- **{w['metric']}**: no method was scored.")
            continue
        best = f"- **{w['metric']}** ({'lower' if w['lower_is_better'] else 'higher'} is better): {_said(r[0])}"
        if len(r) > 1:
            tied = _fmt(r[1]["median"]) == _fmt(r[0]["median"])
            best += f", {'tied with' if tied else 'ahead of'} {_said(r[1])}"
        clean = [e for e in r if e["violation_rate"] == 0 and e["collision_rate"] == 0]
        marked = r[0]["violation_rate"] > 0 or r[0]["collision_rate"] > 0
        if marked and clean and clean[0] is not (r[1] if len(r) > 1 else None):
            best += f"; clear and within the limits in every one of these scenes: {_said(clean[0])}"
        elif marked and not clean:
            best += "; no method is clear and within the limits in every one of these scenes"
        lines.append(best + ".")
    for s in everything:
        if s.failures:
            why = ", ".join(f"{k} {v}" for k, v in s.failures.items())
            lines.append(f"- **{s.method}** failed in {s.scenes - s.smoothed} of its {s.scenes} scenes ({why}).")
    for s in everything:
        if s.collision_rate > 0:
            lines.append(f"- **{s.method}** collides (certified clearance bound below 0) in "
                         f"{100 * s.collision_rate:.0f} % of the scenes it smoothed.")
    return lines


def table_rows(summaries: list[MethodSummary]) -> list[dict]:
    """One row per method: scenes, smoothed, rates, and each metric as ``median [p10, p90]`` (strings)."""
    out = []
    for s in summaries:
        row = {"method": s.method + (" *" if s.marked else ""), "scenes": str(s.scenes), "smoothed": str(s.smoothed),
               "failed": f"{100 * s.failed_rate:.0f} %", "collides": f"{100 * s.collision_rate:.0f} %",
               "leaves a limit": f"{100 * s.violation_rate:.0f} %"}
        for m in METRICS:
            q = s.stats.get(m.column, {})
            row[m.label] = (f"{_fmt(q.get('median', math.nan))} [{_fmt(q.get('p10', math.nan))}, "
                            f"{_fmt(q.get('p90', math.nan))}]")
        out.append(row)
    return out


def table_markdown(summaries: list[MethodSummary]) -> str:
    """:func:`table_rows` as a Markdown table."""
    rows = table_rows(summaries)
    head = list(rows[0]) if rows else ["method"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(r[c] for c in head) + " |" for r in rows]
    return "\n".join(lines)


def distributions_figure(summaries: list[MethodSummary], title: str = ""):
    """Box plots (whiskers at the 10th and 90th percentiles) of every metric per method; a method that collides
    or leaves a limit somewhere is marked ``*`` with a red edge."""
    fig, axes = plt.subplots(2, 3, figsize=(14, 7.5))
    names = [s.method + (" *" if s.marked else "") for s in summaries]
    for ax, m in zip(axes.ravel(), METRICS):
        data = [s.values.get(m.column, np.zeros(0)) for s in summaries]
        data = [np.maximum(v, m.floor) if m.log and m.floor > 0 else v for v in data]
        shown = [v if len(v) else np.array([np.nan]) for v in data]
        bp = ax.boxplot(shown, whis=(10, 90), showfliers=True, patch_artist=True,
                        flierprops={"markersize": 2, "alpha": 0.4})
        for box, s in zip(bp["boxes"], summaries):
            box.set_facecolor("tab:blue" if not s.marked else "white")
            box.set_alpha(0.5 if not s.marked else 1.0)
            if s.marked:
                box.set_edgecolor("tab:red")
                box.set_hatch("//")
        ax.set_xticks(range(1, len(names) + 1), names, rotation=30, fontsize=8)
        if m.log:
            ax.set_yscale("log")
        if m.column == "smooth_min_clearance_bound_m":
            ax.axhline(0.0, color="tab:red", lw=0.8)
        floor = f", drawn >= {m.floor:g}" if m.log and m.floor > 0 else ""
        ax.set_title(m.label + (" lower" if m.lower_is_better else " higher") + f" is better{floor}", fontsize=9)
    n = max((s.scenes for s in summaries), default=0)
    fig.suptitle((title + ": " if title else "") + f"smoothing methods over {n} scenes (boxes: quartiles, whiskers: "
                 "10-90 %; * hatched: collides or leaves a limit somewhere)", fontsize=10)
    return fig


def is_smoothing_table(df) -> bool:
    """Does the table compare smoothing methods (smoothed trajectories of more than one method)?"""
    return "smooth_status" in df.columns and "smoothing" in df.columns and df["smoothing"].nunique() > 1


def smoothing_report(df, title: str = "") -> dict:
    """The report of a smoothing study table: ``{"summaries"`` (every scene), ``"common"`` (the scene seeds every
    method smoothed), ``"paired"`` (the summaries over those), ``"winners"``, ``"lines"``, ``"table"``,
    ``"table_paired"``, ``"figure"`` (the paired distributions)``}``."""
    summaries = method_summaries(df)
    if not summaries:
        raise InvalidSetting("the study table has no successful task to report on")
    common = common_scenes(df)
    paired = method_summaries(df[df["seed"].isin(common)]) if common else []
    lines = ([f"Over the {len(common)} scenes every method smoothed (a paired comparison):", ""]
             + summary_lines(paired, summaries) if paired else
             ["No scene was smoothed by every method; per method over its own scenes:", ""]
             + summary_lines(summaries))
    shown = paired or summaries
    return {"summaries": summaries, "common": common, "paired": paired, "winners": winners(shown), "lines": lines,
            "table": table_markdown(summaries), "table_paired": table_markdown(paired) if paired else "",
            "figure": distributions_figure(shown, title + (f" ({len(common)} scenes every method smoothed)"
                                                           if paired else ""))}


def write_smoothing_report(df, directory: str | Path, *, title: str = "smoothing", command: str = "") -> Path:
    """Write ``README.md``, ``smoothing.json`` and ``smoothing.png`` of :func:`smoothing_report` into
    ``directory``; returns the README's path."""
    out = Path(directory)
    rep = smoothing_report(df, title)
    plotting.save(rep["figure"], out / "smoothing.png")
    plt.close(rep["figure"])
    scenes = int(df["seed"].nunique()) if "seed" in df.columns else 0
    doc = [f"# The smoothing study: {len(rep['summaries'])} methods over {scenes} scenes", ""]
    if command:
        doc += [f"Written by `{command}`.", ""]
    doc += ["Each method smooths the same reached waypoints of each scene (clearance mode, from echoes alone) and "
            "is scored against the true scene and its floor (the certified lower bound of the clearance between "
            "samples), against the limits and by its own compute time. Distributions: median [10th, 90th "
            "percentile]. Who wins is decided on the scenes every method smoothed, so that every method is "
            "measured on the same scenes; a method marked * collides or leaves a limit somewhere.",
            "", "## Who wins where", "", *rep["lines"], ""]
    if rep["table_paired"]:
        doc += [f"## Per method, over the {len(rep['common'])} scenes every method smoothed", "", rep["table_paired"],
                ""]
    doc += ["## Per method, over every scene it smoothed", "", rep["table"], "", "![distributions](smoothing.png)", ""]
    path = out / "README.md"
    path.write_text("\n".join(doc))
    statements = [ln.removeprefix("- ") for ln in rep["lines"] if ln]
    (out / "smoothing.json").write_text(json.dumps(_finite(
        {"scenes": scenes, "paired_scenes": len(rep["common"]), "command": command, "statements": statements,
         "table_paired": table_rows(rep["paired"]), "table": table_rows(rep["summaries"]), "winners": rep["winners"],
         "methods": [{"method": s.method, "scenes": s.scenes, "smoothed": s.smoothed, "failed_rate": s.failed_rate,
                      "collision_rate": s.collision_rate, "violation_rate": s.violation_rate,
                      "failures": s.failures, "stats": s.stats}
                     for s in rep["summaries"]]}), indent=2, allow_nan=False) + "\n")
    return path


def _finite(o):
    """``o`` with every non-finite float as None (JSON has no NaN)."""
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o
