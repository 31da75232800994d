"""The boards in real time: one simulated Uno per triplet, paced to the wall clock, answered at once.

:class:`RealTimeBoards` runs one ``echo_sim --live --realtime`` harness
(:class:`planner.world.board.LiveBoard` with ``realtime=True``) per triplet
of an arm. Board time runs with the wall clock (the harness sleeps when it is
ahead and runs flat out when behind); a query (the firmware triggered a
sensor) freezes board time only until it is answered, so one background
thread watches every board's channels with one selector and answers each
query at once with the noise-free range that sensor measures
(:func:`planner.world.echoes.true_range`, the sensor model's cone and
``max_range``; no echo beyond) with the arm at the pose of the latest
:meth:`RealTimeBoards.poll`, among ``world.obstacles_at(t)`` at the current
run time ``t``. Every frame the firmware sends (parsed by the same
:class:`~planner.sensing.arduino.LineClassifier` as a real port's lines) is
stamped with its arrival time on the run's clock and handed out by the next
:meth:`~RealTimeBoards.poll`, as a real serial reader would.

A board that dies (its harness exits or is killed: end of file on its channels, a broken pipe when answered)
or hangs (sends nothing for ``timeout`` s of wall time as of the answerer's latest look at its channels: a
stopped process) is a **board fault**, not an error:
it is recorded (:class:`BoardFault`, :attr:`RealTimeBoards.faults`, ``board_faults`` of
:meth:`~RealTimeBoards.info`), the answerer goes on serving the other boards, and the faulty board's triplet
simply falls silent, which the controller's watchdog (:mod:`planner.sensing.watchdog`) turns into a brake and
a hold. A hung board that speaks again is heard again (its fault keeps the time it resumed).

Run time is ``clock() - t0`` in s (``clock`` default ``time.perf_counter``,
``t0`` given to :meth:`~RealTimeBoards.start` or taken at the first poll).
Kinematics (pinocchio's shared data) run only on the caller's thread, in
:meth:`~RealTimeBoards.poll`; the answerer reads the sensor apexes and axes
computed there, under a lock. The answerer competes for the GIL with the
caller: a caller that computes in Python for long stretches delays answers
(``sys.getswitchinterval()``, 5 ms by default, at worst), which shows in
:meth:`~RealTimeBoards.info` as answer latency and as board lag.
"""

from __future__ import annotations

import math
import os
import selectors
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np

from planner.core.enums import StrEnum
from planner.core.errors import PlannerError, SolverError
from planner.core.validation import positive_real
from planner.sensing.echo import EchoSensorModel, SensorTriplet
from planner.sensing.protocol import format_line
from planner.sensing.readings import TripletReading
from planner.sensing.timing import FirmwareTiming
from planner.world.board import BoardDied, BoardEnded, Frame, LiveBoard, Query, board_frames
from planner.world.echoes import bounding_sphere, true_range

__all__ = ["BoardFault", "BoardFaultKind", "FrameArrival", "RealTimeBoards"]

#: Default wall time a board may stay silent before :meth:`RealTimeBoards.poll` records it as hung, s
#: (a board sends a query at least every 48 ms of board time: a sensor's 38 ms time-out and 10 ms of quiet).
DEFAULT_HANG_S = 2.0
_SELECT_S = 0.05  # longest the answerer sleeps in its selector (a stop request wakes it at once), s
_HISTORY = 1_000_000  # frame arrivals kept for :meth:`RealTimeBoards.arrivals`
_LATENCIES = 100_000  # query-answer latencies kept for the statistics


class FrameArrival(NamedTuple):
    """Frame ``frame`` of board ``board``: its line was complete at board time ``board_t`` (s since the board's
    reset) and arrived at run time ``t`` (s)."""

    board: int
    frame: Frame
    t: float


class BoardFaultKind(StrEnum):
    """How a board failed (each member equals its string value)."""

    #: the harness exited or was killed: end of file on its channels, or a broken pipe when answered
    DEAD = "dead"
    #: the harness sent nothing for the boards' ``timeout`` (s of wall time): a stopped or stuck process
    HUNG = "hung"


