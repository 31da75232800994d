"""Read the echo-triplet board over a serial port (pyserial), record, replay.

The same :class:`LineClassifier` handles every line whether it comes from a
port (:class:`SerialReader`, through ``serial.serial_for_url`` exactly as a
real board) or from a recording (:class:`ReplayReader`). Bad input is
counted in :class:`ReaderStats` and logged, never raised and never turned
into a reading:

* ``garbage``: not a frame (noise, wrong header, syntax, over-long lines);
* ``partial``: a fragment: the first bytes after (re)connecting, up to the
  first newline, when they do not start a frame, or the unterminated tail
  left when the port goes away;
* ``resync``: a line in which bytes came before a ``$``: the reader drops
  them and parses the frame that starts at the last ``$`` (a stray byte,
  an unterminated partial frame or line noise costs nothing but itself);
* ``checksum``: a well-formed frame whose CRC does not match;
* ``out_of_range``: a well-formed frame with a good CRC but impossible values;
* ``unreadable``: a recording line that is not ``<time> <escaped bytes>``
  (bytes that are not ASCII, a time that is not a plausible epoch time,
  a line longer than :data:`MAX_RECORDING_LINE`); only that line is lost;
* ``disconnects`` / ``reconnects``: the port failed / was opened again
  (with exponential backoff).

Warnings are rate-limited (:class:`WarningLimiter`): the first bad input is
reported at once, later ones in one summary line at most every
``interval`` s (and at the end); ``-v`` logs every line at DEBUG level.

**Ports.** A port that cannot be opened the first time (missing device, bad
URL, invalid baud rate, not a tty, no permission) is a permanent error:
:class:`PortError` at once. A port that was open and went away is a
transient error: the reader reconnects with backoff.

**Recording format** (one raw line per text line, ASCII)::

    # planner-sense recording v1
    <receive time, s since the epoch, 6 decimals> <raw bytes, Python unicode_escape of latin-1>

e.g. ``1712345678.123456 $ECHO,3,120,1744,1748,1752,0*5B\\r\\n``. Replaying
yields exactly the bytes that were received, terminators included. A
recording is appended to (``overwrite=True`` truncates it), and it is
opened only once the port is.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, BinaryIO, TextIO

import serial

from planner.sensing.protocol import MAX_LINE_LENGTH, EchoReading, ParseError, parse_line, parse_line_detailed
from planner.core.validation import positive_int, positive_real
from planner.core.errors import InvalidSetting, PlannerError

__all__ = [
    "BAD_INPUT",
    "LineClassifier",
    "LineRecorder",
    "PortError",
    "ReaderStats",
    "ReplayReader",
    "SerialReader",
    "WarningLimiter",
    "check_limits",
    "check_record_path",
    "parse_line",
    "read_recording",
]

log = logging.getLogger("planner.sensing.arduino")

RECORDING_HEADER = "# planner-sense recording v1"
#: Longest recording line read, bytes (a raw line of the reader is at most a
#: few kB, four escaped characters a byte); longer lines are ``unreadable``.
MAX_RECORDING_LINE = 1 << 16
#: Receive times a recording may carry, s since the epoch (up to the year 2286).
RECORDING_TIME_RANGE = (0.0, 1e10)
#: Default interval between warning summaries, s.
WARNING_INTERVAL = 5.0


class PortError(PlannerError, OSError):
    """The serial port cannot be opened (a permanent error: the device or URL is wrong)."""


def check_limits(
    max_lines: int | None = None, duration: float | None = None, max_readings: int | None = None
) -> None:
    """The stop conditions of a reader: positive integers of lines/readings, a positive finite duration (s)."""
    if max_lines is not None:
        positive_int("max_lines", max_lines)
    if max_readings is not None:
        positive_int("max_readings", max_readings)
    if duration is not None:
        positive_real("duration", duration, unit="s")


def check_record_path(path: str | Path) -> Path:
    """A recording path that can be written: its folder exists and it is not a folder itself.

    Raises :class:`~planner.core.validation.InvalidSetting`; nothing is created or truncated.
    """
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise InvalidSetting(f"record path {str(p)!r} is a directory")
    if not parent.is_dir():
        raise InvalidSetting(f"record path {str(p)!r}: directory {str(parent)!r} does not exist")
    if (p.exists() and not os.access(p, os.W_OK)) or (not p.exists() and not os.access(parent, os.W_OK | os.X_OK)):
        raise InvalidSetting(f"record path {str(p)!r} is not writable")
    return p


#: The counters of :class:`ReaderStats` that count bad input (module docstring).
BAD_INPUT = ("garbage", "partial", "resync", "checksum", "out_of_range", "unreadable")


@dataclass
class ReaderStats:
    """Counters of a reader (lines are raw lines as received, fragments included); see the module docstring."""

    lines: int = 0  # raw lines received (or read from a recording)
    good: int = 0  # lines that were a valid frame
    garbage: int = 0  # not a frame
    partial: int = 0  # a fragment: before the first newline after (re)connecting, or an unterminated tail
    resync: int = 0  # bytes before a '$' dropped
    checksum: int = 0  # a frame whose CRC does not match
    out_of_range: int = 0  # a frame with impossible values
    unreadable: int = 0  # a recording line that is not '<time> <escaped bytes>'
    disconnects: int = 0  # the port failed
    reconnects: int = 0  # the port was opened again

    @property
    def bad(self) -> int:
        """Raw or recording lines that were (wholly or partly) not a frame: the sum of :data:`BAD_INPUT`."""
        return sum(getattr(self, kind) for kind in BAD_INPUT)

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class WarningLimiter:
    """Rate-limited warnings about bad input: the first at once, then a summary every ``interval`` s.

    Args:
        interval: shortest time between two warning lines, s.
        clock: monotonic clock, s (injectable for tests).
        logger: where the warnings go.
    """

    def __init__(self, interval: float = WARNING_INTERVAL, *, clock: Callable[[], float] = time.monotonic,
                 logger: logging.Logger = log) -> None:
        self.interval = positive_real("interval", interval, unit="s")
        self.clock = clock
        self.logger = logger
        self._pending: Counter[str] = Counter()
        self._last_detail = ""
        self._last_emit: float | None = None
        self.emitted = 0  # warning lines written

    def note(self, kind: str, detail: str) -> None:
        """One bad input of ``kind`` (a counter name); ``detail`` describes it."""
        self._pending[kind] += 1
        self._last_detail = detail
        now = self.clock()
        if self._last_emit is None or now - self._last_emit >= self.interval:
            self._emit(now)

    def flush(self) -> None:
        """Report what is pending (at the end of a stream)."""
        if self._pending:
            self._emit(self.clock())

    def _emit(self, now: float) -> None:
        n = sum(self._pending.values())
        kinds = ", ".join(f"{k}={v}" for k, v in sorted(self._pending.items()))
        if n == 1:
            self.logger.warning("bad input (%s): %s", kinds, self._last_detail)
        else:
            since = "" if self._last_emit is None else f" in the last {now - self._last_emit:.1f} s"
            self.logger.warning("%d bad inputs%s (%s); latest: %s", n, since, kinds, self._last_detail)
        self.emitted += 1
        self._pending.clear()
        self._last_emit = now


class LineClassifier:
    """Turns raw lines into readings and counts the rest.

    Args:
        stats: counters to update (a new :class:`ReaderStats` by default).
        warnings: rate limiter for the warnings (a new :class:`WarningLimiter` by default).
    """

    def __init__(self, stats: ReaderStats | None = None, warnings: WarningLimiter | None = None) -> None:
        self.stats = stats if stats is not None else ReaderStats()
        self.warnings = warnings if warnings is not None else WarningLimiter()

    def _bad(self, kind: str, detail: str) -> None:
        setattr(self.stats, kind, getattr(self.stats, kind) + 1)
        log.debug("%s: %s", kind, detail)
        self.warnings.note(kind, detail)

    def classify(self, raw: bytes, *, fragment: bool = False, at_start: bool = False) -> EchoReading | None:
        """One raw line.

        Args:
            raw: the bytes up to and including ``\\n`` (or an unterminated run).
            fragment: a known partial line (the tail left by a disconnect).
            at_start: the first line after (re)connecting: without a ``$``
                it is a fragment of a frame sent before the reader joined.
        """
        st = self.stats
        st.lines += 1
        if fragment or (at_start and b"$" not in raw):
            self._bad("partial", f"partial line {raw[:80]!r}")
            return None
        start = raw.rfind(b"$")
        if start > 0:
            # resynchronise: whatever precedes the last '$' cannot belong to the frame it starts
            self._bad("resync", f"{start} byte(s) before a '$' dropped: {raw[:min(start, 80)]!r}")
            raw = raw[start:]
        if not raw.endswith(b"\n"):
            # over-long run without a terminator (the reader cut it) or an
            # unterminated last line of a recording
            if len(raw) > MAX_LINE_LENGTH:
                self._bad("garbage", f"over-long line ({len(raw)} bytes) dropped")
            else:
                self._bad("partial", f"unterminated line {raw[:80]!r}")
            return None
        res = parse_line_detailed(raw)
        if res.reading is not None:
            st.good += 1
            return res.reading
        kind = {ParseError.CHECKSUM: "checksum", ParseError.OUT_OF_RANGE: "out_of_range"}.get(res.error, "garbage")
        self._bad(kind, f"{res.error.value} line {raw[:80]!r}: {res.detail}")
        return None


class LineRecorder:
    """Writes every raw line with its receive time (see the module docstring).

    Args:
        path: the recording; appended to, or truncated when ``overwrite``.
        overwrite: start the file afresh.
    """

    def __init__(self, path: str | Path, *, overwrite: bool = False) -> None:
        self.path = Path(path)
        self._f: TextIO = open(self.path, "w" if overwrite else "a", encoding="ascii", newline="\n")
        if self._f.tell() == 0:
            self._f.write(RECORDING_HEADER + "\n")
            self._f.flush()

    def write(self, raw: bytes, t: float | None = None) -> None:
        t = time.time() if t is None else t
        esc = raw.decode("latin-1").encode("unicode_escape").decode("ascii")
        self._f.write(f"{t:.6f} {esc}\n")
        self._f.flush()

    def mark_connect(self, port: str, t: float | None = None) -> None:
        """A comment line: the next raw line is the first one after (re)connecting."""
        t = time.time() if t is None else t
        safe = port.encode("unicode_escape").decode("ascii")
        self._f.write(f"# connected {t:.6f} {safe}\n")
        self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self) -> LineRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _recording_lines(f: BinaryIO) -> Iterator[bytes | None]:
    """Lines of a binary file, at most :data:`MAX_RECORDING_LINE` bytes each; ``None`` for an over-long one."""
    while True:
        line = f.readline(MAX_RECORDING_LINE)
        if not line:
            return
        if len(line) == MAX_RECORDING_LINE and not line.endswith(b"\n"):
            while True:  # skip the rest of the over-long line in bounded chunks
                more = f.readline(MAX_RECORDING_LINE)
                if not more or more.endswith(b"\n"):
                    break
            yield None
            continue
        yield line


def _parse_stamp(text: str) -> float:
    t = float(text)
    lo, hi = RECORDING_TIME_RANGE
    if not lo <= t <= hi:  # also refuses nan and inf
        raise InvalidSetting(f"receive time {text[:40]!r} outside {lo:g}..{hi:g} s")
    return t


def read_recording(
    path: str | Path | BinaryIO,
    *,
    with_connects: bool = False,
    on_unreadable: Callable[[int, str], None] | None = None,
) -> Iterator[tuple[float, bytes]]:
    """``(receive time, raw bytes)`` of every line of a recording.

    Lines that are not ``<time> <escaped bytes>`` are skipped, one at a
    time (a bad byte costs at most its line), and reported to
    ``on_unreadable(line number, reason)`` (default: a rate-limited warning).
    With ``with_connects=True`` a connection marker yields ``(time, None)``.
    """
    if on_unreadable is None:
        limiter = WarningLimiter()

        def on_unreadable(n: int, why: str) -> None:
            limiter.note("unreadable", f"{path}:{n}: unreadable recording line ({why})")

    own = not hasattr(path, "readline")
    f: BinaryIO = open(path, "rb") if own else path  # type: ignore[arg-type, assignment]
    try:
        for n, bline in enumerate(_recording_lines(f), 1):
            if bline is None:
                on_unreadable(n, f"longer than {MAX_RECORDING_LINE} bytes")
                continue
            try:
                text = bline.decode("ascii")
            except UnicodeDecodeError as exc:
                on_unreadable(n, f"byte {bline[exc.start]:#04x} at column {exc.start + 1} is not ASCII")
                continue
            text = text.rstrip("\n")
            if text.startswith("# connected "):
                if with_connects:
                    try:
                        yield float(text.split()[2]), None  # type: ignore[misc]
                    except (IndexError, ValueError):
                        yield math.nan, None  # type: ignore[misc]
                continue
            if not text or text.startswith("#"):
                continue
            stamp, sep, esc = text.partition(" ")
            try:
                t = _parse_stamp(stamp)
                raw = esc.encode("ascii").decode("unicode_escape").encode("latin-1")
            except (ValueError, UnicodeError) as exc:
                on_unreadable(n, str(exc))
                continue
            if not sep:
                raw = b""
            yield t, raw
    finally:
        if own:
            f.close()


class ReplayReader:
    """Plays a recording back through the same classifier as a live port.

    Args:
        path: recording written by :class:`LineRecorder` (``--record``); it
            is opened here, so a missing file or a directory raises
            ``OSError`` (``FileNotFoundError``, ``IsADirectoryError``) at once.
        realtime: sleep between lines as they were received.
        max_gap: with ``realtime``, the longest pause between two lines, s;
            a longer or backwards step in the recorded times (a pause in the
            recording, a clock jump) re-anchors the pace instead.
        sleep: the sleep function (injectable for tests).
        warning_interval: seconds between two warning summaries.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        realtime: bool = False,
        max_gap: float = 1.0,
        stats: ReaderStats | None = None,
        sleep: Callable[[float], None] = time.sleep,
        warning_interval: float = WARNING_INTERVAL,
    ) -> None:
        self.path = Path(path)
        self.realtime = bool(realtime)
        self.max_gap = positive_real("max_gap", max_gap, unit="s")
        self._sleep = sleep
        self.classifier = LineClassifier(stats, WarningLimiter(warning_interval))
        self._f: BinaryIO | None = open(self.path, "rb")

    @property
    def stats(self) -> ReaderStats:
        return self.classifier.stats

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None
        self.classifier.warnings.flush()

    def __enter__(self) -> ReplayReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _unreadable(self, n: int, why: str) -> None:
        self.stats.unreadable += 1
        detail = f"{self.path}:{n}: unreadable recording line ({why})"
        log.debug(detail)
        self.classifier.warnings.note("unreadable", detail)

    def readings(
        self, max_lines: int | None = None, duration: float | None = None, max_readings: int | None = None
    ) -> Iterator[EchoReading]:
        """Yield the valid readings, up to ``max_lines`` raw lines, ``duration`` s of recording or ``max_readings``.

        The limits are checked here (:func:`check_limits`), before anything is read.
        """
        check_limits(max_lines, duration, max_readings)
        if self._f is None:
            raise InvalidSetting(f"replay of {self.path} is closed")
        return self._readings(self._f, max_lines, duration, max_readings)

    def _readings(self, f: BinaryIO, max_lines, duration, max_readings) -> Iterator[EchoReading]:
        t_first: float | None = None
        t_prev: float | None = None
        wall_prev = 0.0
        at_start = True
        n_read = 0
        for t, raw in read_recording(f, with_connects=True, on_unreadable=self._unreadable):
            if raw is None:  # connection marker: the next line is the first of a connection
                at_start = True
                continue
            if max_lines is not None and self.stats.lines >= max_lines:
                return
            if t_first is None:
                t_first = t
            if duration is not None and t - t_first > duration:
                return
            if self.realtime:
                if t_prev is not None:
                    step = t - t_prev
                    if not 0.0 <= step <= self.max_gap:
                        log.info("recorded time jumps by %.6g s at seq %d: pace re-anchored", step, self.stats.lines + 1)
                        step = 0.0
                    delay = wall_prev + step - time.monotonic()
                    if delay > 0:
                        self._sleep(delay)
                t_prev = t
                wall_prev = time.monotonic()
            reading = self.classifier.classify(raw, at_start=at_start)
            at_start = False
            if reading is not None:
                n_read += 1
                yield reading
                if max_readings is not None and n_read >= max_readings:
                    return


