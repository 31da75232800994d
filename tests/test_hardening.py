"""Every bad input a clear error, nothing lost, no hang (one section per numbered item)."""

from __future__ import annotations

import logging
import math
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import serial

import robots
from planner.cli.app import main
from planner.ik import PolynomialIK
from planner.ik.result import critical_off_plane, validate_inputs
from planner.ik.polynomial import initial_guess
from planner.model.known import KnownGeometry
from planner.model.obstacles import MAX_EXTENT, Column, Sphere
from planner.sensing.model import FAR_AWAY
from planner.sensing.pipeline import SensingPipeline
from planner.smoothing import trajopt_nlp
from planner.sensing.arduino import (
    LineRecorder,
    PortError,
    ReplayReader,
    SerialReader,
    WarningLimiter,
    read_recording,
)
from planner.sensing.echo import EchoSensorModel
from planner.sensing.sound import speed_of_sound
from planner.sensing.protocol import EchoReading, format_line
from planner.sensing.trilateration import TrilaterationError, medians, ranges_to_point, trilaterate
from planner.core.errors import InvalidSetting

REPO = Path(__file__).resolve().parents[1]


def _good(seq: int) -> bytes:
    return format_line(EchoReading(seq, 37 * seq, (1748, 1804, 1776), 0))


def _recording_line(t: float, raw: bytes) -> bytes:
    return f"{t:.6f} ".encode() + raw.decode("latin-1").encode("unicode_escape") + b"\n"


def _run(argv, capsys):
    code = main(argv)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _assert_usage_error(argv, capsys, *words):
    code, out, err = _run(argv, capsys)
    assert code == 2, (argv, code, err)
    assert "Traceback" not in err and err.strip().count("\n") == 0 and "error:" in err, err
    for w in words:
        assert w in err, (w, err)
    return err


# -- 1. replay of bytes that are not UTF-8 ---------------------------------------------------------------------------
def test_replay_bad_byte_costs_only_its_line(tmp_path, capsys):
    path = tmp_path / "r.log"
    lines = [b"# planner-sense recording v1\n"] + [_recording_line(100.0 + i, _good(i)) for i in range(3)]
    lines.insert(2, b"\xff\xfe bad \x80 line\n")  # in the first 8 kB, after a good line
    lines.append(b"100.5 \xc3\x28\n")
    lines.append(_recording_line(101.0, _good(3)))
    path.write_bytes(b"".join(lines))
    reader = ReplayReader(path)
    assert [r.seq for r in reader.readings()] == [0, 1, 2, 3]
    assert reader.stats.unreadable == 2 and reader.stats.good == 4
    code, out, err = _run(["sense", "--replay", str(path)], capsys)
    assert code == 0 and "Traceback" not in err and "good=4" in out and "unreadable=2" in out


# -- 2. ports: permanent errors at once, recordings not truncated -----------------------------------------------------
@pytest.mark.parametrize("port,baud", [("/dev/nonexistent", 115200), ("nosuch://x", 115200), ("/dev/null", 115200)])
def test_permanent_port_errors_raise_at_once(port, baud):
    reader = SerialReader(port, baud)
    with pytest.raises(PortError, match="cannot open port"):
        reader.readings(duration=30.0)  # raises from the call: no retry loop
    reader.close()


def test_invalid_baud_is_refused():
    with pytest.raises(InvalidSetting, match="baud"):
        SerialReader("loop://", -5)
    with pytest.raises(PortError):  # pyserial refuses what the check lets through
        SerialReader("loop://", 10**12).readings(max_lines=1)


def test_nonexistent_port_leaves_recording_unchanged(tmp_path, capsys):
    existing = tmp_path / "existing.log"
    existing.write_bytes(b"# planner-sense recording v1\n1.000000 precious\\r\\n\n")
    before = existing.read_bytes()
    code, _, err = _run(["sense", "--port", "/dev/nonexistent", "--record", str(existing)], capsys)
    assert code == 2 and "Traceback" not in err and "cannot open port" in err
    assert existing.read_bytes() == before


