"""Hardware in the loop: the firmware on the simulated board, every echo asked of the caller.

:class:`LiveBoard` runs ``firmware/sim/build/echo_sim --live`` on the
unmodified firmware ELF (``make -C firmware all`` builds both). For every
trigger of sensor ``i`` the board stops and hands out a :class:`Query`; the
caller answers with the distance that sensor measures *now*
(:meth:`LiveBoard.answer`) and the firmware times the echo exactly as on a
real Uno. Every line the firmware sends comes out as a :class:`Frame`,
parsed by the same :class:`~planner.sensing.arduino.LineClassifier` as a
real port's lines (malformed lines are counted in :attr:`LiveBoard.stats`,
never raised).

Times are **board time**, seconds of simulated time since the board's
reset: a query's ``t`` is the end of the trigger pulse, a frame's ``t`` the
moment the last byte of its line left the UART. Simulated time stands still
while a query waits for its answer (lock-step), so the result does not
depend on how fast the caller or the machine is.

:class:`LiveBoards` runs several boards (one per sensor triplet of an arm)
and hands out the events of all of them in board-time order, which makes a
co-simulation deterministic.

The control channel (see ``firmware/README.md``, "Live mode") is a pair of
pipes: the harness writes ``Q <sensor> <t_us>`` and ``L <t_us>`` lines, and
reads ``A <metres>`` or ``A -``; the UART bytes come on the harness's stdout.

With ``realtime=True`` the harness paces board time to the wall clock instead
(``--realtime``, the README's "Real time"): a query then freezes board time
only for as long as its answer takes, and :attr:`LiveBoard.pacing` holds the
harness's latest lag report. :meth:`LiveBoard.feed` reads without blocking,
for a caller that watches many boards' :attr:`LiveBoard.channels` with one
selector (:mod:`planner.world.realtime_boards`).
"""

from __future__ import annotations

import os
import select
import subprocess
import tempfile
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from planner.sensing.arduino import LineClassifier, ReaderStats
from planner.sensing.sound import check_temperature
from planner.sensing.protocol import MAX_LINE_LENGTH, N_SENSORS, EchoReading
from planner.core.validation import non_negative_real, positive_int, positive_real
from planner.core.errors import InvalidSetting, MissingFile, PlannerError, SolverError, UnknownName

__all__ = [
    "FIRMWARE_ELF",
    "board_frames",
    "hil_frames",
    "HARNESS",
    "BoardDied",
    "BoardEnded",
    "BoardTimeout",
    "BoardEvent",
    "Frame",
    "LiveBoard",
    "LiveBoards",
    "Pacing",
    "Query",
]

REPO = Path(__file__).resolve().parents[2]
#: The firmware ELF built by ``make -C firmware firmware`` (arduino-mk, ``OBJDIR=build-uno``).
FIRMWARE_ELF = REPO / "firmware" / "build-uno" / "echo_triplet.elf"
#: The simavr harness built by ``make -C firmware sim``.
HARNESS = REPO / "firmware" / "sim" / "build" / "echo_sim"

#: Default wall-clock time :meth:`LiveBoard.next_event` waits, s.
DEFAULT_TIMEOUT = 10.0
#: Bytes of the harness's stderr quoted when it dies.
STDERR_TAIL = 2000
_EXIT_WAIT_S = 5.0  # wall time the harness gets to exit after its channel closed or SIGTERM, s


def board_frames(arm, frames, who: str) -> tuple[str, ...]:
    """The triplet frames ``frames`` of ``arm`` put on boards (None: all of the arm's), checked: at least one,
    each a triplet frame of the arm (``who`` names the caller in the errors)."""
    names = tuple(frames if frames is not None else arm.sensor_frames)
    if not names:
        raise InvalidSetting(f"{who} needs at least one triplet frame")
    for f in names:
        if f not in arm.sensor_frames:
            raise UnknownName(f"{f!r} is not a triplet frame of {arm.name}")
    return names


def hil_frames(arm, n: int, direction: str = "left") -> list[str]:
    """``n`` triplet frames of ``arm`` for boards in the loop: those looking ``direction`` (all, when none does),
    nearest the chain's middle, in chain order (link, then offset along it)."""
    frames = [f for f, t in arm.sensor_frames.items() if t.direction == direction] or list(arm.sensor_frames)
    mid = 0.5 * (arm.nv - 1)
    frames.sort(key=lambda f: abs(arm.sensor_frames[f].link - mid - 0.5))
    return sorted(frames[:n], key=lambda f: (arm.sensor_frames[f].link, arm.sensor_frames[f].offset))


