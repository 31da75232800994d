"""The sensed model's forgetting rules other than *seen free*: passed, stale (with its keep-near grace) and the
count bound (:mod:`planner.sensing.model`, module docstring).

Every update is checked against the rules written out here on the model's own arrays: what goes, what stays,
and where the passed spheres are kept.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.model.geometry import segment_distances
from planner.sensing.echo import EchoSensorModel
from planner.sensing.model import SensedModel

#: a straight arm along +x from the shoulder at 0.5 m (q0 = 0: the arm plane is y = 0, the motion +y)
CHAIN = np.array([[0.0, 0.0, 0.5], [0.25, 0.0, 0.5], [0.5, 0.0, 0.5], [0.75, 0.0, 0.5], [1.0, 0.0, 0.5]])


def _link_distance(centres, radii):
    return segment_distances(CHAIN[:-1], CHAIN[1:], centres).min(axis=0) - radii


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 12), st.booleans())
def test_passed_spheres_go_to_the_passed_list_and_the_rest_stay(seed, n, backwards):
    rng = np.random.default_rng(seed)
    m = SensedModel(EchoSensorModel(), forget_behind=0.25)
    for _ in range(n):
        m.add_sphere(rng.uniform([-0.2, -0.8, 0.0], [1.2, 0.8, 1.0]), float(rng.uniform(0.01, 0.1)))
    c, r = m.centres.copy(), m.radii.copy()
    sign = -1.0 if backwards else 1.0
    behind = -sign * c[:, 1]  # against the motion, off the arm plane y = 0
    gone = (behind - r > 0.25) & (_link_distance(c, r) > 0.25)
    upd = m.update([], CHAIN, 0.0, approach_sign=sign)
    assert upd.passed == int(gone.sum())
    np.testing.assert_array_equal(m.centres, c[~gone])
    np.testing.assert_array_equal(m.radii, r[~gone])
    np.testing.assert_array_equal(m.passed, np.column_stack([c[gone], r[gone]]).reshape(-1, 4))


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 10))
def test_stale_spheres_are_forgotten_unless_beside_the_arm_within_the_grace(seed, n):
    rng = np.random.default_rng(seed)
    m = SensedModel(EchoSensorModel(), forget_after=1.0, forget_behind=10.0)
    m.keep_near, m.keep_near_for = 0.1, 0.5
    for _ in range(n):
        m.add_sphere(rng.uniform([0.0, -0.5, 0.2], [1.0, 0.5, 0.8]), float(rng.uniform(0.01, 0.05)))
    m.stamps = rng.uniform(0.0, 3.0, n)
    c, r, stamps = m.centres.copy(), m.radii.copy(), m.stamps.copy()
    now = 3.0
    old = stamps < now - 1.0
    near = (_link_distance(c, r) <= 0.1) & (stamps >= now - 1.0 - 0.5)
    stale = old & ~near
    upd = m.update([], CHAIN, 0.0, t=now)
    assert upd.stale == int(stale.sum()) and upd.passed == 0
    np.testing.assert_array_equal(m.centres, c[~stale])
    np.testing.assert_array_equal(m.stamps, stamps[~stale])


def test_fresh_spheres_stay_and_nothing_moves():
    m = SensedModel(EchoSensorModel(), forget_after=1.0)
    m.add_sphere([0.5, 0.1, 0.6], 0.03)
    m.add_sphere([0.2, -0.1, 0.4], 0.02)
    m.stamps[:] = 2.5
    c = m.centres.copy()
    upd = m.update([], CHAIN, 0.0, t=3.0)
    assert (upd.stale, upd.passed, upd.seen_free) == (0, 0, 0)
    np.testing.assert_array_equal(m.centres, c)


def test_beyond_the_count_bound_the_spheres_farthest_from_the_arm_go():
    m = SensedModel(EchoSensorModel(), max_spheres=3, forget_behind=10.0)
    ys = [0.05, 0.4, 0.1, 0.3, 0.2]
    for y in ys:
        m.add_sphere([0.5, y, 0.5], 0.01)
    m.update([], CHAIN, 0.0)
    assert len(m) == 3
    np.testing.assert_allclose(np.sort(m.centres[:, 1]), [0.05, 0.1, 0.2])
