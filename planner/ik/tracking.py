"""A solver sweep: any IK solver along a list of targets, warm-started waypoint by waypoint.

For path parameters ``s_0 < s_1 < ...`` (the base angle on the paper's
semicircle, rad) the solver is called at every target ``p(s_i)``, warm-started
from the previous waypoint's solution. This is how the free-space experiment
compares the polynomial-shape IK with the reference IK on the same targets.
It does not sense: the one sensing loop is :class:`planner.planning.path_planner.PathPlanner`
(offline) and :class:`planner.planning.controller.Controller` (reactive), both on
:class:`planner.sensing.pipeline.SensingPipeline`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from tqdm.auto import tqdm

from planner.ik.result import IKResult
from planner.core.errors import InvalidSetting


class IKSummary:
    """Per-waypoint summaries of a dataclass with a field ``results: tuple[IKResult, ...]`` (a mixin, no fields)."""

    @property
    def success(self) -> np.ndarray:
        return np.array([r.success for r in self.results])

    @property
    def success_rate(self) -> float:
        return float(np.mean(self.success))

    @property
    def solve_times(self) -> np.ndarray:
        """IK wall time per waypoint, s."""
        return np.array([r.solve_time for r in self.results])


@dataclass(frozen=True)
class TrackedPath(IKSummary):
    """IK solutions along a path.

    Attributes:
        s: path parameters, (M,).
        targets: end-effector targets, (M, 3), m.
        q: joint configurations, (M, nq), rad (NaN rows where the IK failed).
        results: the IK result of every waypoint.
    """

    s: np.ndarray
    targets: np.ndarray
    q: np.ndarray
    results: tuple[IKResult, ...]

    @property
    def max_ee_error(self) -> float:
        return float(max(r.ee_error for r in self.results))

    @property
    def max_shape_residual(self) -> float:
        return float(max(r.shape_residual for r in self.results))

    @property
    def degrees(self) -> np.ndarray:
        return np.array([r.degree for r in self.results])


def track(
    solve: Callable[..., IKResult],
    s: Sequence[float],
    targets: np.ndarray,
    *,
    q_start: np.ndarray | None = None,
    progress: bool | str = False,
) -> TrackedPath:
    """Solve the IK (no critical points) at every target, each warm-started from the previous solution.

    Args:
        solve: ``solve(target, critical_points, q_init) -> IKResult`` (e.g. a
            bound ``PolynomialIK.solve``), or anything with that signature.
        s: path parameters (M,).
        targets: (M, 3) targets, m.
        q_start: initial guess for the first waypoint.
        progress: show a progress bar (a string sets its label).
    """
    s = np.asarray(s, dtype=float)
    targets = np.asarray(targets, dtype=float)
    if targets.shape != (len(s), 3):
        raise InvalidSetting(f"targets must have shape ({len(s)}, 3), got {targets.shape}")
    results: list[IKResult] = []
    q_prev = q_start
    it = range(len(s))
    if progress:
        it = tqdm(it, desc=progress if isinstance(progress, str) else "IK", leave=False)
    for i in it:
        r = solve(targets[i], (), q_init=q_prev)
        results.append(r)
        if r.success:
            q_prev = r.q
    q = np.array([r.q if r.success else np.full(len(r.q), np.nan) for r in results])
    return TrackedPath(s=s, targets=targets, q=q, results=tuple(results))
