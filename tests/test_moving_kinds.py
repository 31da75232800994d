"""The moving obstacles of :func:`planner.world.scenes.random_moving` and what a closed-loop task records of them.

Every kind is seeded (one seed, one scene), no point of any obstacle is faster than its declared top speed,
``between`` comes in between two neighbouring look directions (far outside both cones), ``drop`` falls straight
down onto the arm's way and ``pair`` is two obstacles of different kinds from opposite sides, arriving together.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import robots
from planner.core.errors import InvalidSetting, UnknownName
from planner.model.obstacles import Box, Capsule, Sphere
from planner.runs.study.tasks import CORES_PER_RUN, clock_scores, workers_for
from planner.sensing.echo import EchoSensorModel
from planner.world import scenes
from planner.world.moving import ChasingSphere, FallingBox, FallingSphere, SlidingSphere
from planner.world.scenario import make_scenario
from planner.world.scenes import (
    APPROACH_DISTANCE,
    DETECTABLE_SIZE,
    MOVING_KINDS,
    PAIR_KINDS,
    look_pairs,
    random_moving,
)

NEW_KINDS = ("between", "drop", "pair", "chase")


def _points(ob) -> np.ndarray:
    """Material points of an obstacle at one moment (m), in an order that follows them in time: a translating
    body's centre (every point moves with it), a rod's far end and the far end of its cap (the fastest points
    of a swinging rod)."""
    if isinstance(ob, (Sphere, Box)):
        return np.array([ob.center], float)
    assert isinstance(ob, Capsule)
    a, b = np.asarray(ob.a, float), np.asarray(ob.b, float)
    return np.array([b, b + ob.radius * (b - a) / np.linalg.norm(b - a)])


@pytest.mark.parametrize("kind", NEW_KINDS)
def test_a_new_kind_is_seeded(kind):
    one, w1 = random_moving(3, kind, 0.1, 4)
    two, w2 = random_moving(3, kind, 0.1, 4)
    other, _ = random_moving(4, kind, 0.1, 4)
    assert repr(w1.moving) == repr(w2.moving) and repr(one) == repr(two)
    assert repr(other.obstacles) != repr(one.obstacles)
    assert one.kind == kind and len(w1.moving) == len(one.obstacles) == (2 if kind == "pair" else 1)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), kind=st.sampled_from(MOVING_KINDS), speed=st.floats(0.02, 0.5),
       n_links=st.sampled_from((4, 8, 16)), t=st.floats(-2.0, 25.0), h=st.floats(1e-4, 0.05))
def test_no_point_of_any_obstacle_is_faster_than_its_speed(seed, kind, speed, n_links, t, h):
    spec, world = random_moving(seed, kind, speed, n_links)
    assert spec.max_speed == world.max_speed <= speed * (1 + 1e-12)
    for m in world.moving:
        moved = np.linalg.norm(_points(m.at(t + h)) - _points(m.at(t)), axis=1)
        assert np.all(moved <= m.max_speed * h * (1 + 1e-9) + 1e-12), (type(m).__name__, moved / h, m.max_speed)


@pytest.mark.parametrize("layout, bisector_deg", [("all_round", 22.5), ("sweep", 45.0)])
@pytest.mark.parametrize("n_links", [4, 16])
@pytest.mark.parametrize("seed", [0, 1, 2, 7])
def test_between_comes_in_between_two_neighbouring_look_directions(seed, n_links, layout, bisector_deg):
    if layout == "all_round":  # random_moving's default: the layout random_moving_scenario builds
        arm = make_scenario(n_links=n_links, directions=robots.ALL_ROUND_TIP).arm
        spec, world = random_moving(seed, "between", 0.1, n_links)
    else:
        arm = make_scenario(n_links=n_links, directions=robots.SWEEP).arm
        spec, world = random_moving(seed, "between", 0.1, n_links, arm=arm)
    (ob,) = world.moving
    assert isinstance(ob, SlidingSphere) and len(spec.frames) == 2
    q = scenes._nominal_q(n_links, math.radians(spec.meet_deg))  # the nominal pose where it meets the arm
    u = [np.asarray(arm.frame_placement(q, f).rotation[:, 0], float) for f in spec.frames]
    b = np.asarray(spec.approach, float)
    # it comes from b: minus its velocity's direction
    v = np.asarray(ob.stop, float) - np.asarray(ob.start, float)
    assert np.allclose(-v / np.linalg.norm(v), b, atol=1e-12)
    angles = [math.degrees(math.acos(np.clip(b @ x, -1.0, 1.0))) for x in u]
    half = math.degrees(EchoSensorModel().half_angle)
    assert angles[0] == pytest.approx(angles[1], abs=1e-9) and min(angles) > half
    assert angles[0] == pytest.approx(bisector_deg, abs=1e-6)  # neighbours 45 deg (all round) or 90 deg apart
    # the two frames are neighbours at one site: same link and offset, the smallest angle there
    f0, f1 = (arm.sensor_frames[f] for f in spec.frames)
    assert (f0.link, f0.offset) == (f1.link, f1.offset) and f0.direction != f1.direction
    assert spec.frames in {(i, j) for i, j, *_ in look_pairs(arm, q)}
    # it passes through the link's axis at the site at the meeting time, starting 0.6 m out
    centre = ob.centre(spec.meet_t)
    pts = arm.chain_points(q)
    seg = pts[f0.link] - pts[f0.link - 1]
    axis_point = pts[f0.link - 1] + f0.offset * seg / np.linalg.norm(seg)
    assert np.allclose(centre, axis_point, atol=1e-9)
    assert np.linalg.norm(np.asarray(ob.start) - centre) == pytest.approx(APPROACH_DISTANCE)
    assert ob.start[2] - ob.radius >= 0.05 and min(ob.stop[2], ob.start[2]) >= ob.radius - 1e-12  # above the floor


def test_between_needs_two_look_directions():
    arm = make_scenario(n_links=4, directions=("up",)).arm
    with pytest.raises(InvalidSetting, match="neighbouring"):
        random_moving(0, "between", 0.1, 4, arm=arm)


@pytest.mark.parametrize("seed", range(6))
def test_drop_falls_straight_down_onto_the_arms_way(seed):
    spec, world = random_moving(seed, "drop", 0.1, 8)
    (ob,) = world.moving
    assert isinstance(ob, (FallingSphere, FallingBox))
    t0 = ob.t_start
    start, at_meet, later = ob.centre(t0 - 1.0), ob.centre(spec.meet_t), ob.centre(spec.meet_t + 5.0)
    assert np.allclose(start[:2], at_meet[:2]) and np.allclose(at_meet, later)  # vertical; at rest once there
    assert start[2] - at_meet[2] == pytest.approx(APPROACH_DISTANCE)
    pts = scenes._nominal_chain(8, math.radians(spec.meet_deg))  # it comes to rest on the nominal arm
    d = min(np.linalg.norm(np.cross(at_meet - a, b - a)) / np.linalg.norm(b - a) for a, b in itertools.pairwise(pts))
    assert d < 1e-9
    # speeding up from rest, then at the run's speed: slower than it at first
    assert np.linalg.norm(ob.centre(t0 + 0.005) - ob.centre(t0)) < 0.1 * 0.005
    assert np.linalg.norm(ob.centre(t0 + 1.0) - ob.centre(t0 + 0.5)) == pytest.approx(0.1 * 0.5)
    assert {type(random_moving(s, "drop", 0.1, 4)[1].moving[0]) for s in range(8)} == {FallingSphere, FallingBox}


@pytest.mark.parametrize("speed", [0.05, 0.4])
@pytest.mark.parametrize("seed", range(5))
def test_pair_is_two_kinds_from_opposite_sides_arriving_together(seed, speed):
    spec, world = random_moving(seed, "pair", speed, 8)
    assert len(spec.obstacles) == len(world.moving) == 2
    names = {type(m).__name__ for m in world.moving}
    assert len(names) == 2 and names <= {"CrossingSphere", "SwingingColumn", "SlidingBox"}
    az = math.radians(spec.meet_deg)
    n = np.array([-math.sin(az), math.cos(az), 0.0])  # the arm plane's normal (it contains the base axis)

    def offset(m, t):
        return float(_points(m.at(t))[0] @ n)

    before = [offset(m, spec.meet_t - 0.5) for m in world.moving]
    assert before[0] * before[1] < 0  # half a second before, on opposite sides of the arm plane
    for m in world.moving:  # both at the arm plane within 0.25 s of the meeting time
        assert abs(offset(m, spec.meet_t)) <= speed * 0.25 + 1e-9


def test_sizes_and_the_in_spec_size():
    assert set(PAIR_KINDS) < set(MOVING_KINDS)
    for kind in MOVING_KINDS:
        for seed in range(4):
            spec, _ = random_moving(seed, kind, 0.1, 4)
            assert spec.min_size >= 0.02 > DETECTABLE_SIZE and spec.in_spec_size


def test_falling_body_checks_and_inverse():
    f = FallingSphere(start=(0.0, 0.0, 1.0), rest_z=0.2, speed=0.1, radius=0.05, t_start=1.0)
    for h in (1e-4, 0.0004, 0.3, 0.8):
        assert f.fallen(f.t_start + f.time_to_fall(h)) == pytest.approx(h, abs=1e-12)
    assert f.fallen(100.0) == pytest.approx(0.8)
    const = FallingBox(start=(0.0, 0.0, 1.0), rest_z=0.2, speed=0.1, half_extents=(0.1, 0.1, 0.1),
                       gravity=math.inf)
    assert const.fallen(2.0) == pytest.approx(0.2)
    for bad in ({"speed": 0.0}, {"gravity": -1.0}, {"rest_z": 1.5}):
        with pytest.raises(InvalidSetting):
            FallingSphere(**{"start": (0.0, 0.0, 1.0), "rest_z": 0.2, "speed": 0.1, "radius": 0.05, **bad})


# --------------------------------------------------------------------------- what a closed-loop task records
def test_clock_scores_copy_the_runs_clock_fields():
    info = {"clock": "wall", "deadline_misses": 2, "step_time_ms": {"median": 1.0, "p99": 3.0, "p99.9": 4.5, "max": 9.0},
            "planner_latency_ms": {"median": 20.0, "p99": 48.0, "max": 60.0}, "stale_answers": 3,
            "rejected_answers": 1, "deferred_answers": 4, "retreats": 5}
    got = clock_scores(info, np.full(10, 0.5))
    assert got == {"deadline_misses": 2, "step_time_ms_p999": 4.5, "step_time_ms_max": 9.0,
                   "planner_latency_ms_median": 20.0, "planner_latency_ms_p99": 48.0, "planner_latency_ms_max": 60.0,
                   "stale_answers": 3, "rejected_answers": 1, "deferred_answers": 4, "retreats": 5}
    # a lock-step run without them: the step time from its own steps, nothing else invented
    own = clock_scores({}, np.array([0.001] * 999 + [0.02]))
    assert own["step_time_ms_max"] == pytest.approx(20.0) and 1.0 < own["step_time_ms_p999"] < 20.0
    assert all(math.isnan(own[k]) for k in own if not k.startswith("step_time"))


def test_a_wall_clock_run_gets_two_cores():
    assert CORES_PER_RUN == {"lockstep": 1, "wall": 2}
    assert (workers_for("wall", 2), workers_for("wall", 5), workers_for("lockstep", 2)) == (1, 2, 2)
    assert workers_for("wall", 1) == 1
    with pytest.raises(UnknownName):
        workers_for("sundial", 2)



def _tip_path(t: float) -> np.ndarray:
    """A chain of two points whose tip runs round a circle (radius 0.3 m, 0.2 rad/s) at z = 0.2 m."""
    return np.array([[0.0, 0.0, 0.3], [0.3 * math.cos(0.2 * t), 0.3 * math.sin(0.2 * t), 0.2]])


def test_a_chasing_sphere_heads_for_the_tip_no_faster_than_its_speed_and_stops_after_its_distance():
    ch = ChasingSphere((1.0, 0.0, 0.5), 0.05, 0.1, t_start=1.0, chase_distance=0.5)
    dt, prev = 0.01, np.array(ch.start)
    for k in range(1, 1201):
        t = k * dt
        before = ch.centre(t - dt)
        ch.follow(t, _tip_path(t))
        now = ch.centre(t)
        moved = float(np.linalg.norm(now - before))
        assert moved <= 0.1 * dt * (1 + 1e-9) + 1e-15
        if t <= 1.0:
            assert np.allclose(now, ch.start)
        elif 0.0 < moved and ch.travelled < 0.5 - 1e-9:  # straight at the tip it saw
            to_tip = _tip_path(t)[-1] - before
            assert float((now - before) @ to_tip) / (moved * np.linalg.norm(to_tip)) == pytest.approx(1.0, abs=1e-9)
        prev = now
    assert ch.travelled == pytest.approx(0.5)  # 11 s at 0.1 m/s would be 1.1 m: it stopped after 0.5
    assert np.allclose(ch.centre(30.0), prev) and np.allclose(ch.at(12.0).center, prev)
    # the record is what the scorer reads afterwards: between two records, on the segment between them
    mid = ch.centre(5.005)
    assert np.allclose(mid, 0.5 * (ch.centre(5.0) + ch.centre(5.01)))
    ch.follow(3.0, _tip_path(3.0))  # an earlier time changes nothing
    assert np.allclose(ch.centre(30.0), prev)
    ch.reset()
    assert np.allclose(ch.centre(5.0), ch.start) and ch.travelled == 0.0


def test_a_chasing_sphere_rolls_along_the_floor_and_refuses_bad_settings():
    ch = ChasingSphere((0.5, 0.0, 0.3), 0.06, 0.2, chase_distance=5.0)
    low = np.array([[0.0, 0.0, 0.3], [0.0, 0.0, -0.5]])  # a tip below the floor
    xs = []
    for k in range(1, 501):
        ch.follow(k * 0.01, low)
        assert ch.centre(k * 0.01)[2] >= 0.06 - 1e-12
        xs.append(ch.centre(k * 0.01)[0])
    assert np.all(np.diff(xs) < 0) and xs[-1] < 0.15  # on along the floor, under the tip's way
    for bad in (dict(radius=0.0), dict(speed=-1.0), dict(chase_distance=math.inf), dict(t_start=math.nan)):
        kw = dict(radius=0.05, speed=0.1) | bad
        with pytest.raises(InvalidSetting):
            ChasingSphere((0.5, 0.0, 0.3), **kw)
    with pytest.raises(InvalidSetting, match="below the floor"):
        ChasingSphere((0.5, 0.0, 0.01), 0.05, 0.1)


def test_the_chase_kind_sets_off_for_the_nominal_tip_and_the_world_moves_it_with_the_arm():
    spec, world = random_moving(5, "chase", 0.1, 4)
    (ch,) = world.moving
    assert isinstance(ch, ChasingSphere) and world.reactive and spec.max_speed == pytest.approx(0.1)
    tip = scenes._nominal_chain(4, math.radians(spec.meet_deg))[-1]
    assert np.linalg.norm(np.asarray(ch.start) - tip) == pytest.approx(APPROACH_DISTANCE)
    assert ch.t_start == pytest.approx(spec.meet_t - APPROACH_DISTANCE / 0.1) and ch.start[2] >= tip[2] - 1e-12
    sc = make_scenario(n_links=4)
    q = scenes._nominal_q(4, math.radians(spec.meet_deg))
    for k in range(int(round(spec.meet_t / 0.01)) + 1):  # the arm held at the nominal pose: reached at meet_t
        world.advance(k * 0.01, sc.arm, q)
    assert np.linalg.norm(ch.centre(spec.meet_t) - sc.arm.chain_points(q)[-1]) < 0.01
    assert not random_moving(5, "sphere", 0.1, 4)[1].reactive
