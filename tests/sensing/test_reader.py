"""The serial reader: garbage, partial lines, checksum and range failures, disconnects; record and replay."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import serial

from planner.cli import main as cli_main
from planner.cli.sense import add_sense_parser
from planner.sensing.arduino import LineRecorder, ReplayReader, SerialReader, read_recording
from planner.sensing.protocol import EchoReading, format_line

REPO = Path(__file__).resolve().parents[2]


def _good(seq: int, t=(1748, 1804, 1776), status: int = 0) -> bytes:
    return format_line(EchoReading(seq, 37 * seq, t, status))


class FakePort:
    """A pyserial-like port replaying chunks; an Exception in the list is raised by read()."""

    def __init__(self, chunks):
        self.chunks = list(chunks)
        self.closed = False

    @property
    def in_waiting(self):
        return len(self.chunks[0]) if self.chunks and isinstance(self.chunks[0], bytes) else 0

    def read(self, n):
        if not self.chunks:
            return b""
        c = self.chunks.pop(0)
        if isinstance(c, BaseException):
            raise c
        return c

    def close(self):
        self.closed = True


def test_reader_counts_everything_and_reconnects(tmp_path):
    g = [_good(i) for i in range(8)]
    first = [
        g[0][10:],  # joined mid-frame: a partial first line
        g[1][:20], g[1][20:],  # a frame split across reads
        b"\x00\xffnoise\r\n",  # garbage
        g[2].replace(b"1748", b"1749"),  # checksum failure
        format_line(EchoReading(9, 0, (40000, 1, 1), 0)),  # out of range (not even formattable by the firmware)
        g[3],
        g[4][:15],  # cut off by the disconnect: partial
        serial.SerialException("device reports readiness to read but returned no data"),
    ]
    second = [b"E,3*00\r\n" + g[5] + g[6], b"x" * 200 + b"\r\n", g[7]]
    ports = [FakePort(first), OSError("not there yet"), FakePort(second)]
    opened = []

    def open_port(port, baud, timeout):
        item = ports.pop(0)
        if isinstance(item, BaseException):
            raise item
        opened.append(item)
        return item

    rec = tmp_path / "rec.log"
    reader = SerialReader("fake://", open_port=open_port, record=rec, backoff_initial=0.001)
    got = list(reader.readings(max_readings=5, duration=5.0))
    reader.close()
    assert [r.seq for r in got] == [1, 3, 5, 6, 7]
    st = reader.stats
    assert (st.good, st.partial, st.garbage, st.checksum, st.out_of_range) == (5, 3, 2, 1, 1)
    assert (st.disconnects, st.reconnects) == (1, 1)
    assert opened[0].closed
    # every raw line was recorded, and replaying reproduces the readings and the counters
    raws = [raw for _, raw in read_recording(rec)]
    assert raws[0] == g[0][10:] and b"".join(raws).count(b"$ECHO") >= 8
    replay = ReplayReader(rec)
    assert list(replay.readings()) == got
    rs = replay.stats
    assert (rs.good, rs.partial, rs.garbage, rs.checksum, rs.out_of_range) == (5, 3, 2, 1, 1)


def test_reader_through_pyserial_loop_url():
    """serial_for_url('loop://'): the same code path as a device."""
    port = serial.serial_for_url("loop://", timeout=0.05)
    payload = b"".join(_good(i) for i in range(5)) + b"junk\r\n"

    reader = SerialReader("loop://", open_port=lambda p, b, t: port)
    port.write(payload)
    got = list(reader.readings(max_lines=6, duration=3.0))
    assert [r.seq for r in got] == [0, 1, 2, 3, 4]
    assert reader.stats.garbage == 1


def test_recording_escapes_any_bytes(tmp_path):
    path = tmp_path / "r.log"
    raw = [bytes(range(256)), b"\\x41\r\n", b""]
    with LineRecorder(path) as rec:
        for i, r in enumerate(raw):
            rec.write(r, t=100.0 + i)
    assert list(read_recording(path)) == [(100.0 + i, r) for i, r in enumerate(raw)]


def test_cli_replay(tmp_path, capsys):
    path = tmp_path / "r.log"
    with LineRecorder(path) as rec:
        rec.mark_connect("/dev/fake")
        for i in range(4):
            # Ra = Rb, Rc 16 us shorter: P about (0.2, 0, 0.014) m at d = 2 cm, close: a critical point appears
            rec.write(_good(i, (1180, 1180, 1164)))
        rec.write(b"garbage\r\n")
        rec.write(_good(4, (0, 0, 0), 7))
    capsys.readouterr()
    assert cli_main(["sense", "--replay", str(path), "--json"]) == 0  # in this interpreter
    out = capsys.readouterr()
    recs = [json.loads(ln) for ln in out.out.splitlines()]
    assert [r["critical_event"] for r in recs] == ["created", "updated", "updated", "updated", "removed"]
    assert recs[-1]["status"] == "no_echo"
    assert "garbage=1" in out.err and "good=5" in out.err
    # empty recording, through the module's own entry point in a fresh interpreter: exit status 1
    empty = tmp_path / "e.log"
    empty.write_text("# planner-sense recording v1\n")
    out = subprocess.run([sys.executable, "-m", "planner.cli.sense", "--replay", str(empty)], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert out.returncode == 1


def test_add_sense_parser_registers_a_subcommand():
    p = argparse.ArgumentParser(prog="planner")
    sub = p.add_subparsers(dest="cmd", required=True)
    add_sense_parser(sub)
    args = p.parse_args(["sense", "--replay", "x.log", "--create-below", "0.25"])
    assert args.func.__name__ == "run_sense" and args.create_below == 0.25 and args.baud == 115200
