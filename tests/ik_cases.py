"""Warm-started IK cases shared by the IK test modules."""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

from planner.ik import PolynomialIK, ReferenceIK
from tests.conftest import random_polynomial_chain


def warm_cases(arm, k: int, seed: int, count: int, noise: float = 0.002) -> Iterator[tuple]:
    """``count`` cases ``(q_true, a_true, target, crit, q_init)`` of :func:`random_polynomial_chain`.

    ``q_init`` is ``q_true`` plus Gaussian noise of ``noise`` rad per joint, so that every solver starts
    near the same solution.
    """
    rng = np.random.default_rng(seed)
    for _ in range(count):
        q_true, a_true, target, crit = random_polynomial_chain(arm, k, rng)
        yield q_true, a_true, target, crit, q_true + rng.normal(0, noise, arm.nq)


def solved_warm_cases(arm, k: int, solvers: Sequence[str | None], seed: int, count: int) -> Iterator[tuple]:
    """:func:`warm_cases` solved from ``q_init`` by each of ``solvers``: ``(q_true, a_true, target, crit, results)``.

    A solver is a :class:`PolynomialIK` ``solver`` name (None: its default) or ``"reference"``
    (:class:`ReferenceIK`); each is built once, for ``k`` critical points.
    """
    built = [ReferenceIK(arm) if name == "reference" else PolynomialIK(arm, n_critical=k, solver=name)
             for name in solvers]
    for q_true, a_true, target, crit, q_init in warm_cases(arm, k, seed, count):
        yield q_true, a_true, target, crit, [s.solve(target, crit, q_init=q_init) for s in built]
