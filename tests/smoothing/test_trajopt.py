"""``trajopt``: whole-trajectory optimisation on the Fig. 6-like jumping waypoints (robots.nlink_arm(4)).

The task path is the semicircle the first (and last) waypoint's tip lies on;
inside R2 the synthetic waypoints' tips are ~0.12 m off it, so the optimiser
has to reshape the arm there, not just retime it.
"""

from __future__ import annotations

import subprocess

import casadi as ca
import numpy as np
import pytest
from smoothing_cases import assert_trajectory_consistent

from planner import smoothing
from planner.evaluation import metrics
from planner.model.geometry import segment_distances
from planner.model.kinematics import SymbolicKinematics, chain_points_function
from planner.model.known import KnownGeometry
from planner.model.obstacles import Column, Scene, Sphere
from planner.model.paths import SemicirclePath
from planner.smoothing import trajopt, trajopt_cache, trajopt_solver
from planner.smoothing.trajopt_nlp import base_clearances, floor_clearances

LIMIT_RTOL = 1e-6
KNOT_DEVIATION_M = 1e-6  # tip vs path at the knots (equality constraints; measured ~4e-16 m)
SAMPLE_DEVIATION_M = 1e-4  # between knots, unconstrained (measured ~1.0e-5 m free, ~1.8e-5 m with the sphere)
CLEARANCE_TOL_M = 1e-5  # coal vs the sampled smooth model (measured 1.2e-6 m below for the sphere)


@pytest.fixture(scope="module")
def path(arm, waypoints):
    tip = arm.tip_position(waypoints.q[0])
    return SemicirclePath(float(np.hypot(tip[0], tip[1])), float(tip[2]))


@pytest.fixture(scope="module")
def free(arm, waypoints, path):
    return smoothing.smooth("trajopt", waypoints, arm.limits, arm=arm, path=path)


def _ratio(x, lim):
    return float(np.max(np.abs(x) / np.asarray(lim)[None, :]))


def _knot_deviation(arm, path, tr):
    knots = tr.pp.x
    q = tr.pp(knots)
    return float(np.max(path.deviation(metrics.tip_positions(arm, q))))


