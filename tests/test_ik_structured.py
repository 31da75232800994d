"""The structured O(N) Newton solver: against IPOPT, the reference IK and Pinocchio; fallback and iteration counts."""

import importlib.util
import os
import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest

import robots
from planner.ik import PolynomialIK
from planner.ik.result import check_solution
from planner.ik.chain_check import chain_lengths
from planner.ik.chain_newton import CONVERGED
from planner.ik.structured import StructuredNewton
from planner.runs.results import REPO_ROOT
from tests.conftest import random_polynomial_chain
from tests.ik_cases import solved_warm_cases

_spec = importlib.util.spec_from_file_location("critical_sweep", REPO_ROOT / "benchmarks" / "critical_sweep.py")
critical_sweep = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(critical_sweep)


@pytest.fixture(scope="module")
def arms():
    return {n: robots.nlink_arm(n, total_length=1.0) for n in (4, 8, 32, 64)}


def test_default_solver_is_structured_for_the_square_system(arm4):
    assert PolynomialIK(arm4).solver_name == "structured"
    assert PolynomialIK(arm4, n_critical=2).solver_name == "structured"
    assert PolynomialIK(arm4, n_critical=1, n_obstacles=1, clearance=0.02).solver_name == "ipopt"
    assert PolynomialIK(arm4, extra_degree=1).solver_name == "ipopt"
    with pytest.raises(ValueError, match="square system"):
        PolynomialIK(arm4, solver="structured", extra_degree=1)


def test_chain_lengths_come_from_the_pinocchio_model(arms):
    for arm in arms.values():
        np.testing.assert_array_equal(chain_lengths(arm), arm.link_lengths)
    arm = robots.nlink_arm(4)
    moved = pin.SE3(np.eye(3), np.array([0.25, 0.01, 0.0]))  # a lateral offset breaks the planar chain
    arm.model.jointPlacements[4] = moved
    with pytest.raises(ValueError, match="placed along"):
        chain_lengths(arm)
    assert PolynomialIK(arm).solver_name == "ipopt"  # the default falls back to the NLP


@pytest.mark.parametrize("n_links", [8, 32, 64])
@pytest.mark.parametrize("k", [0, 1, 2])
def test_structured_matches_ipopt_and_reference(arms, n_links, k):
    arm = arms[n_links]
    for q_true, a_true, target, crit, (r, *others) in solved_warm_cases(arm, k, (None, "ipopt", "reference"),
                                                                        7 * n_links + k, 3):
        assert r.success and r.message == "structured Newton: converged", r.message
        assert r.ee_error < 1e-6 and r.shape_residual < 1e-6 and r.critical_residual < 1e-6
        for other in others:
            assert other.success, other.message
            np.testing.assert_allclose(r.q, other.q, atol=1e-6)
            np.testing.assert_allclose(r.coefficients, other.coefficients, atol=1e-5)
        # the independent check, recomputed here with Pinocchio's full forward kinematics
        ee, shape, crit_res, v = check_solution(arm, r.q, r.coefficients, target, crit,
                                                ee_tolerance=1e-6, shape_tolerance=1e-6)
        assert not v and ee < 1e-6 and shape < 1e-6 and crit_res < 1e-6


def test_one_pass_check_agrees_with_check_solution(arms):
    """The one-pass Pinocchio check (joint Jacobian columns) against check_solution (frame placements)."""
    arm = arms[8]
    sn = StructuredNewton(arm, 1, delta=1e-4)
    rng = np.random.default_rng(5)
    for trial in range(40):
        q_true, a_true, target, crit = random_polynomial_chain(arm, 1, rng)
        cand = sn.solve(target, crit, q_true)
        assert cand.status == CONVERGED
        if trial % 4 == 1:  # move a joint: tip and shape errors
            cand.x[3] += rng.normal(0, 1e-4)
        elif trial % 4 == 2:  # bend the curve: shape and critical residuals
            cand.x[arm.nq + 2] += 1e-5
        elif trial % 4 == 3:  # off the plane: base angle
            cand.x[0] += 1e-5
        sn.check(cand, target, crit)
        ee, shape, crit_res, v = check_solution(arm, cand.q, cand.coefficients, target, crit,
                                                ee_tolerance=1e-6, shape_tolerance=1e-6)
        assert cand.ee_error == pytest.approx(ee, abs=1e-12)
        assert cand.shape_residual == pytest.approx(shape, abs=1e-12)
        assert cand.critical_residual == pytest.approx(crit_res, abs=1e-12)
        assert (not cand.problems) == (not v), (cand.problems, v)
    # limits are checked as well
    limited = robots.nlink_arm(8, total_length=1.0, pitch_limit=0.05)
    sn = StructuredNewton(limited, 1, delta=1e-4)
    q_true, a_true, target, crit = random_polynomial_chain(arm, 1, np.random.default_rng(1))
    cand = sn.solve(target, crit, q_true)
    if cand.status == CONVERGED and np.any(np.abs(cand.q[1:]) > 0.05):
        assert any("limits" in p for p in cand.problems)


