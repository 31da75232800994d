"""The compiled kernels of the fast loop's geometry against the NumPy statement of their formulas.

:func:`planner.model.geometry.segment_distances` (point to segment), the sensed model's *seen free* rule
(:meth:`planner.sensing.model.SensedModel._seen_free`) and the planar chain's closed form
(:class:`planner.planning.horizon.PlanarChain`) run as numba kernels (or as the same Python without numba).
Each is compared with the vectorised NumPy version of its formula written out here: the distances to the last
bit (the kernel adds its dot products in NumPy's order), the rule's decisions exactly, the chain to Pinocchio.
"""

from __future__ import annotations

import types

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from planner.core.errors import InvalidSetting
from planner.model.geometry import segment_distances
from planner.planning.horizon import PlanarChain, sensed_clearances
from planner.sensing.echo import EchoSensorModel
from planner.sensing.model import SensedModel
from robots import nlink_arm


def numpy_segment_distances(a, b, c):
    """The module's formula, vectorised: t* = clip((c - a).(b - a) / |b - a|^2, 0, 1), d = |c - a - t* (b - a)|."""
    ab = b - a
    ac = c[None, :, :] - a[:, None, :]
    den = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-24)
    t = np.clip(np.einsum("lsj,lj->ls", ac, ab) / den[:, None], 0.0, 1.0)
    d = ac - t[..., None] * ab[:, None, :]
    return np.sqrt(np.einsum("lsj,lsj->ls", d, d))


coords = st.floats(-2.0, 2.0, allow_nan=False, width=64)


@settings(max_examples=150, deadline=None)
@given(st.integers(1, 9).flatmap(lambda n: st.tuples(arrays(float, (n, 3), elements=coords),
                                                     arrays(float, (n, 3), elements=coords))),
       st.integers(0, 12).flatmap(lambda m: arrays(float, (m, 3), elements=coords)))
def test_segment_distances_are_the_numpy_formula_to_the_last_bit(segments, points):
    a, b = segments
    got = segment_distances(a, b, points)
    assert got.shape == (len(a), len(points))
    np.testing.assert_array_equal(got, numpy_segment_distances(a, b, points))


def test_segment_distances_of_degenerate_segments_and_bad_shapes():
    a = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    c = np.array([[0.0, 3.0, 4.0]])
    # a segment of one point is the point; the nearest point of [0, 1] x {0} to (0, 3, 4) is the origin
    np.testing.assert_allclose(segment_distances(a[:1], a[:1], c), [[5.0]])
    np.testing.assert_allclose(segment_distances(a[:1], a[1:], c), [[5.0]])
    np.testing.assert_allclose(segment_distances(a[:1], a[1:], np.array([[0.5, 0.0, 0.2]])), [[0.2]])
    with pytest.raises(InvalidSetting, match="segment starts"):
        segment_distances(a, a[:1], c)


def numpy_seen_free(model: SensedModel, observations) -> np.ndarray:
    """The *seen free* rule (planner.sensing.model's docstring), vectorised over cones and spheres."""
    tol = 3.0 * model.sensor.noise_std + model.sensor.resolution
    apex = np.concatenate([o.apexes for o in observations])
    axis = np.repeat(np.array([o.axis for o in observations]), 3, axis=0)
    rng = np.array([np.nan if r is None else r for o in observations for r in o.ranges])
    length = np.where(np.isnan(rng), model.sensor.max_range, rng - tol)
    v = model.centres[None, :, :] - apex[:, None, :]
    dist = np.linalg.norm(v, axis=2)
    safe = np.maximum(dist, 1e-12)
    ang = np.arccos(np.clip(np.einsum("mnj,mj->mn", v, axis) / safe, -1.0, 1.0)) + \
        np.arcsin(np.clip(model.radii[None, :] / safe, 0.0, 1.0))
    inside = (dist + model.radii < length[:, None]) & (dist > model.radii) & (ang < model.sensor.half_angle)
    g = model._gen
    same = (np.linalg.norm(g[None, :, :3] - apex[:, None, :], axis=2) < 5e-3) & \
        (np.einsum("nj,mj->mn", g[:, 3:6], axis) > np.cos(np.radians(0.5)))
    farther = np.isnan(rng)[:, None] | (g[None, :, 6] + 2 * tol < np.nan_to_num(rng, nan=np.inf)[:, None])
    return np.any(inside | (same & farther & np.isfinite(g[:, 6])[None, :]), axis=0)


