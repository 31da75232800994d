"""The fast step's cheaper parts give the numbers of the plain formulas they replace.

* :class:`planner.planning.history.PoseHistory` against the scalar bisection and interpolation of the
  controller's old pose history (a list of ``(t, q)``), exactly: the same operations row by row;
* the compiled known-geometry and sensed clearances of :mod:`planner.planning.horizon` against the batched
  :func:`planner.model.geometry.segment_distances` formulas (within 1e-12 m: the kernels add in NumPy's order,
  bitwise equal on this machine, but another NumPy build may sum a dot product otherwise).
"""

from __future__ import annotations

import bisect

import numpy as np
import pytest

from planner.core.errors import InvalidSetting
from planner.model.geometry import SEGMENT_SAMPLES, segment_distances
from planner.model.known import KnownGeometry
from planner.model.obstacles import Column
from planner.planning.history import PoseHistory
from planner.planning.horizon import PlanarChain, known_clearances, sensed_clearances
from planner.sensing.echo import EchoSensorModel
from planner.sensing.model import SensedModel
from planner.world.scenario import make_scenario


def _scalar_pose_at(h, t):
    ts = [x[0] for x in h]
    i = bisect.bisect_left(ts, t)
    if i <= 0:
        return h[0][1]
    if i >= len(h):
        return h[-1][1]
    (ta, qa), (tb, qb) = h[i - 1], h[i]
    f = 0.0 if tb <= ta else (t - ta) / (tb - ta)
    return (1 - f) * qa + f * qb


def test_pose_history_is_the_scalar_interpolation_and_keeps_its_capacity():
    rng = np.random.default_rng(0)
    hist, ref = PoseHistory(5, capacity=7), []
    t = 0.0
    for _ in range(40):  # wraps the buffer several times
        t += float(rng.uniform(1e-4, 0.02))
        q = rng.normal(size=5)
        hist.append(t, q)
        ref = (ref + [(t, q.copy())])[-7:]
        assert len(hist) == len(ref) and hist.oldest == ref[0][0] and hist.newest == ref[-1][0]
        times = np.concatenate([rng.uniform(ref[0][0] - 0.01, t + 0.01, 6), [x[0] for x in ref]])
        for got in (hist.at(times), np.vstack([hist.at(times[k:k + 2]) for k in range(0, len(times), 2)])):
            for x, row in zip(times, got):  # many at once (vectorised) and a few (row by row)
                assert np.array_equal(row, _scalar_pose_at(ref, float(x)))


def test_pose_history_refuses_an_empty_lookup():
    with pytest.raises(InvalidSetting):
        PoseHistory(3).at([0.0])
    with pytest.raises(InvalidSetting):
        PoseHistory(3, capacity=0)


def _known_reference(known, P, link_radius, h):
    S = len(P)
    out = np.full(S, np.inf)
    if known.floor_z is not None:
        out = np.minimum(out, P[:, 1:, 2].min(axis=1) - known.floor_z - link_radius)
    f = np.linspace(0.0, 1.0, SEGMENT_SAMPLES)[None, None, :, None]

    def sampled(Q):
        return (Q[:, :-1, None, :] + f * (Q[:, 1:] - Q[:, :-1])[:, :, None, :]).reshape(S, -1, 3)

    def to_segment(pts, a, b):
        return segment_distances(a[None], b[None], pts.reshape(-1, 3))[0].reshape(S, -1).min(axis=1)

    seg = known.base_segment(h)
    if seg is not None:
        d = np.minimum(to_segment(P[:, 1:2], *seg), to_segment(sampled(P[:, 1:]), *seg))
        out = np.minimum(out, d - known.base_radius - link_radius)
    caps = known.mapped_capsules()
    for o in range(caps.shape[1]):
        out = np.minimum(out, to_segment(sampled(P), caps[0:3, o], caps[3:6, o]) - caps[6, o] - link_radius)
    return out


