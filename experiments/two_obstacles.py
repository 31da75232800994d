"""Two obstacles seen at once (paper Fig. 3): the column and a hanging sphere, the quartic configuration.

Same pipeline and metrics as ``experiments/paper_semicircle_column.py`` (:mod:`planner.reproduction`);
writes ``results/two_obstacles/``.

Run: ``python experiments/two_obstacles.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from planner import scenario as sc
from planner.reproduction import reproduce


def run(out_dir: Path | None = None, quick: bool = False) -> dict:
    return reproduce(sc.two_obstacles(), out_dir, quick)


if __name__ == "__main__":
    run(quick="--quick" in sys.argv)
