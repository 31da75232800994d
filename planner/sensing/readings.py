"""What one triplet reading tells the planner: the one interpretation step shared by every loop.

A **triplet reading** is the three echo times (us, 0 = time-out) of the
sensors A, B, C of one triplet frame, fired while the arm was at a known
configuration. :func:`interpret` turns it, with the frame's world placement
``oMf`` (Pinocchio), into a :class:`TripletObservation`:

* every sensor that echoed is a **proximity indicator** (paper, "Detection of
  an Obstacle in 3D Space"): the obstacle surface has a point on the *cap*
  of that sensor's cone at the measured range ``r``
  (``{s + r v : angle(v, u) <= alpha}``, apex ``s``, axis ``u``,
  half-angle ``alpha``), and the cone is free of obstacles closer than ``r``;
* with all three echoes and the ranges equal within the noise tolerance the
  triplet is **saturated** (a surface larger than the triplet facing it): the
  obstacle point is taken on the triplet's axis at the common range;
* with all three echoes and distinct ranges, ``P`` is **trilaterated**
  (paper eqs. 5-13, :func:`planner.sensing.trilateration.trilaterate`);
* ranges that are not geometry (triangle inequality, negative radicand) keep
  their proximity information but give no ``P``.

Noise tolerance of saturation: each range carries Gaussian noise of standard
deviation ``sigma`` (m) and a quantisation error below one timer tick
(``resolution``, m), so two sensors at the same true range differ by at most
``2 resolution + 3 sqrt(2) sigma`` (3 sigma) — the tolerance used here,
unless a caller sets it by hand (``tolerance``, m; ``planner sense
--saturation-tolerance``), e.g. for a noise-free simulated board.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from planner.sensing.echo import EchoSensorModel
from planner.sensing.sound import range_from_echo
from planner.sensing.trilateration import TrilaterationError, check_resolution, sensor_positions, trilaterate
from planner.core.errors import InvalidSetting


class TripletStatus(enum.Enum):
    """What a triplet reading amounts to."""

    NO_ECHO = "no_echo"  # every sensor timed out: the three cones are free up to the span
    PARTIAL = "partial"  # one or two echoes: proximity only
    SATURATED = "saturated"  # three equal ranges: a large surface facing the triplet
    LOCATED = "located"  # P trilaterated
    INVALID = "invalid"  # three echoes that are not geometry: proximity only


@dataclass(frozen=True)
class TripletReading:
    """Echo times of one triplet, as the board reports them.

    Attributes:
        frame: the triplet frame's name on the arm.
        echo_us: reported echo times of A, B, C, us (0 = time-out).
        t: time stamp of the reading, s (0 in quasi-static planning).
    """

    frame: str
    echo_us: tuple[int, int, int]
    t: float = 0.0


@dataclass(frozen=True)
class TripletObservation:
    """One reading interpreted at the frame's placement (world frame, m).

    Attributes:
        frame: triplet frame name.
        status: see :class:`TripletStatus`.
        ranges: measured ranges of A, B, C, m (None for a time-out).
        apexes: (3, 3) world positions of the sensors A, B, C, m.
        axis: (3,) unit viewing direction in the world.
        origin: the triplet origin ``O`` in the world, m.
        p_local, p_world: the obstacle point ``P`` (LOCATED or SATURATED), m.
        reason: why three ranges were rejected (INVALID only).
    """

    frame: str
    status: TripletStatus
    ranges: tuple[float | None, float | None, float | None]
    apexes: np.ndarray
    axis: np.ndarray
    origin: np.ndarray
    placement: pin.SE3
    p_local: np.ndarray | None = None
    p_world: np.ndarray | None = None
    reason: str = ""

    @property
    def distance(self) -> float:
        """``|OP|``, m (inf without ``P``)."""
        return float(np.linalg.norm(self.p_local)) if self.p_local is not None else math.inf

    @property
    def min_range(self) -> float:
        """Smallest measured range, m (inf when nothing echoed)."""
        r = [x for x in self.ranges if x is not None]
        return min(r) if r else math.inf

    @property
    def critical_world(self) -> np.ndarray | None:
        """The paper's critical point ``oMf (P / 2)``, m (None without ``P``)."""
        if self.p_local is None:
            return None
        return np.asarray(self.placement.act(0.5 * self.p_local), dtype=float).copy()


