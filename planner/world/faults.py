"""Fault injectors: the world misbehaving on purpose, around what the closed loops already take.

Each injector wraps one thing :func:`planner.runs.closed_loop.simulate` is given and changes nothing else; the
controller is never told (it meets the fault as it would meet the real one):

* :class:`FaultyReadings`: a source of readings (``poll(t, q)``) whose readings stamped within a time window
  are dropped or corrupted (:class:`ReadingFault`: dropped, a NaN, an inf or a negative echo time, a
  two-value triplet), for some triplets or for all;
* :class:`StepGap`: a gap between two control steps (``simulate(..., gaps=...)``): the loop is not run for
  ``length`` s; the drive follows the last command's trajectory unsupervised meanwhile and nobody reads the
  sensors (the source's :meth:`skip`, when it has one: the lines sent in the gap are lost);
* :class:`BumpedPlant`: perfect tracking, but the arm is knocked ``delta`` rad on one joint at one time (the
  measured configuration jumps; from there on the arm follows its commands again);
* :class:`BoardSabotage`: real-time boards (:class:`planner.world.realtime_boards.RealTimeBoards`) one of whose
  harness processes is killed (``SIGKILL``: a dead board) or stopped (``SIGSTOP``: a hung board) at a run time.

Every injector records what it did (:attr:`injected`, :class:`Injected` rows). Times are the loop's clock, s;
angles rad; echo times us.
"""

from __future__ import annotations

import math
import os
import signal
from collections.abc import Collection, Sequence
from dataclasses import dataclass

import numpy as np

from planner.core.enums import StrEnum
from planner.core.errors import InvalidSetting, UnknownName
from planner.core.validation import non_negative_real, positive_real
from planner.sensing.readings import TripletReading
from planner.world.plant import PerfectPlant, PlantState

__all__ = ["BoardFailure", "BoardSabotage", "BumpedPlant", "FaultyReadings", "Injected", "ReadingFault", "StepGap",
           "skip_source"]


@dataclass(frozen=True)
class Injected:
    """One fault an injector applied: ``kind`` (its name), at loop time ``t`` (s), ``detail`` for people."""

    kind: str
    t: float
    detail: str

    def as_dict(self) -> dict:
        return {"kind": self.kind, "t_s": self.t, "detail": self.detail}


class ReadingFault(StrEnum):
    """What :class:`FaultyReadings` does to a reading in its window (each member equals its string value)."""

    #: the reading never arrives (a silent triplet, a cut cable)
    DROP = "drop"
    #: its first echo time is NaN
    NAN = "nan"
    #: its first echo time is +inf
    INF = "inf"
    #: its first echo time is negative (minus the measured one, less 1 us)
    NEGATIVE = "negative"
    #: its last echo time is lost: a two-value triplet
    SHORT = "short"


def _corrupt(r: TripletReading, fault: ReadingFault) -> TripletReading | None:
    e = tuple(r.echo_us)
    if fault is ReadingFault.DROP:
        return None
    if fault is ReadingFault.SHORT:
        return TripletReading(r.frame, e[:-1], r.t)
    first = {ReadingFault.NAN: math.nan, ReadingFault.INF: math.inf,
             ReadingFault.NEGATIVE: -abs(float(e[0])) - 1.0}[fault]
    return TripletReading(r.frame, (first, *e[1:]), r.t)


def skip_source(source, t: float) -> None:
    """Nobody read ``source`` until loop time ``t`` (s): its :meth:`skip` if it has one (what it would have
    delivered by ``t`` is lost), else nothing (it delivers that at its next poll)."""
    skip = getattr(source, "skip", None)
    if skip is not None:
        skip(t)


class FaultyReadings:
    """A source of readings whose readings stamped in ``[start, start + duration)`` (s) are ``fault``-ed.

    Args:
        source: any source with ``poll(t, q) -> list[TripletReading]`` (:class:`planner.world.echoes.TimedEchoSimulator`,
            real-time boards, ...).
        fault: what happens to them (:class:`ReadingFault`).
        start, duration: the window, s (loop time of the readings' stamps).
        frames: the triplets affected (None: every triplet).

    ``start``, ``skip`` and ``frames`` are passed on to ``source`` (when it has them).
    """

    def __init__(self, source, fault: ReadingFault | str, start: float, duration: float,
                 frames: Collection[str] | None = None):
        try:
            self.fault = ReadingFault(fault)
        except ValueError:
            raise UnknownName(f"reading fault must be one of {', '.join(ReadingFault)}, got {fault!r}") from None
        self.source = source
        self.start_s = non_negative_real("start", start, unit="s")
        self.duration = positive_real("duration", duration, unit="s")
        self.affected = None if frames is None else frozenset(frames)
        #: the readings faulted so far
        self.n_faulted = 0
        self.injected: list[Injected] = []

    @property
    def frames(self) -> tuple[str, ...]:
        return tuple(getattr(self.source, "frames", ()))

    def start(self, now) -> None:
        start = getattr(self.source, "start", None)
        if start is not None:
            start(now)

    def skip(self, t: float) -> None:
        skip_source(self.source, t)

    @property
    def exhausted(self) -> bool:
        return bool(getattr(self.source, "exhausted", False))

    def poll(self, t: float, q: np.ndarray) -> list:
        out = []
        for r in self.source.poll(t, q):
            if self.start_s <= r.t < self.start_s + self.duration and (self.affected is None or r.frame in self.affected):
                if not self.injected:
                    who = "every triplet" if self.affected is None else ", ".join(sorted(self.affected))
                    self.injected.append(Injected(f"readings_{self.fault}", r.t,
                                                  f"{self.fault} readings of {who} from {self.start_s:g} s for "
                                                  f"{self.duration:g} s"))
                self.n_faulted += 1
                r = _corrupt(r, self.fault)
                if r is None:
                    continue
            out.append(r)
        return out