class _FakePort:
    def __init__(self, chunks):
        self.chunks = list(chunks)

    @property
    def in_waiting(self):
        return len(self.chunks[0]) if self.chunks else 0

    def read(self, n):
        if not self.chunks:
            raise serial.SerialException("gone")
        return self.chunks.pop(0)

    def close(self):
        pass


def test_recording_appends_unless_overwrite_and_opens_after_the_port(tmp_path):
    rec = tmp_path / "rec.log"
    rec.write_text("# planner-sense recording v1\n5.000000 old\\r\\n\n")
    ports = [_FakePort([_good(1)])]

    def opener(p, b, t):
        assert rec.read_text().startswith("# planner-sense recording v1\n5.000000 old")  # untouched before opening
        return ports.pop(0)

    reader = SerialReader("fake://", open_port=opener, record=rec)
    assert [r.seq for r in reader.readings(max_readings=1)] == [1]
    reader.close()
    raws = [raw for _, raw in read_recording(rec)]
    assert raws == [b"old\r\n", _good(1)]
    assert rec.read_text().count("# planner-sense recording v1") == 1
    reader = SerialReader("fake://", open_port=lambda p, b, t: _FakePort([_good(2)]), record=rec, overwrite=True)
    assert [r.seq for r in reader.readings(max_readings=1)] == [2]
    reader.close()
    assert [raw for _, raw in read_recording(rec)] == [_good(2)]


def test_transient_disconnect_reconnects():
    ports = [_FakePort([_good(1)]), OSError("re-enumerating"), _FakePort([_good(2)])]

    def opener(p, b, t):
        item = ports.pop(0)
        if isinstance(item, BaseException):
            raise item
        return item

    reader = SerialReader("fake://", open_port=opener, backoff_initial=0.001)
    assert [r.seq for r in reader.readings(max_readings=2, duration=30.0)] == [1, 2]
    assert (reader.stats.disconnects, reader.stats.reconnects) == (1, 1)


# -- 3. resynchronisation on '$' ------------------------------------------------------------------------------------
def test_reader_resynchronises_on_dollar(tmp_path):
    g = [_good(i) for i in range(6)]
    chunks = [
        g[0],
        b"\x7f" + g[1],  # one stray byte
        g[2][:20] + g[3],  # an unterminated partial frame, then a frame
        b"noise noise" + g[4][:9], g[4][9:],  # line noise, a frame split across reads
        b"#" * 80 + g[5],  # a run longer than a line before the frame
    ]
    rec = tmp_path / "rec.log"
    reader = SerialReader("fake://", open_port=lambda p, b, t: _FakePort(list(chunks)), record=rec)
    got = [r.seq for r in reader.readings(max_readings=5, duration=30.0)]
    reader.close()
    assert got == [0, 1, 3, 4, 5]  # only the frame cut off by the partial one (2) is lost
    assert reader.stats.resync == 4 and reader.stats.good == 5
    replay = ReplayReader(rec)
    assert [r.seq for r in replay.readings()] == got
    assert replay.stats.resync == reader.stats.resync and replay.stats.good == 5


def test_over_long_run_keeps_the_frame_after_the_last_dollar():
    g = _good(7)
    chunks = [b"x" * 100 + g[:30], g[30:]]
    reader = SerialReader("fake://", open_port=lambda p, b, t: _FakePort(list(chunks)))
    assert [r.seq for r in reader.readings(max_readings=1, duration=30.0)] == [7]


# -- 4. usage errors: exit 2, one line, no traceback ----------------------------------------------------------------
@pytest.fixture
def good_log(tmp_path):
    path = tmp_path / "good.log"
    with LineRecorder(path) as rec:
        for i in range(3):
            rec.write(_good(i), t=100.0 + 0.01 * i)
    return path


@pytest.mark.parametrize(
    "argv,word",
    [
        (["ik", "--n-links", "0", "--target", "0.5", "0", "0.2"], "n_links"),
        (["ik", "--total-length", "0", "--target", "0.5", "0", "0.2"], "total_length"),
        (["ik", "--total-length", "-1", "--target", "0.5", "0", "0.2"], "total_length"),
        (["ik", "--total-length", "nan", "--target", "0.5", "0", "0.2"], "total_length"),
        (["ik", "--target", "nan", "0", "0.2"], "target"),
        (["ik", "--n-links", "500", "--target", "0.5", "0", "0.2"], "n_links"),
    ],
)
def test_ik_usage_errors(argv, word, capsys):
    _assert_usage_error(argv, capsys, word)


