"""The dual active-set QP of the clearance SQP (:mod:`planner.ik.dual_qp`) against DAQP, and its refusals."""

from __future__ import annotations

import daqp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.ik.dual_qp import QP_INFEASIBLE, QP_NOT_CONVEX, QP_OPTIMAL, dual_qp


def _objective(H, f, x):
    return 0.5 * x @ H @ x + f @ x


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 5), st.integers(0, 40), st.integers(0, 2**32 - 1))
def test_dual_qp_finds_daqps_minimiser(n, m, seed):
    """Random strictly convex QPs with two-sided, one-sided and absent row bounds, feasible by construction (a
    point inside every row), some rows parallel: the minimiser is unique, so both solvers must find it."""
    rng = np.random.default_rng(seed)
    R = rng.normal(size=(n, n))
    H = R @ R.T + rng.uniform(1e-3, 10.0) * np.eye(n)
    f = 10.0 * rng.normal(size=n)
    C = rng.normal(size=(m, n))
    if m >= 2:
        C[1] = -2.5 * C[0]  # a parallel pair (degenerate for the active set)
    inside = C @ rng.normal(size=n)
    lo, hi = inside - rng.uniform(0.0, 1.0, m), inside + rng.uniform(1e-6, 1.0, m)
    lo[rng.random(m) < 0.3] = -1e30
    hi[rng.random(m) < 0.4] = 1e30
    x = np.zeros(n)
    status, iterations = dual_qp(H, f, C, lo, hi, x)
    assert status == QP_OPTIMAL and iterations > 0
    ref, _, flag, _ = daqp.solve(H.copy(), f.copy(), np.vstack([np.eye(n), C]),
                                 np.concatenate([np.full(n, 1e30), hi]), np.concatenate([np.full(n, -1e30), lo]))
    assert flag >= 1
    assert np.all(C @ x >= lo - 1e-8) and np.all(C @ x <= hi + 1e-8)
    assert abs(_objective(H, f, x) - _objective(H, f, ref)) <= 1e-8 * max(1.0, abs(_objective(H, f, ref)))
    np.testing.assert_allclose(x, ref, atol=1e-5 * max(1.0, float(np.abs(ref).max())))


def test_dual_qp_without_rows_is_the_unconstrained_minimiser():
    H = np.array([[4.0, 1.0], [1.0, 3.0]])
    f = np.array([1.0, -2.0])
    x = np.zeros(2)
    assert dual_qp(H, f, np.zeros((0, 2)), np.zeros(0), np.zeros(0), x)[0] == QP_OPTIMAL
    np.testing.assert_allclose(x, np.linalg.solve(H, -f), atol=1e-14)


def test_dual_qp_refuses_an_infeasible_problem_and_a_nonconvex_one():
    x = np.zeros(2)
    C = np.array([[1.0, 0.0], [1.0, 1e-9]])
    lo, hi = np.array([1.0, -1e30]), np.array([1e30, 0.0])  # x0 >= 1 and x0 + 1e-9 x1 <= 0 (within |x1| small)
    C = np.vstack([C, [0.0, 1.0], [0.0, 1.0]])
    lo, hi = np.concatenate([lo, [-1.0, -1e30]]), np.concatenate([hi, [1e30, 1.0]])
    assert dual_qp(np.eye(2), np.zeros(2), C, lo, hi, x)[0] == QP_INFEASIBLE
    assert dual_qp(np.array([[1.0, 0.0], [0.0, -1.0]]), np.zeros(2), np.zeros((0, 2)), np.zeros(0), np.zeros(0),
                   x)[0] == QP_NOT_CONVEX
