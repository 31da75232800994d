"""Two obstacles seen at once (paper Fig. 3): the column and a hanging sphere, the quartic configuration.

Same pipeline and metrics as :mod:`experiments.paper_semicircle_column`;
writes ``results/two_obstacles/``.

Run: ``python experiments/two_obstacles.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from paper_semicircle_column import analyse  # noqa: E402

from planner import scenario as sc  # noqa: E402
from planner.results import print_summary, results_dir, write_metrics  # noqa: E402


def run(out_dir: Path | None = None, quick: bool = False) -> dict:
    s = sc.two_obstacles()
    out = results_dir(s.name, out_dir)
    metrics = analyse(s, out, quick)
    write_metrics(out, metrics)
    print_summary(s.name, metrics)
    print(f"results written to {out}")
    return metrics


if __name__ == "__main__":
    run(quick="--quick" in sys.argv)
