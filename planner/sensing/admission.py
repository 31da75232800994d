"""Readings checked at the door: what a loop lets into its sensing, and why it turns the rest away.

A :class:`ReadingGate` stands between whatever delivers triplet readings (a serial port, simulated boards, a
simulator, a user's own code) and the sensing pipeline. :meth:`ReadingGate.check` never raises, whatever it is
given; a reading is **admitted** when

* it is a :class:`~planner.sensing.readings.TripletReading` (or has its three fields) naming a triplet frame
  the gate knows (``UNKNOWN_TRIPLET`` otherwise);
* its echo times are three real numbers (``MALFORMED``: not three, or not numbers, booleans included), finite
  (``NON_FINITE_ECHO``), not negative (``NEGATIVE_ECHO``) and not longer than the firmware's echo time-out
  ``timeout_us`` (``ECHO_OUT_OF_SPAN``: no sensor of this board can report it), each rounded to a whole us;
* its time stamp ``t`` (s, the loop's clock) is finite (``NON_FINITE_TIME``), not later than ``now +
  future_tolerance_s`` (``FROM_THE_FUTURE``) and not earlier than ``now - horizon_s`` (``TOO_OLD``: older
  than the loop's memory of its own poses, so nobody can say where the triplet was when it fired).

Two normalisations keep a plausible reading and stay on the safe side:

* an echo time below the sensor's minimum range ``min_range`` (an HC-SR04 reports a short pulse when
  something is very near) is raised to the echo time of ``min_range``: the obstacle is then taken *at* the
  nearest distance the sensor can tell, never farther than it was (unless ``raise_short=False``: the echo is
  kept as measured, nearer still, which the sensed model takes as an obstacle nearer than ``min_range``: the
  reactive controller's choice, the safe side whatever the sensor);
* an echo time beyond ``max_range`` but within the time-out is a time-out (0): the cone is free up to the
  span, which is all the sensed model takes from a time-out.

Echo time ``t`` (us) and range ``r`` (m) are related by ``r = c t / 2`` with ``c`` the speed of sound of the
sensor model (:func:`planner.sensing.sound.range_from_echo`).
"""

from __future__ import annotations

import enum
import math
import numbers
from collections import Counter
from collections.abc import Collection, Iterable
from dataclasses import dataclass

from planner.core.errors import InvalidSetting
from planner.sensing.echo import EchoSensorModel
from planner.sensing.readings import TripletReading
from planner.sensing.sound import echo_from_range


class RejectReason(str, enum.Enum):
    """Why a reading was turned away (module docstring)."""

    UNKNOWN_TRIPLET = "unknown_triplet"
    MALFORMED = "malformed"
    NON_FINITE_ECHO = "non_finite_echo"
    NEGATIVE_ECHO = "negative_echo"
    ECHO_OUT_OF_SPAN = "echo_out_of_span"
    NON_FINITE_TIME = "non_finite_time"
    FROM_THE_FUTURE = "from_the_future"
    TOO_OLD = "too_old"


@dataclass(frozen=True)
class Admission:
    """The gate's answer for one reading.

    Attributes:
        reading: the reading as admitted (echo times whole us, normalised), or None when rejected.
        reason: why it was rejected (None when admitted).
        detail: one line saying what was wrong ("" when admitted).
    """

    reading: TripletReading | None
    reason: RejectReason | None = None
    detail: str = ""

    @property
    def admitted(self) -> bool:
        return self.reason is None


