"""The detection limit (planner.evaluation.detection): measured with the simulators' echo model, checked against
the layout's own coverage statement, and the scorer marking scenes that hold an obstacle below it (issue 21)."""

from __future__ import annotations

import math

import coal
import numpy as np
import pinocchio as pin
import pytest

import robots
from experiments import detection_limit as experiment
from planner.core.errors import InvalidSetting
from planner.evaluation.detection import (
    LIMITS,
    LOOK,
    WIDTH_TOL,
    _probe,
    _seen,
    _Sensors,
    below_limit,
    detection_limit,
    obstacle_width,
    probe_kind,
)
from planner.evaluation.scoring import detection_scores
from planner.model.obstacles import Box, Capsule, Column, Sphere, Wall
from planner.sensing.echo import EchoSensorModel
from planner.world.echoes import true_range
from planner.world.scenario import make_scenario


@pytest.fixture(scope="module")
def arm():
    return make_scenario(n_links=8).arm


def test_the_experiment_measures_the_scorers_limits_at_the_design_range(tmp_path):
    """``planner experiment detection_limit --quick``: the look directions at the design range, for N = 8. LIMITS
    (what the scorer marks with) is that measurement; the files are written."""
    m = experiment.run(tmp_path, quick=True)
    for kind in ("rod", "sphere"):
        assert abs(m["measured_limits_m"]["8"][kind] - LIMITS[kind]) <= WIDTH_TOL
        points = [p for p in m["points"] if p["kind"] == kind]
        assert {p["bearing_deg"] for p in points} == set(LOOK.values())
        assert all(0.0 < p["blind_at_m"] < 1.0 for p in points)  # the next narrower probe is missed: said where
    assert {f.name for f in tmp_path.iterdir()} >= {"metrics.json", "curve.csv", "curve.png", "README.md"}
    assert "| 10 |" in (tmp_path / "README.md").read_text()


def test_a_probe_at_the_limit_is_seen_everywhere_and_a_narrower_one_is_missed_where_it_says(arm):
    sensors = _Sensors(arm, EchoSensorModel())
    p = detection_limit(arm, 0.10, LOOK["left"], kind="rod", _sensors=sensors)
    rng = np.random.default_rng(1)
    for t in rng.uniform(0.02, arm.reach - 0.02, 40):  # anywhere along the chain, not only on the scan's grid
        assert _seen(sensors, _probe(arm, "rod", float(t), 0.10, 0.0, p.width + WIDTH_TOL), 0.25)
    assert not _seen(sensors, _probe(arm, "rod", p.blind_at, 0.10, 0.0, p.width - WIDTH_TOL), 0.25)


def test_the_measurement_keeps_the_layouts_coverage_statement():
    """robots.layout.Coverage states that every obstacle at least min_width wide in front of a link is seen from
    design_range on: the measured rod limit there is no wider."""
    scen = make_scenario(n_links=4)
    cov = scen.coverage
    p = detection_limit(scen.arm, cov.design_range, LOOK["right"], kind="rod")
    assert p.width <= cov.min_width + WIDTH_TOL


def test_between_the_look_directions_a_compact_obstacle_is_not_seen(arm):
    p = detection_limit(arm, 0.10, 45.0, kind="sphere")
    assert math.isinf(p.width)


@pytest.mark.parametrize("directions", [robots.ALL_ROUND, robots.SWEEP])
@pytest.mark.parametrize("radius", [0.02, 0.04, 0.08])
def test_the_wedge_gap_is_where_a_cone_from_the_links_surface_first_meets_a_sphere_in_the_wedge(directions, radius):
    """Coverage.wedge_gap against the echo model's exact cone (true_range, noise-free) of one sensor on the link's
    surface looking along a direction next to the widest wedge: the sphere in the middle of the wedge is in the
    cone 1 mm inside the stated gap and out of it 1 mm beyond."""
    _, cov = robots.coverage_layout([0.25] * 4, directions=directions, half_angle=EchoSensorModel().half_angle)
    sensor, a = EchoSensorModel(), 0.02
    gap = cov.wedge_gap(radius, a)
    assert 0.0 <= gap < 1.0
    b0 = math.radians(90.0)  # the look direction "up" borders a widest wedge of both layouts ...
    mid = b0 + 0.5 * cov.wedge_angle  # ... towards "left" and beyond
    u = np.array([0.0, math.cos(b0), math.sin(b0)])

    def seen(rho: float) -> bool:
        centre = rho * np.array([0.0, math.cos(mid), math.sin(mid)])
        return true_range([Sphere(tuple(centre), radius)], a * u, u, sensor) <= sensor.max_range

    if gap > 0.001:
        assert seen(a + radius + gap - 0.001)
    assert not seen(a + radius + gap + 0.001)


