import numpy as np
import pytest

from planner import regions as reg
from planner import scenario as sc
from planner.sensing.critical import critical_point


@pytest.fixture(scope="module")
def scen():
    return sc.paper_column()


@pytest.fixture(scope="module")
def runs(scen):
    cache = sc.SolverCache(scen.arm, scen.margin + scen.nlp_buffer)
    return {m: sc.plan(scen, m, n_waypoints=61, solvers=cache) for m in ("free", "paper", "clearance")}, cache


def test_sensing_sees_column_only_near_it(scen):
    sensors = sc.Sensors(scen, "echo", np.random.default_rng(1))
    free = sc.SolverCache(scen.arm, scen.margin).get("free", 0)
    far = sensors.fire(free.solve(scen.path.point(np.deg2rad(-70))).q)
    near = sensors.fire(free.solve(scen.path.point(np.deg2rad(-25))).q)
    assert not far.observations
    assert near.observations
    o = min(near.observations, key=lambda o: o.distance)
    # the critical point is the midpoint of O and P, and P lies on the column's surface
    assert np.allclose(o.critical_world, 0.5 * (o.origin_world + o.p_world), atol=1e-9)
    col = scen.obstacles[0]
    assert abs(np.hypot(o.p_world[0] - col.x, o.p_world[1] - col.y) - col.radius) < 0.01


def test_memory_hysteresis_and_release_behind():
    mem = sc.CriticalPointMemory(0.09, 0.17)
    cp = critical_point(np.array([0.1, 0, 0]), __import__("pinocchio").SE3.Identity())

    def ob(d, create=True, y=0.0):
        p = np.array([0.4, y, 0.5])
        return sc.SenseReport((sc.Observation("f", 0, create, np.array([d, 0, 0]), p, p, p, d),), (), ())

    assert mem.update(ob(0.1), 0.0) == []  # above create_below: nothing
    assert len(mem.update(ob(0.08), 0.0)) == 1  # created
    assert len(mem.update(ob(0.15), 0.0)) == 1  # between thresholds: kept (hysteresis)
    assert mem.update(ob(0.18), 0.0) == []  # above release_above: removed
    assert mem.update(ob(0.05, create=False), 0.0) == []  # backward triplets never create
    assert len(mem.update(ob(0.05), 0.0)) == 1
    empty = sc.SenseReport((), (), ())
    # held while unseen, released when P is more than release_above behind the arm plane
    assert len(mem.update(empty, np.arctan2(0.1, 0.4))) == 1
    assert mem.update(empty, np.arctan2(0.2, 0.4) + 0.2) == []
    assert cp.distance == pytest.approx(0.1)


def test_degree_follows_critical_points_and_solvers_reused(runs):
    r, cache = runs
    for m, extra in (("paper", 0), ("clearance", 1)):
        p = r[m]
        # paper: 2 + k (eqs. 1-2); clearance: one more coefficient for the clearance to act on
        assert np.all(p.degrees == 2 + p.n_critical + extra * (p.n_critical > 0))
        assert p.n_critical.max() == 1
    assert np.all(r["free"].degrees == 2)
    assert len(cache) == 3  # free, paper k=1, clearance k=1: built once each


def test_free_collides_clearance_keeps_margin_paper_reported(scen, runs):
    r, _ = runs
    c = {m: sc.clearance_along(scen, p.q) for m, p in r.items()}
    assert np.nanmin(c["free"]) < 0
    assert r["clearance"].success_rate == 1.0
    assert np.nanmin(c["clearance"]) >= scen.margin
    assert np.isfinite(np.nanmin(c["paper"]))


def test_profiles_constant_outside_r2_and_jump_at_boundaries(runs):
    p = runs[0]["paper"]
    rs = p.regions
    assert [x.n_critical for x in rs] == [0, 1, 0]
    on, off = p.on_off_deg()[0]
    assert -30 <= on <= -12 and 12 <= off <= 30
    for x in (rs[0], rs[2]):
        assert reg.constant_within(p.q, x, [1, 2, 3, 4], 1e-5)
        assert not reg.constant_within(p.q, x, [0], 1e-5)
    for t in p.transitions:
        assert np.max(np.abs(t.jump[1:])) > np.deg2rad(5)
    # R3 mirrors R1 (the arm returns to its free-space branch), in every mode that leaves R2
    for m in ("paper", "clearance"):
        q = runs[0][m].q
        rr = runs[0][m].regions
        np.testing.assert_allclose(q[rr[-1].first, 1:], q[rr[0].last, 1:], atol=1e-6)


def test_linearised_profile_continuous_and_through_knots(scen, runs):
    from planner.reproduction import linearised
    from planner.smoothing.linearise import region_knots

    p = runs[0]["paper"]
    wp, q_lin = linearised(scen, p)
    (_, first, last, knots), = region_knots(wp)
    assert np.allclose(q_lin[list(knots)], p.q[list(knots)], atol=1e-12)
    steps = np.abs(np.diff(q_lin[first - 1:last + 2, 1:], axis=0))
    ik_steps = np.abs(np.diff(p.q[first - 1:last + 2, 1:], axis=0))
    assert steps.max() < 0.5 * ik_steps.max()  # no jump left at the boundaries
    assert np.allclose(q_lin[: first], p.q[: first]) and np.allclose(q_lin[last + 1:], p.q[last + 1:])


def test_bad_mode(scen):
    with pytest.raises(ValueError):
        sc.plan(scen, "nonsense")
