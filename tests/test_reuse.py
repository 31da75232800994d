"""Reusing identical plans within a process (planner.runs.reuse): transparent, opt-in, exact keys."""

import dataclasses

import numpy as np

from planner.runs import reuse
from planner.planning.path_planner import PathPlanner
from planner.world.scenario import paper_column, two_obstacles
from planner.runs.offline import plan
from planner.planning.solvers import SolverCache


def _same(a, b):
    assert a.scenario_name == b.scenario_name and a.mode == b.mode
    np.testing.assert_array_equal(a.q, b.q)
    assert list(a.status) == list(b.status) and list(a.reasons) == list(b.reasons)


def test_a_plan_does_not_depend_on_what_the_solvers_planned_before():
    """What makes reuse transparent: the same plan from fresh solvers and after other modes."""
    s = paper_column(n_waypoints=46)
    solvers = SolverCache.for_scenario(s)
    plan(s, "free", solvers=solvers)
    after = plan(s, "paper", solvers=solvers)
    fresh = plan(paper_column(n_waypoints=46), "paper", solvers=SolverCache.for_scenario(s))
    _same(after, fresh)


def test_reusing_plans_returns_copies_of_identical_plans_only(monkeypatch):
    calls = []
    run = PathPlanner.run

    def counting(self, *a, **kw):
        calls.append(self.mode)
        return run(self, *a, **kw)

    monkeypatch.setattr(PathPlanner, "run", counting)
    s = paper_column(n_waypoints=46)
    outside = plan(s, "paper")
    with reuse.reusing_plans() as memo:
        first = plan(s, "paper")
        again = plan(paper_column(n_waypoints=46), "paper")  # an equal scenario built anew
        assert len(calls) == 2 and len(memo) == 1
        _same(first, again)
        _same(first, outside)
        again.q[:] = 0.0  # a copy: the memo is not changed through it
        _same(plan(s, "paper"), first)
        plan(s, "paper", seed=1)  # another seed, another mode, another scene: planned
        plan(s, "free")
        moved = dataclasses.replace(s, obstacles=(dataclasses.replace(s.obstacles[0], radius=0.061),))
        plan(moved, "paper")
        assert len(calls) == 5
    plan(s, "paper")  # outside the block nothing is kept
    assert len(calls) == 6


def test_fingerprint_is_exact_or_nothing():
    a = np.arange(2000.0)
    b = a.copy()
    b[1000] += 1e-12  # beyond what an array's repr shows
    assert reuse.fingerprint(a) != reuse.fingerprint(b)
    assert reuse.fingerprint(0.1 + 0.2) != reuse.fingerprint(0.3)
    assert reuse.fingerprint({"x": 1, "y": (2.0, "z")}) == reuse.fingerprint({"y": (2.0, "z"), "x": 1})
    assert reuse.fingerprint(object()) is None
    s = paper_column()
    assert reuse.fingerprint(s) == reuse.fingerprint(paper_column())
    assert reuse.fingerprint(s) != reuse.fingerprint(two_obstacles())