@pytest.mark.parametrize("n", [4, 16])
def test_compiled_clearances_match_the_batched_formulas(n):
    sc = make_scenario(n_links=n)
    arm, rng = sc.arm, np.random.default_rng(n)
    chain = PlanarChain(arm)
    knowns = [sc.known, KnownGeometry(mapped=(Column(0.4, 0.0, 0.04, 0.1, 1.2),))]
    for _ in range(10):
        P = chain.points(rng.uniform(-1.5, 1.5, (12, arm.nq)))
        for known in knowns:
            np.testing.assert_allclose(known_clearances(known, P, arm.link_radius, arm.shoulder_height),
                                       _known_reference(known, P, arm.link_radius, arm.shoulder_height),
                                       atol=1e-12, rtol=0)
        m = SensedModel(EchoSensorModel())
        for _ in range(int(rng.integers(1, 30))):
            m.add_sphere(rng.uniform(-1, 1, 3) * [1, 1, 0.5] + [0, 0, 0.5], float(rng.uniform(0.01, 0.1)))
        m.inflation_rate = 0.1
        m.advance(0.3)
        ref = np.array([m.clearance(p, arm.link_radius) for p in P])
        np.testing.assert_allclose(sensed_clearances(m, P, arm.link_radius, 10.0), ref, atol=1e-12, rtol=0)
        got = sensed_clearances(m, P, arm.link_radius, 0.03)  # within the reach exact; beyond, beyond it
        assert np.all(np.where(ref <= 0.03, np.abs(got - ref) <= 1e-12, got > 0.03))


class _Motion:
    """A smooth joint motion ``q(t) = a sin(w t + phi)`` (rad) with ``at`` and ``states``, counting the poses
    it is asked for."""

    def __init__(self, nq, rng):
        self.a, self.w, self.phi = rng.uniform(0.2, 1.0, nq), rng.uniform(0.5, 2.0, nq), rng.uniform(-1, 1, nq)
        self.asked = 0

    def at(self, t):
        x = self.w * t + self.phi
        return self.a * np.sin(x), self.a * self.w * np.cos(x), -self.a * self.w ** 2 * np.sin(x)

    def states(self, times):
        self.asked += len(times)
        got = [self.at(float(t)) for t in times]
        return np.array([g[0] for g in got]), np.array([g[1] for g in got])


def test_the_horizon_samples_cached_are_the_samples_computed_afresh():
    """The reaction-horizon check keeps the grid poses of the trajectory it follows across steps: the cached
    samples and the check's result equal those of a check that caches nothing, step after step (the horizon
    growing, shrinking, a new trajectory), and a step asks the trajectory only for the poses it lacks."""
    from planner.planning.controller import Controller
    sc = make_scenario((Column(0.4, 0.0, 0.04, 0.48, 1.2),), n_links=4)
    rng = np.random.default_rng(2)
    with Controller.for_scenario(sc) as ctl:
        cached, fresh = ctl.horizon, Controller.for_scenario(sc).horizon
        m = SensedModel(EchoSensorModel())
        m.add_sphere([0.4, 0.0, 0.6], 0.05)
        for key in (1, 2):
            motion, t, h_prev = _Motion(sc.arm.nq, rng), 0.0, 0.0
            for step in range(40):
                h = float(rng.uniform(0.0, 0.3))
                before = motion.asked
                T1, Q1, V1 = cached._samples(motion, key, t, h)
                new = motion.asked - before
                T2, Q2, V2 = fresh._samples(motion, None, t, h)
                assert T1.tobytes() == T2.tobytes() and Q1.tobytes() == Q2.tobytes() and V1.tobytes() == V2.tobytes()
                assert new <= len(T1)
                if step and h <= h_prev - cached.period:  # nothing new past the last horizon: only the pose at t
                    assert new == 1
                a = cached.check(motion, key, t, m, horizon=h)
                b = fresh.check(motion, None, t, m, horizon=h)
                assert a == b
                t, h_prev = t + cached.period, h


