"""The echo simulators' pre-filters (planner.world.echoes): they skip the echo model only where it would hear
nothing, so the readings are the same with them and without."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.model.obstacles import Capsule
from planner.sensing.echo import EchoSensorModel, nearest_in_cone
from planner.world.echoes import PIECE, TimedEchoSimulator, _capsule_outside_cone, obstacle_bounds, true_range
from planner.world.scenes import _nominal_q, random_moving_scenario

coord = st.floats(-1.0, 1.0)


@settings(max_examples=300, deadline=None)
@given(a=st.tuples(coord, coord, coord), b=st.tuples(coord, coord, coord), r=st.floats(0.005, 0.1),
       axis=st.tuples(coord, coord, coord), span=st.floats(0.05, 2.0))
def test_the_capsule_filter_never_drops_a_capsule_the_cone_reaches(a, b, r, axis, span):
    u = np.asarray(axis, float)
    if np.linalg.norm(u) < 1e-3 or np.linalg.norm(np.subtract(b, a)) < 1e-6:
        return
    u /= np.linalg.norm(u)
    cap, apex, alpha = Capsule(a, b, r), np.zeros(3), math.radians(7.5)
    A, B, rr = cap.capsule()
    if _capsule_outside_cone(A, B, rr, apex, u, alpha, span, PIECE):
        assert math.isinf(nearest_in_cone(cap, apex, u, alpha, max_range=span))


def test_the_capsule_filter_drops_a_rod_beside_the_cone_that_its_bounding_sphere_keeps():
    sensor = EchoSensorModel()
    rod = Capsule((0.3, -0.6, 0.0), (0.3, 0.6, 0.0), 0.02)  # 1.2 m long, 0.3 m ahead, across the axis ...
    apex, up = np.zeros(3), np.array([0.0, 0.0, 1.0])  # ... of a sensor looking up past it
    b = obstacle_bounds(rod)
    assert b[1] > 0.6 and not _capsule_outside_cone(b[2], b[3], b[4], apex, np.array([1.0, 0.0, 0.0]),
                                                     sensor.half_angle, sensor.max_range, PIECE)
    assert _capsule_outside_cone(b[2], b[3], b[4], apex, up, sensor.half_angle, sensor.max_range, PIECE)
    assert math.isinf(true_range([rod], apex, up, sensor))
    assert math.isinf(nearest_in_cone(rod, apex, up, sensor.half_angle))


@pytest.mark.parametrize("kind", ["pair", "pendulum", "drop"])
def test_the_timed_simulator_reads_the_same_with_its_window_filter_and_without(kind):
    scen, spec, world = random_moving_scenario(4, kind, 0.1, 4)
    sims = [TimedEchoSimulator(world, scen.arm, scen.triplets, scen.sensor, np.random.default_rng(4))
            for _ in range(2)]
    sims[1].window_filter = False
    q = _nominal_q(4, math.radians(spec.meet_deg))
    got = [[], []]
    for t in np.arange(0.0, 2.0, 0.01) + spec.meet_t - 1.0:
        for s, out in zip(sims, got):
            out.extend(s.poll(t, q))
    assert got[0] == got[1] and sum(r.echo_us != (0, 0, 0) for r in got[0]) > 20  # echoes heard, the same
