"""``planner sense`` on a scripted recording: the output contract of the bench pipeline (text and --json)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import robots
from planner.cli.app import main
from planner.sensing.arduino import LineRecorder
from planner.sensing.echo import EchoSensorModel
from planner.sensing.protocol import EchoReading, format_line
from planner.sensing.trilateration import ranges_to_point

EXACT = EchoSensorModel(noise_std=0.0)
TWO_TICKS = 2 * EXACT.resolution  # a noise-free board: 1.37 mm at 20 C
KEYS = {"seq", "millis", "echo_us", "ranges", "status", "point", "reason", "freeze", "critical_event", "critical_world"}


def _times(p, d=0.02):
    return tuple(EXACT.echo_time_us(r) for r in ranges_to_point(np.asarray(p, float), d))


# (echo times, status, critical event, freeze) with --saturation-tolerance TWO_TICKS and the default thresholds (0.3, 0.36)
SCRIPT = [
    (_times((0.4, 0.03, 0.03)), "located", "none", False),
    (_times((0.25, 0.03, 0.03)), "located", "created", False),
    (_times((0.2, 0.03, -0.03)), "located", "updated", False),
    ((0, 1200, 1190), "partial", "held", False),
    ((1000, 2000, 1000), "invalid", "held", False),  # |Ra - Rb| = 17 cm > 2d
    ((2000, 2000, 2004), "saturated", "removed", True),  # a wall at 34 cm, away from the point: released
    (_times((0.2, 0.03, 0.03)), "located", "created", False),
    ((0, 0, 0), "no_echo", "removed", False),
    ((0, 0, 0), "no_echo", "none", False),
]


@pytest.fixture
def recording(tmp_path):
    path = tmp_path / "script.log"
    with LineRecorder(path) as rec:
        for i, (t, *_) in enumerate(SCRIPT):
            rec.write(format_line(EchoReading(i, 50 * i, t, sum(1 << k for k, x in enumerate(t) if x == 0))),
                      t=100.0 + 0.05 * i)
    return path


def _sense(argv, capsys):
    code = main(["sense", *argv])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    return cap.out, cap.err


def test_json_records(recording, capsys):
    out, err = _sense(["--replay", str(recording), "--json", "--saturation-tolerance", f"{TWO_TICKS:.9f}"], capsys)
    recs = [json.loads(ln) for ln in out.splitlines()]
    assert len(recs) == len(SCRIPT) and "readings=9 " in err
    assert all(set(r) == KEYS for r in recs)
    assert [(r["status"], r["critical_event"], r["freeze"]) for r in recs] == [s[1:] for s in SCRIPT]
    assert [r["seq"] for r in recs] == list(range(len(SCRIPT))) and recs[3]["millis"] == 150
    assert recs[3]["ranges"][0] is None and recs[3]["point"] is None
    assert recs[4]["reason"] == "triangle-inequality" and recs[4]["point"] is None
    # without --frame the triplet frame is the world: the critical point is P / 2
    for r in recs:
        if r["critical_event"] in ("created", "updated"):
            np.testing.assert_allclose(r["critical_world"], np.array(r["point"]) / 2, atol=1e-12)
        elif r["critical_event"] == "held":
            assert r["critical_world"] == recs[2]["critical_world"]
        else:
            assert r["critical_world"] is None
    assert np.linalg.norm(np.array(recs[2]["point"]) - [0.2, 0.03, -0.03]) < 0.05
    # a saturated reading is located on the axis at the common range
    sat = recs[5]
    assert sat["point"][1:] == [0.0, 0.0] and sat["point"][0] == pytest.approx(np.mean(sat["ranges"]), abs=2e-3)


def test_default_tolerance_is_the_sensor_models(recording, capsys):
    """Without --saturation-tolerance, ranges a few mm apart are one surface within the 2 mm noise: saturated, freeze."""
    out, _ = _sense(["--replay", str(recording), "--json"], capsys)
    recs = [json.loads(ln) for ln in out.splitlines()]
    assert recs[2]["status"] == "saturated" and recs[2]["freeze"]  # 6 mm spread < 9.9 mm
    assert recs[2]["point"][1:] == [0.0, 0.0]


def test_danger_freezes_only_close_saturated_readings(recording, capsys):
    out, _ = _sense(["--replay", str(recording), "--json", "--danger-distance", "0.3"], capsys)
    recs = [json.loads(ln) for ln in out.splitlines()]
    sat = [r for r in recs if r["status"] == "saturated"]
    assert sat and all(r["freeze"] == (min(r["ranges"]) < 0.3) for r in sat)
    assert {r["freeze"] for r in sat} == {True, False}
    assert not any(r["freeze"] for r in recs if r["status"] != "saturated")


def test_text_lines(recording, capsys):
    out, _ = _sense(["--replay", str(recording), "--saturation-tolerance", f"{TWO_TICKS:.9f}"], capsys)
    lines = out.splitlines()
    assert len(lines) == len(SCRIPT) + 1 and lines[-1].startswith("# readings=9 ")
    assert "P=(" in lines[0] and "critical" not in lines[0]
    assert "critical created at (" in lines[1] and lines[1].endswith("(triplet)")
    assert "critical updated at" in lines[2]
    assert "partial  critical held at" in lines[3]
    assert "rejected: triangle-inequality  critical held" in lines[4]
    assert "SATURATED (large obstacle): freeze" in lines[5] and lines[5].endswith("critical removed")
    assert "no echo  critical removed" in lines[7] and lines[8].endswith("no echo")


def test_frame_places_the_critical_point_in_the_world(recording, capsys):
    q = "0.2,-0.3,0.4,0.1,0.0"
    out, _ = _sense(["--replay", str(recording), "--json", "--saturation-tolerance", f"{TWO_TICKS:.9f}",
                     "--frame", "tri_3_125_up", "--q", q], capsys)
    recs = [json.loads(ln) for ln in out.splitlines()]
    M = robots.nlink_arm(n_links=4).frame_placement(np.array([float(x) for x in q.split(",")]), "tri_3_125_up")
    r = recs[1]
    assert r["critical_event"] == "created"
    np.testing.assert_allclose(r["critical_world"], M.act(np.array(r["point"]) / 2), atol=1e-12)
    assert not np.allclose(r["critical_world"], np.array(r["point"]) / 2)