@pytest.mark.parametrize(
    "extra,word",
    [
        (["--create-below", "-1"], "create_below"),
        (["--create-below", "nan"], "create_below"),
        (["--create-below", "0.3", "--release-above", "0.2"], "release_above"),
        (["--frame", "tri_1_125_up", "--q", "0,1,x"], "--q"),
        (["--frame", "tri_1_125_up", "--q", "0,0"], "--q"),
        (["--saturation-tolerance", "-1"], "saturation_tolerance"),
        (["--saturation-tolerance", "nan"], "saturation_tolerance"),
        (["--danger-distance", "-0.1"], "danger_distance"),
        (["--danger-distance", "inf"], "danger_distance"),
        (["--frame", "nosuch"], "nosuch"),
        (["--spacing", "0"], "spacing"),
        (["--temperature-c", "-300"], "absolute zero"),
        (["--temperature-c", "nan"], "temperature"),
        (["--max-readings", "0"], "max_readings"),
        (["--duration", "-1"], "duration"),
        (["--n-links", "0", "--frame", "tri_1_125_up"], "n_links"),
    ],
)
def test_sense_usage_errors(extra, word, good_log, capsys):
    _assert_usage_error(["sense", "--replay", str(good_log), *extra], capsys, word)


def test_sense_source_errors(tmp_path, capsys):
    _assert_usage_error(["sense", "--replay", str(tmp_path / "missing.log")], capsys, "No such file")
    _assert_usage_error(["sense", "--replay", str(tmp_path)], capsys, "directory")
    _assert_usage_error(["sense", "--port", "/dev/nonexistent", "--record", str(tmp_path / "no" / "r.log")], capsys, "does not exist")
    assert not (tmp_path / "no").exists()


def test_realtime_replay_with_absurd_timestamps_does_not_hang(tmp_path, capsys):
    path = tmp_path / "r.log"
    path.write_bytes(
        b"".join([
            b"# planner-sense recording v1\n",
            _recording_line(100.0, _good(0)),
            _recording_line(1e300, _good(1)).replace(b"1" + b"0" * 300 + b".000000", b"1e300"),
            b"inf " + _good(2).replace(b"\r\n", b"\\r\\n") + b"\n",
            _recording_line(3e9, _good(3)),  # a jump of 95 years
            _recording_line(50.0, _good(4)),  # and back
            _recording_line(50.2, _good(5)),
        ])
    )
    sleeps: list[float] = []
    reader = ReplayReader(path, realtime=True, sleep=sleeps.append)
    assert [r.seq for r in reader.readings()] == [0, 3, 4, 5]
    assert reader.stats.unreadable == 2
    assert all(0 < s <= reader.max_gap for s in sleeps) and len(sleeps) >= 1  # only the 0.2 s step is slept
    code, out, err = _run(["sense", "--replay", str(path), "--realtime"], capsys)
    assert code == 0 and "Traceback" not in err


# -- 5. impossible physical settings ----------------------------------------------------------------------------------
def test_sensor_physics_refused():
    for t in (-300.0, -273.15, math.nan, math.inf):
        with pytest.raises(InvalidSetting, match="temperature"):
            speed_of_sound(t)
        with pytest.raises(InvalidSetting, match="temperature"):
            EchoSensorModel(temperature_c=t)
    with pytest.raises(InvalidSetting, match="max_range"):
        EchoSensorModel(min_range=1.0, max_range=0.5)
    with pytest.raises(InvalidSetting, match="noise_std"):
        EchoSensorModel(noise_std=-0.001)
    assert speed_of_sound(20.0) == pytest.approx(343.42)


def test_arm_and_ik_arguments_refused():
    with pytest.raises(InvalidSetting, match="n_links"):
        robots.nlink_arm(n_links=True)
    with pytest.raises(InvalidSetting, match="jerk_limit"):
        robots.nlink_arm(4, jerk_limit=math.nan)
    with pytest.raises(InvalidSetting, match="triplet_spacing"):
        robots.nlink_arm(4, triplet_spacing=-1)
    with pytest.raises(InvalidSetting, match="n_critical"):
        PolynomialIK(robots.nlink_arm(4), n_critical=2.5)