def test_the_seen_free_kernel_decides_as_the_numpy_rule():
    rng = np.random.default_rng(1)
    sensor = EchoSensorModel()
    decided = freed = 0
    for _ in range(300):
        m = SensedModel(sensor)
        n = int(rng.integers(1, 30))
        m.centres, m.radii, m.stamps = rng.uniform(-0.5, 0.5, (n, 3)), rng.uniform(0.0, 0.1, n), np.zeros(n)
        g = np.zeros((n, 7))
        g[:, :3] = rng.uniform(-0.5, 0.5, (n, 3))
        ax = rng.normal(size=(n, 3))
        g[:, 3:6] = ax / np.linalg.norm(ax, axis=1)[:, None]
        g[:, 6] = np.where(rng.random(n) < 0.3, np.nan, rng.uniform(0.05, 0.5, n))  # NaN: a merged sphere
        m._gen = g
        obs = []
        for _ in range(int(rng.integers(1, 5))):
            a = rng.normal(size=3)
            a /= np.linalg.norm(a)
            base = rng.uniform(-0.3, 0.3, 3)
            if rng.random() < 0.5:  # the cone that produced a sphere, from (about) the same place
                k = int(rng.integers(n))
                base, a = g[k, :3], g[k, 3:6]
            apexes = base + rng.normal(scale=0.01, size=(3, 3)) * (rng.random() < 0.5)
            ranges = tuple(None if rng.random() < 0.3 else float(rng.uniform(0.03, 1.0)) for _ in range(3))
            obs.append(types.SimpleNamespace(apexes=apexes, axis=a, ranges=ranges))
        want = numpy_seen_free(m, obs)
        np.testing.assert_array_equal(m._seen_free(obs), want)
        decided, freed = decided + n, freed + int(want.sum())
    assert freed > 50 and decided - freed > 1000  # both outcomes were exercised


def test_the_planar_chain_is_pinocchios_and_checks_its_input():
    arm = nlink_arm(7)
    chain = PlanarChain(arm)
    rng = np.random.default_rng(3)
    Q = rng.uniform(-2.0, 2.0, (5, arm.nq))
    P = chain.points(Q)
    for q, p in zip(Q, P):
        np.testing.assert_allclose(p, arm.chain_points(q), atol=1e-12, rtol=0)
    np.testing.assert_array_equal(chain.points(Q[0]), P[:1])  # one pose is a batch of one
    with pytest.raises(InvalidSetting, match="joint angles"):
        chain.points(Q[:, :-1])


def test_the_horizon_sensed_clearance_leaves_out_only_what_is_beyond_its_reach():
    arm = nlink_arm(4)
    chain = PlanarChain(arm)
    rng = np.random.default_rng(5)
    P = chain.points(rng.uniform(-1.0, 1.0, (6, arm.nq)))
    m = SensedModel(EchoSensorModel())
    for c in rng.uniform(-1.0, 1.0, (40, 3)):
        m.add_sphere(c, float(rng.uniform(0.01, 0.05)))
    want = np.array([float(np.min(segment_distances(p[:-1], p[1:], m.centres) - m.radii[None, :]))
                     for p in P]) - arm.link_radius
    np.testing.assert_allclose(sensed_clearances(m, P, arm.link_radius, reach=10.0), want, atol=1e-12, rtol=0)
    got = sensed_clearances(m, P, arm.link_radius, reach=0.05)
    near = want <= 0.05
    np.testing.assert_allclose(got[near], want[near], atol=1e-12, rtol=0)
    assert np.all(got[~near] > 0.05)


