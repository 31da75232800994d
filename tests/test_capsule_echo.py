"""The echo model on a capsule of any orientation, against coal's exact distances and the equivalent column."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.model.obstacles import Capsule, Column
from planner.sensing.echo import nearest_in_cone


def test_vertical_capsule_echoes_like_a_column_from_the_side():
    col = Column(0.5, 0.0, 0.04, 0.2, 0.8)
    cap = Capsule((0.5, 0.0, 0.2), (0.5, 0.0, 0.8), 0.04)
    apex, axis = np.array([0.0, 0.0, 0.5]), np.array([1.0, 0.0, 0.0])
    r_col = nearest_in_cone(col, apex, axis, np.radians(7.5), max_range=4.0)
    r_cap = nearest_in_cone(cap, apex, axis, np.radians(7.5), max_range=4.0)
    assert abs(r_col - 0.46) < 1e-9 and abs(r_cap - 0.46) < 1e-9


@settings(max_examples=60, deadline=None)
@given(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(0.1, 1.0), st.floats(0.02, 0.1))
def test_capsule_range_is_the_nearest_surface_point_in_the_cone(dx, dz, length, radius):
    """The range along the axis of a wide cone is never below coal's distance from the apex, and a ray aimed at
    the capsule's nearest point hits within that distance (the cone contains it)."""
    import coal

    a = np.array([0.6, 0.0, 0.4])
    u = np.array([dx, 0.3, dz]) / np.linalg.norm([dx, 0.3, dz])
    cap = Capsule(tuple(a), tuple(a + length * u), radius)
    apex = np.zeros(3)
    g, M = cap.coal_geometry()
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    d = coal.distance(g, coal.Transform3s(M.rotation, M.translation), coal.Sphere(1e-9),
                      coal.Transform3s(np.eye(3), apex), req, res)
    near = np.asarray(res.getNearestPoint1())
    axis = near / np.linalg.norm(near)
    r = nearest_in_cone(cap, apex, axis, np.radians(7.5), max_range=4.0)
    assert r >= d - 1e-6
    assert r <= d + 1e-4
