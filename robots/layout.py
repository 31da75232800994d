"""A default sensor layout for any N: triplets along the whole chain, looking where the arm moves.

The paper's arm moves its plane sideways (the base angle sweeps the task
path) and reshapes within the plane. What a link sweeps lies in front of
triplets looking *sideways* (``left``: towards increasing base angle,
``right``: towards decreasing) and, for the in-plane reshaping, *up* and
*down*. The layout places, at regular arc-length sites along the chain, one
triplet per requested direction.

**Coverage.** A triplet's three sensors sit ``d`` apart either side of its
origin; at range ``r`` their cones (half-angle ``alpha``) cover a footprint
``2 (d + r tan alpha)`` wide along the link. Sites ``pitch`` apart along the
chain therefore leave no gap wider than ``pitch - 2 (d + r tan alpha)``: an
obstacle at least ``w_min`` wide is seen by some triplet at every range
``r >= r_cover`` with

    pitch = 2 (d + r_design tan alpha) + w_min,   r_cover = r_design,

for the default ``r_design = 0.10 m`` and ``w_min = 0.02 m`` (a 1 cm radius
rod): ``pitch = 0.086 m`` with ``d = 0.02 m`` and ``alpha = 7.5 deg``, 12 sites
on a 1 m chain. :class:`Coverage` states this for the layout built. The
triplets are named by :func:`robots.arm.triplet_name` (``tri_2_208_left``:
link 2, 208 mm from its proximal joint, looking left), like every layout's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from robots.arm import TRIPLET_DIRECTIONS, SensorTripletFrame
from planner.core.errors import InvalidSetting


@dataclass(frozen=True)
class Coverage:
    """What a layout covers (lengths in m, angles in rad)."""

    pitch: float
    sites: tuple[float, ...]  # arc length of every site from the shoulder
    directions: tuple[str, ...]
    design_range: float
    min_width: float
    half_angle: float
    spacing: float

    def __str__(self) -> str:
        return (f"{len(self.sites)} sites x {len(self.directions)} directions ({', '.join(self.directions)}), "
                f"{self.pitch * 100:.1f} cm apart along the chain: every obstacle at least {self.min_width * 100:.1f} cm "
                f"wide in front of a link (in those directions) is seen at ranges >= {self.design_range * 100:.0f} cm")


def coverage_layout(
    link_lengths: Sequence[float],
    *,
    spacing: float = 0.02,
    half_angle: float = math.radians(7.5),
    design_range: float = 0.10,
    min_width: float = 0.02,
    directions: Sequence[str] = ("left", "right", "up", "down"),
) -> tuple[list[SensorTripletFrame], Coverage]:
    """Triplets along the chain (module docstring) and the statement of what they cover."""
    lengths = np.asarray(link_lengths, dtype=float)
    if lengths.ndim != 1 or not len(lengths) or np.any(~np.isfinite(lengths)) or np.any(lengths <= 0):
        raise InvalidSetting("link_lengths must be positive finite lengths")
    if not (spacing > 0 and 0 < half_angle < math.pi / 2 and design_range > 0 and min_width >= 0):
        raise InvalidSetting("need spacing > 0, 0 < half_angle < pi/2, design_range > 0, min_width >= 0")
    bad = [d for d in directions if d not in TRIPLET_DIRECTIONS or d == "forward"]
    if bad or not directions:
        raise InvalidSetting(f"directions must be among left, right, up, down; got {list(directions)}")
    reach = float(lengths.sum())
    pitch = 2.0 * (spacing + design_range * math.tan(half_angle)) + min_width
    n = max(1, int(math.ceil(reach / pitch)))
    step = reach / n
    sites = tuple(float(step * (i + 0.5)) for i in range(n))
    starts = np.concatenate([[0.0], np.cumsum(lengths)])
    out = []
    for s in sites:
        j = int(min(np.searchsorted(starts, s, side="right") - 1, len(lengths) - 1))
        off = float(s - starts[j])
        for d in directions:
            out.append(SensorTripletFrame.on_link(j + 1, off, d, spacing))
    cov = Coverage(pitch=step, sites=sites, directions=tuple(directions), design_range=design_range,
                   min_width=max(0.0, step - 2.0 * (spacing + design_range * math.tan(half_angle))),
                   half_angle=half_angle, spacing=spacing)
    return out, cov
