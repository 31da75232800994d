"""The line protocol: CRC, format/parse round trip, and a 100 000-line fuzz of parse_line."""

from __future__ import annotations

import random
import re

import pytest

from planner.sensing.protocol import (
    EchoReading,
    ParseError,
    crc8,
    format_line,
    parse_line,
    parse_line_detailed,
)

# ----------------------------------------------------------------------------
# An independent oracle written from firmware/README.md (regex + bitwise CRC),
# sharing no code with planner.sensing.protocol.
# ----------------------------------------------------------------------------

_FRAME = re.compile(
    rb"\$(ECHO,(0|[1-9][0-9]*),(0|[1-9][0-9]*),(0|[1-9][0-9]*),(0|[1-9][0-9]*),(0|[1-9][0-9]*),(0|[1-9][0-9]*))"
    rb"\*([0-9A-F]{2})(\r\n|\n)?\Z"
)


def _crc_bitwise(data: bytes) -> int:
    crc = 0
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


# the eight shifts after ``crc ^= b`` depend on ``crc ^ b`` only: tabulated from the bitwise definition above, for the
# fuzz's 100 000 lines (test_oracle_crc_table_is_the_bitwise_crc checks the two agree)
_CRC_STEP = [_crc_bitwise(bytes([v])) for v in range(256)]


def _crc_oracle(data: bytes) -> int:
    crc = 0
    for b in data:
        crc = _CRC_STEP[crc ^ b]
    return crc


def test_oracle_crc_table_is_the_bitwise_crc():
    rng = random.Random(7)
    for _ in range(2000):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 40)))
        assert _crc_oracle(data) == _crc_bitwise(data)


def oracle(line) -> tuple | None:
    """Expected (seq, millis, (ta, tb, tc), status) of a valid line, else None."""
    if isinstance(line, str):
        if any(ord(ch) > 127 for ch in line):
            return None
        line = line.encode("ascii")
    if not isinstance(line, (bytes, bytearray)):
        return None
    m = _FRAME.match(bytes(line))
    if not m:
        return None
    if _crc_oracle(m.group(1)) != int(m.group(8), 16):
        return None
    seq, millis, ta, tb, tc, status = (int(m.group(i)) for i in range(2, 8))
    if seq >= 2**32 or millis >= 2**32 or status > 7:
        return None
    for i, t in enumerate((ta, tb, tc)):
        if status >> i & 1:
            if t != 0:
                return None
        elif not 1 <= t <= 30000:
            return None
    return seq, millis, (ta, tb, tc), status


def _good_line(rng: random.Random) -> bytes:
    status = rng.choice([0, 0, 0, 0, 1, 2, 4, 3, 5, 6, 7])
    times = [0 if status >> i & 1 else rng.choice([rng.randint(1, 30000), 4 * rng.randint(1, 7500), 1, 30000]) for i in range(3)]
    seq = rng.choice([rng.randint(0, 2**32 - 1), rng.randint(0, 1000), 0, 2**32 - 1])
    millis = rng.choice([rng.randint(0, 2**32 - 1), rng.randint(0, 10**6), 0])
    payload = f"ECHO,{seq},{millis},{times[0]},{times[1]},{times[2]},{status}".encode()
    term = rng.choice([b"\r\n", b"\r\n", b"\n", b""])
    return b"$" + payload + b"*" + f"{_crc_oracle(payload):02X}".encode() + term


def _with_good_crc(payload: bytes) -> bytes:
    return b"$" + payload + b"*" + f"{_crc_oracle(payload):02X}".encode() + b"\r\n"


def _mutate(line: bytes, rng: random.Random) -> bytes:
    b = bytearray(line)
    kind = rng.randrange(14)
    if kind == 0 and b:  # flip one bit
        i = rng.randrange(len(b))
        b[i] ^= 1 << rng.randrange(8)
    elif kind == 1 and b:  # replace a byte
        b[rng.randrange(len(b))] = rng.randrange(256)
    elif kind == 2:  # insert a byte
        b.insert(rng.randrange(len(b) + 1), rng.randrange(256))
    elif kind == 3 and b:  # delete a byte
        del b[rng.randrange(len(b))]
    elif kind == 4:  # truncate (a partial line)
        b = b[: rng.randrange(len(b) + 1)]
    elif kind == 5:  # drop the start (joined mid-frame)
        b = b[rng.randrange(len(b) + 1) :]
    elif kind == 6 and b:  # swap two bytes
        i, j = rng.randrange(len(b)), rng.randrange(len(b))
        b[i], b[j] = b[j], b[i]
    elif kind == 7:  # two frames glued together
        b = b.rstrip(b"\r\n") + b
    elif kind == 8:  # a digit changed, CRC recomputed: may be out of range
        body = bytes(b).split(b"*")[0][1:]
        digits = [i for i, c in enumerate(body) if 48 <= c <= 57]
        if digits:
            body = bytearray(body)
            body[rng.choice(digits)] = rng.randrange(48, 58)
            b = bytearray(_with_good_crc(bytes(body)))
    elif kind == 9:  # a field replaced by an extreme value, CRC recomputed
        fields = bytes(b).split(b"*")[0][1:].split(b",")
        if len(fields) == 7:
            k = rng.randrange(1, 7)
            fields[k] = rng.choice([b"0", b"-1", b"4294967296", b"99999999999", b"30001", b"65535", b"8", b"007", b"", b" 1", b"1e3", b"0x10"])
            b = bytearray(_with_good_crc(b",".join(fields)))
    elif kind == 10:  # lower-case checksum
        b = bytearray(bytes(b).replace(b"*", b"*").lower().replace(b"$echo", b"$ECHO"))
    elif kind == 11:  # wrong header, CRC recomputed
        body = bytes(b).split(b"*")[0][1:]
        b = bytearray(_with_good_crc(rng.choice([b"ECH0", b"echo", b"ECHOX", b"ECH"]) + body[4:]))
    elif kind == 12:  # extra or missing field, CRC recomputed
        body = bytes(b).split(b"*")[0][1:]
        body = body + b",0" if rng.random() < 0.5 else body.rsplit(b",", 1)[0]
        b = bytearray(_with_good_crc(body))
    else:  # random garbage of random length
        b = bytearray(rng.randrange(256) for _ in range(rng.randrange(0, 80)))
    return bytes(b)