def test_same_words_in_library_and_cli(good_log, capsys):
    with pytest.raises(InvalidSetting) as lib:
        speed_of_sound(-300)
    err = _assert_usage_error(["sense", "--replay", str(good_log), "--temperature-c", "-300"], capsys)
    assert str(lib.value) in err


ABSURD = [1e308, 1e200, 1e20, 1e-300, 5e-324, -0.0]


@pytest.mark.parametrize("value", ABSURD)
@pytest.mark.parametrize("name", ["total_length", "link_lengths", "shoulder_height", "link_radius", "link_mass_per_m",
                                  "pitch_limit", "base_limit", "velocity_limit", "acceleration_limit", "jerk_limit",
                                  "effort_margin", "triplet_spacing"])
def test_absurd_arm_numbers_refused_by_the_builder(name, value):
    if name == "shoulder_height" and value < 1.0:  # 0 and tiny shoulder heights are valid: the arm builds
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert robots.nlink_arm(4, shoulder_height=value).shoulder_height == value
        return
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # refused before any product overflows
        with pytest.raises(InvalidSetting, match=rf"^{re.escape(name)} must be "):
            robots.nlink_arm(4, **{name: value})


def test_arm_lengths_and_triplets_refused_by_the_builder():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(InvalidSetting, match=r"link_lengths\[3\] must be <= 100 m"):
            robots.nlink_arm(4, link_lengths=[0.5, 0.5, 0.5, 1e308])
        with pytest.raises(InvalidSetting, match="reach .* must be <= 100 m"):
            robots.nlink_arm(4, link_lengths=[60, 50, 1, 1])
        with pytest.raises(InvalidSetting, match=r"link_lengths\[0\] must be >= 0.001 m"):
            robots.nlink_arm(4, link_lengths=[1e-300, 1, 1, 1])
        with pytest.raises(InvalidSetting, match=r"total_length must be >= 0.256 m .* for each of 256 links"):
            robots.nlink_arm(256, total_length=0.1)  # refused before Pinocchio allocates anything
        with pytest.raises(InvalidSetting, match="offset"):
            robots.nlink_arm(2, triplets=[robots.SensorTripletFrame("x", 1, 1e308)])
        with pytest.raises(InvalidSetting, match="spacing"):
            robots.nlink_arm(2, triplets=[robots.SensorTripletFrame("x", 1, 0.1, spacing=5e-324)])
    # the edges themselves build and solve
    for length, target in ((robots.nlink.MAX_REACH, [60.0, 10.0, 5.0]), (4 * robots.nlink.MIN_LINK_LENGTH, [0.0025, 0.001, 0.3])):
        arm = robots.nlink_arm(4, total_length=length)
        assert PolynomialIK(arm).solve(np.array(target), np.zeros((0, 3))).success


@pytest.mark.parametrize("length", ["1e308", "1e-300", "5e-324", "1e20"])
def test_absurd_length_same_words_in_library_and_cli(length, capsys):
    with pytest.raises(InvalidSetting) as lib:
        robots.nlink_arm(4, total_length=float(length))
    err = _assert_usage_error(["ik", "--total-length", length, "--target", "0.5", "0.2", "0"], capsys, "total_length")
    assert err == f"planner: error: {lib.value}\n"


@pytest.mark.parametrize("flags", [[], ["-W", "error"]])
def test_cli_absurd_length_is_one_line_with_and_without_warnings_as_errors(flags):
    """urdfdom's 'joint xml is not initialized correctly' and the overflow RuntimeWarning never show."""
    out = subprocess.run([sys.executable, *flags, "-m", "planner.cli", "ik", "--total-length", "1e308", "--target", "0.5", "0.2", "0"],
                         capture_output=True, text=True, timeout=120, cwd=REPO)
    assert out.returncode == 2, out.stderr
    assert out.stderr == "planner: error: total_length must be <= 100 m (robots.nlink.MAX_REACH), got 1e+308 m\n"
    assert out.stdout == ""


