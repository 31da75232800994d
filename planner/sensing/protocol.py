"""The serial line protocol of ``firmware/echo_triplet`` (see ``firmware/README.md``).

One frame per measurement cycle, ASCII, 115200 baud 8N1::

    $ECHO,<seq>,<millis>,<ta_us>,<tb_us>,<tc_us>,<status>*<CC>\\r\\n

* ``seq``: frame counter, uint32, wraps at 2^32;
* ``millis``: board time at the start of the cycle, ms, uint32;
* ``ta_us, tb_us, tc_us``: echo pulse widths of sensors A, B, C in us as the
  board measured them (difference of two ``micros()`` readings, a multiple of
  4 us on a 16 MHz Uno); ``0`` when that sensor timed out;
* ``status``: bit mask, bit 0 / 1 / 2 set when sensor A / B / C timed out
  (no echo within ``ECHO_TIMEOUT_US``, or no echo pulse at all); a timed-out
  sensor carries ``0`` in its time field, a valid one ``1..ECHO_TIMEOUT_US``;
* ``CC``: CRC-8 (polynomial 0x07, initial value 0x00, no reflection, no final
  XOR: CRC-8/SMBUS) of the bytes strictly between ``$`` and ``*``, two
  upper-case hex digits.

Integers are plain decimal: no sign, no leading zeros (``0`` itself is fine),
no spaces. The terminator is ``\\r\\n``; :func:`parse_line` also accepts a
bare ``\\n`` or no terminator (a line already split off a stream).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from planner.sensing.sound import range_from_echo, speed_of_sound

HEADER = "ECHO"
N_SENSORS = 3
#: The firmware's echo timeout, us (a 5.1 m range at 20 C; the span ends at 4 m).
ECHO_TIMEOUT_US = 30000
#: Tick of ``micros()`` on a 16 MHz Uno, us: echo times are multiples of it.
MICROS_TICK_US = 4
UINT32_MAX = 2**32 - 1
STATUS_MASK = (1 << N_SENSORS) - 1
#: Longest valid line (with the terminator), bytes; longer input is garbage.
MAX_LINE_LENGTH = len("$ECHO,4294967295,4294967295,30000,30000,30000,7*FF\r\n")


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8_TABLE = _crc8_table()


def crc8(data: bytes) -> int:
    """CRC-8/SMBUS (poly 0x07, init 0, no reflection, no final XOR) of ``data``."""
    crc = 0
    for b in data:
        crc = _CRC8_TABLE[crc ^ b]
    return crc


class ParseError(enum.Enum):
    """Why a line did not yield a reading (the reader counts each kind)."""

    OK = "ok"
    GARBAGE = "garbage"  # not a frame: wrong framing, header, field count or syntax
    CHECKSUM = "checksum"  # well-formed but the CRC does not match
    OUT_OF_RANGE = "out_of_range"  # well-formed, CRC good, but a value is impossible


@dataclass(frozen=True)
class EchoReading:
    """One measurement cycle of the board.

    Attributes:
        seq: frame counter.
        millis: board time at the start of the cycle, ms.
        echo_us: echo pulse widths of sensors A, B, C, us (0 when timed out).
        status: timeout bit mask (bit i: sensor i timed out).
    """

    seq: int
    millis: int
    echo_us: tuple[int, int, int]
    status: int

    @property
    def timed_out(self) -> tuple[bool, bool, bool]:
        return tuple(bool(self.status >> i & 1) for i in range(N_SENSORS))  # type: ignore[return-value]

    @property
    def complete(self) -> bool:
        """True when all three sensors echoed."""
        return self.status == 0

    def ranges(self, temperature_c: float = 20.0) -> tuple[float | None, float | None, float | None]:
        """Ranges ``c t / 2`` in m (``None`` for a timed-out sensor); ``c`` from the air temperature, deg C."""
        c = speed_of_sound(temperature_c)
        return tuple(None if to else range_from_echo(t, c) for t, to in zip(self.echo_us, self.timed_out))  # type: ignore[return-value]

    @classmethod
    def of_echo_times(cls, echo_us: tuple[int, int, int], seq: int = 0, millis: int = 0) -> EchoReading:
        """The frame a board sends for the echo times ``echo_us`` (us, 0 = timed out): the status bits from the zeros."""
        status = sum(1 << i for i, t in enumerate(echo_us) if t == 0)
        return cls(seq=seq, millis=millis, echo_us=tuple(int(t) for t in echo_us), status=status)  # type: ignore[arg-type]


@dataclass(frozen=True)
class ParseResult:
    reading: EchoReading | None
    error: ParseError
    detail: str = ""


_DIGITS = frozenset(b"0123456789")
_HEX_UPPER = frozenset(b"0123456789ABCDEF")


def _uint(field: bytes) -> int | None:
    """A plain decimal unsigned integer (no sign, no leading zero), else ``None``."""
    if not field or len(field) > 10 or any(b not in _DIGITS for b in field):
        return None
    if len(field) > 1 and field[0] == 0x30:
        return None
    return int(field)


def format_line(reading: EchoReading) -> bytes:
    """The frame the firmware sends for ``reading`` (with ``\\r\\n``)."""
    payload = (
        f"{HEADER},{reading.seq},{reading.millis},"
        f"{reading.echo_us[0]},{reading.echo_us[1]},{reading.echo_us[2]},{reading.status}"
    ).encode("ascii")
    return b"$" + payload + b"*" + f"{crc8(payload):02X}".encode("ascii") + b"\r\n"


def parse_line_detailed(line: bytes | bytearray | memoryview | str) -> ParseResult:
    """Parse one line; never raises. See :func:`parse_line`."""
    try:
        return _parse(line)
    except Exception as exc:  # pragma: no cover - defensive: the parser is total by construction
        return ParseResult(None, ParseError.GARBAGE, f"parser error: {exc!r}")


def _parse(line: object) -> ParseResult:
    if isinstance(line, str):
        try:
            raw = line.encode("ascii")
        except UnicodeEncodeError:
            return ParseResult(None, ParseError.GARBAGE, "non-ASCII text")
    elif isinstance(line, (bytes, bytearray, memoryview)):
        raw = bytes(line)
    else:
        return ParseResult(None, ParseError.GARBAGE, f"not bytes or str: {type(line).__name__}")
    if len(raw) > MAX_LINE_LENGTH:
        return ParseResult(None, ParseError.GARBAGE, "line too long")
    if raw.endswith(b"\r\n"):
        raw = raw[:-2]
    elif raw.endswith(b"\n"):
        raw = raw[:-1]
    if len(raw) < 4 or raw[0] != 0x24 or raw[-3] != 0x2A:  # '$' ... '*' CC
        return ParseResult(None, ParseError.GARBAGE, "bad framing")
    payload, cc = raw[1:-3], raw[-2:]
    if any(b not in _HEX_UPPER for b in cc):
        return ParseResult(None, ParseError.GARBAGE, "checksum is not two upper-case hex digits")
    fields = payload.split(b",")
    if len(fields) != 7 or fields[0] != HEADER.encode("ascii"):
        return ParseResult(None, ParseError.GARBAGE, "bad header or field count")
    values = [_uint(f) for f in fields[1:]]
    if any(v is None for v in values):
        return ParseResult(None, ParseError.GARBAGE, "a field is not a plain decimal integer")
    if crc8(payload) != int(cc, 16):
        return ParseResult(None, ParseError.CHECKSUM, f"CRC {crc8(payload):02X} != {cc.decode('ascii')}")
    seq, millis, ta, tb, tc, status = values  # type: ignore[misc]
    if seq > UINT32_MAX or millis > UINT32_MAX:
        return ParseResult(None, ParseError.OUT_OF_RANGE, "seq or millis exceeds uint32")
    if status > STATUS_MASK:
        return ParseResult(None, ParseError.OUT_OF_RANGE, f"status {status} has unknown bits")
    times = (ta, tb, tc)
    for i, t in enumerate(times):
        if status >> i & 1:
            if t != 0:
                return ParseResult(None, ParseError.OUT_OF_RANGE, f"sensor {'ABC'[i]} timed out but carries {t} us")
        elif not 1 <= t <= ECHO_TIMEOUT_US:
            return ParseResult(None, ParseError.OUT_OF_RANGE, f"sensor {'ABC'[i]} echo {t} us outside 1..{ECHO_TIMEOUT_US}")
    return ParseResult(EchoReading(seq, millis, times, status), ParseError.OK)  # type: ignore[arg-type]


def parse_line(line: bytes | bytearray | memoryview | str) -> EchoReading | None:
    """One protocol line to an :class:`EchoReading`, or ``None`` if it is not a valid frame.

    Never raises, whatever the input (any object is accepted; non-bytes,
    non-str input returns ``None``).
    """
    return parse_line_detailed(line).reading
