"""The detection limit of the default sensor layout: the narrowest obstacle seen wherever it lies along the arm,
against its gap from the links and its bearing around them (issue 21, point 4).

Thin script over :mod:`planner.evaluation.detection`. Writes ``results/detection_limit/``: ``metrics.json``
(every point of the curve, and the limits the scorer marks scenes with), ``curve.csv``, ``curve.png`` and
``README.md`` (the tables), and prints the tables.

Set-up: the N-link arm (1 m reach) with the default layout, straight and level; a rod across the chain (a
capsule 0.3 m long, its axis perpendicular to the link and the bearing) or a sphere, its surface ``gap`` m from
the links' surface in bearing ``beta`` (0 left, 90 up, 180 right, 270 down), at every position along the chain
(every 5 mm); the narrowest width seen at every position, by bisection to 0.5 mm (inf: not even 12 cm). The
layout is the same for every N (sites evenly along the chain); ``--quick`` measures N = 8 at the design range
in the look directions only (the limits at that gap).

Also (not with ``--quick``) the all-round layout (:data:`robots.layout.ALL_ROUND`: eight directions 45 deg apart,
what the moving-obstacle closed loop carries) at the bearings of a look direction (0), the middle of its wedges
(22.5) and its diagonal (45): ``all_round`` in ``metrics.json`` and its tables in ``README.md``.
"""

from __future__ import annotations

import csv
import json
import math
import pathlib

import matplotlib.pyplot as plt
import numpy as np

from planner.evaluation.detection import (
    BEARINGS,
    GAPS,
    KINDS,
    LIMITS,
    LOOK,
    detection_curve,
    measured_limits,
)
from planner.runs.results import experiment_args, results_dir
from planner.world.scenario import make_scenario
from robots.layout import ALL_ROUND


def _cm(w: float) -> str:
    return "not seen" if not math.isfinite(w) else f"{w * 100:.2f}"


def _table(points, kind: str, gaps, bearings) -> list[str]:
    lines = [f"**{kind}**: narrowest width seen everywhere along the chain (cm), by gap (rows) and bearing (columns, "
             "deg; 0 left, 90 up, 180 right, 270 down)", "",
             "| gap (cm) | " + " | ".join(f"{b:g}" for b in bearings) + " |",
             "|---|" + "---|" * len(bearings)]
    for g in gaps:
        row = [next(p for p in points if p.kind == kind and p.gap == g and p.bearing == b).width for b in bearings]
        lines.append(f"| {g * 100:g} | " + " | ".join(_cm(w) for w in row) + " |")
    return lines


def _figure(out: pathlib.Path, points, gaps, bearings) -> str:
    fig, axes = plt.subplots(1, len(KINDS), figsize=(11, 4), sharey=True)
    for ax, kind in zip(axes, KINDS):
        for b in bearings:
            w = [next(p for p in points if p.kind == kind and p.gap == g and p.bearing == b).width for g in gaps]
            style = "-o" if b in LOOK.values() else ":x"
            ax.plot(np.array(gaps) * 100, np.where(np.isfinite(w), np.array(w) * 100, np.nan), style,
                    label=f"{b:g} deg" + (f" ({next(k for k, v in LOOK.items() if v == b)})" if b in LOOK.values() else ""))
        ax.set_xlabel("gap from the links (cm)")
        ax.set_title(f"{kind}: narrowest seen everywhere")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("width (cm)")
    axes[-1].legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    path = out / "curve.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path.name


def run(out_dir: pathlib.Path | None = None, quick: bool = False) -> dict:
    """Run the experiment; returns the metrics dict (also written to ``metrics.json``)."""
    out = results_dir("detection_limit", out_dir)
    gaps = (0.10,) if quick else GAPS
    bearings = tuple(LOOK.values()) if quick else BEARINGS
    arm = make_scenario(n_links=8).arm
    points = detection_curve(arm, gaps, bearings)
    if quick:  # the curve is the look directions at the design range: the limits of N = 8 at that gap
        per_n = {8: {k: max(p.width for p in points if p.kind == k) for k in KINDS}}
    else:
        per_n = {n: measured_limits(make_scenario(n_links=n).arm) for n in (4, 8, 16, 32)}
    with open(out / "curve.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["n_links", "kind", "gap_m", "bearing_deg", "width_m", "blind_at_m"])
        for p in points:
            w.writerow([p.n_links, p.kind, p.gap, p.bearing, p.width, p.blind_at])
    figure = _figure(out, points, gaps, bearings)
    round_bearings = (0.0, 22.5, 45.0)
    round_points = [] if quick else detection_curve(make_scenario(n_links=8, directions=ALL_ROUND).arm, gaps,
                                                    round_bearings)
    lines = ["# Detection limit of the default sensor layout", "",
             "`planner experiment detection_limit` (planner.evaluation.detection). N = 8, 1 m reach, 12 sites x 4 "
             "directions; the layout is the same for every N.", ""]
    for kind in KINDS:
        lines += [*_table(points, kind, gaps, bearings), ""]
    over = "the design range" if quick else "the gaps from the layout's design range to near the sensed model's range"
    lines += [f"Limits the scorer marks scenes with (the largest over the look directions and over {over}, "
              "N = " + ", ".join(map(str, per_n)) + "):", ""]
    for kind in KINDS:
        got = max(v[kind] for v in per_n.values())
        lines.append(f"- {kind}: {got * 100:.2f} cm measured (planner.evaluation.detection.LIMITS: "
                     f"{LIMITS[kind] * 100:.2f} cm)")
    if round_points:
        lines += ["", "## The all-round layout", "",
                  "12 sites x 8 directions (robots.layout.ALL_ROUND, 45 deg apart; bearing 22.5: the middle of a "
                  "wedge), N = 8:", ""]
        for kind in KINDS:
            lines += [*_table(round_points, kind, gaps, round_bearings), ""]
    (out / "README.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    metrics = {"experiment": "detection_limit", "quick": quick, "n_links": 8,
               "points": [{"kind": p.kind, "gap_m": p.gap, "bearing_deg": p.bearing,
                           "width_m": p.width if math.isfinite(p.width) else None,
                           "blind_at_m": p.blind_at if math.isfinite(p.blind_at) else None} for p in points],
               "measured_limits_m": {str(n): v for n, v in per_n.items()}, "limits_m": dict(LIMITS),
               "all_round": [{"kind": p.kind, "gap_m": p.gap, "bearing_deg": p.bearing,
                              "width_m": p.width if math.isfinite(p.width) else None} for p in round_points],
               "figures": [figure]}
    with open(out / "metrics.json", "w") as f:
        json.dump(metrics, f, indent=1, allow_nan=False)
    return metrics


if __name__ == "__main__":
    a = experiment_args(__doc__)
    run(a.out, a.quick)