def test_the_all_round_layout_sees_a_sphere_coming_in_between_look_directions_and_says_so(arm):
    """Between two look directions of the four-direction layout a compact obstacle is never seen (the test above);
    the all-round layout sees every sphere of the moving obstacles (4 cm radius or more) there, all along the
    chain, from 5 and 10 cm, and its coverage statement names the wedge."""
    scen = make_scenario(n_links=8, directions=robots.ALL_ROUND)
    for gap in (0.05, 0.10):
        assert detection_limit(scen.arm, gap, 22.5, kind="sphere").width <= 0.08
    assert math.degrees(scen.coverage.wedge_angle) == pytest.approx(45.0)
    assert scen.coverage.wedge_gap(0.04, 0.02) > 0.05 > make_scenario(n_links=8).coverage.wedge_gap(0.04, 0.02)
    assert "45 deg apart" in str(scen.coverage)


def test_the_tip_cap_sits_on_the_last_links_end_face_and_sees_ahead_of_the_tip():
    """robots.layout.TIP_CAP: forward and 45 deg from it, on the tip only. A sphere ahead of the tip (the seed-5 pair's
    rod end, 30-40 deg off the last link's axis, 6 cm out) is in no cone of the all-round sites; the cap sees it."""
    bare = make_scenario(n_links=8, directions=robots.ALL_ROUND)
    capped = make_scenario(n_links=8, directions=robots.ALL_ROUND_TIP)
    tip = {n: f for n, f in capped.arm.sensor_frames.items() if f.direction in robots.TIP_CAP}
    assert sorted(f.direction for f in tip.values()) == sorted(robots.TIP_CAP)
    assert len(capped.arm.sensor_frames) == len(bare.arm.sensor_frames) + len(robots.TIP_CAP)
    assert all(f.link == 8 and f.offset == pytest.approx(0.125) for f in tip.values())
    assert capped.coverage.tip == robots.TIP_CAP and "at the tip 5 more" in str(capped.coverage)
    q = np.zeros(capped.arm.nq)
    end = capped.arm.chain_points(q)[-1]
    for f in tip:  # on the end face (within the link's radius of the axis), looking ahead of it
        pl = capped.arm.frame_placement(q, f)
        assert pl.translation[0] == pytest.approx(end[0]) and np.linalg.norm(pl.translation - end) <= 0.02 + 1e-12
        assert pl.rotation[0, 0] > 0.7 - 1e-9
    sensor = EchoSensorModel()
    for off_deg, side in ((35.0, 1.0), (40.0, -1.0)):
        a = math.radians(off_deg)
        centre = end + (0.06 + 0.033) * np.array([math.cos(a), side * math.sin(a), 0.0])
        ball = Sphere(tuple(centre), 0.033)
        assert not _seen(_Sensors(bare.arm, sensor), ball, 0.25)
        assert _seen(_Sensors(capped.arm, sensor), ball, 0.25)
    with pytest.raises(InvalidSetting, match="at least one"):
        robots.coverage_layout([0.5, 0.5], directions=("forward",))


def test_widths_kinds_and_what_is_below_the_limit():
    thin = Column(0.5, 0.0, 0.004, 0.0, 1.0)  # the 8 mm column
    wide = Column(0.5, 0.0, 0.015, 0.0, 1.0)
    panel = Box((0.5, 0.0, 0.5), (0.005, 0.1, 0.2))  # 1 cm thick, 20 cm wide, 40 cm tall: its narrower face
    assert obstacle_width(thin) == pytest.approx(0.008) and obstacle_width(panel) == pytest.approx(0.2)
    assert obstacle_width(Sphere((0, 0, 0), 0.01)) == pytest.approx(0.02)
    assert math.isinf(obstacle_width(Wall((0.3, 0, 0), (-1, 0, 0))))
    assert probe_kind(thin) == "rod" and probe_kind(Capsule((0, 0, 0), (1, 0, 0), 0.01)) == "rod"
    assert probe_kind(panel) == "sphere" and probe_kind(Wall((0.3, 0, 0), (-1, 0, 0))) is None
    assert below_limit([thin, wide, panel, Sphere((0.5, 0, 0.5), 0.01)]) == [thin, Sphere((0.5, 0, 0.5), 0.01)]
    class Plate:  # a user's own shape (docs/extending.md): its coal geometry's box in its own frame
        def coal_geometry(self):
            return coal.Box(0.01, 0.2, 0.4), pin.SE3.Identity()

    assert obstacle_width(Plate()) == pytest.approx(0.2) and probe_kind(Plate()) == "sphere"
    with pytest.raises(InvalidSetting, match="no width"):
        obstacle_width(object())
    with pytest.raises(InvalidSetting, match="unknown probe"):
        detection_limit(make_scenario(n_links=4).arm, 0.1, 0.0, kind="cube")
    with pytest.raises(InvalidSetting, match="positive length"):
        detection_limit(make_scenario(n_links=4).arm, 0.0, 0.0)


def test_the_scorer_marks_a_scene_with_an_obstacle_below_the_limit():
    marked = make_scenario([Column(0.5, 0.0, 0.004, 0.3, 1.5)], n_links=4)
    clear = make_scenario([Column(0.5, 0.0, 0.03, 0.3, 1.5)], n_links=4)
    assert detection_scores(marked) == {"sub_limit_obstacles": 1, "below_detection_limit": True}
    assert detection_scores(clear) == {"sub_limit_obstacles": 0, "below_detection_limit": False}