def test_cli_valid_ik_leaks_no_warning():
    out = subprocess.run([sys.executable, "-W", "error", "-m", "planner.cli", "ik", "--target", "0.5", "0.2", "0"],
                         capture_output=True, text=True, timeout=300, cwd=REPO)
    assert out.returncode == 0 and out.stderr == "", out.stderr
    assert "success: True" in out.stdout


# -- 6. a limit on N ----------------------------------------------------------------------------------------------------
def test_arm_size_limit():
    with pytest.raises(InvalidSetting, match="<= 256"):
        robots.nlink_arm(257)
    with pytest.raises(InvalidSetting, match="<= 256"):
        robots.nlink_arm(5000)


@pytest.mark.slow
def test_largest_arm_builds():
    arm = robots.nlink_arm(robots.nlink.MAX_LINKS)
    assert arm.n_links == 256 and arm.nq == 257
    np.testing.assert_allclose(arm.chain_points(arm.neutral())[-1], [arm.reach, 0.0, arm.shoulder_height], atol=1e-9)


# -- 7. silent wrong numbers ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("scale", [1e154, 1e200, 1e300])
def test_trilateration_without_span_does_not_overflow(scale):
    p_unit, d_unit = np.array([0.3, 0.05, -0.02]), 0.02
    ranges = ranges_to_point(p_unit, d_unit) * scale
    got = trilaterate(*ranges, d_unit * scale, span=None)
    np.testing.assert_allclose(got, p_unit * scale, rtol=1e-9, atol=1e-9 * scale)
    if scale > 1e155:  # squares in m^2 cannot be represented: said, not NaN
        with pytest.raises(TrilaterationError, match="non-finite"):
            medians(*ranges, d_unit * scale, span=None)
    # a spacing too small for the ranges in double precision: an error or finite numbers, never NaN
    try:
        out = trilaterate(*ranges, 0.02, span=None)
    except TrilaterationError:
        pass
    else:
        assert np.all(np.isfinite(out))


def test_off_plane_critical_point_is_refused_or_reported():
    arm = robots.nlink_arm(4)
    target = [0.7, 0.0, 0.2]
    with pytest.raises(ValueError, match="arm plane"):
        validate_inputs(arm, target, [[0.35, 2.0, 0.5]], None, 1)
    with pytest.raises(ValueError, match="arm plane"):
        PolynomialIK(arm, n_critical=1).solve(target, [[0.35, -1.5, 0.5]])
    t, c, _ = validate_inputs(arm, target, [[0.35, 0.1, 0.5]], None, 1)
    np.testing.assert_allclose(critical_off_plane(t, c), [0.1])


def test_cli_ik_reports_the_projection(capsys):
    code, out, _ = _run(["ik", "--target", "0.7", "0", "0.2", "--critical-point", "0.35", "0.1", "0.5"], capsys)
    assert code in (0, 1) and "off the arm plane" in out and "1.000e-01 m" in out


# -- 8. bounded warnings -----------------------------------------------------------------------------------------------
def test_warning_limiter_summarises():
    now = [0.0]
    msgs: list[str] = []

    class _Log:
        def warning(self, fmt, *a):
            msgs.append(fmt % a)

    lim = WarningLimiter(5.0, clock=lambda: now[0], logger=_Log())  # type: ignore[arg-type]
    for i in range(10_001):
        now[0] = i * 1e-3  # 10 s of bad input, one every ms
        lim.note("garbage", f"line {i}")
    assert len(msgs) == 3  # at once, after 5 s, after 10 s
    assert msgs[0].startswith("bad input (garbage=1)") and msgs[1].startswith("5000 bad inputs in the last 5.0 s")
    lim.note("checksum", "one more")
    lim.flush()
    assert len(msgs) == 4 and "checksum=1" in msgs[3] and lim.emitted == 4