def test_crc8_check_value():
    assert crc8(b"123456789") == 0xF4  # CRC-8/SMBUS catalogue check value
    assert all(crc8(bytes([i])) == _crc_bitwise(bytes([i])) for i in range(256))


def test_format_parse_round_trip():
    r = EchoReading(seq=42, millis=123456, echo_us=(1744, 0, 30000), status=2)
    line = format_line(r)
    assert line == b"$ECHO,42,123456,1744,0,30000,2*" + f"{_crc_bitwise(line[1:-5]):02X}".encode() + b"\r\n"
    assert parse_line(line) == r
    assert parse_line(line.decode()) == r
    assert parse_line(line.rstrip(b"\r\n")) == r


def test_known_firmware_line():
    # captured from the firmware running on the simulated board
    r = parse_line(b"$ECHO,0,0,2912,5828,0,4*ED\r\n")
    assert r == EchoReading(0, 0, (2912, 5828, 0), 4)
    assert r.timed_out == (False, False, True)
    ra, rb, rc = r.ranges(20.0)
    assert ra == pytest.approx(0.5 * 343.42 * 2912e-6) and rc is None


@pytest.mark.parametrize(
    "line, error",
    [
        (b"$ECHO,0,0,2912,5828,0,4*EE\r\n", ParseError.CHECKSUM),
        (b"$ECHO,0,0,2912,5828,0,4*ed\r\n", ParseError.GARBAGE),
        (b"ECHO,0,0,2912,5828,0,4*ED\r\n", ParseError.GARBAGE),
        (b"", ParseError.GARBAGE),
        (b"\xff\xfe", ParseError.GARBAGE),
        ("$ECHO,0,0,2912,5828,0,4*ED\u00e9", ParseError.GARBAGE),
        (None, ParseError.GARBAGE),
        (12345, ParseError.GARBAGE),
        (_with_good_crc(b"ECHO,0,0,30001,5828,0,0"), ParseError.OUT_OF_RANGE),
        (_with_good_crc(b"ECHO,0,0,0,5828,100,0"), ParseError.OUT_OF_RANGE),
        (_with_good_crc(b"ECHO,0,0,12,5828,100,1"), ParseError.OUT_OF_RANGE),
        (_with_good_crc(b"ECHO,0,0,12,5828,100,8"), ParseError.OUT_OF_RANGE),
        (_with_good_crc(b"ECHO,4294967296,0,12,5828,100,0"), ParseError.OUT_OF_RANGE),
        (_with_good_crc(b"ECHO,01,0,12,5828,100,0"), ParseError.GARBAGE),
    ],
)
def test_bad_lines_are_classified(line, error):
    res = parse_line_detailed(line)
    assert res.reading is None and res.error is error
    assert parse_line(line) is None


def test_fuzz_parse_line_100k():
    """>= 100 000 random and mutated lines: no exception, readings exactly for the oracle's good lines."""
    rng = random.Random(20240503)
    n_total = 100_000
    n_good = n_bad = 0
    for k in range(n_total):
        base = _good_line(rng)
        line: object
        if k % 5 == 0:
            line = base  # an unmutated good line
        else:
            line = base
            for _ in range(rng.choice([1, 1, 1, 2, 3])):
                line = _mutate(line, rng)
            if k % 7 == 0:
                line = line.decode("latin-1")  # as str, possibly non-ASCII
        expected = oracle(line)
        got = parse_line(line)  # must not raise
        if expected is None:
            assert got is None, f"bad line yielded a reading: {line!r} -> {got}"
            n_bad += 1
        else:
            assert got is not None, f"good line rejected: {line!r} ({parse_line_detailed(line)})"
            assert (got.seq, got.millis, got.echo_us, got.status) == expected
            n_good += 1
    for junk in (None, 3.5, object(), [b"$ECHO"], b"\x00" * 10_000, "\ud800", bytearray(b"$"), memoryview(b"*00")):
        assert parse_line(junk) is None
    assert n_good + n_bad == n_total >= 100_000
    assert n_good > 20_000 and n_bad > 60_000  # both classes are well exercised