@dataclass(frozen=True)
class StepGap:
    """A gap between two control steps: the first step due at or after ``at`` (s) comes ``length`` s late (> 0)
    and the loop runs on from there (:func:`planner.runs.closed_loop.simulate`, lock-step)."""

    at: float
    length: float

    def __post_init__(self):
        if not (isinstance(self.at, (int, float)) and math.isfinite(self.at) and self.at >= 0):
            raise InvalidSetting(f"a gap's time must be a finite number of s >= 0, got {self.at!r}")
        positive_real("length", self.length, unit="s")


class BumpedPlant:
    """Perfect tracking (:class:`planner.world.plant.PerfectPlant`) but for one knock: at the first
    :meth:`advance` at or after ``at`` (s), joint ``joint`` is ``delta`` rad off its reference (clipped to the
    joint's limits); the arm is at rest relative to that displacement, and from the next advance on it is on its
    reference again (which, if the controller took the measured state in, starts from where the knock left it).

    A plant for ``simulate(..., plant=...)``: ``reset(q0, t0)``, ``advance(t, reference) -> PlantState``.
    """

    name = "bumped"

    def __init__(self, arm, at: float, joint: int, delta: float):
        if not (isinstance(joint, (int, np.integer)) and 0 <= joint < arm.nq):
            raise InvalidSetting(f"joint must be an index in 0..{arm.nq - 1}, got {joint!r}")
        if not (isinstance(delta, (int, float)) and math.isfinite(delta)):
            raise InvalidSetting(f"delta must be a finite angle in rad, got {delta!r}")
        self.arm, self.joint, self.delta = arm, int(joint), float(delta)
        self.at = non_negative_real("at", at, unit="s")
        self._perfect = PerfectPlant(arm)
        self.injected: list[Injected] = []

    def reset(self, q0: np.ndarray, t0: float = 0.0) -> PlantState:
        self.injected.clear()
        return self._perfect.reset(q0, t0)

    def advance(self, t: float, reference) -> PlantState:
        st = self._perfect.advance(t, reference)
        if self.injected or t < self.at:
            return st
        q = st.q.copy()
        lim = self.arm.limits
        q[self.joint] = float(np.clip(q[self.joint] + self.delta, lim.lower[self.joint], lim.upper[self.joint]))
        self.injected.append(Injected("tracking_bump", float(t), f"joint {self.joint} knocked "
                                      f"{q[self.joint] - st.q[self.joint]:+.3f} rad off its reference"))
        return PlantState(st.t, q, st.dq, st.tau, st.q_ref, ddq=st.ddq)


class BoardFailure(StrEnum):
    """How :class:`BoardSabotage` fails a board (each member equals its string value)."""

    #: ``SIGKILL``: the harness dies (end of file on its channels)
    KILL = "kill"
    #: ``SIGSTOP``: the harness stops (it sends nothing; ``SIGCONT`` when the boards close)
    STOP = "stop"


class BoardSabotage:
    """Real-time boards (:class:`planner.world.realtime_boards.RealTimeBoards`) as a source of readings, with board
    ``board``'s harness killed or stopped (``failure``, :class:`BoardFailure`) at the first poll at or after run
    time ``at`` (s). Everything else is the boards' (their ``poll``, ``faults``, ``info``)."""

    def __init__(self, boards, failure: BoardFailure | str, at: float, board: int = 0):
        try:
            self.failure = BoardFailure(failure)
        except ValueError:
            raise UnknownName(f"board failure must be one of {', '.join(BoardFailure)}, got {failure!r}") from None
        if not (isinstance(board, (int, np.integer)) and 0 <= board < len(boards.boards)):
            raise InvalidSetting(f"board must be an index in 0..{len(boards.boards) - 1}, got {board!r}")
        self.boards, self.board = boards, int(board)
        self.at = non_negative_real("at", at, unit="s")
        self.injected: list[Injected] = []

    @property
    def frames(self) -> Sequence[str]:
        return self.boards.frames

    def poll(self, t: float, q: np.ndarray) -> list:
        if not self.injected and t >= self.at:
            pid = self.boards.pids[self.board]
            os.kill(pid, signal.SIGKILL if self.failure is BoardFailure.KILL else signal.SIGSTOP)
            self.injected.append(Injected(f"board_{self.failure}", float(t),
                                          f"board {self.board} ({self.boards.frames[self.board]}, pid {pid}) "
                                          f"sent {'SIGKILL' if self.failure is BoardFailure.KILL else 'SIGSTOP'}"))
        return self.boards.poll(t, q)
