"""The one rule set (planner.planning.rules): danger, critical points, safe pose, safe segment, shared by the
offline planner and the controller."""

from __future__ import annotations

import numpy as np
import pytest

from planner.model.known import KnownGeometry
from planner.planning.controller import Controller
from planner.planning.path_planner import PathPlanner
from planner.planning.rules import (CLOSER_SLACK, KNOWN_SLACK, SEGMENT_RESOLUTION, DangerWatch, Rules,
                                    linear_segment, segment_samples)
from planner.planning.settings import PlannerSettings
from planner.planning.status import ControlStatus, FreezeReason, WaypointStatus
from planner.sensing.model import SensedModel
from planner.sensing.pipeline import SensingPipeline
from planner.sensing.readings import TripletReading, TripletStatus
from planner.world.scenario import make_scenario

#: a danger distance beyond the reach of the sensed spheres to the arm, so that the controller freezes rather
#: than evades what it senses
SETTINGS = PlannerSettings(danger_distance=0.2)


@pytest.fixture(scope="module")
def scen():
    return make_scenario(n_links=4, settings=SETTINGS)


@pytest.fixture(scope="module")
def rules(scen):
    return Rules(scen.arm, scen.settings, scen.known)


@pytest.fixture(scope="module")
def start(scen):
    planner = PathPlanner(scen.arm, scen.path, settings=scen.settings, known=scen.known, sensor=scen.sensor)
    return planner.start(scen.path.point(scen.path.start)).q


def _reading(frame: str, ranges, sensor, t: float = 0.0) -> TripletReading:
    """A triplet's echo times (us, on the firmware's 4 us tick) for the ranges of A, B, C (m)."""
    return TripletReading(frame, tuple(int(round(2 * r / sensor.speed_of_sound * 1e6 / 4)) * 4 for r in ranges), t)


def _frame(arm, direction: str) -> str:
    return next(f for f, s in arm.sensor_frames.items() if s.direction == direction)


def _beyond_tip(scen, q, gap: float, radius: float = 0.05) -> SensedModel:
    """A sensed model of one sphere on the extension of the last link, ``gap`` (m) clear of the arm at ``q``."""
    pts = scen.arm.chain_points(q)
    u = (pts[-1] - pts[-2]) / np.linalg.norm(pts[-1] - pts[-2])
    model = SensedModel(scen.sensor)
    model.add_sphere(pts[-1] + (radius + scen.arm.link_radius + gap) * u, radius)
    return model


def _observe(scen, reading, q):
    pipe = SensingPipeline.for_arm(scen.arm, scen.settings, scen.sensor, scen.known)
    return pipe.observe(reading, scen.arm.frame_placements(q, [reading.frame])[reading.frame])


def test_danger_is_a_saturated_reading_nearer_than_danger_distance_whichever_way_the_triplet_looks(scen, rules,
                                                                                                   start):
    """The old controller skipped triplets looking back along the path; the one rule does not (the safer)."""
    for direction in ("left", "right", "up"):
        f = _frame(scen.arm, direction)
        near = _observe(scen, _reading(f, (0.15, 0.15, 0.15), scen.sensor), start)
        assert near.status is TripletStatus.SATURATED
        assert rules.danger(near) == f"saturated triplet {f} at {near.min_range:.3f} m"
        far = _observe(scen, _reading(f, (0.3, 0.3, 0.3), scen.sensor), start)
        assert far.status is TripletStatus.SATURATED and rules.danger(far) == ""
        located = _observe(scen, _reading(f, (0.15, 0.16, 0.17), scen.sensor), start)
        assert located.status is not TripletStatus.SATURATED and rules.danger(located) == ""


def test_a_triplet_stays_in_danger_until_its_next_reading(scen, rules, start):
    a, b = _frame(scen.arm, "left"), _frame(scen.arm, "right")
    near_a = _observe(scen, _reading(a, (0.15, 0.15, 0.15), scen.sensor), start)
    near_b = _observe(scen, _reading(b, (0.1, 0.1, 0.1), scen.sensor), start)
    clear_a = _observe(scen, _reading(a, (0.0, 0.0, 0.0), scen.sensor), start)  # time-outs: nothing there
    watch = DangerWatch(rules)
    assert watch.update([near_a]) == rules.danger(near_a) and watch
    assert watch.update([]) == rules.danger(near_a)  # no new reading of a: still in danger
    assert watch.update([near_b]) == rules.danger(near_b)  # the fresh one is named
    assert watch.update([clear_a]) == rules.danger(near_b)
    assert watch.update([_observe(scen, _reading(b, (0.0, 0.0, 0.0), scen.sensor), start)]) == ""
    assert not watch