def test_random_megabyte_then_good_frames(tmp_path, capsys, caplog):
    rng = np.random.default_rng(12)
    path = tmp_path / "random.log"
    good = b"".join(_recording_line(200.0 + 0.01 * i, _good(i)) for i in range(100))
    path.write_bytes(b"# planner-sense recording v1\n" + rng.integers(0, 256, 1 << 20, dtype=np.uint8).tobytes() + b"\n" + good)
    with caplog.at_level(logging.WARNING, logger="planner.sensing.arduino"):
        code, out, err = _run(["sense", "--replay", str(path), "--json"], capsys)
    assert code == 0 and "Traceback" not in err
    assert len(out.splitlines()) == 100
    assert "readings=100 " in err and "good=100" in err
    warnings = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert 1 <= len(warnings) <= 20  # thousands of bad lines; a summary every 5 s


# -- 8b. no CasADi "NaN detected" / "Inf detected" lines (printed from C++: captured at the fd level) ------------------
def _no_casadi_warning(capfd):
    out, err = capfd.readouterr()
    for text in ("NaN detected", "Inf detected"):
        assert text not in out + err, out + err


NAN_TARGET = np.array([0.6, 0.2, 0.35])
# interpolation nodes that coincide in X: CasADi's Newton rootfinder stepped to NaN on these (singular everywhere)
COINCIDENT_NODES = {
    "at the shoulder": [[0.0, 0.0, 0.3]],
    "on the base axis above the shoulder": [[0.0, 0.0, 0.5]],
    "at the target": [NAN_TARGET.tolist()],
    "two at one point": [[0.3, 0.1, 0.32], [0.3, 0.1, 0.32]],
    "one at the shoulder, one free": [[0.3, 0.1, 0.32], [0.0, 0.0, 0.3]],
}


@pytest.fixture(scope="module")
def arm1m():
    return robots.nlink_arm(4, total_length=1.0)


@pytest.mark.parametrize("name", list(COINCIDENT_NODES))
def test_newton_on_coincident_nodes_prints_no_nan(name, arm1m, capfd):
    crit = np.array(COINCIDENT_NODES[name])
    capfd.readouterr()
    newton = PolynomialIK(arm1m, n_critical=len(crit), solver="newton").solve(NAN_TARGET, crit)
    ipopt = PolynomialIK(arm1m, n_critical=len(crit), solver="ipopt").solve(NAN_TARGET, crit)
    _no_casadi_warning(capfd)
    assert "interpolation nodes coincide" in newton.message  # skipped, straight to IPOPT: same answer
    assert newton.success == ipopt.success
    if ipopt.success:
        np.testing.assert_allclose(newton.q, ipopt.q, atol=1e-9)


def test_cli_newton_critical_point_on_the_base_axis():
    out = subprocess.run([sys.executable, "-W", "error", "-m", "planner.cli", "ik", "--solver", "newton",
                          "--target", "0.6", "0.2", "0.35", "--critical-point", "0", "0", "0.3"],
                         capture_output=True, text=True, timeout=300, cwd=REPO)
    assert out.returncode == 0 and out.stderr == "", out.stderr
    assert "NaN detected" not in out.stdout and "success: True" in out.stdout


def test_singular_clearance_inputs_print_no_nan(arm1m, capfd):
    """A sweep over the clearance NLP's non-differentiable points (distance 0 of a link to a point or segment,
    the shoulder, the base axis, the reach boundary): the smooth distance keeps every derivative finite."""
    chain = arm1m.chain_points(initial_guess(arm1m, NAN_TARGET))
    edge = np.array([1.0, 0.0, 0.3])  # stretched: |target - shoulder| = reach
    obs = PolynomialIK(arm1m, n_obstacles=1, clearance=0.02)
    sph = PolynomialIK(arm1m, n_critical=1, n_spheres=2, known=KnownGeometry(), clearance=0.02)

    def slots(c, r):
        s = np.zeros((4, 2))
        s[:3] = FAR_AWAY[:, None]
        s[:3, 0], s[3, 0] = c, r
        return s

    capfd.readouterr()
    for j, p in enumerate(chain):
        obs.reset()
        obs.solve(NAN_TARGET, obstacles=((p, p, 0.0),))  # a point obstacle on a joint
        sph.reset()
        sph.solve(NAN_TARGET, [[0.3, 0.1, 0.32]], spheres=slots(p, 0.0))
    for j in range(len(chain) - 1):
        obs.reset()
        obs.solve(NAN_TARGET, obstacles=((chain[j], chain[j + 1], 0.01),))  # a capsule along a link
    obs.reset()
    obs.solve(NAN_TARGET, obstacles=(Column(0.0, 0.0, 0.01, 0.0, 1.0),))  # on the base axis, through the shoulder
    obs.reset()
    obs.solve(edge, obstacles=((FAR_AWAY, FAR_AWAY, 0.0),))
    sph.reset()
    sph.solve(edge, [[0.5, 0.0, 0.3]], spheres=slots(FAR_AWAY, 0.0))
    _no_casadi_warning(capfd)


