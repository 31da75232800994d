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
on a 1 m chain.

**Around the link.** The cones of one site look in a few directions about the
link's axis; between two neighbouring ones (``gamma`` apart) lies a *wedge* no
cone sees far out. A sphere of radius ``R`` in the middle of a wedge, its
centre ``rho`` from the axis, enters a cone whose apex sits on the link's
surface (radius ``a``) once

    theta(rho) - asin(R / D(rho)) <= alpha,

with ``D`` the distance from the apex to the centre and ``theta`` the angle
between the look direction and the line from the apex to the centre (the site's
plane; the sensors' ``+-d`` offsets and the neighbouring sites only help):
:meth:`Coverage.wedge_gap` is the largest gap from the link's surface at which
this holds. The four directions of :data:`SWEEP` (90 deg apart) see a 4 cm
sphere in a wedge only when it is 0.1 cm from a 2 cm link; the eight of
:data:`ALL_ROUND` (45 deg apart), from 8.4 cm: a reactive controller facing
obstacles that come from anywhere around the arm carries them (:data:`ALL_ROUND_TIP`).
:class:`Coverage` states both for the layout built.

**Ahead of the tip.** Directions with a forward component (:data:`AHEAD`) go on
the last link's end face only, a *tip cap*: an obstacle ahead of the tip, 30-40
deg off the last link's axis, is in no sideways cone of the last site (half a
pitch back) and not in the forward one; :data:`TIP_CAP` adds the four
directions 45 deg from forward. :data:`ALL_ROUND_TIP` (all round and the tip
cap) is the closed loop's layout. The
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


#: the four directions the arm sweeps (sideways with the base angle, up and down with the reshaping): the
#: default layout of the static scenes
SWEEP: tuple[str, ...] = ("left", "right", "up", "down")
#: eight directions every 45 deg about the link: the layout for obstacles that come from anywhere (the moving
#: obstacles' closed loop)
ALL_ROUND: tuple[str, ...] = ("left", "up_left", "up", "up_right", "right", "down_right", "down", "down_left")
#: the directions looking about the link (at every site)
ABOUT_THE_LINK: tuple[str, ...] = ALL_ROUND
#: the directions with a forward component: a layout puts them at the tip only (its *tip cap*)
AHEAD: tuple[str, ...] = ("forward", "forward_left", "forward_right", "forward_up", "forward_down")
#: the tip cap of the all-round layout: forward and 45 deg from it towards each side (what lies ahead of the tip,
#: where the sideways cones of the last site and the forward one do not reach)
TIP_CAP: tuple[str, ...] = AHEAD
#: the closed loop's layout: all round the links and the tip cap (obstacles that move come from anywhere)
ALL_ROUND_TIP: tuple[str, ...] = ALL_ROUND + TIP_CAP


def _bearing(direction: str) -> float:
    """The angle of a look direction about the link's axis, rad (``atan2(z, y)`` in the link frame)."""
    _, y, z = TRIPLET_DIRECTIONS[direction]
    return math.atan2(z, y)