@dataclass(frozen=True)
class Query:
    """Sensor ``sensor`` (0, 1, 2 = A, B, C) was triggered: its trigger pulse ended at board time ``t`` (s).

    The board waits until the query is answered (:meth:`LiveBoard.answer`).
    """

    sensor: int
    t: float


@dataclass(frozen=True)
class Frame:
    """A valid line of the firmware: ``reading``, complete (last byte sent) at board time ``t`` (s)."""

    reading: EchoReading
    t: float


class Pacing(NamedTuple):
    """A real-time harness's report (its ``T`` line): at board time ``t`` (s), board time was ``lag`` s behind
    the paced wall clock (``max_lag`` the largest so far, s of board time); the longest wall time a query
    waited for its answer so far was ``max_wait`` s."""

    t: float
    lag: float
    max_lag: float
    max_wait: float


class BoardEvent(NamedTuple):
    """An event of :class:`LiveBoards`: ``event`` came from board number ``board``."""

    board: int
    event: Query | Frame


class BoardEnded(PlannerError, EOFError):
    """The board stopped normally (its ``seconds`` limit) and all its events have been handed out."""


class BoardDied(SolverError):
    """The simulated board's harness died or sent what it never sends (a ``RuntimeError``)."""


class BoardTimeout(PlannerError, TimeoutError):
    """The simulated board sent nothing within the wall-clock timeout (it stays usable)."""


def _until_ended(next_event: Callable[[float | None], object], timeout: float | None) -> Iterator:
    """``next_event(timeout)`` again and again until the board (or every board) has ended."""
    while True:
        try:
            yield next_event(timeout)
        except BoardEnded:
            return


def _check_paths(elf: str | Path | None, harness: str | Path | None) -> tuple[Path, Path]:
    elf_p = FIRMWARE_ELF if elf is None else Path(elf)
    harness_p = HARNESS if harness is None else Path(harness)
    if not harness_p.is_file():
        raise MissingFile(f"simulated board {harness_p} not found: build it with `make -C firmware sim`")
    if not elf_p.is_file():
        raise MissingFile(
            f"firmware {elf_p} not found: build it with `make -C firmware firmware` "
            "(`make -C firmware all` builds the firmware and `make -C firmware sim` the simulated board)"
        )
    return elf_p, harness_p