def test_far_or_non_finite_obstacle_data_is_refused(arm1m, capfd):
    """Squares of coordinates beyond ~1e154 m overflowed in the smooth distance: IPOPT got inf and NaN."""
    obs = PolynomialIK(arm1m, n_obstacles=1, clearance=0.02)
    sph = PolynomialIK(arm1m, n_spheres=1, clearance=0.02)
    capfd.readouterr()
    bad = [Sphere((1e200, 0.0, 0.0), 0.05), Sphere((math.nan, 0.0, 0.0), 0.05), Sphere((0.5, 0.0, 0.0), math.inf),
           Column(0.3, 0.1, 0.05, 0.6, 1e200), Sphere((0.5, 0.0, 0.0), -0.1)]
    for ob in bad:
        with pytest.raises(InvalidSetting, match=r"obstacle 0 \((sphere|column)\)"):
            obs.solve(NAN_TARGET, obstacles=(ob,))
        with pytest.raises(InvalidSetting, match="obstacle 0"):
            trajopt_nlp.capsules([ob])
    with pytest.raises(InvalidSetting, match="sensed spheres: .* within 1e\\+06 m"):
        sph.solve(NAN_TARGET, spheres=np.array([[1e200], [0.0], [0.0], [0.0]]))
    with pytest.raises(ValueError, match="MAX_EXTENT"):
        KnownGeometry(mapped=(Sphere((1e200, 0.0, 0.0), 0.1),))
    with pytest.raises(ValueError, match="base_top"):
        KnownGeometry(base_top=math.inf)
    with pytest.raises(ValueError, match="MAX_EXTENT"):
        KnownGeometry(floor_z=-1e300)
    _no_casadi_warning(capfd)
    # the edge itself is accepted
    assert obs.solve(NAN_TARGET, obstacles=(Sphere((MAX_EXTENT, 0.0, 0.0), 0.05),)).success


# -- 9. experiment names ------------------------------------------------------------------------------------------------
def test_experiment_name_cannot_be_a_path(tmp_path, capsys):
    marker = tmp_path / "ran"
    evil = tmp_path / "evil.py"
    evil.write_text(f"open({str(marker)!r}, 'w').write('x')\ndef run(**kw):\n    return {{}}\n")
    rel = Path("..") / Path(*[".."] * 10) / evil.relative_to("/")
    for name in (str(evil.with_suffix("")), str(rel.with_suffix("")), "../README", "list/../x"):
        _assert_usage_error(["experiment", name], capsys, "unknown experiment")
    assert not marker.exists()


def test_version_and_debug(capsys):
    code, out, _ = _run(["--version"], capsys)
    assert code == 0 and out.startswith("planner ")
    code, _, err = _run(["--debug", "ik", "--n-links", "0", "--target", "0.5", "0", "0.2"], capsys)
    assert code == 2 and "Traceback" in err and "n_links" in err


@pytest.mark.parametrize("kw", [{"spacings": {"t": 0.0}}, {"spacings": {"t": -0.02}}, {"spacings": {"t": float("nan")}},
                                {"spacings": {}}, {"saturation_tolerance": -1e-3},
                                {"saturation_tolerance": float("nan")}, {"create_below": float("inf")},
                                {"danger_distance": float("nan")}])
def test_sensing_pipeline_refuses_impossible_settings(kw):
    kw = {"spacings": {"t": 0.02}, **kw}
    with pytest.raises(ValueError):
        SensingPipeline(EchoSensorModel(), **kw)
