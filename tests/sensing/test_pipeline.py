"""The one sensing pipeline on a bench triplet (no arm): critical points, saturation, the model, placements.

These are the cases ``planner sense`` relies on (``chain_points=None``: the
paper's release rule), and the transform of located points into the world.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import robots
from planner.cli.sense import critical_event
from planner.sensing.echo import EchoSensorModel
from planner.sensing.pipeline import SensingPipeline
from planner.sensing.readings import TripletReading, TripletStatus, saturation_tolerance
from planner.sensing.trilateration import ranges_to_point

EXACT = EchoSensorModel(noise_std=0.0)  # the echo time is only quantised (4 us)
D = 0.05
DIRECTION = np.array([1.0, 0.12, -0.1]) / np.linalg.norm([1.0, 0.12, -0.1])


def _reading(p, d=D, sensor=EXACT, frame="bench") -> TripletReading:
    return TripletReading(frame, tuple(sensor.echo_time_us(r) for r in ranges_to_point(np.asarray(p, float), d)))


def _bench(create_below=0.30, release_above=0.36, d=D, sensor=EXACT, **kw) -> SensingPipeline:
    return SensingPipeline(sensor, {"bench": d}, create_below=create_below, release_above=release_above, **kw)


def _step(pipe, reading, placement=None):
    obs = pipe.observe(reading, pin.SE3.Identity() if placement is None else placement)
    return obs, pipe.step([obs])


def test_hysteresis_create_follow_release():
    pipe = _bench()
    seq = [0.5, 0.31, 0.29, 0.33, 0.35, 0.30, 0.37, 0.33, 0.29]
    events, distances = [], []
    for x in seq:
        obs, per = _step(pipe, _reading(x * DIRECTION))
        assert obs.status is TripletStatus.LOCATED, obs
        distances.append(obs.distance)
        events.append(critical_event(per)[0])
    np.testing.assert_allclose(distances, seq, atol=2e-3)  # |OP| recovered well within the thresholds' gaps
    assert events == ["none", "none", "created", "updated", "updated", "updated", "removed", "none", "created"]
    assert len(per.active) == 1 and per.active[0].distance == pytest.approx(0.29, abs=2e-3)


def test_saturated_partial_invalid_and_no_echo():
    pipe = _bench()
    obs, per = _step(pipe, _reading(0.2 * DIRECTION))
    assert critical_event(per)[0] == "created"
    held = per.active[0].critical_world
    # one or two echoes: proximity only, the critical point is held where it was
    obs, per = _step(pipe, TripletReading("bench", (0, 1200, 1190)))
    assert obs.status is TripletStatus.PARTIAL and obs.p_local is None and per.n_partial == 1
    event, world = critical_event(per)
    assert event == "held" and not per.active[0].seen
    np.testing.assert_array_equal(world, held)
    # ranges that are not geometry: rejected with the reason, held too
    obs, per = _step(pipe, TripletReading("bench", (1000, 2000, 1000)))  # |Ra - Rb| = 17 cm > 2d
    assert obs.status is TripletStatus.INVALID and obs.reason == "triangle-inequality" and obs.p_local is None
    assert critical_event(per)[0] == "held"
    # nothing in any cone: released
    obs, per = _step(pipe, TripletReading("bench", (0, 0, 0)))
    assert obs.status is TripletStatus.NO_ECHO and critical_event(per) == ("removed", None) and per.active == ()
    obs, per = _step(pipe, TripletReading("bench", (0, 0, 0)))
    assert critical_event(per) == ("none", None)


def test_saturation_is_a_point_on_the_axis_and_a_danger_when_close():
    pipe = _bench(create_below=0.09, release_above=0.12, danger_distance=0.06)
    far, per = _step(pipe, TripletReading("bench", (2000, 2000, 2004)))  # 34.3 cm, equal within two ticks
    assert far.status is TripletStatus.SATURATED and per.n_saturated == 1 and per.danger == ""
    r = float(np.mean(far.ranges))
    np.testing.assert_allclose(far.p_local, [math.sqrt(r * r - 2 * D * D), 0.0, 0.0])
    near, per = _step(pipe, TripletReading("bench", (300, 300, 300)))  # 5.2 cm
    assert near.status is TripletStatus.SATURATED and "bench" in per.danger
    assert critical_event(per)[0] == "created"  # a saturated reading locates a point too: on the axis


def test_saturation_tolerance_override():
    noisy = EchoSensorModel()  # sigma = 2 mm: ranges 4 mm apart are one surface within 3 sigma
    reading = _reading(np.array([0.2, 0.01, -0.02]), d=0.02)
    spread = np.ptp([noisy.range_from_time(t) for t in reading.echo_us])
    assert 0.00137 < spread < saturation_tolerance(noisy)
    assert _bench(d=0.02, sensor=noisy).observe(reading, pin.SE3.Identity()).status is TripletStatus.SATURATED
    tight = _bench(d=0.02, sensor=noisy, saturation_tolerance=0.00137)
    assert tight.observe(reading, pin.SE3.Identity()).status is TripletStatus.LOCATED


def test_an_obstacle_elsewhere_releases_the_old_point():
    pipe = _bench()
    _, per = _step(pipe, _reading(0.2 * DIRECTION))
    (old,) = per.active
    # a point 20 cm to the side (beyond cluster_radius): another obstacle, still below create_below
    other = np.array([0.2, 0.2, 0.0])
    obs, per = _step(pipe, _reading(0.25 * other / np.linalg.norm(other), d=D))
    assert obs.status is TripletStatus.LOCATED
    assert per.released == (old.obstacle,) and len(per.created) == 1 and per.created[0] != old.obstacle
    assert [a.obstacle for a in per.active] == list(per.created)
    assert critical_event(per)[0] == "created"
    # elsewhere again, between the thresholds: released, nothing created
    third = np.array([0.3, -0.05, 0.18])
    _, per = _step(pipe, _reading(0.33 * third / np.linalg.norm(third)))
    assert per.active == () and per.created == () and len(per.released) == 1
    assert critical_event(per)[0] == "removed"


@settings(max_examples=60, deadline=None)
@given(
    q=st.lists(st.floats(-1.5, 1.5), min_size=5, max_size=5),
    frame=st.sampled_from(["tri_1_125_up", "tri_2_125_up", "tri_3_125_up", "tri_4_125_up"]),
    p=st.tuples(st.floats(0.05, 0.5), st.floats(-0.1, 0.1), st.floats(-0.1, 0.1)),
)
def test_placement_carries_points_into_the_world(q, frame, p):
    arm = robots.nlink_arm(n_links=4)
    q, p = np.array(q), np.array(p)
    d = arm.sensor_frames[frame].spacing
    pipe = SensingPipeline(EXACT, {frame: d}, create_below=1.0, release_above=1.2)
    obs = pipe.observe(_reading(p, d=d, frame=frame), arm.frame_placement(q, frame))
    assert obs.status in (TripletStatus.LOCATED, TripletStatus.SATURATED), obs
    per = pipe.step([obs])
    # independent: the frame's parent-joint placement times the frame's fixed placement
    model, data = arm.model, arm.model.createData()
    pin.forwardKinematics(model, data, q)
    f = model.frames[model.getFrameId(frame)]
    oMf = data.oMi[f.parentJoint] * f.placement
    np.testing.assert_allclose(obs.p_world, oMf.rotation @ obs.p_local + oMf.translation, atol=1e-12)
    np.testing.assert_allclose(obs.origin, oMf.translation, atol=1e-12)
    np.testing.assert_allclose(obs.axis, oMf.rotation[:, 0], atol=1e-12)
    (active,) = per.active
    np.testing.assert_allclose(active.critical_world, oMf.rotation @ (obs.p_local / 2) + oMf.translation, atol=1e-12)
    # the critical point is the midpoint: equidistant from O and P in the world
    assert np.linalg.norm(active.critical_world - obs.origin) == pytest.approx(
        np.linalg.norm(active.critical_world - obs.p_world))
    if obs.status is TripletStatus.LOCATED:
        assert np.linalg.norm(obs.p_local - p) < 0.05  # 4 us quantisation at d = 2 cm


def test_model_spheres_within_model_range_and_forgotten_when_seen_free():
    M = pin.SE3(pin.utils.rotate("z", 0.7) @ pin.utils.rotate("y", -0.4), np.array([0.1, -0.2, 0.3]))
    pipe = _bench(model_range=0.25)
    _, per = _step(pipe, _reading(0.4 * DIRECTION), M)  # beyond model_range: not stored
    assert per.model.added == 0 and len(pipe.model) == 0
    obs, per = _step(pipe, _reading(0.2 * DIRECTION), M)
    assert per.model.added >= 1 and len(pipe.model) >= 1
    # the spheres lie in front of the triplet in the world, about the measured range along its axis
    along = (pipe.model.centres - M.translation) @ obs.axis
    assert np.all((along > 0.19) & (along < 0.22)), along
    np.testing.assert_allclose(obs.axis, M.rotation[:, 0])
    # the cones now see nothing up to their span: the spheres go
    _, per = _step(pipe, TripletReading("bench", (0, 0, 0)), M)
    assert per.model.seen_free >= 1 and len(pipe.model) == 0


@pytest.mark.parametrize(
    "kw,word",
    [
        ({"create_below": -1.0}, "create_below"),
        ({"create_below": float("nan")}, "create_below"),
        ({"create_below": 0.3, "release_above": 0.2}, "release_above (0.2 m) must be >= create_below (0.3 m)"),
        ({"release_above": float("inf")}, "release_above"),
        ({"saturation_tolerance": -1e-3}, "saturation_tolerance"),
        ({"saturation_tolerance": float("nan")}, "saturation_tolerance"),
        ({"danger_distance": -0.1}, "danger_distance"),
    ],
)
def test_impossible_settings_refused(kw, word):
    with pytest.raises(ValueError) as exc:
        _bench(**kw)
    assert word in str(exc.value)


def test_unknown_frame_refused():
    with pytest.raises(KeyError, match="nosuch"):
        _bench().observe(TripletReading("nosuch", (0, 0, 0)), pin.SE3.Identity())


def _on_arm(release: str) -> tuple[SensingPipeline, dict]:
    """Two triplets 0.5 m out on an arm in the plane ``q0 = 0`` (its normal +y, the motion along +y): ``fwd``
    looks along the motion, ``back`` against it from 0.5 m ahead, so that both see one obstacle."""
    pipe = SensingPipeline(EXACT, {"fwd": D, "back": D}, create_below=0.30, release_above=0.36, release=release)
    rz = lambda a: pin.SE3(pin.utils.rpyToMatrix(0.0, 0.0, a), np.zeros(3))  # noqa: E731
    places = {"fwd": pin.SE3(rz(math.pi / 2).rotation, np.array([0.5, 0.0, 0.0])),
              "back": pin.SE3(rz(-math.pi / 2).rotation, np.array([0.5, 0.5, 0.0]))}
    return pipe, places


def _arm_step(pipe, places, frame, reading, q0=0.0):
    obs = pipe.observe(reading, places[frame])
    chain = np.array([[0.0, 0.0, 0.0], [0.01 * math.cos(q0), 0.01 * math.sin(q0), 0.0]])
    return pipe.step([obs], chain_points=chain, q0=q0, approach_sign=1.0, may_create=lambda f: f == "fwd")


def test_paper_release_rule_on_an_arm():
    """The paper's rule (``release="paper"``, paper mode): a triplet looking back neither keeps nor moves the
    point; unseen, it is held until its point lies more than ``release_above`` behind the arm plane; the safe
    rule (``"past"``) lets the triplet looking back move it."""
    for release in ("paper", "past"):
        pipe, places = _on_arm(release)
        per = _arm_step(pipe, places, "fwd", _reading(0.29 * DIRECTION, frame="fwd"))
        (made,) = per.active
        assert per.created == (made.obstacle,)
        per = _arm_step(pipe, places, "back", _reading(0.2 * DIRECTION, frame="back"))
        (a,) = per.active
        if release == "paper":
            assert not a.seen and np.array_equal(a.critical_world, made.critical_world)
        else:
            assert a.seen and not np.allclose(a.critical_world, made.critical_world)
        if release == "past":
            continue
        # unseen (its triplet hears nothing): held while the point is not far enough behind the plane
        p_y = made.p_world
        for q0 in (0.0, 0.9):
            behind = -float(p_y @ np.array([-math.sin(q0), math.cos(q0), 0.0]))
            assert behind < 0.36
            per = _arm_step(pipe, places, "fwd", TripletReading("fwd", (0, 0, 0)), q0=q0)
            assert len(per.active) == 1 and not per.active[0].seen
        per = _arm_step(pipe, places, "fwd", TripletReading("fwd", (0, 0, 0)), q0=1.5)
        assert -float(p_y @ np.array([-math.sin(1.5), math.cos(1.5), 0.0])) > 0.36
        assert per.active == () and per.released == (made.obstacle,)
    # seen beyond release_above by the triplet looking along the motion: released at once
    pipe, places = _on_arm("paper")
    _arm_step(pipe, places, "fwd", _reading(0.29 * DIRECTION, frame="fwd"))
    per = _arm_step(pipe, places, "fwd", _reading(0.33 * DIRECTION, frame="fwd"))
    assert len(per.active) == 1 and per.active[0].seen  # within the hysteresis band: followed
    per = _arm_step(pipe, places, "fwd", _reading(0.40 * DIRECTION, frame="fwd"))
    assert per.active == ()


def test_unknown_release_rule_refused():
    with pytest.raises(ValueError, match="release"):
        _bench(release="never")