@pytest.mark.parametrize("spread", [0.3, 0.04])
def test_inserting_many_spheres_at_once_is_inserting_them_one_by_one(spread):
    """The compiled insertion (:meth:`SensedModel._insert_many`, what a sensing step does) against the rule
    applied sphere by sphere (:meth:`SensedModel._insert`): the same spheres, stamps and cones, in the same order,
    and the same counts (a small ``spread`` makes most of them merge)."""
    rng = np.random.default_rng(2)
    totals = np.zeros(2, int)
    for _ in range(300):
        one, many = SensedModel(EchoSensorModel()), SensedModel(EchoSensorModel())
        one._now = many._now = 1.0
        for _ in range(int(rng.integers(0, 15))):
            c, r = rng.uniform(-spread, spread, 3), float(rng.uniform(0.005, 0.08))
            one._insert(c, r)
            many._insert(c, r)
        k = int(rng.integers(1, 12))
        C, R, G = rng.uniform(-spread, spread, (k, 3)), rng.uniform(0.005, 0.15, k), rng.normal(size=(k, 7))
        counts = np.sum([one._insert(C[i], float(R[i]), G[i]) for i in range(k)], axis=0)
        assert many._insert_many(C, R, G) == tuple(int(x) for x in counts)
        for name in ("centres", "radii", "stamps", "_gen"):
            np.testing.assert_array_equal(getattr(many, name), getattr(one, name), err_msg=name)
        totals += counts
    assert totals.min() > 100  # spheres were both added and merged


def test_the_pruned_link_sampling_is_every_sample_measured():
    """The known geometry's sampled link-to-capsule distance skips links that cannot lower the minimum: it is the
    minimum over every sample to the last bit (chains of 2 to 64 links, random segments near and far)."""
    from planner.planning.horizon import _FRACTIONS, _sampled_to_segment

    rng = np.random.default_rng(7)
    f = _FRACTIONS
    for _ in range(400):
        m = int(rng.integers(2, 66))
        P = np.cumsum(rng.normal(scale=rng.choice([0.02, 0.2]), size=(m, 3)), axis=0)
        a, b = rng.normal(scale=0.5, size=3), rng.normal(scale=0.5, size=3)
        first = int(rng.integers(0, 2))
        pts = (P[first:-1, None, :] + f[None, :, None] * (P[first + 1:] - P[first:-1])[:, None, :]).reshape(-1, 3)
        want = numpy_segment_distances(a[None], b[None], pts).min() if len(pts) else np.inf
        assert _sampled_to_segment(np.ascontiguousarray(P), first, f, *a, *b) == want


def numpy_links_segment(P, a, b, samples):
    """The sampled links-to-segment distance written with NumPy: every link at ``samples`` points, both ends."""
    f = np.linspace(0.0, 1.0, samples)[None, :, None]
    pts = (P[:-1, None, :] + f * (P[1:] - P[:-1])[:, None, :]).reshape(-1, 3)
    return float(numpy_segment_distances(a[None, :], b[None, :], pts).min())


@settings(max_examples=100, deadline=None)
@given(st.integers(2, 9).flatmap(lambda n: arrays(float, (n, 3), elements=coords)),
       arrays(float, (2, 3), elements=coords), st.integers(1, 20))
def test_links_segment_min_is_the_sampled_numpy_formula(P, seg, samples):
    from planner.model.geometry import links_segment_distance
    got = links_segment_distance(P, seg[0], seg[1], samples)
    assert got == pytest.approx(numpy_links_segment(P, seg[0], seg[1], samples), abs=1e-12)
    assert links_segment_distance(P[:1], seg[0], seg[1]) == np.inf


@settings(max_examples=60, deadline=None)
@given(st.integers(2, 9).flatmap(lambda n: arrays(float, (n, 3), elements=coords)),
       st.lists(arrays(float, (7,), elements=st.floats(0.01, 1.0)), max_size=3),
       st.booleans(), st.floats(0.0, 0.1))