def saturation_tolerance(sensor: EchoSensorModel, tolerance: float | None = None) -> float:
    """Largest spread (m) of three ranges of one flat surface: ``2 resolution + 3 sqrt(2) sigma``.

    ``tolerance`` (m), when given, overrides it (checked by
    :func:`~planner.sensing.trilateration.check_resolution`: finite, >= 0).
    """
    if tolerance is not None:
        return check_resolution(tolerance)
    return 2.0 * sensor.resolution + 3.0 * math.sqrt(2.0) * sensor.noise_std


_CONSTANTS: dict[tuple, tuple] = {}


def _constants(sensor: EchoSensorModel, spacing: float, tolerance: float | None):
    """What :func:`interpret` takes from the sensor model and the spacing, computed once per (sensor, spacing,
    tolerance): ``echo_us -> range`` (m), the sensor positions (3, 3) and the saturation tolerance
    (m). The same numbers as asking the sensor each time (an :class:`EchoSensorModel` validates its
    temperature whenever it is asked for the speed of sound); a sensor model that cannot be a dictionary key,
    or that is not an :class:`EchoSensorModel`, is asked each time."""
    try:
        key = (sensor, float(spacing), tolerance)
        got = _CONSTANTS.get(key)
    except TypeError:  # not hashable
        key, got = None, None
    if got is not None:
        return got
    to_range = sensor.range_from_time
    if type(sensor) is EchoSensorModel:
        c = sensor.speed_of_sound
        to_range = lambda t: range_from_echo(t, c)  # noqa: E731 - EchoSensorModel.range_from_time with c known
    got = (to_range, sensor_positions(spacing), saturation_tolerance(sensor, tolerance))
    if key is not None and type(sensor) is EchoSensorModel:
        if len(_CONSTANTS) > 64:
            _CONSTANTS.clear()
        _CONSTANTS[key] = got
    return got


def interpret(reading: TripletReading, placement: pin.SE3, spacing: float, sensor: EchoSensorModel, *,
              tolerance: float | None = None) -> TripletObservation:
    """Interpret ``reading`` of a triplet with spacing ``spacing`` (m) at world placement ``placement``.

    ``tolerance``: the saturation tolerance, m (default :func:`saturation_tolerance` of ``sensor``).
    """
    try:
        ea, eb, ec = reading.echo_us
    except (TypeError, ValueError):
        raise InvalidSetting(f"a triplet reading has three echo times, got {reading.echo_us!r}") from None
    to_range, positions, tol = _constants(sensor, spacing, tolerance)
    ea, eb, ec = int(ea), int(eb), int(ec)
    ranges = (None if ea <= 0 else to_range(ea), None if eb <= 0 else to_range(eb), None if ec <= 0 else to_range(ec))
    H = placement.homogeneous  # one copy of the placement: R = H[:3, :3], the origin H[:3, 3]
    origin = H[:3, 3]
    apexes = (H[:3, :3] @ positions.T).T + origin
    axis = H[:3, 0]
    echoed = [r for r in ranges if r is not None]
    if not echoed:
        return TripletObservation(reading.frame, TripletStatus.NO_ECHO, ranges, apexes, axis, origin, placement)
    base = dict(frame=reading.frame, ranges=ranges, apexes=apexes, axis=axis, origin=origin, placement=placement)
    if len(echoed) < 3:
        return TripletObservation(status=TripletStatus.PARTIAL, **base)
    ra, rb, rc = ranges  # type: ignore[misc]
    if max(echoed) - min(echoed) <= tol:
        r = (echoed[0] + echoed[1] + echoed[2]) / 3.0  # the mean, summed in order as NumPy's for three
        x = math.sqrt(max(r * r - 2.0 * spacing * spacing, 0.0))  # on the axis, |AP| = |BP| = |CP| = r
        p = np.array([x, 0.0, 0.0])
        return TripletObservation(status=TripletStatus.SATURATED, p_local=p,
                                  p_world=np.asarray(placement.act(p), dtype=float).copy(), **base)
    try:
        p = trilaterate(ra, rb, rc, spacing, span=(sensor.min_range, sensor.max_range))
    except TrilaterationError as exc:
        return TripletObservation(status=TripletStatus.INVALID, reason=exc.reason, **base)
    return TripletObservation(status=TripletStatus.LOCATED, p_local=p,
                              p_world=np.asarray(placement.act(p), dtype=float).copy(), **base)
