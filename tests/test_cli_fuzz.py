"""Property-based fuzz of the CLI: any argument vector ends in exit 0, 1 or 2, never a traceback.

Runs in-process (``planner.cli.app.main(argv)``, stdout/stderr captured) so that
2000 vectors stay fast. Generated values keep every call cheap: small arms
(``--n-links`` at most 6 when valid), ports that fail to open at once, small
recordings, experiment names that are never real experiments (``list``
aside).
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.cli.app import main
from planner.sensing.arduino import LineRecorder
from planner.sensing.protocol import EchoReading, format_line

NUMBERS = ["0", "1", "-1", "0.3", "0.25", "2.5", "nan", "inf", "-inf", "1e308", "-300", "x", "", "1,2", "0x10"]
SMALL_INTS = ["1", "2", "3", "4", "6", "0", "-1", "257", "500", "2.5", "nan", "x", "True"]


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("fuzz")
    good = d / "good.log"
    with LineRecorder(good) as rec:
        rec.mark_connect("/dev/fake", t=99.0)
        for i in range(4):
            rec.write(format_line(EchoReading(i, 37 * i, (1180, 1180, 1164), 0)), t=100.0 + 1e-3 * i)
        rec.write(b"garbage\r\n", t=100.01)
    empty = d / "empty.log"
    empty.write_text("# planner-sense recording v1\n")
    noise = d / "noise.log"
    noise.write_bytes(bytes(range(256)) * 8 + b"\n1e300 $ECHO\n")
    existing = d / "existing.log"
    existing.write_text("# planner-sense recording v1\n1.000000 keep\\r\\n\n")
    return {"good": good, "empty": empty, "noise": noise, "dir": d, "missing": d / "missing.log", "existing": existing,
            "nodir": d / "no" / "r.log"}


def _value(pool):
    return st.sampled_from(pool)


def _opt(name: str, values: st.SearchStrategy) -> st.SearchStrategy:
    return st.tuples(st.just(name), values).map(list)


def _ik_vectors() -> st.SearchStrategy:
    coord = _value(["0.5", "0.6", "0.2", "0", "-0.3", "0.1", "5", "nan", "x"])
    opts = st.lists(
        st.one_of(
            _opt("--n-links", _value(SMALL_INTS)),
            _opt("--total-length", _value(NUMBERS)),
            _opt("--solver", _value(["ipopt", "newton", "reference", "nosuch"])),
            st.tuples(st.just("--critical-point"), coord, coord, coord).map(list),
            st.tuples(st.just("--target"), coord, coord, coord).map(list),
            st.just(["--target", "0.5"]),  # too few values
            st.just(["--bogus"]),
        ),
        max_size=4,
    )
    return opts.map(lambda parts: ["ik"] + [tok for part in parts for tok in part])


def _sense_vectors(files: dict[str, Path]) -> st.SearchStrategy:
    paths = [str(files[k]) for k in ("good", "empty", "noise", "dir", "missing")]
    ports = ["/dev/nonexistent", "nosuch://x", "/dev/null", ""]
    records = [str(files["existing"]), str(files["nodir"]), str(files["dir"])]
    opts = st.lists(
        st.one_of(
            _opt("--replay", _value(paths)),
            _opt("--port", _value(ports)),
            _opt("--record", _value(records)),
            _opt("--baud", _value(["115200", "0", "-5", "x", "1e12", "9600"])),
            _opt("--spacing", _value(NUMBERS)),
            _opt("--create-below", _value(NUMBERS)),
            _opt("--release-above", _value(NUMBERS)),
            _opt("--temperature-c", _value(NUMBERS)),
            _opt("--saturation-tolerance", _value(NUMBERS)),
            _opt("--danger-distance", _value(NUMBERS)),
            _opt("--frame", _value(["tri_1_125_up", "tri_2_125_up", "nosuch", ""])),
            _opt("--n-links", _value(SMALL_INTS)),
            _opt("--q", _value(["0,0,0,0,0", "0,0,0", "a,b", "nan,0,0,0,0", "0.1,0.2,0.1,0,0", ""])),
            _opt("--max-lines", _value(SMALL_INTS)),
            _opt("--max-readings", _value(SMALL_INTS)),
            _opt("--duration", _value(["0.5", "1", "0", "-1", "nan", "x"])),
            st.just(["--json"]), st.just(["--realtime"]), st.just(["--overwrite"]), st.just(["-v"]),
        ),
        max_size=6,
    )
    return opts.map(lambda parts: ["sense"] + [tok for part in parts for tok in part])


def _other_vectors() -> st.SearchStrategy:
    return st.one_of(
        st.lists(_value(["--version", "--help", "-h", "--debug", "nosuch", "ik", "sense", "experiment"]), max_size=2),
        st.tuples(st.just("experiment"), _value(["list", "nope", "../x", "/etc/passwd", "", "..", "experiments/x"]),
                  st.lists(_value(["--quick", "--bogus"]), max_size=1)).map(lambda t: [t[0], t[1], *t[2]]),
        st.lists(st.text(alphabet=st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=8), max_size=4),
    )


@pytest.fixture(scope="module")
def argv_vectors(files) -> st.SearchStrategy:
    """Every argument vector the fuzz draws from (built once: building a strategy costs more than a CLI call)."""
    return st.one_of(_ik_vectors(), _sense_vectors(files), _other_vectors())


@given(data=st.data())
@settings(max_examples=2000, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
def test_cli_exit_codes_and_no_traceback(files, argv_vectors, data):
    argv = data.draw(argv_vectors, label="argv")
    before = files["existing"].read_bytes()
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    stderr = err.getvalue()
    assert code in (0, 1, 2), (argv, code, stderr)
    if "--debug" not in argv:
        assert "Traceback" not in stderr, (argv, stderr)
    assert "internal error" not in stderr, (argv, stderr)
    if code == 2:
        assert stderr.strip(), argv  # a usage error always says why
    if "--overwrite" not in argv:
        assert files["existing"].read_bytes() == before, argv  # no port ever opens: the recording is untouched