@pytest.mark.parametrize("n", [4, 16])
def test_the_between_samples_bound_holds_on_jerk_limited_motions(n):
    """The reaction-horizon check's lower bound of a clearance between two samples
    (:func:`planner.planning.horizon._pair_lower`: from the net motion, and from the velocities at both samples
    with the acceleration limits) is below the clearance at every time between them, measured every 0.5 ms, on
    Ruckig trajectories within the controller's limits from random states, to random spheres and the known
    geometry (the floor, the base)."""
    from planner.model.sweep import chain_levers
    from planner.planning.controller import Controller
    from planner.planning.horizon import _pair_lower
    from planner.planning.worker import _State, new_ruckig, ruckig_to

    sc = make_scenario((Column(0.4, 0.0, 0.04, 0.48, 1.2),), n_links=n)
    arm = sc.arm
    rng = np.random.default_rng(n)
    with Controller.for_scenario(sc) as ctl:
        limits, chain = ctl.limits, ctl.horizon.chain
        acc, levers = limits.acceleration, chain_levers(arm)
        otg, inp = new_ruckig(limits)
        tightened = 0
        for trial in range(30):
            st = _State(rng.uniform(-0.6, 0.6, arm.nq), rng.uniform(-1, 1, arm.nq) * limits.velocity * 0.8,
                        rng.uniform(-1, 1, arm.nq) * limits.acceleration * 0.5)
            goal = rng.uniform(-0.8, 0.8, arm.nq)
            traj = ruckig_to(otg, inp, st, goal, np.zeros(arm.nq), 1.0, limits.velocity)
            assert traj is not None
            m = SensedModel(EchoSensorModel())
            for _ in range(3):
                m.add_sphere(rng.uniform(-0.8, 0.8, 3) * [1, 1, 0.5] + [0, 0, 0.5], float(rng.uniform(0.01, 0.1)))
            h = float(rng.uniform(0.005, 0.1))
            ta = float(rng.uniform(0.0, max(traj.duration - h, 0.0)))
            times = np.linspace(ta, ta + h, int(h / 5e-4) + 2)
            got = [traj.at_time(float(x)) for x in times]
            Q, V = np.array([g[0] for g in got]), np.array([g[1] for g in got])
            P = chain.points(Q)
            sensed = sensed_clearances(m, P, arm.link_radius, 10.0)
            known = known_clearances(sc.known, P, arm.link_radius, arm.shoulder_height)
            for c in (sensed, known):
                lb = _pair_lower(c[0], c[-1], h, Q[0], Q[-1], V[0], V[-1], acc, levers)
                d = float(np.sum((np.abs(Q[-1] - Q[0]) + 0.5 * h * h * acc) * levers))
                assert lb <= float(c.min()) + 1e-9, (trial, lb, float(c.min()))
                tightened += lb > (c[0] + c[-1] - d) / 2 + 1e-9
        assert tightened > 0  # the velocities' bound is the larger one at times


def test_a_prefilled_grid_gives_the_samples_and_the_check_computed_afresh():
    """A trajectory spliced in at its due time with its grid states computed beforehand (``prefilled``, as a
    process worker's courier computes them: HorizonCheck.grid_states from the due time on) gives the reaction-
    horizon check the very samples, velocities and result of one that samples everything itself, from a step
    before its due time and in the steps after."""
    from planner.planning.controller import Controller, FollowedTrajectory
    from planner.planning.worker import _State, new_ruckig, ruckig_to

    sc = make_scenario((Column(0.4, 0.0, 0.04, 0.48, 1.2),), n_links=8)
    rng = np.random.default_rng(5)
    with Controller.for_scenario(sc) as ctl:
        cached, fresh = ctl.horizon, Controller.for_scenario(sc).horizon
        otg, inp = new_ruckig(ctl.limits)
        v = ctl.limits.velocity
        old = FollowedTrajectory(ruckig_to(otg, inp, _State(np.zeros(sc.arm.nq), np.zeros(sc.arm.nq),
                                                            np.zeros(sc.arm.nq)),
                                           rng.uniform(-0.5, 0.5, sc.arm.nq), np.zeros(sc.arm.nq), 1.0, v), 0.0)
        m = SensedModel(EchoSensorModel())
        m.add_sphere([0.45, 0.05, 0.55], 0.05)
        t, t_due = 0.1234, 0.1734
        q, dq, ddq = old.at(t_due)
        nxt = ruckig_to(otg, inp, _State(q, dq, ddq), rng.uniform(-0.5, 0.5, sc.arm.nq), np.zeros(sc.arm.nq), 1.0, v)
        a = FollowedTrajectory(nxt, t_due, old)
        b = FollowedTrajectory(nxt, t_due, old, key=a.key + 10_000)
        a.prefilled = cached.grid_states(FollowedTrajectory(nxt, t_due, key=-1), t_due, t_due + cached.h_max + 0.02)
        assert a.prefilled[1] * cached.delta >= t_due and len(a.prefilled[2]) > 10
        for step in range(12):
            h = (t_due - t) + cached.horizon(a.at(t)[1]) if step == 0 else cached.horizon(a.at(t)[1])
            T1, Q1, V1 = cached._samples(a, a.key, t, h)
            T2, Q2, V2 = fresh._samples(b, None, t, h)
            assert T1.tobytes() == T2.tobytes() and Q1.tobytes() == Q2.tobytes() and V1.tobytes() == V2.tobytes()
            assert cached.check(a, a.key, t, m, horizon=h) == fresh.check(b, None, t, m, horizon=h)
            t += 0.01
