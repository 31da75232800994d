"""Exact arm-obstacle distances against hand-computed values, and the IK capsules containing the shapes."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import robots
from planner.core.errors import InvalidSetting
from planner.model.obstacles import Box, Column, Scene, Sphere, Wall

ARM = robots.nlink_arm(4)
STRETCHED = np.zeros(5)  # horizontal along +x at z = 0.3, capsule radius 0.02, tip at x = 1


@pytest.mark.parametrize("obstacle, expected", [
    (Sphere((0.5, 0.0, 0.5), 0.1), 0.5 - 0.3 - 0.1 - 0.02),
    (Column(0.5, 0.0, 0.05, 0.4, 1.2), 0.4 - 0.3 - 0.02),
    (Column(0.5, 0.3, 0.05, 0.0, 1.2), 0.3 - 0.05 - 0.02),
    (Column(0.5, 0.0, 0.05, 0.25, 1.2), -(0.05 + 0.02)),  # penetration depth
    (Box((0.5, 0.0, 0.45), (0.1, 0.1, 0.1)), 0.35 - 0.3 - 0.02),
    (Wall((1.1, 0.0, 0.0), (-1.0, 0.0, 0.0)), 1.1 - 1.0 - 0.02),
    (Wall((0.9, 0.0, 0.0), (-1.0, 0.0, 0.0)), 0.9 - 1.0 - 0.02),
])
def test_distances_to_the_stretched_arm(obstacle, expected):
    # separation distances are exact; penetration depths come from EPA, accurate to ~1e-4 m
    tol = 1e-6 if expected > 0 else 2e-4
    assert Scene([obstacle]).min_distance(ARM, STRETCHED) == pytest.approx(expected, abs=tol)


def test_scene_minimum_over_obstacles_and_links():
    scene = Scene([Sphere((0.5, 0.0, 0.5), 0.1), Sphere((0.9, 0.0, 0.4), 0.05)])
    d = scene.distances(ARM, STRETCHED)
    assert d.shape == (2, 4)
    assert scene.min_distance(ARM, STRETCHED) == pytest.approx(0.4 - 0.3 - 0.05 - 0.02, abs=1e-6)
    assert Scene([]).min_distance(ARM, STRETCHED) == np.inf


@settings(max_examples=60, deadline=None)
@given(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(0.0, 1.0))
def test_capsules_contain_their_obstacles(x, y, z):
    """Points inside an obstacle are inside its IK capsule (the capsule is conservative)."""
    p = np.array([x, y, z])
    for ob, inside in [
        (Column(0.1, 0.0, 0.2, 0.4, 0.9), np.hypot(x - 0.1, y) <= 0.2 and 0.4 <= z <= 0.9),
        (Box((0.0, 0.1, 0.5), (0.3, 0.1, 0.2)), abs(x) <= 0.3 and abs(y - 0.1) <= 0.1 and abs(z - 0.5) <= 0.2),
        (Sphere((0.0, 0.0, 0.5), 0.3), np.linalg.norm(p - [0, 0, 0.5]) <= 0.3),
    ]:
        if inside:
            A, B, r = ob.capsule()
            t = np.clip(np.dot(p - A, B - A) / max(np.dot(B - A, B - A), 1e-12), 0, 1)
            assert np.linalg.norm(p - (A + t * (B - A))) <= r + 1e-12


def test_bad_column():
    with pytest.raises(ValueError):
        Column(0, 0, 0.1, 1.0, 0.5)
    with pytest.raises(NotImplementedError):
        Wall((1, 0, 0), (-1, 0, 0)).capsule()


def test_link_clearances_symbolic_equals_numeric_and_bounds_coal():
    """The smooth sampled clearance the NLPs bound: the same numbers symbolically and numerically, never
    below coal's exact capsule distance, and close to it with dense samples."""
    import casadi as ca

    from planner.model.obstacles import capsule_parameters, link_clearances

    rng = np.random.default_rng(5)
    for _ in range(10):
        q = rng.uniform(-0.8, 0.8, ARM.nq)
        sphere = Sphere(tuple(rng.uniform([0.2, -0.3, 0.3], [0.8, 0.3, 0.7])), 0.05)
        column = Column(*rng.uniform([0.2, -0.3], [0.8, 0.3]), 0.04, 0.45, 1.2)
        obs = [sphere, column]
        caps = capsule_parameters(obs)
        pts = ARM.chain_points(q).T
        num = link_clearances(pts, caps, ARM.link_radius, 9)
        P, C = ca.SX.sym("P", *pts.shape), ca.SX.sym("C", *caps.shape)
        f = ca.Function("f", [P, C], [link_clearances(P, C, ARM.link_radius, 9)])
        np.testing.assert_allclose(np.asarray(f(pts, caps)).ravel(), num, atol=1e-12)
        # the sphere's capsule is exact, so the sampled distance is an upper bound of coal's
        exact = Scene([sphere]).min_distance(ARM, q)
        dense = link_clearances(pts, capsule_parameters([sphere]), ARM.link_radius, 401)
        assert np.min(num[: len(num) // 2]) >= exact - 1e-6
        assert abs(np.min(dense) - exact) < 1e-4


def test_every_obstacle_is_an_obstacle_and_is_drawn_by_plotting():
    import matplotlib.pyplot as plt

    from planner.viz import plotting
    from planner.model.obstacles import Capsule, Obstacle

    shapes = [Sphere((0.4, 0.0, 0.3), 0.05), Column(0.4, 0.0, 0.04, 0.2, 1.2), Box((0.5, 0.2, 0.3), (0.1, 0.05, 0.05)),
              Capsule((0.3, -0.2, 0.2), (0.3, 0.2, 0.4), 0.02), Wall((0.6, 0.0, 0.0), (-1.0, 0.0, 0.0))]
    # what the figures showed before the drawing moved out of the classes: (patches, lines) per view;
    # the side view at base angle 0 cuts the sphere and the column only
    drawn = {"Sphere": (1, 0, 1), "Column": (1, 0, 1), "Box": (1, 0, 0), "Capsule": (0, 1, 0), "Wall": (0, 1, 0)}
    for ob in shapes:
        assert isinstance(ob, Obstacle)
        fig, (top, side) = plt.subplots(1, 2)
        try:
            plotting.draw_top(ob, top)
            plotting.draw_side(ob, side, 0.0, 0.3)
            assert (len(top.patches), len(top.lines), len(side.patches)) == drawn[type(ob).__name__], ob
            assert "draw_top" not in vars(type(ob)) and "draw_side" not in vars(type(ob))  # none in the class
        finally:
            plt.close(fig)


@pytest.mark.parametrize("point, normal", [((0, 0, 0), (0, 0, 0)), ((0, 0, 0), (float("nan"), 0, 1)),
                                           ((float("inf"), 0, 0), (1, 0, 0)), ((0, 0), (1, 0, 0))])
def test_a_wall_without_a_finite_nonzero_normal_is_refused(point, normal):
    """A zero normal used to become a NaN half-space silently (coal_geometry divided by its norm)."""
    with pytest.raises(InvalidSetting, match="a wall needs"):
        Wall(point, normal)
    assert Wall((0.5, 0, 0), (-2.0, 0, 0)).coal_geometry()[0].n[0] == pytest.approx(-1.0)


@pytest.mark.parametrize("center, half", [((0, 0, 0), (0.1, 0.0, 0.1)), ((0, 0, 0), (0.1, -0.1, 0.1)),
                                          ((0, 0, float("nan")), (0.1, 0.1, 0.1)), ((0, 0), (0.1, 0.1, 0.1)),
                                          ((0, 0, 0), (0.1, 0.1, float("inf")))])
def test_a_box_without_three_positive_finite_half_extents_is_refused(center, half):
    with pytest.raises(InvalidSetting, match="a box needs"):
        Box(center, half)
    assert Box((0.5, 0, 0.2), (0.1, 0.2, 0.05)).capsule()[2] == pytest.approx(np.hypot(0.1, 0.05))