class ReadingGate:
    """The checks of the module docstring for one arm's triplets and one sensor model.

    Args:
        frames: the triplet frames readings may name.
        sensor: the sensor model (its span, time-out and speed of sound).
        horizon_s: readings older than ``now - horizon_s`` are too old, s.
        future_tolerance_s: readings later than ``now + future_tolerance_s`` are from the future, s (a clock
            that rounds may stamp a reading a little ahead).
        raise_short: raise an echo time below ``min_range``'s to it (module docstring; False: keep it).
    """

    def __init__(self, frames: Collection[str], sensor: EchoSensorModel | None = None, *, horizon_s: float,
                 future_tolerance_s: float = 1e-3, raise_short: bool = True):
        self.frames = frozenset(frames)
        self.sensor = sensor or EchoSensorModel()
        if not (isinstance(horizon_s, numbers.Real) and math.isfinite(horizon_s) and horizon_s > 0):
            raise InvalidSetting(f"horizon_s must be a positive number of seconds, got {horizon_s!r}")
        if not (isinstance(future_tolerance_s, numbers.Real) and math.isfinite(future_tolerance_s)
                and future_tolerance_s >= 0):
            raise InvalidSetting(f"future_tolerance_s must be >= 0 s, got {future_tolerance_s!r}")
        self.horizon_s, self.future_tolerance_s = float(horizon_s), float(future_tolerance_s)
        self.raise_short = bool(raise_short)
        c = self.sensor.speed_of_sound
        self.min_echo_us = int(math.ceil(echo_from_range(self.sensor.min_range, c)))
        self.max_echo_us = int(math.floor(echo_from_range(self.sensor.max_range, c)))
        self.timeout_us = int(self.sensor.timeout_us)
        #: readings rejected since the gate was made (or :meth:`reset`), by reason
        self.rejected: Counter[RejectReason] = Counter()

    def reset(self) -> None:
        """Forget the counts."""
        self.rejected.clear()

    def check(self, reading: object, now: float) -> Admission:
        """The admission of one reading at loop time ``now`` (s); never raises, counts a rejection."""
        a = self._check(reading, float(now))
        if a.reason is not None:
            self.rejected[a.reason] += 1
        return a

    def admit(self, readings: Iterable[object], now: float) -> tuple[list[TripletReading], Counter[RejectReason]]:
        """The admitted readings of ``readings`` (in order) and this call's rejections by reason."""
        ok: list[TripletReading] = []
        bad: Counter[RejectReason] = Counter()
        try:
            items = list(readings)
        except TypeError:
            items = [readings]  # not even a collection: one malformed reading
        for r in items:
            a = self.check(r, now)
            if a.reading is not None:
                ok.append(a.reading)
            else:
                bad[a.reason] += 1
        return ok, bad

    # ------------------------------------------------------------------ the checks
    def _check(self, r: object, now: float) -> Admission:
        if type(r) is TripletReading:  # the usual reading (whole us, a float time) admitted without the ABC checks
            echo, t = r.echo_us, r.t
            if type(echo) is tuple and len(echo) == 3 and type(t) is float and r.frame in self.frames and \
                    now - self.horizon_s <= t <= now + self.future_tolerance_s:
                a, b, c = echo
                if type(a) is int and type(b) is int and type(c) is int and \
                        0 <= a <= self.timeout_us and 0 <= b <= self.timeout_us and 0 <= c <= self.timeout_us:
                    low = self.min_echo_us if self.raise_short else 1
                    norm = tuple(0 if v == 0 or v > self.max_echo_us else max(v, low) for v in echo)
                    return Admission(r if norm == echo else TripletReading(r.frame, norm, t))
        frame, echo, t = (getattr(r, k, None) for k in ("frame", "echo_us", "t"))
        if not isinstance(frame, str) or frame not in self.frames:
            return Admission(None, RejectReason.UNKNOWN_TRIPLET, f"names {frame!r}, not a triplet frame of the arm")
        try:
            values = tuple(echo)
        except TypeError:
            return Admission(None, RejectReason.MALFORMED, f"echo times {echo!r} are not three numbers")
        if len(values) != 3 or not all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in values):
            return Admission(None, RejectReason.MALFORMED, f"echo times {echo!r} are not three numbers")
        if not all(math.isfinite(float(v)) for v in values):
            return Admission(None, RejectReason.NON_FINITE_ECHO, f"echo times {values!r} are not all finite")
        if any(float(v) < 0 for v in values):
            return Admission(None, RejectReason.NEGATIVE_ECHO, f"echo times {values!r}: a negative time")
        us = [int(round(float(v))) for v in values]
        if any(v > self.timeout_us for v in us):
            return Admission(None, RejectReason.ECHO_OUT_OF_SPAN,
                             f"echo times {values!r}: longer than the {self.timeout_us} us time-out")
        if not (isinstance(t, numbers.Real) and not isinstance(t, bool) and math.isfinite(float(t))):
            return Admission(None, RejectReason.NON_FINITE_TIME, f"time stamp {t!r} is not a finite time in s")
        t = float(t)
        if t > now + self.future_tolerance_s:
            return Admission(None, RejectReason.FROM_THE_FUTURE, f"stamped {t:.6g} s, after now ({now:.6g} s)")
        if t < now - self.horizon_s:
            return Admission(None, RejectReason.TOO_OLD,
                             f"stamped {t:.6g} s, more than {self.horizon_s:g} s before now ({now:.6g} s)")
        # only an echo time of exactly 0 is a time-out: a short one that rounds to 0 us is an echo (1 us at least)
        low = self.min_echo_us if self.raise_short else 1
        norm = tuple(0 if float(o) == 0 or v > self.max_echo_us else max(v, low) for o, v in zip(values, us))
        return Admission(TripletReading(frame, norm, t))


__all__ = ["Admission", "ReadingGate", "RejectReason"]
