"""Exact arm-obstacle distances against hand-computed values, and the IK capsules containing the shapes."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import robots
from planner.obstacles import Box, Column, Scene, Sphere, Wall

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