class LiveBoard:
    """One simulated echo-triplet board in live mode (a context manager).

    Args:
        temperature_c: air temperature of the simulated sensors, deg C (sets
            the speed of sound ``c = 331.3 + 0.606 T`` m/s of the echo widths).
        latency_us: time from the end of a trigger pulse to the rise of its
            echo, us (the harness's ``--latency-us``; it adds to the cycle,
            not to the measured width).
        seconds: stop the board after this much board time, s (``None``: run
            until closed). Once stopped, :meth:`next_event` hands out what is
            left, then raises :class:`BoardEnded`.
        elf: the firmware ELF (default :data:`FIRMWARE_ELF`).
        harness: the ``echo_sim`` program (default :data:`HARNESS`).
        realtime: pace board time to the wall clock (``--realtime``) instead of lock-step; the board
            starts (its reset, board time 0) at :meth:`go`.
        time_scale: with ``realtime``, board time runs at this multiple of the wall clock (< 1: slow motion).

    Raises:
        FileNotFoundError: the ELF or the harness is not built.
        planner.core.validation.InvalidSetting: a bad option (a ``ValueError``).
    """

    def __init__(
        self,
        *,
        temperature_c: float = 20.0,
        latency_us: float = 200.0,
        seconds: float | None = None,
        elf: str | Path | None = None,
        harness: str | Path | None = None,
        realtime: bool = False,
        time_scale: float = 1.0,
    ) -> None:
        self.temperature_c = check_temperature(temperature_c)
        self.realtime = bool(realtime)
        self.time_scale = positive_real("time_scale", time_scale)
        if self.time_scale != 1.0 and not self.realtime:
            raise InvalidSetting("time_scale needs realtime=True")
        #: the harness's latest pacing report (``realtime`` only; None before the first)
        self.pacing: Pacing | None = None
        self.latency_us = non_negative_real("latency_us", latency_us, unit="us")
        self.seconds = None if seconds is None else positive_real("seconds", seconds, unit="s")
        self.elf, self.harness = _check_paths(elf, harness)
        self._classifier = LineClassifier()
        self._n_queries = 0
        self._events: deque[Query | Frame] = deque()
        self._ctl_buf = bytearray()  # control lines from the harness, not yet processed
        self._uart_buf = bytearray()  # UART bytes whose line has not been reported sent yet
        self._blocked: Query | None = None  # the query the board waits on
        self._handed: Query | None = None  # ... once next_event has handed it out
        self._ctl_eof = False
        self._uart_eof = False
        self._finished = False  # the harness has exited and its output is consumed
        self._error: BoardDied | None = None
        self._closed = False
        self._gone = False  # a realtime board was told to go

        to_sim_r, to_sim_w = os.pipe()
        from_sim_r, from_sim_w = os.pipe()
        self._stderr = tempfile.TemporaryFile()
        cmd = [
            str(self.harness),
            "--live", f"{to_sim_r},{from_sim_w}",
            "--temp", repr(self.temperature_c),
            "--latency-us", repr(self.latency_us),
        ]
        if self.seconds is not None:
            cmd += ["--seconds", repr(self.seconds)]
        if self.realtime:
            cmd += ["--realtime", "--time-scale", repr(self.time_scale)]
        cmd.append(str(self.elf))
        try:
            self._proc = subprocess.Popen(
                cmd,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=self._stderr,
                pass_fds=(to_sim_r, from_sim_w),
            )
        except BaseException:
            for fd in (to_sim_w, from_sim_r):
                os.close(fd)
            self._stderr.close()
            raise
        finally:
            os.close(to_sim_r)
            os.close(from_sim_w)
        self._answer_fd = to_sim_w
        self._ctl_fd = from_sim_r
        assert self._proc.stdout is not None
        self._uart_fd = self._proc.stdout.fileno()

    # -- public ---------------------------------------------------------------
    @property
    def stats(self) -> ReaderStats:
        """Counters of the lines received (good frames, malformed lines by kind)."""
        return self._classifier.stats

    @property
    def n_queries(self) -> int:
        """Queries the board has asked so far."""
        return self._n_queries

    @property
    def pid(self) -> int:
        """Process id of the harness."""
        return self._proc.pid

    def next_event(self, timeout: float | None = DEFAULT_TIMEOUT) -> Query | Frame:
        """The board's next event, in board-time order (blocking).

        Args:
            timeout: longest wall-clock wait, s (``None``: no limit).

        Raises:
            SolverError: (a ``RuntimeError``) a query handed out is not answered yet;
                :class:`BoardDied` (one too) the harness died (its stderr tail in the message).
            BoardTimeout: (a ``TimeoutError``) nothing came within ``timeout``; the board stays usable.
            BoardEnded: the board stopped at its ``seconds`` limit and every
                event has been handed out.
        """
        if self._handed is not None:
            raise SolverError(f"answer the pending query {self._handed} first")
        self._pump(_deadline(timeout), lambda: bool(self._events))
        if not self._events:
            raise self._end_error()
        ev = self._events.popleft()
        if isinstance(ev, Query):
            self._handed = ev
        return ev

    def events(self, timeout: float | None = DEFAULT_TIMEOUT) -> Iterator[Query | Frame]:
        """:meth:`next_event` until the board ends (a query must be answered before the next ``next``)."""
        return _until_ended(self.next_event, timeout)

    def answer(self, distance_m: float | None) -> None:
        """Answer the pending query: the distance the sensor measures, m (``None``: no echo).

        A distance whose echo would last longer than 38 ms (6.5 m at 20 C) is
        a 38 ms pulse like "no echo", as an HC-SR04 gives.

        Raises:
            ValueError: ``distance_m`` is not a finite number >= 0 (the query
                stays pending: answer it again).
            SolverError: (a ``RuntimeError``) no query is pending; :class:`BoardDied` the harness died.
        """
        if self._handed is None:
            raise SolverError("no query is pending")
        if distance_m is None:
            line = b"A -\n"
        else:
            d = non_negative_real("distance_m", distance_m, unit="m")
            line = f"A {d!r}\n".encode("ascii")
        try:
            _write_all(self._answer_fd, line)
        except OSError as exc:  # BrokenPipeError: the harness is gone
            self._reap()
            raise self._died(f"could not answer ({exc})") from exc
        self._handed = None
        self._blocked = None

    def go(self) -> None:
        """Start a ``realtime`` board: its harness waits for this (board time 0, the reset, is now).

        Raises:
            SolverError: not a ``realtime`` board, already started, or closed; :class:`BoardDied` the harness
                died.
        """
        if not self.realtime or self._closed or self._gone:
            raise SolverError("go() starts a realtime board once" + (" (it is closed)" if self._closed else ""))
        try:
            _write_all(self._answer_fd, b"G\n")
        except OSError as exc:
            self._reap()
            raise self._died(f"could not start ({exc})") from exc
        self._gone = True

    @property
    def running(self) -> bool:
        """The harness process has not exited (nor been reaped)."""
        return self._proc.poll() is None

    @property
    def channels(self) -> tuple[int, ...]:
        """The harness's file descriptors still open for reading (control channel, UART), for a selector."""
        return tuple(fd for fd, eof in ((self._ctl_fd, self._ctl_eof), (self._uart_fd, self._uart_eof)) if not eof)

    def feed(self, fd: int | None = None) -> list[Query | Frame]:
        """Without blocking: read once from ``fd`` (one of :attr:`channels` that is ready; None: read nothing),
        then hand out every event now complete, in board-time order. A query the board waits on comes last;
        answer it (:meth:`answer`), then ``feed()`` again for what followed it.

        Raises:
            SolverError: a query handed out is not answered yet, or the board is closed;
                :class:`BoardDied` the harness died (its stderr tail in the message).
            BoardEnded: the harness stopped normally and every event has been handed out.
        """
        if self._closed:
            raise SolverError("the board is closed")
        if self._handed is not None:
            raise SolverError(f"answer the pending query {self._handed} first")
        if fd is not None:
            self._read(fd)
        self._process()
        if not self._events and self._ctl_eof and not self._finished:
            self._finish()
        out = list(self._events)
        self._events.clear()
        if out and isinstance(out[-1], Query):
            self._handed = out[-1]
        if not out and self._finished:
            raise self._end_error()
        return out

    def stderr_tail(self) -> str:
        """The last :data:`STDERR_TAIL` bytes the harness wrote to stderr (its messages), as text."""
        self._stderr.flush()
        size = self._stderr.seek(0, os.SEEK_END)
        self._stderr.seek(max(0, size - STDERR_TAIL))
        return self._stderr.read().decode("utf-8", "replace").strip()

    def close(self) -> None:
        """Stop the harness (SIGTERM, then SIGKILL after 5 s), reap it and close every pipe."""
        if self._closed:
            return
        self._closed = True
        _close_fd(self._answer_fd)  # end of file: a harness waiting for an answer ends too
        if self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=_EXIT_WAIT_S)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        _close_fd(self._ctl_fd)
        assert self._proc.stdout is not None
        self._proc.stdout.close()
        self._stderr.close()
        self._classifier.warnings.flush()

    def __enter__(self) -> LiveBoard:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- machinery ------------------------------------------------------------
    @property
    def _head_time(self) -> float | None:
        return self._events[0].t if self._events else None

    def _advance(self, deadline: float | None) -> None:
        """Read until the board waits at a query or has finished (for :class:`LiveBoards`)."""
        self._pump(deadline, lambda: self._blocked is not None)

    def _pump(self, deadline: float | None, done: Callable[[], bool]) -> None:
        """Read the harness's output until ``done()`` or the harness has finished.

        Raises :class:`BoardTimeout` at ``deadline`` (a ``time.monotonic()`` value).
        """
        if self._closed:
            raise SolverError("the board is closed")
        while True:
            self._process()
            if done() or self._finished:
                return
            if self._ctl_eof:
                self._finish()
                return
            fds = [fd for fd, eof in ((self._ctl_fd, self._ctl_eof), (self._uart_fd, self._uart_eof)) if not eof]
            poller = select.poll()
            for fd in fds:
                poller.register(fd, select.POLLIN)
            if deadline is None:
                ready = poller.poll()
            else:
                left = deadline - time.monotonic()
                ready = poller.poll(max(0.0, left) * 1e3) if left > 0 else poller.poll(0)
                if not ready and left <= 0:
                    raise BoardTimeout(f"echo_sim (pid {self._proc.pid}) sent nothing in time")
            for fd, _ in ready:
                self._read(fd)

    def _read(self, fd: int) -> None:
        chunk = os.read(fd, 65536)
        if fd == self._ctl_fd:
            if chunk:
                self._ctl_buf += chunk
            else:
                self._ctl_eof = True
        elif chunk:
            self._uart_buf += chunk
            self._trim_uart()
        else:
            self._uart_eof = True

    def _trim_uart(self) -> None:
        """An unterminated run longer than any frame: cut it as a serial reader does (garbage)."""
        tail = self._uart_buf.rfind(b"\n") + 1
        while len(self._uart_buf) - tail > MAX_LINE_LENGTH:
            run = self._uart_buf[tail:]
            start = run.rfind(b"$")
            cut = start if 0 < start and len(run) - start <= MAX_LINE_LENGTH else len(run)
            self._classifier.classify(bytes(run[:cut]))
            del self._uart_buf[tail : tail + cut]

    def _process(self) -> None:
        """Turn the complete control lines into events (a query stops it: the board waits)."""
        while self._blocked is None:
            nl = self._ctl_buf.find(b"\n")
            if nl < 0:
                return
            words = bytes(self._ctl_buf[:nl]).split()
            kind = words[0] if words else b""
            try:
                if kind == b"L" and len(words) == 2:
                    t = float(words[1]) / 1e6
                    end = self._uart_buf.find(b"\n")
                    if end < 0:
                        if self._uart_eof:
                            raise InvalidSetting("a line reported sent is missing from the UART stream")
                        return  # its bytes are still in the pipe
                    raw = bytes(self._uart_buf[: end + 1])
                    del self._uart_buf[: end + 1]
                    # the board is watched from its reset: no line is a fragment of an earlier one
                    reading = self._classifier.classify(raw)
                    if reading is not None:
                        self._events.append(Frame(reading, t))
                elif kind == b"T" and len(words) == 5:
                    t, lag, max_lag, max_wait = (float(w) / 1e6 for w in words[1:])
                    self.pacing = Pacing(t, lag, max_lag, max_wait)
                elif kind == b"Q" and len(words) == 3:
                    sensor, t = int(words[1]), float(words[2]) / 1e6
                    if not 0 <= sensor < N_SENSORS:
                        raise InvalidSetting(f"sensor {sensor}")
                    q = Query(sensor, t)
                    self._n_queries += 1
                    self._blocked = q
                    self._events.append(q)
                else:
                    raise InvalidSetting("unknown line")
            except ValueError as exc:
                raise BoardDied(
                    f"echo_sim sent a bad control line {bytes(self._ctl_buf[:nl])[:80]!r}: {exc}"
                ) from None
            del self._ctl_buf[: nl + 1]

    def _finish(self) -> None:
        """The control channel closed: reap the harness, drain the UART, note how it ended."""
        self._reap()
        while not self._uart_eof:
            self._read(self._uart_fd)
        # bytes with no "line sent" report: the run stopped before their line was out
        rest = bytes(self._uart_buf)
        self._uart_buf.clear()
        for raw in rest.splitlines(keepends=True):
            self._classifier.classify(raw, fragment=True)
        rc = self._proc.returncode
        if rc != 0:
            why = f"was killed by signal {-rc}" if rc < 0 else f"exited with status {rc}"
            self._error = self._died(why)
        self._finished = True

    def _reap(self) -> None:
        try:
            self._proc.wait(timeout=_EXIT_WAIT_S)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()

    def _died(self, why: str) -> BoardDied:
        tail = self.stderr_tail()
        return BoardDied(f"echo_sim (pid {self._proc.pid}) {why}; stderr: {tail or '(empty)'}")

    def _end_error(self) -> Exception:
        if self._error is not None:
            return self._error
        return BoardEnded(f"echo_sim (pid {self._proc.pid}) ended (board time limit {self.seconds} s)")


