"""Planning with a deadline (a real-time planner worker's request): no IPOPT, the reconfiguration search cut at
the deadline and resumed where it stopped, and the controller's requests carrying their share of the deadline.

No test here asserts a wall-clock time: a zero limit is spent before the first solve, a limit of an hour never.
"""

from __future__ import annotations

import numpy as np
import pytest

from planner.core.errors import InvalidSetting
from planner.ik.result import IKReason, failure
from planner.planning.controller import Controller
from planner.planning.path_planner import PathPlanner, reconfiguration_starts
from planner.planning.settings import ControlSettings, PlannerSettings
from planner.planning.solvers import SolverCache
from planner.planning.status import FreezeReason
from planner.sensing.echo import EchoSensorModel
from planner.sensing.model import SensedModel
from planner.world.scenario import make_scenario, paper_column
from planner.world.truth import World
from tests.test_control_worker import DelayedExecutor, _loop


class _Failing:
    """A solver that records every call (its start and whether IPOPT was allowed) and never succeeds."""

    def __init__(self, arm, calls):
        self.arm, self.calls = arm, calls

    def solve(self, target, critical_points=(), q_init=None, *, spheres=None, q_bounds=None, ipopt=True, **kw):
        self.calls.append((np.asarray(q_init, float).copy(), ipopt))
        return failure(self.arm, 2, IKReason.SOLVER_FAILED, "a test solver that always fails")


class _Cache:
    def __init__(self, arm):
        self.calls: list = []
        self.solver = _Failing(arm, self.calls)

    def get(self, kind, k):
        return self.solver


@pytest.fixture()
def stuck():
    """A clearance planner (4 links) whose every IK solve fails, 3 solves per reconfiguration search."""
    sc = make_scenario(n_links=4)
    cache = _Cache(sc.arm)
    planner = PathPlanner(sc.arm, sc.path, "clearance", settings=PlannerSettings(search_solves=3),
                          known=sc.known, solvers=cache)
    target = np.asarray(sc.path.point(0.3), float)
    q_prev = np.full(sc.arm.nq, 0.2)
    return sc, planner, cache, target, q_prev, SensedModel(EchoSensorModel())


def _search_starts(cache, n_trust: int):
    """The starts of a waypoint's reconfiguration search, in order (the trust-region solves left out)."""
    return [q for q, _ in cache.calls[n_trust:]]


def test_without_a_limit_every_solve_may_use_ipopt_and_every_search_starts_at_the_first(stuck):
    sc, planner, cache, target, q_prev, model = stuck
    crit = np.zeros((1, 3)) + target * 0.5
    for _ in range(2):
        cache.calls.clear()
        planner._frozen_for = 0
        r, _, why = planner._step_clearance(target, crit, q_prev, 1, 1, model, 0.1)
        assert r is None and why.code is FreezeReason.SEARCH_BUDGET
        assert all(ipopt for _, ipopt in cache.calls)
        # two solves from the held pose in the trust region (clearance, relaxed), then the search from q_prev
        assert np.array_equal(_search_starts(cache, 2)[0], q_prev)
    assert planner._search_resume is None


def test_under_a_deadline_no_ipopt_and_a_cut_search_goes_on_where_it_stopped(stuck):
    sc, planner, cache, target, q_prev, model = stuck
    crit = np.zeros((1, 3)) + target * 0.5
    seq = [q_prev, *reconfiguration_starts(sc.arm, target)]
    firsts = []
    for _ in range(len(seq) + 1):
        cache.calls.clear()
        planner._frozen_for = 0
        with planner.time_limit(3600.0):
            r, _, why = planner._step_clearance(target, crit, q_prev, 1, 1, model, 0.1)
        assert r is None and why.code is FreezeReason.SEARCH_BUDGET
        assert not any(ipopt for _, ipopt in cache.calls)
        firsts.append(next(i for i, q in enumerate(seq) if np.array_equal(q, _search_starts(cache, 2)[0])))
    # 3 solves a search, 2 per start: each search starts at the start the last one was cut at, round and round
    assert firsts[:3] == [0, 1, 2] and all(b == (a + 1) % len(seq) for a, b in zip(firsts, firsts[1:]))
    # another target starts over; so does a search without a limit
    cache.calls.clear()
    planner._frozen_for = 0
    with planner.time_limit(3600.0):
        planner._step_clearance(target + 0.01, crit, q_prev, 1, 1, model, 0.1)
    assert np.array_equal(_search_starts(cache, 2)[0], q_prev)
    assert planner._deadline is None  # the limit ends with its block


def test_a_spent_deadline_cuts_the_search_before_its_first_solve(stuck):
    sc, planner, cache, target, q_prev, model = stuck
    crit = np.zeros((1, 3)) + target * 0.5
    with planner.time_limit(0.0):
        r, _, why = planner._step_clearance(target, crit, q_prev, 1, 1, model, 0.1)
    assert r is None and why.code is FreezeReason.SEARCH_BUDGET and "0 solves" in str(why)
    assert len(cache.calls) == 2  # only the trust-region solves


def test_planning_share_is_validated():
    for bad in (0, -0.1, 1.5, "half"):
        with pytest.raises(InvalidSetting, match="planning_share"):
            ControlSettings(planning_share=bad)


def test_requests_carry_their_share_of_the_deadline_and_waited_ones_none():
    column = paper_column()
    cache = SolverCache.for_scenario(column)
    seen = []

    class Recording(DelayedExecutor):
        def submit(self, req):
            seen.append(req.budget_s)
            super().submit(req)

    ctl = Controller.for_scenario(column, solvers=cache, control=ControlSettings(planning_share=0.5),
                                  executor=lambda p: Recording(p, 2))
    q0 = ctl.planner.start(column.path.point(column.path.start)).q
    _loop(ctl, column, World(column.obstacles), q0, 12, wait=False)
    assert seen and all(b == pytest.approx(0.5 * ctl.deadline) for b in seen)
    waited = []
    plan = ctl.planning.plan
    ctl.planning.plan = lambda req: waited.append(req.budget_s) or plan(req)
    ctl.reset()
    _loop(ctl, column, World(column.obstacles), q0, 12, wait=True)
    assert waited and all(b is None for b in waited)
    ctl.close()
