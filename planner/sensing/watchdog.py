"""A watchdog per triplet: which triplets have gone silent.

Every triplet's board sends one line per cycle; the longest cycle is the firmware's worst case
(:attr:`planner.sensing.timing.FirmwareTiming.worst_cycle_s`: three sensors timing out and the line, about
0.15 s). A triplet not heard for ``missed_cycles`` of those cycles (default 3) is **silent**: its cone is
unknown, whatever the sensed model last held there, until it is heard again. A dead or hung board, a cut cable
and a reader that stopped are all the same event to the loop.

Times are the loop's clock, s. A triplet never heard is counted from :meth:`TripletWatchdog.start` (the start
of the run): a board that never speaks is silent after the same grace as one that stops.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Collection, Iterable

from planner.core.errors import InvalidSetting, UnknownName
from planner.sensing.timing import FirmwareTiming


class TripletWatchdog:
    """Last time each triplet was heard, and which are silent.

    Args:
        frames: the triplet frames watched.
        timing: the board's :class:`FirmwareTiming` (its worst cycle sets the expected period).
        missed_cycles: cycles without a reading after which a triplet is silent (> 0).
    """

    def __init__(self, frames: Collection[str], timing: FirmwareTiming | None = None, *, missed_cycles: float = 3.0):
        if not (isinstance(missed_cycles, numbers.Real) and math.isfinite(missed_cycles) and missed_cycles > 0):
            raise InvalidSetting(f"missed_cycles must be a positive number, got {missed_cycles!r}")
        self.frames = tuple(frames)
        self.timing = timing or FirmwareTiming()
        #: a triplet not heard for this long is silent, s
        self.timeout_s = float(missed_cycles) * self.timing.worst_cycle_s
        self._last: dict[str, float] = {}
        self._t0: float | None = None

    def start(self, t: float) -> None:
        """The run starts at ``t`` (s): triplets never heard are counted from here."""
        self._t0 = float(t)
        self._last.clear()

    def heard(self, frames: Iterable[str], t: float) -> None:
        """Triplets ``frames`` delivered a reading (admitted or not: the board is alive) at loop time ``t``, s."""
        if self._t0 is None:
            self.start(t)
        for f in frames:
            if f not in self.frames:
                raise UnknownName(f"{f!r} is not a watched triplet frame")
            self._last[f] = max(self._last.get(f, -math.inf), float(t))

    def last_heard(self, frame: str) -> float | None:
        """When ``frame`` was last heard, s (None: never)."""
        return self._last.get(frame)

    def silent(self, now: float) -> tuple[str, ...]:
        """The triplets not heard for more than ``timeout_s`` at ``now`` (s), in frame order."""
        if self._t0 is None:
            self.start(now)
        limit = float(now) - self.timeout_s
        return tuple(f for f in self.frames if self._last.get(f, self._t0) < limit)


__all__ = ["TripletWatchdog"]