class LiveBoards:
    """Several live boards (one per sensor triplet), their events merged in board-time order.

    A board is either waiting at a query (its time known) or running.
    :meth:`next_event` waits until every board waits at a query or has ended,
    then hands out the earliest event of all (ties: the lower board index):
    the frames sent before the earliest query, then that query. As every
    board's own events are in time order and nothing a waiting board will
    do can be earlier than its query, the merged order is exact and
    repeatable.

    Args:
        n: number of boards.
        temperature_c: air temperature, deg C: one for all, or one per board.
        latency_us: trigger-to-echo latency, us: one for all, or one per board.
        seconds: board-time limit of every board, s (``None``: until closed).
        elf, harness: as for :class:`LiveBoard`.
    """

    def __init__(
        self,
        n: int,
        *,
        temperature_c: float | Sequence[float] = 20.0,
        latency_us: float | Sequence[float] = 200.0,
        seconds: float | None = None,
        elf: str | Path | None = None,
        harness: str | Path | None = None,
    ) -> None:
        n = positive_int("n", n)
        temps = _per_board("temperature_c", temperature_c, n)
        lats = _per_board("latency_us", latency_us, n)
        self.boards: tuple[LiveBoard, ...] = ()
        boards: list[LiveBoard] = []
        try:
            for i in range(n):
                boards.append(
                    LiveBoard(temperature_c=temps[i], latency_us=lats[i], seconds=seconds, elf=elf, harness=harness)
                )
        except BaseException:
            for b in boards:
                b.close()
            raise
        self.boards = tuple(boards)
        self._pending: int | None = None  # board whose handed-out query awaits its answer

    def __len__(self) -> int:
        return len(self.boards)

    def __getitem__(self, i: int) -> LiveBoard:
        return self.boards[i]

    def next_event(self, timeout: float | None = DEFAULT_TIMEOUT) -> BoardEvent:
        """The earliest event of all boards (blocking).

        Args:
            timeout: longest wall-clock wait, s (``None``: no limit).

        Raises:
            SolverError: (a ``RuntimeError``) the query handed out last is not answered yet;
                :class:`BoardDied` a board died (once its earlier events have been handed out).
            BoardTimeout: (a ``TimeoutError``) a board gave nothing within ``timeout``.
            BoardEnded: every board ended and all events have been handed out.
        """
        if self._pending is not None:
            raise SolverError(f"answer the pending query of board {self._pending} first")
        deadline = _deadline(timeout)
        for b in self.boards:
            b._advance(deadline)
        best: int | None = None
        for i, b in enumerate(self.boards):
            t = b._head_time
            if t is None:
                if b._error is not None:
                    raise b._error
                continue
            if best is None or t < self.boards[best]._head_time:  # type: ignore[operator]
                best = i
        if best is None:
            raise BoardEnded("every board ended")
        ev = self.boards[best].next_event(timeout=0.0)  # already buffered: no wait
        if isinstance(ev, Query):
            self._pending = best
        return BoardEvent(best, ev)

    def events(self, timeout: float | None = DEFAULT_TIMEOUT) -> Iterator[BoardEvent]:
        """:meth:`next_event` until every board ended (answer each query before the next ``next``)."""
        return _until_ended(self.next_event, timeout)

    def answer(self, distance_m: float | None) -> None:
        """Answer the query handed out last (see :meth:`LiveBoard.answer`; distance in m, ``None``: no echo)."""
        if self._pending is None:
            raise SolverError("no query is pending")
        self.boards[self._pending].answer(distance_m)
        self._pending = None

    def close(self) -> None:
        """Close every board (no process left behind)."""
        for b in self.boards:
            b.close()

    def __enter__(self) -> LiveBoards:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _per_board(name: str, value: float | Sequence[float], n: int) -> list[float]:
    if isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
        if len(value) != n:
            raise InvalidSetting(f"{name} needs one value per board ({n}), got {len(value)}")
        return list(value)
    return [value] * n  # type: ignore[list-item]


def _deadline(timeout: float | None) -> float | None:
    if timeout is None:
        return None
    return time.monotonic() + non_negative_real("timeout", timeout, unit="s")


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def _close_fd(fd: int) -> None:
    try:
        os.close(fd)
    except OSError:
        pass
