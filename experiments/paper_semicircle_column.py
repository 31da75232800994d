"""The paper's column scenario (Figs. 4-8): a semicircle past a column hanging from the ceiling.

The 4-link arm follows the semicircle (radius 0.7 m, height 0.15 m, base
angle -90 -> +90 deg) past a column at azimuth 0 that the free-space
parabola would hit. The default sensor layout's triplets sense it;
trilaterated critical points switch the IK from the parabola to the cubic
(:mod:`planner.scenario`). Runs the modes ``free``, ``paper``, ``clearance``
and ``relaxed`` with echo sensing, from the sensors alone (the scene is the
simulator's and the scorer's); linearises the paper-mode profile by eqs. 3-4
(:mod:`planner.reproduction`); writes ``results/paper_semicircle_column/``
(metrics.json, profiles.npz, PNG figures).

Run: ``python experiments/paper_semicircle_column.py [--quick]``.
"""

from __future__ import annotations

from pathlib import Path

from planner import scenario as sc
from planner.reproduction import reproduce
from planner.results import experiment_args


def run(out_dir: Path | None = None, quick: bool = False) -> dict:
    return reproduce(sc.paper_column(), out_dir, quick)


if __name__ == "__main__":
    args = experiment_args(__doc__)
    run(out_dir=args.out, quick=args.quick)
