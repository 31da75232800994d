"""Writing experiment results: ``results/<experiment>/metrics.json`` and a summary table.

Results go to ``./results/<experiment>/`` relative to the working directory (so an installed
``planner experiment NAME`` writes beside the user, not into site-packages), or to ``--out DIR``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

#: the source checkout (notebooks and benchmarks live there; an installed package has only planner/ and robots/)
REPO_ROOT = Path(__file__).resolve().parents[2]


def default_results_dir(name: str) -> Path:
    """``./results/<name>``: relative to the current working directory."""
    return Path.cwd() / "results" / name


def results_dir(name: str, out_dir: Path | None = None) -> Path:
    """``out_dir`` or :func:`default_results_dir` ``(name)``, created."""
    d = Path(out_dir) if out_dir is not None else default_results_dir(name)
    d.mkdir(parents=True, exist_ok=True)
    return d


def experiment_args(description: str, argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line of an experiment script: ``--quick`` and ``--out DIR`` (default ``./results/<name>``)."""
    ap = argparse.ArgumentParser(description=(description or "").strip().splitlines()[0] if description else None)
    ap.add_argument("--quick", action="store_true", help="fewer waypoints/trials")
    ap.add_argument("--out", type=Path, default=None, help="result folder (default ./results/<experiment>)")
    return ap.parse_args(argv)


def _plain(x):
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def write_metrics(directory: Path, metrics: dict, filename: str = "metrics.json") -> Path:
    """Write ``metrics`` as JSON (NaN/inf become null); returns the path."""
    path = Path(directory) / filename
    path.write_text(json.dumps(_plain(metrics), indent=2) + "\n")
    return path


def format_table(rows: list[dict], columns: list[str] | None = None, floatfmt: str = ".4g") -> str:
    """A plain-text table of ``rows`` (dicts), one line each."""
    if not rows:
        return "(no rows)"
    columns = columns or list(rows[0])

    def cell(v):
        if isinstance(v, (float, np.floating)):
            return format(float(v), floatfmt)
        return str(v)

    cells = [[cell(r.get(c, "")) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)]
    line = "  ".join(c.ljust(w) for c, w in zip(columns, widths))
    sep = "  ".join("-" * w for w in widths)
    body = ["  ".join(v.ljust(w) for v, w in zip(row, widths)) for row in cells]
    return "\n".join([line, sep, *body])


def print_summary(title: str, metrics: dict) -> None:
    """Print the scalar entries of ``metrics`` as a two-column table."""
    rows = []
    for k, v in metrics.items():
        if isinstance(v, dict):
            for kk, vv in v.items():
                if not isinstance(vv, (dict, list)):
                    rows.append({"metric": f"{k}.{kk}", "value": vv})
        elif not isinstance(v, list):
            rows.append({"metric": k, "value": v})
    print(f"\n== {title} ==")
    print(format_table(rows, ["metric", "value"]))
