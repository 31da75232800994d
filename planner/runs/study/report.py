"""A study's summary: rates and quantiles of its table per group of parameters, as a table or Markdown.

Each task kind has its statistics (:data:`SUMMARIES`), computed over the tasks
with status ``ok`` of a group: a *rate* is the fraction of those whose score is
> 0 (or true), a *mean* the mean of a score, a number ``p`` the ``p``-quantile of
a score (NaN dropped). Every group also counts its ``tasks``, ``errors`` and
``timeouts``. Lengths in m, times in s.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from planner.core.errors import InvalidSetting
from planner.runs.study.spec import ALL_PARAMETERS

#: per task kind: ``(summary column, statistic, score column)``; statistic ``rate``, ``mean`` or a quantile
SUMMARIES: dict[str, tuple[tuple[str, str | float, str], ...]] = {
    "offline": (
        ("collision_rate", "rate", "colliding_waypoints"),  # tasks with a colliding waypoint
        ("silent_rate", "rate", "silent_collisions"),  # a collision at an ``ok`` waypoint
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
    ),
}


def _kind(df) -> str:
    """The task kind of a table (tables written before closed-loop tasks existed are offline)."""
    kinds = set(df["task"].dropna()) if "task" in df.columns else set()
    if len(kinds) > 1:
        raise InvalidSetting(f"the table mixes task kinds {sorted(kinds)}; summarise one kind at a time")
    return kinds.pop() if kinds else "offline"


def _statistics(g, stats) -> dict:
    ok = g[g["status"] == "ok"]
    n = len(ok)
    out = {"tasks": len(g), "errors": int((g["status"] == "error").sum()),
           "timeouts": int((g["status"] == "timeout").sum())}
    for name, stat, col in stats:
        if stat == "rate":
            out[name] = float((ok[col] > 0).sum() / n) if n else float("nan")
        elif stat == "mean":
            out[name] = float(ok[col].mean()) if n else float("nan")
        else:
            v = ok[col].dropna()
            out[name] = float(np.quantile(v, stat)) if len(v) else float("nan")
    return out


def summarise(df, by: Iterable[str] | None = None):
    """Rates and quantiles per group of ``by`` (default: the parameters that vary in the table); module docstring.

    Offline columns: ``tasks``, ``errors``, ``timeouts``, ``collision_rate``, ``silent_rate``, ``freeze_rate``,
    ``completed_mean``, ``completed_p10``, ``clearance_p10_m``, ``clearance_median_m``, ``runtime_median_s``;
    closed-loop columns: :data:`SUMMARIES`.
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
