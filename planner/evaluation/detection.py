"""The detection limit of a sensor layout: the narrowest rod it sees wherever the rod lies along the arm.

The layout's statement (:class:`robots.layout.Coverage`) is a bound from the cones' footprints; this is the
measurement, with the echo model the simulators use (exact cones, :func:`planner.world.echoes.true_range`,
noise-free). The arm is straight and level (``q = 0``: the links along +x, ``left`` = +y, ``up`` = +z). A
**rod** (a capsule of diameter ``w``, :data:`ROD_LENGTH` long) lies across the chain at arc length ``t``
from the shoulder, its surface ``gap`` (m) from the link's surface, in **bearing** ``beta`` around the link
(deg: 0 ``left``, 90 ``up``, 180 ``right``, 270 ``down``; the look directions of the default layout at
multiples of 90), its axis perpendicular to the link and to the bearing: what a link moving that way
sweeps into (a vertical column for ``left`` and ``right``). It is **seen** when some sensor's first echo
comes from it within the sensed model's range (``model_range``).

:func:`detection_limit` is, for one gap and bearing, the smallest ``w`` (bisection to :data:`WIDTH_TOL`)
for which the rod is seen at every ``t`` along the chain (every :data:`POSITION_STEP` m, :data:`END_CLEAR`
m in from either end), or inf when even :data:`WIDTH_MAX` is missed somewhere: between two sites the cones'
footprints leave a gap that narrows with range, and between two look directions there is none but the
cones' own width. :func:`detection_curve` tabulates it, :func:`measured_limits` takes the largest over the
look directions from the design range on (:data:`LIMITS`, the scorer's); :func:`obstacle_width` is the
width an obstacle presents (the middle one of its three extents: a rod's or a sphere's diameter, a panel's
narrower face), and :func:`below_limit` says which obstacles of a scene are narrower than the limit of
their kind.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import coal
import numpy as np

from planner.core.errors import InvalidSetting
from planner.model.obstacles import Box, Capsule, Column, Sphere, Wall
from planner.sensing.echo import EchoSensorModel, SensorTriplet
from planner.world.echoes import bounding_sphere, true_range

#: the rod's length (m), the bisection's range and tolerance on its width (m)
ROD_LENGTH, WIDTH_MIN, WIDTH_MAX, WIDTH_TOL = 0.3, 0.002, 0.12, 5e-4
#: positions along the chain: every this many m, this far in from the shoulder and the tip
POSITION_STEP, END_CLEAR = 0.005, 0.02
#: the gaps (m) and bearings (deg) of the default curve
GAPS = (0.03, 0.05, 0.075, 0.10, 0.15, 0.20)
BEARINGS = (0, 45, 90, 135, 180, 225, 270, 315)
#: the look directions' bearings, deg
LOOK = {"left": 0, "up": 90, "right": 180, "down": 270}


@dataclass(frozen=True)
class DetectionPoint:
    """One point of the curve: the narrowest probe of ``kind`` seen everywhere at ``gap`` (m) in ``bearing`` (deg), ``width``
    (m; inf: none up to :data:`WIDTH_MAX`), and where the next narrower one is missed (``blind_at``: arc
    length from the shoulder, m; NaN when the limit is the bisection's floor)."""

    n_links: int
    kind: str
    gap: float
    bearing: float
    width: float
    blind_at: float


class _Sensors:
    """Every sensor of the arm's layout at ``q = 0``: apexes and axes (world, m)."""

    def __init__(self, arm, sensor: EchoSensorModel):
        q = np.zeros(arm.nq)
        frames = list(arm.sensor_frames)
        if not frames:
            raise InvalidSetting(f"{arm.name} has no sensor triplets to measure")
        placements = arm.frame_placements(q, frames)
        apex, axis = [], []
        for f in frames:
            tri = SensorTriplet.from_arm(arm, f, sensor)
            pl = placements[f]
            for p in tri.positions_world(pl):
                apex.append(p)
                axis.append(pl.rotation[:, 0])
        self.apex, self.axis = np.array(apex), np.array(axis)
        self.sensor = sensor


#: the probes :func:`detection_limit` measures with: a rod across the chain, or a sphere (the most compact
#: obstacle: nothing of it reaches into a neighbouring look direction's cones)
KINDS = ("rod", "sphere")


def _probe(arm, kind: str, t: float, gap: float, bearing_deg: float, width: float):
    b = math.radians(bearing_deg)
    toward = np.array([0.0, math.cos(b), math.sin(b)])  # left = +y, up = +z
    shoulder = np.array([0.0, 0.0, float(arm.shoulder_height)])
    centre = shoulder + t * np.array([1.0, 0.0, 0.0]) + (arm.link_radius + gap + 0.5 * width) * toward
    if kind == "sphere":
        return Sphere(tuple(centre), 0.5 * width)
    half = 0.5 * ROD_LENGTH * np.cross([1.0, 0.0, 0.0], toward)
    return Capsule(tuple(centre - half), tuple(centre + half), 0.5 * width)


def _seen(sensors: _Sensors, rod, model_range: float) -> bool:
    bounds = [bounding_sphere(rod)]
    for apex, axis in zip(sensors.apex, sensors.axis):
        if true_range([rod], apex, axis, sensors.sensor, bounds) <= model_range:
            return True
    return False


def _blind_spot(arm, kind, sensors, gap, bearing, width, positions, model_range) -> float | None:
    """The first arc length where the probe of ``width`` is missed (None: seen everywhere)."""
    for t in positions:
        if not _seen(sensors, _probe(arm, kind, float(t), gap, bearing, width), model_range):
            return float(t)
    return None


def detection_limit(arm, gap: float, bearing: float, *, kind: str = "rod", sensor: EchoSensorModel | None = None,
                    model_range: float = 0.25, _sensors: _Sensors | None = None) -> DetectionPoint:
    """The narrowest probe (:data:`KINDS`: a rod, or a sphere of that diameter) the layout of ``arm`` sees at
    every position along the chain, ``gap`` m from the links in ``bearing`` deg (module docstring)."""
    if not (math.isfinite(gap) and gap > 0):
        raise InvalidSetting(f"the gap must be a positive length in m, got {gap!r}")
    if kind not in KINDS:
        raise InvalidSetting(f"unknown probe {kind!r}; choose from {', '.join(KINDS)}")
    sensors = _sensors or _Sensors(arm, sensor or EchoSensorModel())
    reach = float(arm.reach)
    positions = np.arange(END_CLEAR, reach - END_CLEAR + 1e-12, POSITION_STEP)
    blind_hi = _blind_spot(arm, kind, sensors, gap, bearing, WIDTH_MAX, positions, model_range)
    if blind_hi is not None:
        return DetectionPoint(arm.n_links, kind, gap, bearing, math.inf, blind_hi)
    lo, hi = WIDTH_MIN, WIDTH_MAX
    blind = _blind_spot(arm, kind, sensors, gap, bearing, lo, positions, model_range)
    if blind is None:
        return DetectionPoint(arm.n_links, kind, gap, bearing, lo, math.nan)
    while hi - lo > WIDTH_TOL:
        mid = 0.5 * (lo + hi)
        at = _blind_spot(arm, kind, sensors, gap, bearing, mid, positions, model_range)
        if at is None:
            hi = mid
        else:
            lo, blind = mid, at
    return DetectionPoint(arm.n_links, kind, gap, bearing, hi, blind)


def detection_curve(arm, gaps: Sequence[float] = GAPS, bearings: Sequence[float] = BEARINGS, *,
                    kinds: Sequence[str] = KINDS, sensor: EchoSensorModel | None = None,
                    model_range: float = 0.25) -> list[DetectionPoint]:
    """:func:`detection_limit` at every probe kind, bearing and gap."""
    sensors = _Sensors(arm, sensor or EchoSensorModel())
    return [detection_limit(arm, g, b, kind=k, model_range=model_range, _sensors=sensors)
            for k in kinds for b in bearings for g in gaps]


#: the gaps (m) the scorer's limits are taken over: from the default layout's design range
#: (:class:`robots.layout.Coverage`, 0.10 m) to near the sensed model's range
LIMIT_GAPS = (0.10, 0.15, 0.20)
#: the limits (m) the scorer marks scenes with, per probe: the largest :func:`detection_limit` over the look
#: directions and :data:`LIMIT_GAPS` for the default layout, N = 4, 8, 16, 32, as ``planner experiment
#: detection_limit`` measures it (tests/test_detection.py measures it again); a rod-like obstacle (a column, a
#: capsule) narrower than ``rod``, or a compact one (a sphere, a box) narrower than ``sphere``, may be missed
LIMITS = {"rod": 0.0154, "sphere": 0.0287}


def measured_limits(arm, gaps: Sequence[float] = LIMIT_GAPS, *, sensor: EchoSensorModel | None = None,
                    model_range: float = 0.25) -> dict[str, float]:
    """Per probe kind, the largest :func:`detection_limit` (m) over the look directions (:data:`LOOK`) and
    ``gaps``: what the layout of ``arm`` sees wherever it is, from the smallest of those gaps on."""
    points = detection_curve(arm, gaps, tuple(LOOK.values()), sensor=sensor, model_range=model_range)
    return {k: max(p.width for p in points if p.kind == k) for k in KINDS}


def obstacle_width(obstacle) -> float:
    """The width (m) an obstacle presents to the sensors: the middle one of its three extents (a sphere's, a
    column's or a capsule's diameter; a box's or a panel's middle side; another shape's, from its coal geometry's
    box in its own frame); inf for a wall."""
    if isinstance(obstacle, Wall):
        return math.inf
    if isinstance(obstacle, (Sphere, Column, Capsule)):
        return 2.0 * float(obstacle.radius)
    if isinstance(obstacle, Box):
        return float(sorted(2.0 * np.asarray(obstacle.half_extents, float))[1])
    try:  # any other obstacle: the middle side of its geometry's box in its own frame (coal's local AABB)
        geom = obstacle.coal_geometry()[0]
    except (AttributeError, TypeError, NotImplementedError):
        raise InvalidSetting(f"no width is defined for {type(obstacle).__name__}: it has no coal_geometry()") from None
    if isinstance(geom, coal.Halfspace):
        return math.inf
    geom.computeLocalAABB()
    box = geom.aabb_local
    return float(sorted(np.asarray(box.max_, float) - np.asarray(box.min_, float))[1])


def probe_kind(obstacle) -> str | None:
    """The probe an obstacle is measured against: ``rod`` for a column or a capsule, ``sphere`` for anything else
    (a sphere, a box, another shape: the stricter limit), None for a wall (never below a limit)."""
    if isinstance(obstacle, Wall):
        return None
    return "rod" if isinstance(obstacle, (Column, Capsule)) else "sphere"


def below_limit(obstacles: Sequence, limits: dict[str, float] | None = None) -> list:
    """The obstacles narrower (:func:`obstacle_width`) than the limit of their probe kind (:func:`probe_kind`,
    ``limits`` m, default :data:`LIMITS`)."""
    limits = LIMITS if limits is None else limits
    out = []
    for o in obstacles:
        kind = probe_kind(o)
        if kind is not None and obstacle_width(o) < limits[kind]:
            out.append(o)
    return out


__all__ = ["BEARINGS", "DetectionPoint", "GAPS", "KINDS", "LIMITS", "LIMIT_GAPS", "LOOK", "below_limit",
           "detection_curve", "detection_limit", "measured_limits", "obstacle_width", "probe_kind"]
