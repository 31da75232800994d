"""A study's summary: rates and quantiles of its table per group of parameters, as a table or Markdown.

Each task kind has its statistics (:data:`SUMMARIES`), computed over the tasks
with status ``ok`` of a group: a *rate* is the fraction of those whose score is
> 0 (or true), a *mean* the mean of a score, a number ``p`` the ``p``-quantile of
a score (NaN dropped), ``max`` its largest (NaN dropped); a rate drops NaN too
(a lock-step run has no deadline to miss). Every group also counts its
``tasks``, ``errors`` and ``timeouts``. Lengths in m, times in s (``_ms``: ms).

:func:`closed_loop_metrics` is the summary of a closed-loop study's runs that
``experiments/moving_obstacles.py`` writes as ``metrics.json``: collisions in
and out of spec apart, the real clock's deadline misses, step times and planner
latencies, limit violations and completion, overall, per obstacle kind, per N
and per kind, speed and N.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from planner.core.errors import InvalidSetting
from planner.runs.study.spec import ALL_PARAMETERS

#: per task kind: ``(summary column, statistic, score column)``; statistic ``rate``, ``mean``, ``max`` or a quantile
SUMMARIES: dict[str, tuple[tuple[str, str | float, str], ...]] = {
    "offline": (
        ("collision_rate", "rate", "colliding_waypoints"),  # tasks with a colliding waypoint
        ("silent_rate", "rate", "silent_collisions"),  # a collision at an ``ok`` waypoint
        ("segment_collision_rate", "rate", "colliding_segments"),  # tasks with a motion between waypoints that collides
        ("freeze_rate", "rate", "freezes"),
        ("completed_mean", "mean", "completed_fraction"),
        ("completed_p10", 0.1, "completed_fraction"),
        ("clearance_p10_m", 0.1, "min_true_clearance_m"),  # per-task minimum true clearance
        ("clearance_median_m", 0.5, "min_true_clearance_m"),
        ("runtime_median_s", 0.5, "runtime_s"),
    ),
    "closed_loop": (
        ("collision_rate", "rate", "collided"),  # runs with a period of true clearance < 0
        ("contact_at_rest_rate", "rate", "contact_at_rest_periods"),
        ("freeze_rate", "rate", "freezes"),
        ("completed_rate", "rate", "done"),
        ("limit_violation_rate", "rate", "limit_violations"),
        ("clearance_p10_m", 0.1, "min_true_clearance_m"),
        ("clearance_median_m", 0.5, "min_true_clearance_m"),
        ("step_ms_p99_median", 0.5, "step_ms_p99"),
        ("runtime_median_s", 0.5, "wall_s"),
        ("in_spec_rate", "rate", "in_spec"),
        ("position_violation_rate", "rate", "position_violations"),
        ("deadline_miss_rate", "rate", "deadline_misses"),  # runs with a missed deadline (wall clock)
        ("step_time_ms_p999_max", "max", "step_time_ms_p999"),
        ("step_time_ms_max", "max", "step_time_ms_max"),
        ("planner_latency_ms_p99_max", "max", "planner_latency_ms_p99"),
    ),
}


#: an offline table with smoothed trajectories (``smooth_status``) adds these, over the tasks whose smoothing
#: succeeded (``smooth_failed_rate``: over every ``ok`` task); each distribution as median and 10th/90th percentiles
SMOOTHING_SUMMARY: tuple[tuple[str, str | float, str], ...] = (
    ("smooth_collision_rate", "rate", "smooth_collides"),  # the certified clearance bound below 0
    ("smooth_violation_rate", "rate", "smooth_violations"),  # a limit left
    *((f"{name}_{tag}", q, col) for name, col in (
        ("smooth_peak_jerk", "smooth_peak_jerk_rad_s3"),
        ("smooth_peak_torque_rate", "smooth_peak_torque_rate_nm_s"),
        ("smooth_ee_deviation_m", "smooth_ee_deviation_max_m"),
        ("smooth_clearance_bound_m", "smooth_min_clearance_bound_m"),
        ("smooth_duration_s", "smooth_duration_s"),
        ("smooth_compute_s", "smooth_compute_time_s"),
    ) for tag, q in (("p10", 0.1), ("median", 0.5), ("p90", 0.9))),
)


def _kind(df) -> str:
    """The task kind of a table (tables written before closed-loop tasks existed are offline)."""
    kinds = set(df["task"].dropna()) if "task" in df.columns else set()
    if len(kinds) > 1:
        raise InvalidSetting(f"the table mixes task kinds {sorted(kinds)}; summarise one kind at a time")
    return kinds.pop() if kinds else "offline"


def _statistic(rows, col: str, stat) -> float:
    """One statistic (module docstring) of column ``col`` over ``rows`` (NaN dropped; NaN when none is left)."""
    if col not in rows.columns:
        return float("nan")
    v = rows[col].dropna().to_numpy(float)
    if not len(v):
        return float("nan")
    if stat == "rate":
        return float(np.mean(v > 0))
    if stat == "mean":
        return float(np.mean(v))
    if stat == "max":
        return float(np.max(v))
    return float(np.quantile(v, stat))


def _statistics(g, stats) -> dict:
    ok = g[g["status"] == "ok"]
    n = len(ok)
    out = {"tasks": len(g), "errors": int((g["status"] == "error").sum()),
           "timeouts": int((g["status"] == "timeout").sum())}
    for name, stat, col in stats:
        out[name] = _statistic(ok, col, stat)
    if "smooth_status" in g.columns:
        done = ok[ok["smooth_status"] == "ok"]
        out["smooth_failed_rate"] = float((ok["smooth_status"] == "failed").sum() / n) if n else float("nan")
        for name, stat, col in SMOOTHING_SUMMARY:
            out[name] = _statistic(done, col, stat)
    return out


def summarise(df, by: Iterable[str] | None = None):
    """Rates and quantiles per group of ``by`` (default: the parameters that vary in the table); module docstring.

    Offline columns: ``tasks``, ``errors``, ``timeouts``, ``collision_rate``, ``silent_rate``,
    ``segment_collision_rate``, ``freeze_rate``,
    ``completed_mean``, ``completed_p10``, ``clearance_p10_m``, ``clearance_median_m``, ``runtime_median_s``;
    closed-loop columns: :data:`SUMMARIES`. A table of smoothed trajectories adds ``smooth_failed_rate`` and
    :data:`SMOOTHING_SUMMARY`.
    """
    import pandas as pd

    stats = SUMMARIES[_kind(df)]
    if by is None:
        by = [c for c in ALL_PARAMETERS if c in df.columns and df[c].nunique(dropna=False) > 1]
    by = list(by)
    unknown = [c for c in by if c not in df.columns]
    if unknown:
        raise InvalidSetting(f"cannot group by {unknown[0]!r}: not a column; columns: {', '.join(df.columns)}")
    missing = {col: np.nan for _, _, col in stats if col not in df.columns}
    if missing:  # every task failed: no score columns at all
        df = df.assign(**missing)
    if not by:
        return pd.DataFrame([_statistics(df, stats)])
    rows = [{**dict(zip(by, key if isinstance(key, tuple) else (key,))), **_statistics(g, stats)}
            for key, g in df.groupby(by, sort=True, dropna=False)]
    return pd.DataFrame(rows)


def format_markdown(table) -> str:
    """A ``pandas.DataFrame`` as a Markdown table (floats to 3 significant digits)."""
    def cell(v) -> str:
        if isinstance(v, (float, np.floating)):
            return "" if not np.isfinite(v) else f"{float(v):.3g}"
        return str(v)

    cols = list(table.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in table.itertuples(index=False)]
    return "\n".join(lines)


# --------------------------------------------------------------------------- a closed-loop study's metrics
def _values(rows: list[dict], key: str) -> np.ndarray:
    """The finite values of ``key`` over ``rows`` (missing, None and NaN dropped)."""
    v = np.array([float(r[key]) for r in rows if r.get(key) is not None], float)
    return v[np.isfinite(v)]


def _total(rows: list[dict], key: str) -> int | None:
    """The sum of ``key`` over the rows that report it (None when none does)."""
    v = _values(rows, key)
    return int(v.sum()) if v.size else None


def _largest(rows: list[dict], key: str) -> float | None:
    v = _values(rows, key)
    return float(v.max()) if v.size else None


def _clock_summary(rows: list[dict]) -> dict:
    """The summary of some closed-loop rows (status ``ok``): :func:`closed_loop_metrics`."""
    ins = [r for r in rows if r["in_spec"]]
    outs = [r for r in rows if not r["in_spec"]]
    med = _values(rows, "planner_latency_ms_median")
    clear = _values(ins, "min_true_clearance_m")
    return {
        "runs": len(rows),
        "in_spec_runs": len(ins),
        "collisions_in_spec": int(sum(bool(r["collided"]) for r in ins)),
        "collisions_out_of_spec": int(sum(bool(r["collided"]) for r in outs)),
        "contacts_at_rest_in_spec": int(sum(r["contact_at_rest_periods"] > 0 for r in ins)),
        "min_true_clearance_in_spec_m": float(clear.min()) if clear.size else None,
        "deadline_misses": _total(rows, "deadline_misses"),
        "step_time_ms": {"p99.9": _largest(rows, "step_time_ms_p999"), "max": _largest(rows, "step_time_ms_max")},
        "planner_latency_ms": {"median": float(np.median(med)) if med.size else None,
                               "p99": _largest(rows, "planner_latency_ms_p99"),
                               "max": _largest(rows, "planner_latency_ms_max")},
        "stale_answers": _total(rows, "stale_answers"),
        "rejected_answers": _total(rows, "rejected_answers"),
        "deferred_answers": _total(rows, "deferred_answers"),
        "retreats": _total(rows, "retreats"),
        "limit_violations": int(sum(int(r["limit_violations"]) + int(r.get("position_violations", 0) or 0)
                                    for r in rows)),
        "position_violations": _total(rows, "position_violations"),
        "freezes": int(sum(int(r["freezes"]) for r in rows)),
        "completion": float(np.mean([bool(r["done"]) for r in rows])) if rows else None,
    }


def closed_loop_metrics(rows, kind: str = "obstacle") -> dict:
    """The metrics of a closed-loop study's runs (rows with status ``ok``: dicts or a ``pandas.DataFrame``).

    Overall, then ``by_kind`` (``kind`` column), ``by_n_links`` and ``by_kind_and_n_links`` (a list), each
    with: ``runs``, ``in_spec_runs``, ``collisions_in_spec`` and ``collisions_out_of_spec`` (runs with a period
    of true clearance < 0), ``contacts_at_rest_in_spec``, ``min_true_clearance_in_spec_m`` (m),
    ``deadline_misses`` (periods, summed over the runs), ``step_time_ms`` (``p99.9`` and ``max``: the largest
    of the runs', ms), ``planner_latency_ms`` (``median`` of the runs' medians, ``p99`` and ``max``: the
    largest, ms), ``stale_answers``, ``rejected_answers``, ``deferred_answers`` and ``retreats`` (summed), ``limit_violations``
    (periods over a velocity, acceleration or jerk limit plus periods outside a position limit, summed),
    ``position_violations``, ``freezes`` and ``completion`` (the fraction of runs done). A field no run reports
    (a lock-step run has no deadlines or planner latency) is None.
    """
    rows = rows.to_dict("records") if hasattr(rows, "to_dict") else list(rows)
    out = _clock_summary(rows)
    kinds = sorted({r[kind] for r in rows})
    links = sorted({int(r["n_links"]) for r in rows})
    out["by_kind"] = {k: _clock_summary([r for r in rows if r[kind] == k]) for k in kinds}
    out["by_n_links"] = {str(n): _clock_summary([r for r in rows if int(r["n_links"]) == n]) for n in links}
    out["by_kind_and_n_links"] = [
        {kind: k, "n_links": n, **_clock_summary(g)}
        for k in kinds for n in links if (g := [r for r in rows if r[kind] == k and int(r["n_links"]) == n])]
    return out


def closed_loop_groups(rows, kind: str = "obstacle") -> list[dict]:
    """One line per obstacle kind, speed (m/s) and N of a closed-loop study's runs (status ``ok``): ``runs``,
    ``collided``, ``at_rest`` (runs with a contact at rest), ``min_clearance_m``, ``completed``, ``freezes``,
    ``median_time_s`` (of the completed runs, s), ``deadline_misses``, ``step_ms_max``, ``limit_violations``."""
    rows = rows.to_dict("records") if hasattr(rows, "to_dict") else list(rows)
    out = []
    for key in sorted({(r[kind], float(r["speed"]), int(r["n_links"])) for r in rows}):
        g = [r for r in rows if (r[kind], float(r["speed"]), int(r["n_links"])) == key]
        s = _clock_summary(g)
        times = _values([r for r in g if r["done"]], "time_to_complete_s")
        out.append({kind: key[0], "speed": key[1], "n_links": key[2], "in_spec": all(bool(r["in_spec"]) for r in g),
                    "runs": len(g), "collided": s["collisions_in_spec"] + s["collisions_out_of_spec"],
                    "at_rest": int(sum(r["contact_at_rest_periods"] > 0 for r in g)),
                    "min_clearance_m": round(float(_values(g, "min_true_clearance_m").min()), 4),
                    "completed": int(sum(bool(r["done"]) for r in g)), "freezes": s["freezes"],
                    "median_time_s": round(float(np.median(times)), 2) if times.size else float("nan"),
                    "deadline_misses": s["deadline_misses"], "step_ms_max": s["step_time_ms"]["max"],
                    "limit_violations": s["limit_violations"]})
    return out


#: the oracle's mode in an offline table (planner.runs.study.tasks.ORACLE)
_ORACLE = "oracle"


def oracle_comparison(df) -> list[dict]:
    """Every variant (``mode``, ``recovery_s``) of an offline table against the oracle on the same scenes.

    Only the scene seeds where every variant ran ``ok`` count, so the variants are compared scene by scene.
    Per variant:

    - ``scenes``;
    - ``completed_mean`` and ``completed_p10``, the mean and 10th percentile of the completed fraction;
    - ``mean_vs_oracle`` and ``p10_vs_oracle``, those over the oracle's (issue 21's acceptance: at least 0.97 and
      0.9);
    - ``runtime_median_s``;
    - ``colliding_waypoints``, ``colliding_segments`` and ``silent_collisions``, summed over the scenes without
      an obstacle below the detection limit;
    - ``sub_limit_scenes`` and ``sub_limit_collisions``: the other scenes, and how many of them collided
      (reported apart, :func:`planner.evaluation.scoring.detection_scores`).

    Raises :class:`InvalidSetting` when the table has no oracle rows.
    """
    ok = df[df["status"] == "ok"].copy()
    if "mode" not in ok or not (ok["mode"] == _ORACLE).any():
        raise InvalidSetting("the table has no oracle rows (mode = 'oracle'): nothing to compare with")
    rec = ok["recovery_s"] if "recovery_s" in ok else 0.0
    ok["variant"] = np.where(ok["mode"] == _ORACLE, _ORACLE,
                             ok["mode"].astype(str) + np.where(np.asarray(rec, float) > 0, " + recovery", ""))
    variants = list(dict.fromkeys(ok["variant"]))
    counts = ok.groupby("seed")["variant"].nunique()
    seeds = counts[counts == len(variants)].index
    ok = ok[ok["seed"].isin(seeds)]
    if "below_detection_limit" in ok:
        sub = ok["below_detection_limit"].fillna(False).astype(bool)
    else:
        sub = ok["seed"] != ok["seed"]  # no marking in the table: no scene below the limit
    oracle = ok.loc[ok["variant"] == _ORACLE, "completed_fraction"]
    o_mean, o_p10 = float(oracle.mean()), float(np.quantile(oracle, 0.1))
    out = []
    for v in variants:
        at = ok["variant"] == v
        g, inside, below = ok[at], ok[at & ~sub], ok[at & sub]
        c = g["completed_fraction"]
        mean, p10 = float(c.mean()), float(np.quantile(c, 0.1))
        out.append({"variant": v, "scenes": int(len(g)), "completed_mean": round(mean, 3),
                    "completed_p10": round(p10, 3),
                    "mean_vs_oracle": round(mean / o_mean, 3) if o_mean > 0 else float("nan"),
                    "p10_vs_oracle": round(p10 / o_p10, 3) if o_p10 > 0 else float("nan"),
                    "runtime_median_s": round(float(g["runtime_s"].median()), 2),
                    "colliding_waypoints": int(inside["colliding_waypoints"].sum()),
                    "colliding_segments": int(inside["colliding_segments"].sum()),
                    "silent_collisions": int(inside["silent_collisions"].sum()),
                    "sub_limit_scenes": int(len(below)),
                    "sub_limit_collisions": int((below["colliding_segments"] > 0).sum())})
    return out
