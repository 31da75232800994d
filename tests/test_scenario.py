"""The paper's column scenario through the sensing-only loop (planner.planning.path_planner)."""

import numpy as np
import pytest

from planner.model import regions as reg
from planner.planning.status import FreezeReason, STATUSES, WaypointStatus
from planner.core.errors import PlannerError
from planner.world.scenario import make_scenario, paper_column
from planner.runs.offline import plan
from planner.evaluation.scoring import true_clearance
from planner.runs.reproduction import linearised, waypoints_of
from planner.smoothing.linearise import region_knots
from planner.planning.solvers import SolverCache


@pytest.fixture(scope="module")
def scen():
    return paper_column()


@pytest.fixture(scope="module")
def runs(scen):
    cache = SolverCache.for_scenario(scen)
    return {m: plan(scen, m, n_waypoints=61, solvers=cache) for m in ("free", "paper", "clearance")}, cache


def test_default_layout_covers_the_chain(scen):
    cov = scen.coverage
    assert cov.sites[0] < cov.pitch and scen.arm.reach - cov.sites[-1] < cov.pitch
    assert len(scen.triplets) == len(cov.sites) * len(cov.directions)
    assert cov.min_width < 0.02


def test_degree_follows_critical_points_and_solvers_reused(runs):
    r, cache = runs
    p = r["paper"]
    ok = p.success
    assert np.all(p.degrees[ok] == 2 + p.n_critical[ok])  # eqs. 1-2
    assert p.n_critical.max() == 1
    assert np.all(r["free"].degrees == 2)
    n = len(cache)
    plan(paper_column(), "paper", n_waypoints=46, solvers=cache)
    assert len(cache) == n  # built once, reused


def test_free_collides_clearance_keeps_margin_paper_reported(scen, runs):
    r, _ = runs
    c = {m: true_clearance(scen, p.q) for m, p in r.items()}
    assert np.nanmin(c["free"]) < 0
    assert np.nanmin(c["clearance"]) >= scen.margin - 1e-3
    assert r["clearance"].completed_fraction > 0.9
    # the paper's curve through the midpoint critical point is not enough: it collides, and says so nowhere
    # but in the scorer's numbers, which is what the experiment reports
    assert np.isfinite(np.nanmin(c["paper"]))


def test_statuses_finite_frozen_and_success_only_when_ok(runs):
    for p in runs[0].values():
        assert set(p.status) <= set(STATUSES)
        for st, q in zip(p.status, p.q):
            assert st == "failed" or np.all(np.isfinite(q))
        assert np.array_equal(p.success, np.array([st == "ok" for st in p.status]))
        assert all(isinstance(st, WaypointStatus) for st in p.status)
        # a reason for every waypoint that is not ok, and its kind
        for st, why, code in zip(p.status, p.reasons, p.reason_codes):
            assert isinstance(code, FreezeReason) and (code is FreezeReason.NONE) == (st == "ok")
            assert bool(why) == (st != "ok")


def test_profiles_constant_outside_r2(runs):
    p = runs[0]["paper"]
    rs = p.regions
    assert [x.n_critical for x in rs] == [0, 1, 0]
    on, off = p.on_off_deg()[0]
    assert -30 <= on <= -12 and off >= 12
    x = rs[0]
    assert reg.constant_within(p.q, x, [1, 2, 3, 4], 1e-5)
    assert not reg.constant_within(p.q, x, [0], 1e-5)


def test_paper_mode_reproduces_the_papers_r2_for_nine_noise_seeds(scen):
    """Fig. 5: paper mode's R2 (the paper's release rule) starts and ends within 3 degrees of -20 and +20
    degrees whatever the sensor noise; clearance mode (the safe rule) holds its point until the arm is past."""
    cache = SolverCache.for_scenario(scen)
    for seed in range(9):
        p = plan(scen, "paper", seed=seed, solvers=cache)
        (r2,) = [r for r in p.regions if not r.is_free]
        assert abs(np.rad2deg(r2.s_start) + 20) <= 3 and abs(np.rad2deg(r2.s_end) - 20) <= 3, (seed, r2)
    c = plan(scen, "clearance", seed=0, solvers=cache)
    assert max(np.rad2deg(r.s_end) for r in c.regions if not r.is_free) > 30


def test_clearance_jumps_are_reconfigurations_and_smoothers_get_them(scen, runs):
    p = runs[0]["clearance"]
    ok = np.flatnonzero(p.success)
    steps = np.max(np.abs(np.diff(p.q[ok], axis=0)), axis=1)
    jumped = {j.index for j in p.jumps}
    for i, st in zip(ok[1:], steps):
        if st > p.max_step * (1 + 1e-6):
            assert i in jumped  # every jump is reported
    assert all(j.reconfiguration and j.swept_clearance >= scen.settings.transit_margin for j in p.jumps)
    wp = waypoints_of(scen, p)
    assert np.max(np.abs(np.diff(wp.q, axis=0))) <= p.max_step * (1 + 1e-6)


def test_linearised_profile_continuous_and_through_knots(scen, runs):
    p = runs[0]["paper"]
    wp, q_lin = linearised(scen, p)
    (_, first, last, knots), = region_knots(wp)
    assert np.allclose(q_lin[list(knots)], wp.q[list(knots)], atol=1e-12)
    assert np.allclose(q_lin[: first], wp.q[: first]) and np.allclose(q_lin[last + 1:], wp.q[last + 1:])


def test_bad_mode(scen):
    with pytest.raises(ValueError):
        plan(scen, "nonsense")


def test_make_scenario_refuses_what_is_not_a_sequence_of_obstacles():
    """A scene's name used to be taken as a sequence of one-letter obstacles and failed deep inside coal."""
    for bad in ("paper_semicircle_column", [object()], [(0.4, 0.0, 0.3)]):
        with pytest.raises(PlannerError, match="sequence of obstacles"):
            make_scenario(bad)