def _obstacle_near_the_arm(arm, free, lift):
    """A sphere ``lift`` m above the middle of link 2 at the free trajectory's middle sample."""
    pts = arm.chain_points(free.q[len(free.t) // 2])
    centre = 0.5 * (pts[1] + pts[2]) + np.array([0.0, 0.0, lift])
    return Sphere(tuple(float(c) for c in centre), 0.05), pts


def test_ipopt_succeeds_and_reports(free):
    assert free.method == "trajopt"
    assert free.info["status"] in trajopt.ACCEPTED
    assert free.info["iterations"] > 0
    assert free.info["n_knots"] == trajopt.DEFAULT_KNOTS
    assert np.isfinite(free.info["objective"])
    assert free.compute_time_s > 0
    assert free.pp is not None and len(free.pp.x) == trajopt.DEFAULT_KNOTS


def test_limits_hold_at_every_sample(free, arm):
    lim = arm.limits
    assert _ratio(free.qd, lim.velocity) <= 1 + LIMIT_RTOL
    assert _ratio(free.qdd, lim.acceleration) <= 1 + LIMIT_RTOL
    assert _ratio(free.qddd, lim.jerk) <= 1 + LIMIT_RTOL
    assert np.all(free.q >= lim.lower - 1e-9) and np.all(free.q <= lim.upper + 1e-9)
    # exact at a finer grid too (the representation is the PPoly itself)
    fine = free.resample(dt=1e-4)
    assert _ratio(fine.qd, lim.velocity) <= 1 + LIMIT_RTOL
    assert _ratio(fine.qdd, lim.acceleration) <= 1 + LIMIT_RTOL
    assert metrics.limit_violations(free, lim) == []


def test_starts_and_ends_at_the_waypoints_at_rest(free, waypoints):
    np.testing.assert_allclose(free.q[0], waypoints.q[0], atol=1e-12)
    np.testing.assert_allclose(free.q[-1], waypoints.q[-1], atol=1e-7)
    for x in (free.qd, free.qdd):
        np.testing.assert_allclose(x[[0, -1]], 0.0, atol=1e-7)
    assert free.t[0] == pytest.approx(waypoints.t[0])
    assert np.max(np.diff(free.t)) <= 1e-3 + 1e-12
    assert free.duration >= waypoints.t[-1] - waypoints.t[0] - 1e-9


def test_derivatives_consistent(free):
    assert_trajectory_consistent(free)


def test_end_effector_on_the_path(free, arm, path):
    assert _knot_deviation(arm, path, free) < KNOT_DEVIATION_M
    m = metrics.evaluate(free, arm, path, Scene([]))
    assert m.ee_deviation_max_m < SAMPLE_DEVIATION_M
    assert not m.limits_violated, m.violations


def test_smoother_than_raw(free, arm, waypoints):
    raw = smoothing.smooth("raw", waypoints, arm.limits)
    assert np.max(np.abs(raw.qdd)) / np.max(np.abs(free.qdd)) > 20
    assert np.max(np.abs(raw.qddd)) / np.max(np.abs(free.qddd)) > 100


def test_sphere_clearance_holds(free, arm, waypoints, path):
    sphere, _ = _obstacle_near_the_arm(arm, free, 0.10)
    scene = Scene([sphere])
    clearance = 0.04
    before = metrics.min_clearance(arm, scene, free.t, free.q, free.qd)[0]
    assert before < clearance - 0.02  # the obstacle-free optimum violates it: the constraint has work to do
    # five points per link (the default is nine): the constraint binds at the optimum (measured 0.0400006 m),
    # where nine points let IPOPT wander to a far optimum (0.21 m) in three times the time
    tr = trajopt.smooth(waypoints, arm.limits, arm=arm, path=path, obstacles=[sphere], clearance=clearance,
                        samples_per_link=5)
    assert tr.info["status"] in trajopt.ACCEPTED
    assert clearance - 1e-7 <= tr.info["model_clearance_min_m"] < clearance + 0.01  # held, and it binds
    m = metrics.evaluate(tr, arm, path, scene)
    assert m.min_clearance_m >= clearance - CLEARANCE_TOL_M
    assert not m.limits_violated, m.violations
    assert _knot_deviation(arm, path, tr) < KNOT_DEVIATION_M
    assert m.ee_deviation_max_m < SAMPLE_DEVIATION_M


def test_column_clearance_holds(free, arm, waypoints, path):
    pts = arm.chain_points(free.q[len(free.t) // 2])
    column = Column(float(pts[2][0]), 0.0, 0.04, float(pts[2][2]) + 0.07, 1.5)
    scene = Scene([column])
    clearance = 0.04
    tr = trajopt.smooth(waypoints, arm.limits, arm=arm, path=path, obstacles=[column], clearance=clearance,
                        n_knots=30)
    m = metrics.evaluate(tr, arm, path, scene)
    assert m.min_clearance_m >= clearance - CLEARANCE_TOL_M
    assert not m.limits_violated, m.violations
    assert _knot_deviation(arm, path, tr) < KNOT_DEVIATION_M


def test_missing_arm_or_path_raises(arm, waypoints, path):
    with pytest.raises(ValueError, match="arm"):
        trajopt.smooth(waypoints, arm.limits, path=path)
    with pytest.raises(ValueError, match="path"):
        trajopt.smooth(waypoints, arm.limits, arm=arm)
    with pytest.raises(ValueError, match="arm, path"):
        smoothing.smooth("trajopt", waypoints, arm.limits)


def test_bad_inputs_raise(arm, waypoints, path):
    with pytest.raises(ValueError, match="unknown option"):
        trajopt.smooth(waypoints, arm.limits, arm=arm, path=path, bogus=1)
    off = SemicirclePath(path.radius + 0.1, path.height)
    with pytest.raises(ValueError, match="first waypoint"):
        trajopt.smooth(waypoints, arm.limits, arm=arm, path=off)
    with pytest.raises(ValueError, match="n_knots"):
        trajopt.smooth(waypoints, arm.limits, arm=arm, path=path, n_knots=2)


def test_ipopt_failure_raises_named_error(arm, waypoints, path):
    # the motion cannot be done in 0.3 s within the limits (the base alone needs > 1.5 s)
    with pytest.raises(trajopt.TrajoptError) as err:
        trajopt.smooth(waypoints, arm.limits, arm=arm, path=path, duration=0.3, n_knots=20, max_iter=200,
                       dt_sample=1e-3)
    assert err.value.status not in trajopt.ACCEPTED
    assert "status" in err.value.info


def test_nlp_is_built_once_per_structure_and_reused(free, arm, waypoints, path):
    """DESIGN section 4: one TrajectoryOptimizer, solved twice with other numbers (duration, obstacle,
    clearance), gives what a freshly built one gives; a second optimizer of the structure loads it from
    the cache directory. The smallest structure with an obstacle (16 knots, clearance at the knots only,
    3 points per link): reuse is a matter of the structure, not of its size."""
    assert free.info["build_time_s"] >= 0 and free.info["solve_time_s"] > 0
    sphere, _ = _obstacle_near_the_arm(arm, free, 0.10)
    moved, _ = _obstacle_near_the_arm(arm, free, 0.12)
    structure = dict(n_knots=16, n_obstacles=1, max_degree=3, clearance_subsamples=0, samples_per_link=3,
                     check_at=(waypoints.s[0],))
    kw = dict(duration=1.1 * free.info["duration_s"])
    opt = trajopt.TrajectoryOptimizer(arm, path, persist=False, **structure)
    assert not opt.loaded
    first = opt.solve(waypoints, arm.limits, obstacles=[sphere], clearance=0.03, **kw)
    again = opt.solve(waypoints, arm.limits, obstacles=[moved], clearance=0.02, **kw)
    assert first.info["status"] in trajopt.ACCEPTED and again.info["status"] in trajopt.ACCEPTED
    assert opt.uses == 2 and again.info["solver_uses"] == 2
    # the parameters really change the problem: another obstacle and clearance, another optimum
    assert np.max(np.abs(first.q - again.q)) > 1e-6
    fresh = trajopt.TrajectoryOptimizer(arm, path, persist=False, **structure).solve(
        waypoints, arm.limits, obstacles=[moved], clearance=0.02, **kw)
    np.testing.assert_allclose(fresh.q, again.q, atol=1e-8)
    assert fresh.info["iterations"] == again.info["iterations"]
    # persisted: the first optimizer of a run builds and writes, the next loads
    built = trajopt.TrajectoryOptimizer(arm, path, **structure)
    loaded = trajopt.TrajectoryOptimizer(arm, path, **structure)
    assert loaded.loaded and loaded.key == built.key
    tr = loaded.solve(waypoints, arm.limits, obstacles=[moved], clearance=0.02, **kw)
    np.testing.assert_allclose(tr.q, again.q, atol=1e-8)
    with pytest.raises(ValueError, match="built for 1 capsule"):
        loaded.solve(waypoints, arm.limits, **kw)


def _spheres_along(arm, free, waypoints, n, seed, keep_from_waypoints):
    """``n`` spheres (radius 2-4 cm) 5-20 cm above random points of the free trajectory's links 1-3, each at
    least ``keep_from_waypoints`` m from every waypoint's links (so that the waypoints remain feasible)."""
    rng = np.random.default_rng(seed)
    chains = [arm.chain_points(q) for q in waypoints.q]
    out = []
    while len(out) < n:
        pts = arm.chain_points(free.q[rng.integers(len(free.t))])
        j = int(rng.integers(1, len(pts) - 1))
        c = pts[j] + rng.uniform(0, 1) * (pts[j + 1] - pts[j]) + np.array([0.0, 0.0, rng.uniform(0.05, 0.20)])
        r = float(rng.uniform(0.02, 0.04))
        if min(float(segment_distances(P[:-1], P[1:], c[None]).min()) for P in chains) - r - arm.link_radius \
                >= keep_from_waypoints:
            out.append(Sphere(tuple(float(v) for v in c), r))
    return out


def test_many_spheres_each_link_held_clear_of_its_nearest(free, arm, waypoints, path):
    """Issue 22: any number of sensed spheres, a bounded NLP. Each link at each constrained instant is held
    clear of its ``nearest_spheres`` nearest; the selection rounds make the result clear of every sphere given
    (at the constrained instants), and the NLP's size does not grow with the spheres."""
    clearance = 0.03
    spheres = _spheres_along(arm, free, waypoints, 60, seed=3, keep_from_waypoints=clearance + 0.01)
    scene = Scene(spheres)
    assert metrics.min_clearance(arm, scene, free.t, free.q, free.qd)[0] < clearance - 0.02  # work to do
    kw = dict(arm=arm, path=path, clearance=clearance, n_knots=20, nearest_spheres=2)
    tr = trajopt.smooth(waypoints, arm.limits, obstacles=spheres, **kw)
    info = tr.info
    assert info["spheres_per_link"] == 2 and info["obstacles_given"] == 60
    assert info["all_obstacles_clearance_min_m"] >= clearance - trajopt_solver.SELECTION_TOL_M
    m = metrics.evaluate(tr, arm, path, scene)
    assert m.min_clearance_m >= clearance - 0.01  # between the constrained instants, sampling misses a little
    assert not m.limits_violated, m.violations
    half = trajopt.TrajectoryOptimizer(arm, path, n_knots=20, spheres_per_link=2, max_degree=3, persist=False)
    assert half.n_constraints == info["n_constraints"]  # 60 spheres or any other number: the same NLP
    with pytest.raises(ValueError, match="2 sphere"):
        half.solve(waypoints, arm.limits, obstacles=spheres[:1], clearance=clearance)


def test_select_spheres_spreads_and_keeps_the_binding_ones(arm):
    q = np.zeros(arm.nq)
    pts = arm.chain_points(q)
    mid = 0.5 * (pts[1] + pts[2])
    up = np.array([0.0, 0.0, 1.0])
    # on link 1: a cluster of three overlapping spheres 10 cm above its middle, one more 25 cm above
    spheres = [(mid + 0.10 * up + d, mid + 0.10 * up + d, 0.02) for d in ([0, 0, 0], [0.004, 0, 0], [0, 0.004, 0])]
    spheres.append((mid + 0.25 * up, mid + 0.25 * up, 0.02))
    near = trajopt_solver.select_spheres(arm, q[None], spheres, 2)[0, 1]
    spread = trajopt_solver.select_spheres(arm, q[None], spheres, 2, spread=0.04)[0, 1]
    assert set(near) <= {0, 1, 2}  # by distance alone: the cluster twice
    assert set(spread) == {0, 3}  # spread: the cluster once, and the other sphere
    # a kept sphere still binding keeps its place against a nearer-ranked newcomer that does not cut in
    prev = np.array([[[3, 0]] * (len(pts) - 1)])
    kept = trajopt_solver.select_spheres(arm, q[None], spheres, 1, previous=prev, binding=0.3)[0, 1]
    assert kept.tolist() == [0]  # sphere 0 is nearer than the kept sphere 3: it cuts in first
    kept = trajopt_solver.select_spheres(arm, q[None], spheres[1:], 1, previous=prev - 1, binding=0.3)[0, 1]
    assert kept.tolist() == [0]


def test_floor_and_base_clearances_are_exact_for_the_planar_chain(arm):
    """The NLP's known-geometry constraints (joints against the floor; joints to the base axis and the axis'
    ends to the links) against a dense sampling of every link (2001 points), on random configurations."""
    chain = chain_points_function(SymbolicKinematics(arm.model), arm.tip_frame)
    qs = ca.SX.sym("q", arm.nq)
    known = KnownGeometry(floor_z=0.0, base_radius=0.05, base_top=0.25)
    A, B = known.base_segment(arm.shoulder_height)
    f = ca.Function("known", [qs], [ca.vertcat(ca.mmin(floor_clearances(chain(qs), 0.0, arm.link_radius)),
                                               ca.mmin(base_clearances(chain(qs), ca.DM([*A, *B, 0.05]),
                                                                       arm.link_radius)))])
    rng = np.random.default_rng(0)
    fr = np.linspace(0, 1, 2001)[:, None]
    compared = 0
    for q in rng.uniform(-2.5, 2.5, (200, arm.nq)):
        P = arm.chain_points(q)
        dense = np.vstack([P[j] + fr * (P[j + 1] - P[j]) for j in range(1, len(P) - 1)])
        floor_ref = float(np.min(dense[:, 2])) - arm.link_radius
        base_ref = float(np.min(segment_distances(A[None], B[None], dense))) - 0.05 - arm.link_radius
        got = np.asarray(f(q)).ravel()
        assert got[0] == pytest.approx(floor_ref, abs=1e-9)
        if base_ref + 0.05 + arm.link_radius > 1e-3:  # apart (a link through the axis: the formula's premise fails)
            compared += 1
            assert base_ref - 1e-6 <= got[1] + 1.25e-4 and got[1] <= base_ref + 1e-6  # dense sampling's spacing
    assert compared > 150


def test_known_geometry_needs_its_numbers(arm, waypoints, path):
    with pytest.raises(ValueError, match="known=KnownGeometry"):
        trajopt.TrajectoryOptimizer(arm, path, n_knots=20, floor=True, max_degree=3, persist=False).solve(
            waypoints, arm.limits, clearance=0.03)
    with pytest.raises(ValueError, match="no base body"):
        trajopt.TrajectoryOptimizer(arm, path, n_knots=20, base=True, max_degree=3, persist=False).solve(
            waypoints, arm.limits, clearance=0.03, known=KnownGeometry(base_radius=0.0))


def test_cache_key_follows_structure_and_versions(arm, waypoints, path, monkeypatch):
    a = trajopt.TrajectoryOptimizer(arm, path, n_knots=8, persist=False, compiled=False)
    b = trajopt.TrajectoryOptimizer(arm, path, n_knots=9, persist=False, compiled=False)
    assert a.key != b.key
    monkeypatch.setattr(trajopt_cache.ca, "__version__", "0.0-other")
    c = trajopt.TrajectoryOptimizer(arm, path, n_knots=8, persist=False, compiled=False)
    assert c.key != a.key
    monkeypatch.undo()
    monkeypatch.setattr(trajopt_cache, "FORMAT_VERSION", trajopt_cache.FORMAT_VERSION + 1)
    assert trajopt.TrajectoryOptimizer(arm, path, n_knots=8, persist=False, compiled=False).key != a.key


def test_without_a_working_compiler_it_falls_back_to_the_interpreter(arm, waypoints, path, monkeypatch):
    monkeypatch.setattr(trajopt_solver, "c_compiler", lambda: None)
    opt = trajopt.TrajectoryOptimizer(arm, path, n_knots=10, persist=False, compiled=None)
    assert not opt.compiled
    monkeypatch.setattr(trajopt_solver, "c_compiler", lambda: "/bin/false")  # a "compiler" that always fails
    opt = trajopt.TrajectoryOptimizer(arm, path, n_knots=10, persist=False, compiled=True)
    assert not opt.compiled and opt.compile_error
    tr = opt.solve(waypoints, arm.limits)
    assert tr.info["status"] in trajopt.ACCEPTED and tr.info["compiled"] is False


def test_a_library_call_starts_no_compiler_process(arm, waypoints, path, monkeypatch):
    """Without ``compiled=True`` (or compile_trajopt) no compiler runs: the only process started is
    ``cc --version`` (waited for, in the caller's session), the optimiser is interpreted, and smooth() solves."""
    started = []

    class Recording(subprocess.Popen):
        def __init__(self, args, *rest, **kwargs):
            started.append((list(args), bool(kwargs.get("start_new_session"))))
            super().__init__(args, *rest, **kwargs)

    monkeypatch.setattr(subprocess, "Popen", Recording)
    opt = trajopt.TrajectoryOptimizer(arm, path, n_knots=6, check_at=(waypoints.s[0],))
    tr = trajopt.smooth(waypoints, arm.limits, arm=arm, path=path, n_knots=6)
    assert not opt.compiled and tr.info["compiled"] is False
    assert all(cmd[1:] == ["--version"] and not detached for cmd, detached in started), started


@pytest.mark.skipif(trajopt_cache.c_compiler() is None, reason="no C compiler")
def test_compiled_derivatives_give_the_interpreted_result(arm, waypoints, path):
    """The one compiled build of the suite, at the smallest size (5 knots, no obstacle): compile_trajopt
    compiles into the cache in the foreground; a default construction of that structure then loads the
    library, and solves as the interpreter does."""
    kw = dict(n_knots=5, check_at=(waypoints.s[0],))
    built = trajopt.compile_trajopt(arm, path, **kw)
    assert built.compiled and not built.loaded, built.compile_error
    compiled = trajopt.TrajectoryOptimizer(arm, path, **kw)
    assert compiled.compiled and compiled.loaded and compiled.key == built.key
    interpreted = trajopt.TrajectoryOptimizer(arm, path, compiled=False, persist=False, **kw)
    a = compiled.solve(waypoints, arm.limits)
    b = interpreted.solve(waypoints, arm.limits)
    assert a.info["compiled"] and not b.info["compiled"]
    np.testing.assert_allclose(a.q, b.q, atol=1e-7)
    assert a.info["objective"] == pytest.approx(b.info["objective"], rel=1e-8)
    with pytest.raises(ValueError, match="persist"):
        trajopt.compile_trajopt(arm, path, persist=False, **kw)


def test_a_selection_that_does_not_settle_is_tried_once_with_twice_the_bound(free, arm, waypoints, path, monkeypatch):
    """The escalation of :func:`trajopt.smooth`: a solve whose selection rounds did not settle is made once more
    with twice the spheres per link; any other failure, or a second unsettled one, is raised."""
    spheres = _spheres_along(arm, free, waypoints, 12, seed=3, keep_from_waypoints=0.04)
    real, bounds = trajopt.TrajectoryOptimizer.solve, []

    def first_unsettled(self, *a, **kw):
        bounds.append(self.structure.spheres_per_link)
        if len(bounds) == 1:
            raise trajopt.TrajoptError("not settled", "check_failed", {"selection_settled": False})
        return real(self, *a, **kw)

    monkeypatch.setattr(trajopt.TrajectoryOptimizer, "solve", first_unsettled)
    kw = dict(arm=arm, path=path, clearance=0.03, n_knots=12, obstacles=spheres, nearest_spheres=2)
    tr = trajopt.smooth(waypoints, arm.limits, **kw)
    assert bounds == [2, 4] and tr.info["spheres_per_link_bounds_tried"] == [2, 4] and tr.info["spheres_per_link"] == 4

    def always(self, *a, **kw):
        raise trajopt.TrajoptError("not settled", "check_failed", {"selection_settled": False})

    monkeypatch.setattr(trajopt.TrajectoryOptimizer, "solve", always)
    with pytest.raises(trajopt.TrajoptError, match="not settled"):
        trajopt.smooth(waypoints, arm.limits, **kw)


def test_time_limit_stops_ipopt_and_the_rounds(free, arm, waypoints, path, monkeypatch):
    """``time_limit``: IPOPT stops at it (its max_wall_time), no selection round or escalation starts after it,
    and running out raises TrajoptError; a bad budget is refused."""
    with pytest.raises(trajopt.TrajoptError) as err:
        trajopt.smooth(waypoints, arm.limits, arm=arm, path=path, time_limit=1e-3)
    assert err.value.status == "Maximum_WallTime_Exceeded"
    for bad in (0, -1.0, float("nan"), "1"):
        with pytest.raises(ValueError, match="time_limit"):
            trajopt.smooth(waypoints, arm.limits, arm=arm, path=path, time_limit=bad)
    # a budget spent while the selection has not settled: no further round, status time_limit
    spheres = _spheres_along(arm, free, waypoints, 12, seed=3, keep_from_waypoints=0.04)
    clock = iter(np.arange(0.0, 1e6, 100.0))  # every reading of the clock is 100 s later
    monkeypatch.setattr(trajopt_solver.time, "perf_counter", lambda: float(next(clock)))
    monkeypatch.setattr(trajopt.time, "perf_counter", lambda: float(next(clock)))
    monkeypatch.setattr(trajopt_solver, "model_clearances", lambda *a, **k: np.array([-1.0]))  # never settles
    with pytest.raises(trajopt.TrajoptError) as err:
        trajopt.smooth(waypoints, arm.limits, arm=arm, path=path, clearance=0.03, n_knots=12, obstacles=spheres,
                       nearest_spheres=2, time_limit=150.0)
    assert err.value.status == trajopt_solver.TIME_LIMIT and err.value.info["selection_rounds"] == 1


def test_an_infeasible_margin_is_retried_with_what_the_waypoints_keep(free, arm, waypoints, path, monkeypatch):
    """IPOPT finding the margin infeasible where the waypoints themselves keep less: one more solve keeping the
    waypoints' own clearance less REFERENCE_SLACK_M, said in info; a margin the waypoints keep is not relaxed."""
    spheres = _spheres_along(arm, free, waypoints, 12, seed=3, keep_from_waypoints=0.04)
    own = float(np.min(trajopt_solver.model_clearances(arm, waypoints.q, [c for c in trajopt.capsules(spheres)], [],
                                                        9)))
    real, asked = trajopt.TrajectoryOptimizer.solve, []

    def first_infeasible(self, *a, **kw):
        asked.append(kw["clearance"])
        if len(asked) == 1:
            raise trajopt.TrajoptError("infeasible", "Infeasible_Problem_Detected", {})
        return real(self, *a, **kw)

    monkeypatch.setattr(trajopt.TrajectoryOptimizer, "solve", first_infeasible)
    kw = dict(arm=arm, path=path, n_knots=12, obstacles=spheres, nearest_spheres=2)
    tr = trajopt.smooth(waypoints, arm.limits, clearance=own + 0.05, **kw)
    assert asked == [pytest.approx(own + 0.05), pytest.approx(own - trajopt.REFERENCE_SLACK_M)]
    assert tr.info["clearance_kept_m"] == pytest.approx(own - trajopt.REFERENCE_SLACK_M)
    assert tr.info["clearance_requested_m"] == pytest.approx(own + 0.05)
    asked.clear()
    with pytest.raises(trajopt.TrajoptError, match="infeasible"):  # the waypoints keep the margin: not relaxed
        trajopt.smooth(waypoints, arm.limits, clearance=own - 0.01, **kw)
    assert len(asked) == 1


def test_carry_multipliers_follows_each_item_to_its_new_slot():
    """A sphere (or capsule) selected again keeps its multipliers wherever its new slot is; a new one starts at 0;
    each group (an instant's link, or an instant) is matched on its own."""
    old = np.array([[5, 7, 9], [1, 2, 3]])
    lam = np.arange(12, dtype=float) + 1.0  # two rows per item: group 0 items 5, 7, 9 -> (1, 2), (3, 4), (5, 6)
    new = np.array([[9, 4, 5], [3, 1, 7]])
    out = trajopt_solver.carry_multipliers(lam, old, new, 2).reshape(2, 3, 2)
    np.testing.assert_array_equal(out[0], [[5, 6], [0, 0], [1, 2]])
    np.testing.assert_array_equal(out[1], [[11, 12], [7, 8], [0, 0]])  # 7 was group 0's, not group 1's


def test_later_selection_rounds_are_warm_started(free, arm, waypoints, path, monkeypatch):
    """With ``warm_start`` (the default) a later selection round starts from the last round's solution and
    multipliers: made to re-solve the same selection (the check reports a clash once), the warm round takes a
    few IPOPT iterations; started cold (``warm_start=False``) from the same solution it takes more, to the same
    optimum. A warm round IPOPT does not accept is made again cold."""
    spheres = _spheres_along(arm, free, waypoints, 12, seed=3, keep_from_waypoints=0.04)
    real_clear = trajopt_solver.model_clearances
    calls = []

    def clash_once(*a, **k):  # the first round's solution is reported too close to a sphere outside its selection
        calls.append(1)
        out = real_clear(*a, **k)
        return out - 1.0 if len(calls) == 1 else out

    def same_selection(arm_, q, spheres_, k, *, previous=None, **kw):
        return previous if previous is not None else real_select(arm_, q, spheres_, k, **kw)

    real_select = trajopt_solver.select_spheres
    monkeypatch.setattr(trajopt_solver, "select_spheres", same_selection)
    kw = dict(obstacles=spheres, clearance=0.03)
    infos = {}
    for warm in (True, False):
        calls.clear()
        monkeypatch.setattr(trajopt_solver, "model_clearances", clash_once)
        opt = trajopt.TrajectoryOptimizer(arm, path, n_knots=12, spheres_per_link=2, max_degree=3, persist=False,
                                          warm_start=warm)
        infos[warm] = opt.solve(waypoints, arm.limits, **kw).info
    w, c = infos[True], infos[False]
    assert w["selection_rounds"] == c["selection_rounds"] == 2 and w["call_warm_started"] == [False, True]
    assert c["call_warm_started"] == [False, False] and w["call_iterations"][0] == c["call_iterations"][0]
    assert w["call_iterations"][1] <= 5 < c["call_iterations"][1], (w["call_iterations"], c["call_iterations"])
    assert w["objective"] == pytest.approx(c["objective"], rel=1e-4)
    # a warm round that fails is made again cold
    real_warm = trajopt.TrajectoryOptimizer._warm

    def failing_warm(self):
        solver = real_warm(self)

        def call(**args):
            out = solver(**{**args, "lam_g0": np.full(np.shape(args["lam_g0"]), 1e12)})
            return out
        call.stats = lambda: {**solver.stats(), "return_status": "Invalid_Number_Detected"}
        return call

    monkeypatch.setattr(trajopt.TrajectoryOptimizer, "_warm", failing_warm)
    calls.clear()
    opt = trajopt.TrajectoryOptimizer(arm, path, n_knots=12, spheres_per_link=2, max_degree=3, persist=False)
    info = opt.solve(waypoints, arm.limits, **kw).info
    assert info["call_warm_started"] == [False, True, False] and info["status"] in trajopt.ACCEPTED


@pytest.mark.parametrize("n_obstacles, spheres, path_subsamples, clearance_subsamples",
                         [(2, 3, 1, 2), (0, 0, 0, 1), (1, 0, 0, 0)])
def test_structured_hessian_is_the_lagrangian_hessian(arm, path, n_obstacles, spheres, path_subsamples,
                                                      clearance_subsamples):
    """The NLP's Hessian of the Lagrangian (by blocks, through the constrained instants' configurations) equals
    CasADi's AD of the whole graph, at random points, multipliers and parameters, for structures with every kind
    of block (capsules, spheres, floor, base, path sub-samples) and with few."""
    from planner.smoothing import trajopt_nlp

    st = trajopt_nlp.TrajoptStructure(n_knots=8, nq=arm.nq, n_obstacles=n_obstacles, path_subsamples=path_subsamples,
                                      clearance_subsamples=clearance_subsamples, samples_per_link=3, max_degree=3,
                                      finite_joints=(1, 2), floor=True, base=n_obstacles > 0,
                                      spheres_per_link=spheres)
    chain = chain_points_function(SymbolicKinematics(arm.model), arm.tip_frame)
    nlp, aux = trajopt_nlp.build_nlp(chain, trajopt_nlp.symbolic_path_point(path), st)
    reference = ca.nlpsol("reference", "ipopt", nlp, {"print_time": False}).get_function("nlp_hess_l")
    ours = aux["hess_lag"]
    assert ours.sparsity_out(0).is_triu()
    rng = np.random.default_rng(1)
    for _ in range(3):
        args = (rng.uniform(-1, 1, nlp["x"].numel()), rng.uniform(0.1, 1, nlp["p"].numel()), rng.uniform(0.5, 2),
                rng.normal(size=nlp["g"].numel()))
        want, got = (np.array(ca.densify(fn(*args))) for fn in (reference, ours))
        assert np.max(np.abs(want)) > 1.0  # a non-trivial Hessian
        np.testing.assert_allclose(np.triu(got), np.triu(want), rtol=0, atol=1e-10 * np.max(np.abs(want)))