def test_iterations_are_counted(arm4):
    for solver in ("structured", "newton"):
        ik = PolynomialIK(arm4, solver=solver)
        r1 = ik.solve([0.6, 0.1, 0.2])
        r2 = ik.solve([0.6, 0.1, 0.25])
        assert r1.success and r2.success
        assert r2.iterations > 0, solver
    r = PolynomialIK(arm4).solve([0.6, 0.1, 0.25], q_init=r2.q)
    assert r.iterations == 0  # already a root


def test_a_rejected_candidate_goes_to_ipopt(arm4):
    ik = PolynomialIK(arm4)
    ik._structured.ee_tolerance = 0.0  # the structured check now rejects every candidate
    r = ik.solve([0.6, 0.1, 0.2])
    assert r.success, r.message
    assert "IPOPT fallback" in r.message and "end-effector error" in r.message
    assert r.ee_error < 1e-6


def test_critical_point_sweep_default_succeeds_wherever_ipopt_does(arm4):
    """300 cold-started random critical-point cases (benchmarks/critical_sweep.py runs 2000)."""
    out = critical_sweep.sweep(arm4, 300, seed=11)
    assert out["ipopt_only"] == 0, out["ipopt_only_cases"][:5]
    assert out["ipopt"] > 250
    assert out["newton_missed"] == 0, out


def test_interpreted_kernels_give_the_compiled_answer(arm4, tmp_path):
    """POLYSHAPE_NO_NUMBA=1 runs the same kernels as plain Python: same configuration."""
    code = (
        "import numpy as np, robots\n"
        "from planner.ik import PolynomialIK\n"
        "from planner.core import jit\n"
        "arm = robots.nlink_arm(4)\n"
        "r = PolynomialIK(arm, n_critical=1).solve([0.7, 0.1, 0.2], [[0.35, 0.05, 0.5]])\n"
        "print(jit.COMPILED, r.success, repr(r.q.tolist()))\n"
    )
    env = {**os.environ, "POLYSHAPE_NO_NUMBA": "1", "PYTHONPATH": str(REPO_ROOT)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True,
                         cwd=tmp_path).stdout.split(maxsplit=2)
    assert out[0] == "False" and out[1] == "True"
    q_py = np.array(eval(out[2]))
    r = PolynomialIK(arm4, n_critical=1).solve([0.7, 0.1, 0.2], [[0.35, 0.05, 0.5]])
    assert r.success
    np.testing.assert_allclose(q_py, r.q, atol=1e-12)


def test_fast_path_gives_the_validating_path_answer(arm4):
    """Arrays take the compiled fast path, lists the validating one: the same answers, bit for bit,
    along a path with critical points, and the same refusals of bad or unreachable inputs."""
    rng = np.random.default_rng(5)
    fast, slow = PolynomialIK(arm4, n_critical=1), PolynomialIK(arm4, n_critical=1)
    q = None
    for i in range(40):
        t = np.array([0.55 + 0.1 * np.sin(i / 5), 0.2 * np.cos(i / 7), 0.25 + 0.05 * rng.standard_normal()])
        c = np.array([[0.5 * t[0], 0.5 * t[1], 0.45 + 0.02 * rng.standard_normal()]])
        a = fast.solve(t, c, q_init=q)
        b = slow.solve(t.tolist(), c.tolist(), q_init=None if q is None else q.tolist())
        assert a.success == b.success and a.reason == b.reason, (i, a.message, b.message)
        np.testing.assert_array_equal(a.q, b.q)
        np.testing.assert_array_equal(a.coefficients, b.coefficients)
        assert a.iterations == b.iterations
        q = a.q if a.success else q
    ik = PolynomialIK(arm4)
    q0 = ik.solve([0.6, 0.1, 0.2]).q
    with pytest.raises(ValueError, match="target must be finite"):
        ik.solve(np.array([np.nan, 0.1, 0.2]), q_init=q0)
    with pytest.raises(ValueError, match="q_init must be finite"):
        ik.solve(np.array([0.6, 0.1, 0.2]), q_init=np.full(arm4.nq, np.inf))
    assert ik.solve(np.array([5.0, 0.0, 0.2]), q_init=q0).reason == "out_of_reach"
    assert ik.solve(np.array([1e-3, 0.0, 0.2]), q_init=q0).reason == "too_close_to_base"
    strided = np.zeros((3, 2))[:, 0] + [0.6, 0.12, 0.2]  # a copy, then a strided view below
    view = np.stack([strided, strided], axis=1)[:, 0]
    assert not view.flags.c_contiguous
    r1, r2 = ik.solve(view, q_init=q0), ik.solve(np.ascontiguousarray(view), q_init=q0)
    assert r1.success and np.array_equal(r1.q, r2.q)
    with pytest.raises(ValueError, match="from the arm plane"):
        PolynomialIK(arm4, n_critical=1).solve(np.array([0.6, 0.0, 0.2]), np.array([[0.3, 2.0, 0.3]]),
                                               q_init=q0)