@dataclass(frozen=True)
class BoardFault:
    """Board ``board`` (triplet ``frame``, harness ``pid``) failed as ``kind``; times are run time, s.

    Attributes:
        t: when the fault was detected (dead: its end of file or broken pipe was read; hung: the poll that found
            it silent for longer than the timeout), s.
        last_output_t: the board's last output before the fault (a query or a line), s.
        detail: what was seen (the harness's exit and its stderr tail, or how long it was silent).
        resumed_t: a hung board that spoke again: when (None: it never did; a dead board never does), s.
    """

    board: int
    frame: str
    kind: BoardFaultKind
    t: float
    last_output_t: float
    pid: int
    detail: str
    resumed_t: float | None = None

    def as_dict(self) -> dict:
        """The fault as plain values (for ``metrics.json``)."""
        return {"board": self.board, "frame": self.frame, "kind": str(self.kind), "t_s": self.t,
                "last_output_t_s": self.last_output_t, "pid": self.pid, "detail": self.detail,
                "resumed_t_s": self.resumed_t}


class RealTimeBoards:
    """Simulated boards in real time for the triplets ``frames`` of ``arm`` (default: all of them).

    The harnesses start (and load the firmware) at construction and wait; :meth:`start`, or the first
    :meth:`poll`, sets them off together. Always :meth:`close` (or use ``with``).

    Args:
        arm: the arm carrying the triplets (:attr:`robots.arm.Arm.sensor_frames`).
        world: the truth (:class:`planner.world.truth.World`): ``obstacles_at(t)`` for run time ``t`` (s).
        sensor: the sensor model of the answers (cone half-angle, ``max_range``; m).
        frames: the triplet frames on boards, one board each.
        temperature_c: air temperature of the simulated sensors, deg C (the firmware's echo widths).
        latency_us: trigger-to-echo latency of the simulated sensors, us.
        clock: the run's clock, s (monotonic).
        timeout: wall time a board may send nothing before :meth:`poll` records it as hung (a
            :class:`BoardFault`), s.
        time_scale: board time runs at this multiple of the wall clock (default 1: real time; < 1 is slow
            motion, for a machine too slow for real time; run time and frame stamps stay on ``clock``).
        elf, harness: the firmware ELF and the ``echo_sim`` program (defaults: the built ones).

    Raises:
        KeyError: (:class:`~planner.core.errors.UnknownName`) a frame is not a triplet of ``arm``.
        ValueError: (:class:`~planner.core.errors.InvalidSetting`) no frame, or a bad setting.
        FileNotFoundError: the firmware or the harness is not built (``make firmware``).
    """

    #: the boards run on the wall clock (:func:`planner.runs.closed_loop.is_live`): polled at each boundary
    live = True

    def __init__(self, arm, world, sensor: EchoSensorModel, frames: Sequence[str] | None = None, *,
                 temperature_c: float = 20.0, latency_us: float = 200.0,
                 clock: Callable[[], float] = time.perf_counter, timeout: float = DEFAULT_HANG_S,
                 time_scale: float = 1.0, elf: str | Path | None = None,
                 harness: str | Path | None = None) -> None:
        names = board_frames(arm, frames, "RealTimeBoards")
        self.arm, self.world, self.sensor, self.frames = arm, world, sensor, names
        self.temperature_c, self.latency_us = temperature_c, latency_us
        self.timeout = positive_real("timeout", timeout, unit="s")
        self.time_scale = positive_real("time_scale", time_scale)
        self.timing = FirmwareTiming(latency_us=float(latency_us))
        self._clock = clock
        self._triplets = [SensorTriplet.from_arm(arm, f, sensor) for f in names]
        self._lock = threading.Lock()  # guards everything below that both threads touch
        self._pose: tuple[np.ndarray, np.ndarray] | None = None  # (B, 3, 3) apexes, (B, 3) axes, m
        self._inbox: list[TripletReading] = []
        self._history: deque[FrameArrival] = deque(maxlen=_HISTORY)
        self._latency: deque[float] = deque(maxlen=_LATENCIES)  # query read -> answer written, s
        self._per_board = [0] * len(names)
        self._nominal_s = [0.0] * len(names)  # sum of the nominal cycles of the frames received, s
        self._last_seen = [0.0] * len(names)  # run time of each board's latest output, s
        self._paced: list = [None] * len(names)  # (run time it arrived, s; the harness's latest Pacing)
        self._queries = 0
        self._blind = 0  # queries answered "no echo" before any pose was given
        self._error: PlannerError | None = None  # the answerer itself failed (not a board): poll raises it
        self._faults: list[BoardFault] = []
        self._dead: set[int] = set()  # boards that died (never served again)
        self._hung: dict[int, int] = {}  # board -> index in _faults of its open "hung" fault
        self._started_at: list[float] = []  # run time just before each board was told to go, s
        self._looked = 0.0  # run time the answerer last returned from its selector, s
        self._t0: float | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._wake_r = self._wake_w = -1
        self._closed = False
        # the harnesses load the firmware now and wait for the go of start(): the boards set off together
        boards: list[LiveBoard] = []
        try:
            for _ in names:
                boards.append(LiveBoard(temperature_c=temperature_c, latency_us=latency_us, realtime=True,
                                        time_scale=self.time_scale, elf=elf, harness=harness))
        except BaseException:
            for b in boards:
                b.close()
            raise
        self.boards: tuple[LiveBoard, ...] = tuple(boards)

    # -- public ---------------------------------------------------------------
    def start(self, t0_wall: float | None = None, q: np.ndarray | None = None) -> None:
        """Set every board off (board time 0) and start the answerer; run time 0 is ``t0_wall`` on ``clock``
        (default: now).

        ``q``: the arm's configuration (rad) the first queries are answered at; without it, queries before the
        first :meth:`poll` are answered "no echo" (counted as ``queries_before_pose`` in :meth:`info`).

        Raises:
            SolverError: already started, or closed.
        """
        if self._closed:
            raise SolverError("the boards are closed")
        if self._t0 is not None:
            raise SolverError("the boards are already started")
        self._t0 = self._clock() if t0_wall is None else float(t0_wall)
        if q is not None:
            self._set_pose(q)
        for b in self.boards:  # board time 0 of each (the first query comes after the firmware's setup)
            self._started_at.append(self._now())
            b.go()
        self._last_seen = [self._now()] * len(self.boards)
        self._looked = self._now()  # run time the answerer last returned from its selector, s
        self._wake_r, self._wake_w = os.pipe()
        self._thread = threading.Thread(target=self._answer_loop, name="RealTimeBoards answerer", daemon=True)
        self._thread.start()

    def poll(self, t: float, q: np.ndarray) -> list[TripletReading]:
        """The frames arrived by run time ``t`` (s) and not handed out yet, oldest first, each a
        :class:`~planner.sensing.readings.TripletReading` ``(frame, echo_us, t_arrival)`` (``t_arrival``: run
        time, s); a frame that arrived after ``t`` (the caller polls a little after its period boundary ``t``)
        waits for a later poll, so that no reading is stamped after the time it is handed out for. From now on
        queries are answered with the arm at ``q`` (rad). Starts the boards at the first call, with run time
        ``t`` (s) now.

        A board that died or has sent nothing for ``timeout`` s of wall time is not an error here: it is
        recorded as a :class:`BoardFault` (:attr:`faults`) and its triplet falls silent.

        Raises:
            SolverError: the boards are closed, or the answerer itself failed (a defect, not a board's fault).
        """
        if self._closed:
            raise SolverError("the boards are closed")
        if self._t0 is None:
            self.start(self._clock() - float(t), q)
        else:
            self._set_pose(q)
        t = float(t)
        with self._lock:
            error = self._error
            n = 0
            while n < len(self._inbox) and self._inbox[n].t <= t:  # filed in arrival order
                n += 1
            got, self._inbox = self._inbox[:n], self._inbox[n:]
            last = list(self._last_seen)
        if error is not None:
            raise error
        # silent for the timeout as of the answerer's latest look at the channels (an answerer held up, by a
        # compilation or a busy interpreter, is not a hung board)
        now = min(self._now(), self._looked)
        for i, seen in enumerate(last):
            if now - seen > self.timeout:
                with self._lock:
                    if i in self._dead or i in self._hung:
                        continue
                    b = self.boards[i]
                    why = (f"board {i} ({self.frames[i]}, echo_sim pid {b.pid}) sent nothing for {now - seen:.2f} s "
                           f"(timeout {self.timeout:g} s)")
                    self._hung[i] = len(self._faults)
                    self._faults.append(BoardFault(i, self.frames[i], BoardFaultKind.HUNG, now, seen, b.pid, why))
        return got

    @property
    def faults(self) -> tuple[BoardFault, ...]:
        """The board faults so far (dead or hung boards), in the order they were detected."""
        with self._lock:
            return tuple(self._faults)

    def arrivals(self) -> list[FrameArrival]:
        """Every frame received so far (the latest million), in arrival order."""
        with self._lock:
            return list(self._history)

    def info(self) -> dict:
        """What the boards did so far.

        ``elapsed_s``: run time since the start, s; ``frames_per_board``; ``fps_per_board``: frames per second of
        run time since each board started; ``nominal_fps_per_board``: the rate the firmware's own timing
        (:class:`~planner.sensing.timing.FirmwareTiming`, each frame's cycle from its echo times and line
        length) gives for the frames received, frames/s; ``rate_ratio``: the two's ratio (1 in real time; low by
        up to a cycle's share of the run: the cycle in progress); ``realtime_factor``: board time reached over
        ``time_scale`` times the wall time it took, at each board's latest pacing report (1: the board keeps real
        time; below: the machine simulates it slower than real time);
        ``board_time_s``, ``lag_ms``, ``max_lag_ms``, ``max_wait_ms``: each harness's latest pacing report
        (board time reached, s; how far board time is behind the wall clock now and at most, ms; the longest
        wall time a query waited in the harness, ms); ``latency_ms``: ``median``, ``p99``, ``max`` of the
        answerer's latency, a query's control line read to its answer written, ms; ``queries`` answered,
        ``queries_before_pose``; ``reader_bad``: lines the classifiers rejected; ``boards``; ``time_scale``.
        """
        with self._lock:
            per = list(self._per_board)
            nominal = list(self._nominal_s)
            lat = np.asarray(self._latency, float) * 1e3
            queries, blind = self._queries, self._blind
            paced = list(self._paced)
            faults = [f.as_dict() for f in self._faults]
        now = self._now() if self._t0 is not None else 0.0
        fps = [n / (now - s0) if now > s0 else math.nan for n, s0 in zip(per, self._started_at or [now] * len(per))]
        nom = [n / s if s > 0 else math.nan for n, s in zip(per, nominal)]
        pacing = [p[1] if p else None for p in paced]
        starts = self._started_at or [0.0] * len(per)
        factor = [p[1].t / (self.time_scale * (p[0] - s0)) if p and p[0] > s0 else math.nan
                  for p, s0 in zip(paced, starts)]
        return {
            "boards": len(self.frames),
            "time_scale": self.time_scale,
            "elapsed_s": now,
            "frames_per_board": per,
            "fps_per_board": fps,
            "nominal_fps_per_board": nom,
            "rate_ratio": [f / (self.time_scale * n) if n > 0 else math.nan for f, n in zip(fps, nom)],
            "realtime_factor": factor,
            "board_time_s": [p.t if p else math.nan for p in pacing],
            "lag_ms": [p.lag * 1e3 if p else math.nan for p in pacing],
            "max_lag_ms": [p.max_lag * 1e3 if p else math.nan for p in pacing],
            "max_wait_ms": [p.max_wait * 1e3 if p else math.nan for p in pacing],
            "latency_ms": {"median": float(np.median(lat)) if lat.size else math.nan,
                           "p99": float(np.percentile(lat, 99)) if lat.size else math.nan,
                           "max": float(np.max(lat)) if lat.size else math.nan},
            "queries": queries,
            "queries_before_pose": blind,
            "reader_bad": int(sum(b.stats.bad for b in self.boards)),
            "board_faults": faults,
        }

    @property
    def pids(self) -> tuple[int, ...]:
        """Process ids of the harnesses."""
        return tuple(b.pid for b in self.boards)

    def close(self) -> None:
        """Stop the answerer, then every harness (no process left behind); idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._wake_w >= 0:
            try:
                os.write(self._wake_w, b"x")
            except OSError:
                pass
        if self._thread is not None:
            self._thread.join()
        for b in self.boards:
            if b.running:
                os.kill(b.pid, signal.SIGCONT)  # a stopped (hung) harness could not obey SIGTERM
            b.close()
        for fd in (self._wake_r, self._wake_w):
            if fd >= 0:
                os.close(fd)
        self._wake_r = self._wake_w = -1

    def __enter__(self) -> RealTimeBoards:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- machinery ------------------------------------------------------------
    def _now(self) -> float:
        return self._clock() - self._t0  # type: ignore[operator]

    def _set_pose(self, q: np.ndarray) -> None:
        """The sensors' apexes and axes at ``q`` (kinematics on the caller's thread), for the answerer."""
        pl = self.arm.frame_placements(np.asarray(q, float), self.frames)
        apexes = np.stack([tr.positions_world(pl[f]) for tr, f in zip(self._triplets, self.frames)])
        axes = np.stack([np.asarray(pl[f].rotation[:, 0], float) for f in self.frames])
        with self._lock:
            self._pose = (apexes, axes)

    def _measure(self, board: int, sensor_index: int) -> float | None:
        """The range (m) sensor ``sensor_index`` of ``board`` measures now (None: no echo)."""
        with self._lock:
            pose = self._pose
            if pose is None:
                self._blind += 1
        if pose is None:
            return None
        apexes, axes = pose
        obstacles = self.world.obstacles_at(self._now())
        r = true_range(obstacles, apexes[board][sensor_index], axes[board], self.sensor,
                       [bounding_sphere(o) for o in obstacles])
        return r if math.isfinite(r) and r <= self.sensor.max_range else None

    def _answer_loop(self) -> None:
        """The answerer thread: feed every readable channel, answer each query at once, file every frame; a board
        that dies is recorded (:meth:`_died`) and no longer watched, the others are served on."""
        sel = selectors.DefaultSelector()
        try:
            sel.register(self._wake_r, selectors.EVENT_READ, None)
            for i, b in enumerate(self.boards):
                for fd in b.channels:
                    sel.register(fd, selectors.EVENT_READ, i)
            while not self._stop.is_set():
                ready = sel.select(_SELECT_S)
                self._looked = self._now()  # (a float store: atomic)
                for key, _ in ready:
                    if key.data is None or self._stop.is_set():
                        continue
                    i, b = key.data, self.boards[key.data]
                    if i in self._dead:
                        continue
                    t_read = self._clock()
                    try:
                        self._serve(i, b, key.fd, t_read)
                        while not b.channels and not self._stop.is_set():  # both at end of file: the harness is gone
                            self._serve(i, b, None, t_read)  # what is left, then how it ended (raised)
                    except BoardDied as exc:
                        self._died(i, exc)
                    gone = () if i in self._dead else b.channels
                    for fd in set(sel.get_map()) - set(gone) - {self._wake_r}:
                        if sel.get_key(fd).data == i:
                            sel.unregister(fd)  # end of file on it, or its board died
        except PlannerError as exc:
            with self._lock:
                self._error = exc
        except Exception as exc:  # the caller must hear of it: poll raises it
            with self._lock:
                self._error = SolverError(f"the boards' answerer failed: {exc!r}")
        finally:
            sel.close()

    def _died(self, i: int, exc: BoardDied) -> None:
        """Board ``i`` died (``exc`` says how): recorded as a :class:`BoardFault`; it is not served again."""
        b = self.boards[i]
        with self._lock:
            self._dead.add(i)
            self._hung.pop(i, None)
            self._faults.append(BoardFault(i, self.frames[i], BoardFaultKind.DEAD, self._now(), self._last_seen[i],
                                           b.pid, str(exc)))

    def _serve(self, i: int, b: LiveBoard, fd: int | None, t_read: float) -> None:
        """Read ``fd`` of board ``i`` (ready; None: read nothing), answer its query if it asks one, file its frames.

        Raises:
            BoardDied: the board's harness died or ended (how, and its stderr tail, in the message).
        """
        try:
            events = b.feed(fd)
            while events:
                for ev in events:
                    if isinstance(ev, Frame):
                        self._file(i, ev)
                q = events[-1]
                if not isinstance(q, Query):
                    break
                b.answer(self._measure(i, q.sensor))
                done = self._clock()
                with self._lock:
                    self._latency.append(done - t_read)
                    self._queries += 1
                events = b.feed()
        except BoardEnded as exc:
            if not self._stop.is_set():
                raise BoardDied(f"board {i} ({self.frames[i]}) ended while running: {exc}; "
                                f"stderr: {b.stderr_tail() or '(empty)'}") from None
        with self._lock:
            self._last_seen[i] = t_read - self._t0  # type: ignore[operator]
            k = self._hung.pop(i, None)
            if k is not None:  # a hung board speaks again
                self._faults[k] = replace(self._faults[k], resumed_t=self._last_seen[i])
            if b.pacing is not None and (self._paced[i] is None or self._paced[i][1] is not b.pacing):
                self._paced[i] = (t_read - self._t0, b.pacing)  # type: ignore[operator]

    def _file(self, i: int, fr: Frame) -> None:
        """Frame ``fr`` of board ``i`` has arrived now: for the next poll, the history and the statistics."""
        t = self._now()
        rd = TripletReading(self.frames[i], tuple(fr.reading.echo_us), t)
        cycle_us = sum(self.timing.sensor_us(us) for us in fr.reading.echo_us)
        cycle_us += len(format_line(fr.reading)) * 10 / self.timing.baud * 1e6
        with self._lock:
            self._inbox.append(rd)
            self._history.append(FrameArrival(i, fr, t))
            self._per_board[i] += 1
            self._nominal_s[i] += cycle_us * 1e-6