@dataclass(frozen=True)
class Coverage:
    """What a layout covers (lengths in m, angles in rad; module docstring).

    Attributes:
        pitch: the sites' spacing along the chain.
        sites: arc length of every site from the shoulder.
        directions: the look directions at every site.
        design_range, min_width: every obstacle at least ``min_width`` wide in front of a link, in a look
            direction, is seen at ranges >= ``design_range``.
        half_angle: the cones' half-angle ``alpha``.
        spacing: the triplets' ``d``.
        wedge_angle: the largest angle ``gamma`` between neighbouring look directions about the link.
        tip: the directions of the tip cap (triplets on the last link's end face; empty: none).
    """

    pitch: float
    sites: tuple[float, ...]
    directions: tuple[str, ...]
    design_range: float
    min_width: float
    half_angle: float
    spacing: float
    wedge_angle: float = math.pi / 2
    tip: tuple[str, ...] = ()

    def wedge_gap(self, radius: float, link_radius: float) -> float:
        """The largest gap (m) from the surface of a link of ``link_radius`` (m) at which a sphere of ``radius``
        (m) in the middle of the widest wedge enters a cone (module docstring; 0 when only at contact, inf when
        the cones overlap). Found by bisection on the centre's distance from the axis, to 0.1 mm."""
        if not (radius > 0 and link_radius >= 0):
            raise InvalidSetting(f"need radius > 0 and link_radius >= 0, got {radius!r}, {link_radius!r}")
        half = 0.5 * self.wedge_angle
        if half <= self.half_angle:
            return math.inf

        def seen(rho: float) -> bool:
            x, y = rho * math.cos(half) - link_radius, rho * math.sin(half)
            dist = math.hypot(x, y)
            return dist <= radius or math.atan2(y, x) - math.asin(radius / dist) <= self.half_angle

        lo, hi = link_radius + radius, link_radius + radius + 10.0
        if not seen(lo):
            return 0.0
        while hi - lo > 1e-4:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if seen(mid) else (lo, mid)
        return lo - radius - link_radius

    def __str__(self) -> str:
        return (f"{len(self.sites)} sites x {len(self.directions)} directions ({', '.join(self.directions)}), "
                f"{self.pitch * 100:.1f} cm apart along the chain: every obstacle at least {self.min_width * 100:.1f} cm "
                f"wide in front of a link (in those directions) is seen at ranges >= {self.design_range * 100:.0f} cm; "
                f"neighbouring directions {math.degrees(self.wedge_angle):.0f} deg apart about the link "
                f"(a 4 cm sphere between them is seen within {self.wedge_gap(0.04, 0.02) * 100:.1f} cm of a 2 cm link)"
                + (f"; at the tip {len(self.tip)} more ({', '.join(self.tip)})" if self.tip else ""))


def coverage_layout(
    link_lengths: Sequence[float],
    *,
    spacing: float = 0.02,
    half_angle: float = math.radians(7.5),
    design_range: float = 0.10,
    min_width: float = 0.02,
    directions: Sequence[str] = SWEEP,
) -> tuple[list[SensorTripletFrame], Coverage]:
    """Triplets along the chain (module docstring) and the statement of what they cover."""
    lengths = np.asarray(link_lengths, dtype=float)
    if lengths.ndim != 1 or not len(lengths) or np.any(~np.isfinite(lengths)) or np.any(lengths <= 0):
        raise InvalidSetting("link_lengths must be positive finite lengths")
    if not (spacing > 0 and 0 < half_angle < math.pi / 2 and design_range > 0 and min_width >= 0):
        raise InvalidSetting("need spacing > 0, 0 < half_angle < pi/2, design_range > 0, min_width >= 0")
    bad = [d for d in directions if d not in ABOUT_THE_LINK + AHEAD]
    about = [d for d in directions if d in ABOUT_THE_LINK]
    if bad or not about or len(set(directions)) != len(directions):
        raise InvalidSetting(f"directions must be distinct, at least one of {', '.join(ABOUT_THE_LINK)} (every site) "
                             f"and any of {', '.join(AHEAD)} (the tip); got {list(directions)}")
    ahead = [d for d in directions if d in AHEAD]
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
        for d in about:
            out.append(SensorTripletFrame.on_link(j + 1, off, d, spacing))
    for d in ahead:  # the tip cap: on the last link's end face
        out.append(SensorTripletFrame.on_link(len(lengths), float(lengths[-1]), d, spacing))
    cov = Coverage(pitch=step, sites=sites, directions=tuple(about), design_range=design_range,
                   min_width=max(0.0, step - 2.0 * (spacing + design_range * math.tan(half_angle))),
                   half_angle=half_angle, spacing=spacing, wedge_angle=_widest_gap(about), tip=tuple(ahead))
    return out, cov


def _widest_gap(directions: Sequence[str]) -> float:
    """The largest angle between neighbouring look directions about the link, rad (2 pi for one direction)."""
    b = sorted(_bearing(d) % (2 * math.pi) for d in directions)
    return max((b[(i + 1) % len(b)] - b[i]) % (2 * math.pi) or 2 * math.pi for i in range(len(b)))
