"""The global recovery: a joint-space motion, found by OMPL, when the polynomial family is stuck.

When no configuration of the polynomial family within the continuity bound (and no reconfiguration) keeps
the margin, the arm is not necessarily stuck: a motion through joint space, off the task path, may lead to a
safe configuration of the family further along the path. :func:`search_motion` looks for one with OMPL
(``pip install ompl``; :data:`PLANNERS`: RRTConnect by default, or the asymptotically optimal RRT*):

* the state space is the joint box of the arm's position limits;
* a state is valid when ``excess(q) >= 0``: its clearance less what a motion must keep;
* a motion is valid when it is checked continuously (:func:`planner.model.sweep.sweep`, at ``resolution``),
  OMPL's own motion validator replaced by it, so every edge of the answer keeps the need less ``resolution``
  at every pose; the simplified path is checked again edge by edge before it is returned;
* the goals are given configurations (:class:`ompl.base.GoalStates`): safe configurations of the family at
  path parameters ahead;
* it stops at the first exact solution, after ``time_limit`` s, or after ``max_checks`` validity and
  motion checks, whichever comes first, and says which.

``excess`` is what the caller knows: the offline planner's sensed model and known geometry
(:meth:`planner.planning.rules.Rules.safe_motion`'s excess), or, for the oracle of the evaluation, the true
scene. OMPL's random numbers are seeded once per process (:data:`SEED`; its Python bindings offer no
sampler of one's own), so a search depends on the searches made before it in the process and on the time
limit: a plan with the recovery is not reproducible to the bit the way a plan without it is. The answers are
checked, not trusted.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from planner.core.errors import InvalidSetting, PlannerError
from planner.model.sweep import sweep

#: the OMPL planners :func:`search_motion` offers (``rrtconnect``: bidirectional, the fastest to a first
#: answer; ``rrtstar``: asymptotically optimal, it keeps improving until the time limit)
PLANNERS = ("rrtconnect", "rrtstar")
#: the default planner (benchmarks/recovery.py measures both)
DEFAULT_PLANNER = "rrtconnect"
#: OMPL's seed, set once per process
SEED = 7

_OMPL = None


class RecoveryUnavailable(PlannerError, ImportError):
    """OMPL is not installed."""


def _ompl():
    """The OMPL modules (imported on first use, logging quiet, seeded once)."""
    global _OMPL
    if _OMPL is None:
        try:
            from ompl import base as ob
            from ompl import geometric as og
            from ompl import util as ou
        except ImportError as exc:
            raise RecoveryUnavailable(f"the global recovery needs OMPL ({exc}): pip install ompl") from exc
        ou.setLogLevel(ou.LogLevel.LOG_NONE)
        ou.RNG.setSeed(SEED)
        _OMPL = (ob, og)
    return _OMPL


@dataclass(frozen=True)
class MotionSearch:
    """What :func:`search_motion` found.

    Attributes:
        found: an exact, checked answer.
        path: its configurations (K, nq), rad, start and goal included (None when not found).
        goal: the index of the goal reached among those given (-1 when not found).
        time_s: the search's wall time, s; checks: validity and motion checks it made.
        planner: the OMPL planner used.
        reason: why nothing was found ("" when found).
    """

    found: bool
    path: np.ndarray | None
    goal: int
    time_s: float
    checks: int
    planner: str
    reason: str = ""


def search_motion(excess: Callable[[np.ndarray], float], lever: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                  start: np.ndarray, goals: Sequence[np.ndarray], *, resolution: float, time_limit: float = 2.0,
                  max_checks: int = 200_000, planner: str = DEFAULT_PLANNER) -> MotionSearch:
    """A joint-space motion from ``start`` to one of ``goals`` (rad) whose every pose keeps ``excess >= 0``
    less ``resolution`` (m) (module docstring).

    Raises:
        RecoveryUnavailable: OMPL is not installed.
        InvalidSetting: an unknown planner, limits that are not finite, shapes that do not match.
    """
    if planner not in PLANNERS:
        raise InvalidSetting(f"unknown recovery planner {planner!r}; choose from {', '.join(PLANNERS)}")
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    start = np.asarray(start, float)
    n = len(start)
    if lower.shape != (n,) or upper.shape != (n,) or not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
        raise InvalidSetting("search_motion needs finite joint limits, one per joint of the start")
    if not goals:
        return MotionSearch(False, None, -1, 0.0, 0, planner, "no goal configuration to reach")
    ob, og = _ompl()
    t0 = time.perf_counter()
    checks = [0]

    def inside(q) -> bool:
        return bool(np.all(q >= lower - 1e-12) and np.all(q <= upper + 1e-12))

    def valid_q(q) -> bool:  # a Python bool: OMPL's bindings refuse numpy's
        checks[0] += 1
        return bool(inside(q) and float(excess(q)) >= 0.0)

    def motion_q(qa, qb) -> bool:
        checks[0] += 1
        return bool(inside(qb) and sweep(excess, qa, qb, lever, resolution=resolution).holds)

    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    for j in range(n):
        bounds.setLow(j, float(lower[j]))
        bounds.setHigh(j, float(upper[j]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)

    def as_q(state) -> np.ndarray:
        return np.array([state[j] for j in range(n)])

    ss.setStateValidityChecker(lambda s: valid_q(as_q(s)))
    si = ss.getSpaceInformation()

    class _Continuous(ob.MotionValidator):
        def checkMotion(self, s1, s2, *rest):
            return motion_q(as_q(s1), as_q(s2))

    validator = _Continuous(si)
    si.setMotionValidator(validator)

    def state(q):
        s = space.allocState()
        for j in range(n):
            s[j] = float(q[j])
        return s

    ss.setStartState(state(start))
    goal = ob.GoalStates(si)
    for g in goals:
        goal.addState(state(np.asarray(g, float)))
    ss.setGoal(goal)
    ss.setPlanner(og.RRTConnect(si) if planner == "rrtconnect" else og.RRTstar(si))
    deadline = t0 + float(time_limit)
    stop = ob.PlannerTerminationCondition(lambda: bool(time.perf_counter() > deadline or checks[0] > max_checks))
    status = ss.solve(stop)
    name = status.asString()
    if not ss.haveExactSolutionPath():
        if name in ("Timeout", "Approximate solution"):
            why = "its check budget" if checks[0] > max_checks else f"{time_limit:.3g} s"
            reason = f"no motion found within {why} ({name}, {planner})"
        else:  # e.g. the start itself keeps less than the need: nothing to search from
            reason = f"no motion: OMPL says {name} ({planner})"
        return MotionSearch(False, None, -1, time.perf_counter() - t0, checks[0], planner, reason)
    ss.simplifySolution(max(0.0, min(0.5, deadline - time.perf_counter())))
    p = ss.getSolutionPath()
    path = np.array([as_q(p.getState(i)) for i in range(p.getStateCount())])
    # the answer is checked, not trusted: every edge continuously, the ends where they must be
    ok = all(sweep(excess, path[i], path[i + 1], lever, resolution=resolution).holds for i in range(len(path) - 1))
    reached = int(np.argmin([np.max(np.abs(path[-1] - np.asarray(g, float))) for g in goals]))
    if not ok or np.max(np.abs(path[0] - start)) > 1e-9 or np.max(np.abs(path[-1] - goals[reached])) > 1e-9:
        return MotionSearch(False, None, -1, time.perf_counter() - t0, checks[0], planner,
                            "the motion OMPL returned failed the continuous check")
    return MotionSearch(True, path, reached, time.perf_counter() - t0, checks[0], planner)


def resample(path: np.ndarray, rows: int, motion: Callable[[np.ndarray, np.ndarray], float] | None = None) -> np.ndarray:
    """``rows`` configurations along the polyline ``path`` (K, nq) after its start, ending at its end: every
    interior vertex is one of them (so consecutive rows are pieces of its edges), the rest placed along the
    edges by their length (joint-space, or ``motion(q_a, q_b)``: how far the links move along an edge, m).
    Raises :class:`InvalidSetting` when ``rows`` is fewer than its edges."""
    path = np.asarray(path, float)
    edges = len(path) - 1
    if rows < edges:
        raise InvalidSetting(f"{rows} rows cannot hold a motion of {edges} edges")
    if motion is not None:
        length = np.array([motion(path[e], path[e + 1]) for e in range(edges)])
    else:
        length = np.max(np.abs(np.diff(path, axis=0)), axis=1)
    share = np.ones(edges, int)
    while share.sum() < rows:  # each extra row to the edge whose pieces are longest
        share[int(np.argmax(length / share))] += 1
    out = []
    for e in range(edges):
        m = int(share[e])
        for f in np.arange(1, m + 1) / m:
            out.append((1 - f) * path[e] + f * path[e + 1])
    return np.array(out)


__all__ = ["DEFAULT_PLANNER", "MotionSearch", "PLANNERS", "RecoveryUnavailable", "resample", "search_motion"]