def test_known_chain_clearance_is_the_numpy_formula(P, caps, floor, base_radius):
    """Floor over the joints after the shoulder; base: the shoulder's far joint and links 2..N against the base
    axis; each mapped capsule against every link (sampled); inf where a body is absent."""
    from planner.model.geometry import SEGMENT_SAMPLES
    from planner.model.known import KnownGeometry
    mapped = tuple((c[:3], c[:3] + c[3:6], float(c[6])) for c in caps)
    kn = KnownGeometry(floor_z=-0.2 if floor else None, base_radius=base_radius, mapped=mapped)
    r, h = 0.015, 0.3
    got = kn.chain_clearance(P, r, h)
    want_floor = float(P[1:, 2].min()) + 0.2 - r if floor else np.inf
    seg = kn.base_segment(h)
    want_base = np.inf
    if seg is not None:
        d = float(numpy_segment_distances(seg[0][None], seg[1][None], P[1:2]).min())
        if len(P) > 2:
            d = min(d, numpy_links_segment(P[1:], seg[0], seg[1], SEGMENT_SAMPLES))
        want_base = d - base_radius - r
    want_mapped = min([numpy_links_segment(P, np.asarray(A), np.asarray(B), SEGMENT_SAMPLES) - rad - r
                       for A, B, rad in mapped], default=np.inf)
    assert got["floor"] == pytest.approx(want_floor, abs=1e-12)
    assert got["base"] == pytest.approx(want_base, abs=1e-12)
    assert got["mapped"] == pytest.approx(want_mapped, abs=1e-12)


def test_solution_residuals_are_the_numpy_check():
    """The compiled residuals of check_solution against the NumPy statement: tip error, Z - P(X) over the chain and
    the critical points, the plane error, joints outside their limits, X increasing; and the words of a failure."""
    from planner.ik import PolynomialIK
    from planner.ik.result import check_solution
    from planner.model.shape import ConfigurationPolynomial, out_of_plane, to_plane
    arm = nlink_arm(6, total_length=1.0)
    ik = PolynomialIK(arm, n_critical=1)
    target = np.array([0.5, 0.2, arm.shoulder_height + 0.1])
    crit = np.array([[0.2, 0.08, arm.shoulder_height + 0.1]])
    r = ik.solve(target, crit)
    assert r.success
    rng = np.random.default_rng(3)
    for k in range(20):
        q = r.q + (0.0 if k == 0 else 0.05) * rng.normal(size=arm.nq)
        a = r.coefficients + (0.0 if k == 0 else 0.01) * rng.normal(size=len(r.coefficients))
        pts = arm.chain_points(q)
        xz = to_plane(pts, float(q[0]), arm.shoulder_height)
        poly = ConfigurationPolynomial(a)
        ee, shape, cres, viol = check_solution(arm, q, a, target, crit, ee_tolerance=1e-6, shape_tolerance=1e-6)
        assert ee == pytest.approx(float(np.linalg.norm(pts[-1] - target)), abs=1e-13)
        assert shape == pytest.approx(float(np.max(np.abs(poly.residuals(xz)))), abs=1e-12)
        assert cres == pytest.approx(float(np.max(np.abs(poly.residuals(to_plane(crit, float(q[0]),
                                                                                  arm.shoulder_height))))), abs=1e-12)
        plane = float(np.max(np.abs(out_of_plane(pts, float(q[0])))))
        assert (k == 0) == (viol == ())
        if k:
            assert any("end-effector error" in v for v in viol)
            assert any("shape residual" in v for v in viol) == (shape > 1e-6)
            assert any("leaves the arm plane" in v for v in viol) == (plane > 1e-6)
    q = r.q.copy()
    q[2] = arm.limits.upper[2] + 0.1
    assert any("joint 2" in v for v in check_solution(arm, q, r.coefficients, target, crit, ee_tolerance=1e-6,
                                                       shape_tolerance=1e-6)[3])


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 4), st.integers(0, 8), st.integers(0, 2**32 - 1))
def test_least_squares_is_numpys_on_full_rank_systems(p, extra, seed):
    """The clearance SQP's start fit (Householder QR, planner.ik.clearance_sqp.least_squares) against
    numpy.linalg.lstsq on random full-rank (m >= p) systems; a zero column gets 0."""
    from planner.ik.clearance_sqp import least_squares
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(p + extra, p))
    b = rng.normal(size=p + extra)
    x = np.zeros(p)
    least_squares(A.copy(), b.copy(), x)
    np.testing.assert_allclose(x, np.linalg.lstsq(A, b, rcond=None)[0], atol=1e-9 * max(1.0, np.abs(b).max()) * 1e3)
    A[:, 0] = 0.0
    least_squares(A.copy(), b.copy(), x)
    assert x[0] == 0.0
