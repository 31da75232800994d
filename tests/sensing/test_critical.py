"""Critical points: creation threshold, hysteresis, and the world transform vs Pinocchio."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import robots
from planner.sensing.critical import CriticalEvent, CriticalPointTracker, SenseStatus, TripletPipeline, critical_point
from planner.sensing.echo import EchoSensorModel
from planner.sensing.protocol import EchoReading
from planner.sensing.trilateration import ranges_to_point


def _p(dist):
    return np.array([dist, 0.0, 0.0])


def test_hysteresis_sequence():
    tr = CriticalPointTracker(create_below=0.30, release_above=0.36)
    M = pin.SE3.Identity()
    seq = [0.5, 0.31, 0.29, 0.33, 0.35, 0.30, 0.37, 0.33, 0.29]
    events = [tr.update(_p(x), M).event for x in seq]
    E = CriticalEvent
    assert events == [E.NONE, E.NONE, E.CREATED, E.UPDATED, E.UPDATED, E.UPDATED, E.REMOVED, E.NONE, E.CREATED]
    assert tr.active is not None and tr.active.distance == pytest.approx(0.29)
    assert tr.hold().event is E.HELD
    assert tr.update(None, M).event is E.REMOVED and tr.active is None
    assert tr.update(None, M).event is E.NONE


def test_release_after_misses():
    tr = CriticalPointTracker(0.3, 0.35, release_after_misses=3)
    M = pin.SE3.Identity()
    tr.update(_p(0.2), M)
    assert [tr.update(None, M).event for _ in range(3)] == [CriticalEvent.HELD, CriticalEvent.HELD, CriticalEvent.REMOVED]


def test_bad_thresholds():
    with pytest.raises(ValueError):
        CriticalPointTracker(0.3, 0.2)
    with pytest.raises(ValueError):
        CriticalPointTracker(-1.0)


@settings(max_examples=60, deadline=None)
@given(
    q=st.lists(st.floats(-1.5, 1.5), min_size=5, max_size=5),
    frame=st.sampled_from(["triplet_1", "triplet_2", "triplet_3", "triplet_4"]),
    p=st.tuples(st.floats(0.05, 0.5), st.floats(-0.1, 0.1), st.floats(-0.1, 0.1)),
)
def test_world_transform_matches_pinocchio(q, frame, p):
    arm = robots.nlink_arm(n_links=4)
    q = np.array(q)
    p = np.array(p)
    cp = critical_point(p, arm.frame_placement(q, frame), frame)
    # independent: the frame's parent-joint placement times the frame's fixed placement
    model, data = arm.model, arm.model.createData()
    pin.forwardKinematics(model, data, q)
    f = model.frames[model.getFrameId(frame)]
    oMf = data.oMi[f.parentJoint] * f.placement
    np.testing.assert_allclose(cp.point_world, oMf.rotation @ (p / 2) + oMf.translation, atol=1e-12)
    np.testing.assert_allclose(cp.point_local, p / 2)
    assert cp.distance == pytest.approx(np.linalg.norm(p))
    # the midpoint is equidistant from O (the frame origin) and P (in the world)
    p_world = oMf.act(p)
    assert np.linalg.norm(cp.point_world - oMf.translation) == pytest.approx(np.linalg.norm(cp.point_world - p_world))


def _reading(p, d, seq=0, model=EchoSensorModel(noise_std=0.0)):
    t = tuple(model.echo_time_us(r) for r in ranges_to_point(p, d))
    return EchoReading(seq, 0, t, sum(1 << i for i, x in enumerate(t) if x == 0))


def test_pipeline_states_and_world_point():
    arm = robots.nlink_arm(n_links=4)
    q = np.array([0.2, -0.3, 0.4, 0.1, 0.0])
    M = arm.frame_placement(q, "triplet_3")
    pipe = TripletPipeline(spacing=0.02, create_below=0.3, frame="triplet_3", placement=M)
    p = np.array([0.2, 0.01, -0.015])
    r = pipe.process(_reading(p, 0.02))
    assert r.status is SenseStatus.OK and r.critical.event is CriticalEvent.CREATED
    assert np.linalg.norm(r.point - p) < 0.05  # 4 us quantisation at d = 2 cm
    np.testing.assert_allclose(r.critical.point.point_world, M.act(r.point / 2), atol=1e-12)
    sat = pipe.process(EchoReading(1, 0, (2000, 2000, 2004), 0))
    assert sat.status is SenseStatus.SATURATED and sat.freeze and sat.critical.event is CriticalEvent.HELD
    part = pipe.process(EchoReading(2, 0, (0, 2000, 2000), 1))
    assert part.status is SenseStatus.PARTIAL and part.critical.event is CriticalEvent.HELD
    bad = pipe.process(EchoReading(3, 0, (1000, 2000, 1000), 0))  # |Ra - Rb| = 17 cm > 2d
    assert bad.status is SenseStatus.INVALID and bad.reason == "triangle-inequality" and bad.point is None
    gone = pipe.process(EchoReading(4, 0, (0, 0, 0), 7))
    assert gone.status is SenseStatus.NO_ECHO and gone.critical.event is CriticalEvent.REMOVED
