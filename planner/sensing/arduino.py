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
* ``checksum``: a well-formed frame whose CRC does not match;
* ``out_of_range``: a well-formed frame with a good CRC but impossible values;
* ``disconnects`` / ``reconnects``: the port failed / was opened again
  (with exponential backoff).

**Recording format** (one raw line per text line, UTF-8)::

    # planner-sense recording v1
    <receive time, s since the epoch, 6 decimals> <raw bytes, Python unicode_escape of latin-1>

e.g. ``1712345678.123456 $ECHO,3,120,1744,1748,1752,0*5B\\r\\n``. Replaying
yields exactly the bytes that were received, terminators included.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, TextIO

import serial

from planner.sensing.protocol import MAX_LINE_LENGTH, EchoReading, ParseError, parse_line, parse_line_detailed

__all__ = [
    "LineClassifier",
    "LineRecorder",
    "ReaderStats",
    "ReplayReader",
    "SerialReader",
    "parse_line",
    "read_recording",
]

log = logging.getLogger("planner.sensing.arduino")

RECORDING_HEADER = "# planner-sense recording v1"


@dataclass
class ReaderStats:
    """Counters of a reader (lines are raw lines as received, fragments included)."""

    lines: int = 0
    good: int = 0
    garbage: int = 0
    partial: int = 0
    checksum: int = 0
    out_of_range: int = 0
    disconnects: int = 0
    reconnects: int = 0

    @property
    def bad(self) -> int:
        return self.garbage + self.partial + self.checksum + self.out_of_range

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class LineClassifier:
    """Turns raw lines into readings and counts the rest."""

    def __init__(self, stats: ReaderStats | None = None) -> None:
        self.stats = stats if stats is not None else ReaderStats()

    def classify(self, raw: bytes, *, fragment: bool = False) -> EchoReading | None:
        """One raw line; ``fragment=True`` marks a known partial line (start or end of a connection)."""
        st = self.stats
        st.lines += 1
        if fragment:
            st.partial += 1
            log.debug("partial line %r", raw[:80])
            return None
        if not raw.endswith(b"\n"):
            # over-long run without a terminator (the reader cut it) or an
            # unterminated last line of a recording
            if len(raw) > MAX_LINE_LENGTH:
                st.garbage += 1
                log.debug("over-long line (%d bytes) dropped", len(raw))
            else:
                st.partial += 1
                log.debug("unterminated line %r", raw[:80])
            return None
        res = parse_line_detailed(raw)
        if res.reading is not None:
            st.good += 1
            return res.reading
        if res.error is ParseError.CHECKSUM:
            st.checksum += 1
        elif res.error is ParseError.OUT_OF_RANGE:
            st.out_of_range += 1
        else:
            st.garbage += 1
        log.debug("%s line %r: %s", res.error.value, raw[:80], res.detail)
        return None


class LineRecorder:
    """Writes every raw line with its receive time (see the module docstring)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._f: TextIO = open(self.path, "w", encoding="utf-8", newline="\n")
        self._f.write(RECORDING_HEADER + "\n")

    def write(self, raw: bytes, t: float | None = None) -> None:
        t = time.time() if t is None else t
        esc = raw.decode("latin-1").encode("unicode_escape").decode("ascii")
        self._f.write(f"{t:.6f} {esc}\n")
        self._f.flush()

    def mark_connect(self, port: str, t: float | None = None) -> None:
        """A comment line: the next raw line is the first one after (re)connecting."""
        t = time.time() if t is None else t
        self._f.write(f"# connected {t:.6f} {port}\n")
        self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self) -> LineRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_recording(path: str | Path, *, with_connects: bool = False) -> Iterator[tuple[float, bytes]]:
    """``(receive time, raw bytes)`` of every line of a recording; malformed log lines are skipped and logged.

    With ``with_connects=True`` a connection marker yields ``(time, None)``.
    """
    with open(path, encoding="utf-8") as f:
        for n, text in enumerate(f, 1):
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
                t = float(stamp)
                raw = esc.encode("ascii").decode("unicode_escape").encode("latin-1")
            except (ValueError, UnicodeError) as exc:
                log.warning("%s:%d: unreadable recording line (%s)", path, n, exc)
                continue
            if not sep:
                raw = b""
            yield t, raw


class ReplayReader:
    """Plays a recording back through the same classifier as a live port.

    Args:
        path: recording written by :class:`LineRecorder` (``--record``).
        realtime: sleep between lines as they were received.
    """

    def __init__(self, path: str | Path, *, realtime: bool = False, stats: ReaderStats | None = None) -> None:
        self.path = Path(path)
        self.realtime = realtime
        self.classifier = LineClassifier(stats)

    @property
    def stats(self) -> ReaderStats:
        return self.classifier.stats

    def readings(self, max_lines: int | None = None, duration: float | None = None) -> Iterator[EchoReading]:
        t_first: float | None = None
        wall0 = time.monotonic()
        at_start = True
        for t, raw in read_recording(self.path, with_connects=True):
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
                delay = (t - t_first) - (time.monotonic() - wall0)
                if delay > 0:
                    time.sleep(delay)
            fragment = at_start and not raw.startswith(b"$")
            at_start = False
            reading = self.classifier.classify(raw, fragment=fragment)
            if reading is not None:
                yield reading


class SerialReader:
    """Reads frames from a serial port through pyserial, surviving garbage and disconnects.

    Args:
        port: a device (``/dev/ttyACM0``, a pty) or any pyserial URL.
        baud: line speed (the firmware uses 115200).
        record: path of a recording to write every raw line to.
        timeout: read timeout of the port, s.
        backoff_initial, backoff_max: reconnect delays, s (doubling).
        open_port: factory ``(port, baud, timeout) -> serial.SerialBase``;
            default ``serial.serial_for_url``.
    """

    def __init__(
        self,
        port: str,
        baud: int = 115200,
        *,
        record: str | Path | None = None,
        timeout: float = 0.1,
        backoff_initial: float = 0.05,
        backoff_max: float = 2.0,
        open_port: Callable[[str, int, float], Any] | None = None,
        stats: ReaderStats | None = None,
    ) -> None:
        self.port = port
        self.baud = int(baud)
        self.timeout = float(timeout)
        self.backoff_initial = float(backoff_initial)
        self.backoff_max = float(backoff_max)
        self._open_port = open_port or (lambda p, b, t: serial.serial_for_url(p, baudrate=b, timeout=t))
        self.classifier = LineClassifier(stats)
        self.recorder = LineRecorder(record) if record is not None else None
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
                if self._opened_once:
                    self.stats.reconnects += 1
                    log.info("reconnected to %s", self.port)
                else:
                    log.info("connected to %s at %d baud", self.port, self.baud)
                self._opened_once = True
                if self.recorder is not None:
                    self.recorder.mark_connect(self.port)
                self._buf.clear()
                self._at_start = True
                return True
            except (serial.SerialException, OSError, ValueError) as exc:
                log.warning("cannot open %s: %s (retry in %.2f s)", self.port, exc, delay)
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
        if self._at_start:
            self._at_start = False
            if not raw.startswith(b"$"):
                fragment = True
        return self.classifier.classify(raw, fragment=fragment)

    # -- reading ------------------------------------------------------------
    def readings(
        self,
        max_lines: int | None = None,
        duration: float | None = None,
        max_readings: int | None = None,
    ) -> Iterator[EchoReading]:
        """Yield valid readings until ``max_lines`` raw lines, ``max_readings`` readings or ``duration`` s."""
        deadline = None if duration is None else time.monotonic() + duration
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
                        raw = bytes(self._buf)
                        self._buf.clear()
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
