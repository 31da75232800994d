"""Warm-started IK cases shared by the IK test modules."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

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