class SerialReader:
    """Reads frames from a serial port through pyserial, surviving garbage and disconnects.

    Args:
        port: a device (``/dev/ttyACM0``, a pty) or any pyserial URL.
        baud: line speed (the firmware uses 115200), a positive integer.
        record: path of a recording to write every raw line to; checked
            here (:func:`check_record_path`) but opened only once the port
            is, and appended to unless ``overwrite``.
        overwrite: truncate ``record`` instead of appending.
        timeout: read timeout of the port, s.
        backoff_initial, backoff_max: reconnect delays, s (doubling).
        open_port: factory ``(port, baud, timeout) -> serial.SerialBase``;
            default ``serial.serial_for_url``.
        warning_interval: seconds between two warning summaries.

    The first open failing raises :class:`PortError` (permanent: missing
    device, bad URL, invalid baud rate, not a tty); once the port has been
    open, losing it is transient and the reader reconnects.
    """

    def __init__(
        self,
        port: str,
        baud: int = 115200,
        *,
        record: str | Path | None = None,
        overwrite: bool = False,
        timeout: float = 0.1,
        backoff_initial: float = 0.05,
        backoff_max: float = 2.0,
        open_port: Callable[[str, int, float], Any] | None = None,
        stats: ReaderStats | None = None,
        warning_interval: float = WARNING_INTERVAL,
    ) -> None:
        if not isinstance(port, str) or not port:
            raise InvalidSetting(f"port must be a device path or pyserial URL, got {port!r}")
        self.port = port
        self.baud = positive_int("baud", baud)
        self.timeout = positive_real("timeout", timeout, unit="s")
        self.backoff_initial = positive_real("backoff_initial", backoff_initial, unit="s")
        self.backoff_max = positive_real("backoff_max", backoff_max, unit="s")
        self._open_port = open_port or (lambda p, b, t: serial.serial_for_url(p, baudrate=b, timeout=t))
        self.classifier = LineClassifier(stats, WarningLimiter(warning_interval))
        self._port_warnings = WarningLimiter(warning_interval)
        self.record_path = None if record is None else check_record_path(record)
        self.overwrite = bool(overwrite)
        self.recorder: LineRecorder | None = None
        self._ser: Any = None
        self._buf = bytearray()
        self._at_start = True  # the next line is the first after (re)connecting
        self._opened_once = False

    @property
    def stats(self) -> ReaderStats:
        return self.classifier.stats

    def close(self) -> None:
        if self._ser is not None:
            try:
                self._ser.close()
            except Exception:  # noqa: BLE001 - closing a dead port may fail any way
                pass
            self._ser = None
        if self.recorder is not None:
            self.recorder.close()
        self.classifier.warnings.flush()
        self._port_warnings.flush()

    def __enter__(self) -> SerialReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- connection -------------------------------------------------------
    def _connect(self, deadline: float | None) -> bool:
        delay = self.backoff_initial
        while True:
            try:
                self._ser = self._open_port(self.port, self.baud, self.timeout)
            except (serial.SerialException, OSError, ValueError) as exc:
                if not self._opened_once:
                    errno = getattr(exc, "errno", None)
                    why = os.strerror(errno) if isinstance(errno, int) else str(exc)
                    raise PortError(f"cannot open port {self.port}: {why}") from exc
                self._port_warnings.note("reconnect", f"cannot reopen {self.port}: {exc} (retrying)")
            else:
                if self._opened_once:
                    self.stats.reconnects += 1
                    log.info("reconnected to %s", self.port)
                else:
                    log.info("connected to %s at %d baud", self.port, self.baud)
                    if self.record_path is not None:
                        self.recorder = LineRecorder(self.record_path, overwrite=self.overwrite)
                self._opened_once = True
                if self.recorder is not None:
                    self.recorder.mark_connect(self.port)
                self._buf.clear()
                self._at_start = True
                return True
            if deadline is not None and time.monotonic() + delay > deadline:
                return False
            time.sleep(delay)
            delay = min(2.0 * delay, self.backoff_max)

    def _drop(self, exc: BaseException) -> None:
        self.stats.disconnects += 1
        log.warning("port %s lost: %s", self.port, exc)
        if self._buf:
            self._emit(bytes(self._buf), fragment=True)
            self._buf.clear()
        try:
            self._ser.close()
        except Exception:  # noqa: BLE001
            pass
        self._ser = None

    def _emit(self, raw: bytes, *, fragment: bool = False) -> EchoReading | None:
        if self.recorder is not None:
            self.recorder.write(raw)
        at_start, self._at_start = self._at_start, False
        return self.classifier.classify(raw, fragment=fragment, at_start=at_start)

    # -- reading ------------------------------------------------------------
    def readings(
        self,
        max_lines: int | None = None,
        duration: float | None = None,
        max_readings: int | None = None,
    ) -> Iterator[EchoReading]:
        """Yield valid readings until ``max_lines`` raw lines, ``max_readings`` readings or ``duration`` s.

        The limits are checked (:func:`check_limits`) and the port opened
        here, before the first reading is asked for: a port that cannot be
        opened raises :class:`PortError` from this call.
        """
        check_limits(max_lines, duration, max_readings)
        deadline = None if duration is None else time.monotonic() + duration
        if self._ser is None and not self._connect(deadline):
            return iter(())
        return self._readings(deadline, max_lines, max_readings)

    def _readings(self, deadline: float | None, max_lines: int | None, max_readings: int | None) -> Iterator[EchoReading]:
        n_read = 0
        while True:
            if deadline is not None and time.monotonic() >= deadline:
                return
            if max_lines is not None and self.stats.lines >= max_lines:
                return
            if self._ser is None and not self._connect(deadline):
                return
            try:
                chunk = self._ser.read(max(1, getattr(self._ser, "in_waiting", 0) or 0))
            except (serial.SerialException, OSError) as exc:
                self._drop(exc)
                continue
            if not chunk:
                continue
            self._buf.extend(chunk)
            while True:
                nl = self._buf.find(b"\n")
                if nl < 0:
                    if len(self._buf) > MAX_LINE_LENGTH:
                        # no terminator in sight: keep a frame that may be starting at the
                        # last '$', drop what precedes it
                        start = self._buf.rfind(b"$")
                        cut = start if 0 < start and len(self._buf) - start <= MAX_LINE_LENGTH else len(self._buf)
                        raw = bytes(self._buf[:cut])
                        del self._buf[:cut]
                        self._emit(raw)
                    break
                raw = bytes(self._buf[: nl + 1])
                del self._buf[: nl + 1]
                reading = self._emit(raw)
                if reading is not None:
                    n_read += 1
                    yield reading
                    if max_readings is not None and n_read >= max_readings:
                        return
                if max_lines is not None and self.stats.lines >= max_lines:
                    return
