"""planner.planning.solvers: one solver cache, keyed by what the solvers are built from."""

from __future__ import annotations

import threading

import numpy as np

import robots
from planner.model.known import KnownGeometry
from planner.model.obstacles import Column
from planner.planning.settings import PlannerSettings
from planner.planning.solvers import SHARED_STRUCTURES, SolverCache, structure_key
from planner.world.scenario import make_scenario

MARGIN = 0.032  # m


def test_arms_of_one_structure_share_their_solvers():
    a = robots.nlink_arm(4)
    b = robots.nlink_arm(4, triplets=[])  # another sensor layout: the solvers never read it
    assert a is not b and structure_key(a) == structure_key(b)
    cache = SolverCache.shared(a, MARGIN)
    assert SolverCache.shared(b, MARGIN) is cache
    # two scenarios of one structure (other obstacles, other sensor noise) share; a private cache is new
    s1 = make_scenario(n_links=4)
    s2 = make_scenario((Column(0.5, 0.0, 0.04, 0.3, 1.5),), n_links=4)
    assert SolverCache.for_scenario(s1) is SolverCache.for_scenario(s2)
    assert SolverCache.for_scenario(s1, private=True) is not SolverCache.for_scenario(s1)


def test_what_the_solvers_depend_on_keys_the_cache():
    arm = robots.nlink_arm(4)
    cache = SolverCache.shared(arm, MARGIN)
    others = [
        SolverCache.shared(arm, 0.05),  # another margin
        SolverCache.shared(arm, MARGIN, n_slots=4),  # other slots
        SolverCache.shared(arm, MARGIN, known=KnownGeometry(floor_z=None)),  # other known geometry
        SolverCache.shared(robots.nlink_arm(4, total_length=1.2), MARGIN),  # other link lengths
        SolverCache.shared(robots.nlink_arm(4, pitch_limit=np.deg2rad(120.0)), MARGIN),  # other limits
        SolverCache.shared(robots.nlink_arm(4, link_radius=0.03), MARGIN),  # other capsules
        SolverCache.shared(robots.nlink_arm(6), MARGIN),  # another chain
    ]
    assert all(o is not cache for o in others) and len({id(o) for o in others}) == len(others)
    s = make_scenario(n_links=4)
    wider = make_scenario(n_links=4, settings=PlannerSettings(margin=0.05))
    assert SolverCache.for_scenario(s) is not SolverCache.for_scenario(wider)
    st = s.settings
    assert SolverCache.for_scenario(s) is SolverCache.shared(s.arm, st.margin + st.nlp_buffer, n_slots=st.n_slots,
                                                             known=s.known)


def test_each_thread_has_its_own_caches_and_keeps_the_last_structures():
    arm = robots.nlink_arm(4)
    mine = SolverCache.shared(arm, MARGIN)
    theirs = []
    t = threading.Thread(target=lambda: theirs.append(SolverCache.shared(arm, MARGIN)))
    t.start()
    t.join()
    assert theirs[0] is not mine
    for k in range(SHARED_STRUCTURES):  # other structures push this one out
        SolverCache.shared(arm, 0.1 + 0.01 * k)
    assert SolverCache.shared(arm, MARGIN) is not mine


def test_warm_starts_are_reset_when_a_cache_is_handed_out():
    arm = robots.nlink_arm(4)
    cache = SolverCache.shared(arm, MARGIN)
    free = cache.get("free", 0)
    assert cache.problems == (("free", 0),) and cache.get("paper", 0) is free
    resets = []
    free.reset = lambda: resets.append(1)  # a spy on this solver only
    try:
        assert SolverCache.shared(arm, MARGIN) is cache and resets == [1]
        cache.reset()
        assert resets == [1, 1]
    finally:
        del free.reset
