"""Critical points from trilaterated obstacle points, and the per-reading pipeline.

A **critical point** (paper, end of "Detection of an Obstacle in 3D Space")
is the midpoint of the triplet origin ``O`` and the obstacle point ``P``:

    c_local = P / 2                      (triplet frame, m)
    c_world = oMf * c_local = R_f P / 2 + p_f

with ``oMf = (R_f, p_f)`` the triplet frame's world placement from
Pinocchio. It is *created* when ``|OP| < create_below`` and *removed* when
``|OP| > release_above`` (``release_above >= create_below``: hysteresis, so
an obstacle hovering at the threshold does not make the polynomial degree
flicker) or when the sensors stop seeing anything for ``release_after_misses``
consecutive readings.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from planner.sensing.echo import speed_of_sound
from planner.sensing.protocol import MICROS_TICK_US, EchoReading
from planner.sensing.trilateration import (DEFAULT_SPAN, TrilaterationError, check_resolution, check_spacing,
                                           is_saturated, trilaterate)


@dataclass(frozen=True)
class CriticalPoint:
    """A critical point of one triplet.

    Attributes:
        frame: name of the triplet frame.
        obstacle_local: the obstacle point ``P`` in the triplet frame, m.
        point_local: ``P / 2``, m.
        point_world: ``oMf * (P / 2)``, m.
        distance: ``|OP|``, m.
    """

    frame: str
    obstacle_local: np.ndarray
    point_local: np.ndarray
    point_world: np.ndarray
    distance: float


def critical_point(p_local: np.ndarray, placement: pin.SE3, frame: str = "triplet") -> CriticalPoint:
    """The midpoint of ``O`` and ``P`` carried to the world by ``placement`` (``oMf``)."""
    p = np.asarray(p_local, dtype=float).reshape(3)
    mid = 0.5 * p
    world = np.asarray(placement.act(mid), dtype=float).copy()
    return CriticalPoint(frame=frame, obstacle_local=p.copy(), point_local=mid, point_world=world, distance=float(np.linalg.norm(p)))


class CriticalEvent(enum.Enum):
    NONE = "none"  # no critical point, none created
    CREATED = "created"
    UPDATED = "updated"  # still active, moved to the new measurement
    HELD = "held"  # still active, no usable measurement this time (kept as it was)
    REMOVED = "removed"


@dataclass(frozen=True)
class CriticalUpdate:
    event: CriticalEvent
    point: CriticalPoint | None  # the active point after the update (None when inactive)


class CriticalPointTracker:
    """Creates, moves and removes (with hysteresis) the critical point of one triplet.

    Args:
        create_below: create when ``|OP| < create_below``, m.
        release_above: remove when ``|OP| > release_above``, m (default
            ``1.2 * create_below``); must be ``>= create_below``.
        release_after_misses: remove after this many consecutive readings
            in which the obstacle is not seen at all.
        frame: the triplet frame's name (carried into the critical point).
    """

    def __init__(
        self,
        create_below: float,
        release_above: float | None = None,
        *,
        release_after_misses: int = 1,
        frame: str = "triplet",
    ) -> None:
        if not (math.isfinite(create_below) and create_below > 0):
            raise ValueError(f"create_below must be a positive length, got {create_below!r}")
        release_above = 1.2 * create_below if release_above is None else float(release_above)
        if not release_above >= create_below:
            raise ValueError(f"release_above ({release_above}) must be >= create_below ({create_below})")
        if release_after_misses < 1:
            raise ValueError("release_after_misses must be >= 1")
        self.create_below = float(create_below)
        self.release_above = release_above
        self.release_after_misses = int(release_after_misses)
        self.frame = frame
        self.active: CriticalPoint | None = None
        self._misses = 0

    def update(self, p_local: np.ndarray | None, placement: pin.SE3) -> CriticalUpdate:
        """Feed one measurement: ``P`` in the triplet frame, or ``None`` when nothing is seen."""
        if p_local is None:
            if self.active is None:
                return CriticalUpdate(CriticalEvent.NONE, None)
            self._misses += 1
            if self._misses >= self.release_after_misses:
                self.active = None
                self._misses = 0
                return CriticalUpdate(CriticalEvent.REMOVED, None)
            return CriticalUpdate(CriticalEvent.HELD, self.active)
        self._misses = 0
        cp = critical_point(p_local, placement, self.frame)
        if self.active is None:
            if cp.distance < self.create_below:
                self.active = cp
                return CriticalUpdate(CriticalEvent.CREATED, cp)
            return CriticalUpdate(CriticalEvent.NONE, None)
        if cp.distance > self.release_above:
            self.active = None
            return CriticalUpdate(CriticalEvent.REMOVED, None)
        self.active = cp
        return CriticalUpdate(CriticalEvent.UPDATED, cp)

    def hold(self) -> CriticalUpdate:
        """No usable geometry this reading (saturated or rejected): keep the state."""
        return CriticalUpdate(CriticalEvent.HELD if self.active is not None else CriticalEvent.NONE, self.active)


class SenseStatus(enum.Enum):
    OK = "ok"  # P trilaterated
    NO_ECHO = "no_echo"  # every sensor timed out: nothing within the span
    PARTIAL = "partial"  # one or two sensors timed out: cannot trilaterate
    SATURATED = "saturated"  # all ranges equal: large obstacle, freeze
    INVALID = "invalid"  # ranges are not geometry (TrilaterationError)


@dataclass(frozen=True)
class SenseResult:
    """What one board reading means for the planner.

    Attributes:
        reading: the frame it came from.
        ranges: Ra, Rb, Rc in m (None for timed-out sensors).
        status: see :class:`SenseStatus`.
        point: ``P`` in the triplet frame, m (status OK only).
        reason: the TrilaterationError reason (status INVALID only).
        critical: the critical-point update.
        freeze: True when the planner must stop (saturation).
    """

    reading: EchoReading
    ranges: tuple[float | None, float | None, float | None]
    status: SenseStatus
    point: np.ndarray | None
    reason: str
    critical: CriticalUpdate
    freeze: bool


@dataclass
class TripletPipeline:
    """Reading -> ranges -> saturation test -> trilateration -> critical point.

    Attributes:
        spacing: triplet spacing d, m.
        create_below, release_above: critical-point thresholds, m.
        temperature_c: air temperature, deg C.
        resolution: saturation tolerance, m. Default: two ``micros()`` ticks of
            range (1.37 mm at 20 C): each reported time is within
            [t - 4 us, t + 5 us] of the true one (tick, plus the Timer0
            interrupt), so two sensors at the same range report times at
            most 9 us, i.e. two 4 us ticks, apart.
        span: accepted range span, m.
        frame: triplet frame name.
        placement: the triplet frame's world placement (identity: report in the triplet frame).
    """

    spacing: float = 0.02
    create_below: float = 0.3
    release_above: float | None = None
    temperature_c: float = 20.0
    resolution: float | None = None
    span: tuple[float, float] = DEFAULT_SPAN
    frame: str = "triplet"
    placement: pin.SE3 = field(default_factory=pin.SE3.Identity)
    tracker: CriticalPointTracker = field(init=False)

    def __post_init__(self) -> None:
        # the same checks, with the same words, as the CLI and the sensor model (planner.validation)
        self.spacing = check_spacing(self.spacing)
        self.tracker = CriticalPointTracker(self.create_below, self.release_above, frame=self.frame)
        if self.resolution is None:
            self.resolution = 2 * 0.5 * speed_of_sound(self.temperature_c) * MICROS_TICK_US * 1e-6
        self.resolution = check_resolution(self.resolution)

    def process(self, reading: EchoReading, placement: pin.SE3 | None = None) -> SenseResult:
        if placement is not None:
            self.placement = placement
        ranges = reading.ranges(self.temperature_c)
        n_out = sum(r is None for r in ranges)
        if n_out == 3:
            upd = self.tracker.update(None, self.placement)
            return SenseResult(reading, ranges, SenseStatus.NO_ECHO, None, "", upd, False)
        if n_out > 0:
            return SenseResult(reading, ranges, SenseStatus.PARTIAL, None, "", self.tracker.hold(), False)
        ra, rb, rc = ranges  # type: ignore[misc]
        if is_saturated(ra, rb, rc, float(self.resolution)):  # type: ignore[arg-type]
            return SenseResult(reading, ranges, SenseStatus.SATURATED, None, "", self.tracker.hold(), True)
        try:
            p = trilaterate(ra, rb, rc, self.spacing, span=self.span)  # type: ignore[arg-type]
        except TrilaterationError as exc:
            return SenseResult(reading, ranges, SenseStatus.INVALID, None, exc.reason, self.tracker.hold(), False)
        upd = self.tracker.update(p, self.placement)
        return SenseResult(reading, ranges, SenseStatus.OK, p, "", upd, False)


def arm_placement(arm: Any, q: np.ndarray, frame: str) -> pin.SE3:
    """World placement of a triplet frame of ``arm`` at ``q`` (Pinocchio forward kinematics)."""
    return arm.frame_placement(np.asarray(q, dtype=float), frame)
