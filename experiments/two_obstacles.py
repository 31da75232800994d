"""Two obstacles seen at once (paper Fig. 3): the column and a hanging sphere, the quartic configuration.

Same pipeline and metrics as ``experiments/paper_semicircle_column.py`` (:mod:`planner.runs.reproduction`);
writes ``results/two_obstacles/``.

Run: ``python experiments/two_obstacles.py``.
"""

from __future__ import annotations

from pathlib import Path

from planner.world.scenario import two_obstacles
from planner.runs.reproduction import reproduce
from planner.runs.results import experiment_args


def run(out_dir: Path | None = None, quick: bool = False) -> dict:
    return reproduce(two_obstacles(), out_dir, quick)


if __name__ == "__main__":
    args = experiment_args(__doc__)
    run(out_dir=args.out, quick=args.quick)
