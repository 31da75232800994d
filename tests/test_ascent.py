"""The max-min step (planner.planning.ascent): the LP's step against a brute-force search of the same linear
model (the evasion it gives an arm between two sensed spheres: tests/test_control_worker.py)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.planning.ascent import LENGTH_COST, max_min_step


def _least(c, g, d):
    return float(np.min(c + g @ d))


def _objective(c, g, d):
    return _least(c, g, d) - LENGTH_COST * float(np.sum(np.abs(d)))


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 4), st.integers(1, 6))
def test_the_step_is_the_best_of_the_box_to_first_order(seed, n, k):
    rng = np.random.default_rng(seed)
    c = rng.uniform(-0.05, 0.05, k)
    g = rng.normal(0.0, 0.3, (k, n))
    step = 0.1
    lower, upper = -rng.uniform(0.0, 0.2, n), rng.uniform(0.0, 0.2, n)
    found = max_min_step(c, g, step, lower, upper)
    # the box's corners and random points: no step of the box does better than the LP's
    box_lo, box_hi = np.maximum(-step, lower), np.minimum(step, upper)
    samples = rng.uniform(box_lo, box_hi, (400, n))
    corners = np.array(np.meshgrid(*zip(box_lo, box_hi))).reshape(n, -1).T
    tried = np.vstack([samples, corners])
    best = max(_objective(c, g, d) for d in tried)
    if found is None:  # nothing in the box raises the least (by more than the step's length costs)
        assert max(_least(c, g, d) for d in tried) <= float(np.min(c)) + LENGTH_COST * n * step + 1e-7
        assert best <= float(np.min(c)) + 1e-7
        return
    d, s = found
    assert np.all(d >= box_lo - 1e-9) and np.all(d <= box_hi + 1e-9)
    assert abs(s - _least(c, g, d)) < 1e-7 and s > float(np.min(c))
    assert _objective(c, g, d) >= best - 1e-7  # the LP's optimum: no point of the box does better


def test_two_binding_pieces_are_raised_together_where_either_gradient_lowers_the_other():
    # c1 = 0 + x, c2 = 0 - x + y: a step along either piece's gradient lowers the other; (x, y) = (step/2,
    # step) raises both to step/2 (the max-min ascent), and the LP finds it
    c = np.array([0.0, 0.0])
    g = np.array([[1.0, 0.0], [-1.0, 1.0]])
    for binding in g:
        d = 0.1 * binding / np.max(np.abs(binding))
        assert _least(c, g, d) <= 0.0
    d, s = max_min_step(c, g, 0.1, -np.ones(2), np.ones(2))
    assert abs(s - 0.05) < 1e-9 and _least(c, g, d) > 0.0


def test_another_clearance_may_not_fall_below_its_need():
    c, g = np.array([0.0]), np.array([[1.0, 1.0]])
    # the other clearance 0.02 (need 0.02) falls along x: the step goes along y only
    d, s = max_min_step(c, g, 0.1, -np.ones(2), np.ones(2), other=(0.02, np.array([-1.0, 0.0]), 0.02))
    assert d[0] <= 1e-9 and abs(s - 0.1) < 1e-9
    # joint limits: no room upwards and the piece rises only upwards: no step
    assert max_min_step(c, g, 0.1, -np.ones(2), np.zeros(2)) is None
    # not finite: no step
    assert max_min_step(np.array([np.nan]), g, 0.1, -np.ones(2), np.ones(2)) is None