def test_only_triplets_looking_along_the_motion_create_critical_points(scen, rules):
    arm = scen.arm
    for f, s in arm.sensor_frames.items():
        assert rules.may_create(f, +1.0) == (s.direction == "left")
        assert rules.may_create(f, -1.0) == (s.direction == "right")
        assert rules.creator(+1.0)(f) == rules.may_create(f, +1.0)


def test_safe_pose_keeps_the_margin_and_allows_the_known_slack(scen, rules, start):
    arm, st = scen.arm, scen.settings
    empty = SensedModel(scen.sensor)
    c = rules.pose_clearance(start, empty)
    assert c.sensed == np.inf and c.known == pytest.approx(rules.known_clearance(start))
    # raise the floor under the start pose: safe down to margin - KNOWN_SLACK to the floor, not below
    z = float(np.min(arm.chain_points(start)[1:, 2])) - arm.link_radius
    for gap, safe in ((st.margin + 1e-3, True), (st.margin - 0.5 * KNOWN_SLACK, True),
                      (st.margin - 2 * KNOWN_SLACK, False)):
        r = Rules(arm, st, KnownGeometry(floor_z=z - gap, base_radius=0.0))
        assert r.pose_clearance(start, empty).known == pytest.approx(gap, abs=1e-12)
        assert r.safe_pose(start, empty) == safe
    # a sensed sphere: no slack
    for gap, safe in ((st.margin + 1e-3, True), (st.margin - 0.5 * KNOWN_SLACK, False)):
        model = _beyond_tip(scen, start, gap)
        assert rules.pose_clearance(start, model).sensed == pytest.approx(gap, abs=1e-9)
        assert rules.safe_pose(start, model) == safe


def test_safe_segment_sampling_and_need(scen, rules, start):
    max_step = 0.1
    qb = start + np.linspace(-0.3, 0.45, len(start))
    poses = linear_segment(start, qb, max_step)
    assert np.allclose(poses[0], start) and np.allclose(poses[-1], qb)
    assert np.max(np.abs(np.diff(poses, axis=0))) <= SEGMENT_RESOLUTION * max_step + 1e-12
    assert len(poses) == segment_samples(0.45, max_step) == 19
    assert segment_samples(0.0, max_step) == 2 and segment_samples(0.0, max_step, at_least=12) == 12
    tm = scen.settings.transit_margin
    empty = SensedModel(scen.sensor)
    assert rules.segment_need(start, empty).sensed == tm  # nothing sensed: the transit margin
    # a sphere closer than transit_margin to the start: the motion may not come closer than now
    model = _beyond_tip(scen, start, 0.5 * tm)
    need = rules.segment_need(start, model)
    assert need.sensed == pytest.approx(0.5 * tm - CLOSER_SLACK, abs=1e-9)
    assert rules.safe_segment([start, start], start, model)  # holding still is safe
    moves = []
    for sign in (1.0, -1.0):
        qb = start.copy()
        qb[1] += sign * 0.05
        poses = linear_segment(start, qb, max_step)
        moves.append((rules.segment_clearance(poses, model).sensed, poses))
    (c_near, toward), (c_far, away) = sorted(moves, key=lambda m: m[0])
    assert c_near < need.sensed <= c_far  # one way the shoulder brings the tip closer, the other not
    assert not rules.safe_segment(toward, start, model)
    assert rules.safe_segment(away, start, model)


def test_planner_and_controller_freeze_on_the_same_saturated_reading(scen, start):
    """A triplet looking back along the path reads a large surface nearer than danger_distance: both stop."""
    behind = _frame(scen.arm, "right")  # the path's base angle increases: "right" looks back
    reading = _reading(behind, (0.15, 0.15, 0.15), scen.sensor)
    planner = PathPlanner(scen.arm, scen.path, settings=scen.settings, known=scen.known, sensor=scen.sensor)
    p = planner.run(lambda q: [reading], 61)
    assert all(s == WaypointStatus.FROZEN for s in p.status)
    assert set(p.reason_codes) == {FreezeReason.DANGER}
    ctl = Controller.for_scenario(scen, solvers=planner.solvers)
    cmd = ctl.step(0.0, start, [reading])
    assert cmd.status in (ControlStatus.FREEZING, ControlStatus.FROZEN)
    assert cmd.reason == p.reasons[0] and behind in cmd.reason
    for k in range(1, 20):  # held: no further reading of that triplet says otherwise
        cmd = ctl.step(0.01 * k, cmd.q)
        assert cmd.status in (ControlStatus.FREEZING, ControlStatus.FROZEN) and cmd.s == scen.path.start
