"""The structured clearance solver (planner.ik.clearance) against IPOPT, its gradients, and the neutral-start retry."""

import numpy as np
import pytest

import robots
from planner.ik import PolynomialIK
from planner.ik.clearance import SQP_CONVERGED, StructuredClearance
from planner.ik.clearance_kernels import clearance_rows, family_chain
from planner.ik.chain_newton import CONVERGED, interpolation_family
from planner.ik.polynomial import neutral_starts, restart_starts
from planner.ik.result import IKReason, failure
from planner.model.geometry import segment_distances
from planner.model.known import KnownGeometry
from tests.conftest import random_polynomial_chain

MARGIN = 0.032


def _case(arm, rng, free):
    """A target on a wobbling arc, a critical point just above the free chain at 40 % of its X, and three
    spheres (radius 3 cm) above the chain at 60-80 %: the free shape violates the margin."""
    az = rng.uniform(-1.0, 1.0)
    rad = arm.reach * rng.uniform(0.55, 0.75)
    z = arm.shoulder_height + arm.reach * rng.uniform(-0.2, 0.0)
    target = np.array([rad * np.cos(az), rad * np.sin(az), z])
    r0 = free.solve(target, ())
    pts = arm.chain_points(r0.q)
    c, s = np.cos(az), np.sin(az)
    X = c * pts[:, 0] + s * pts[:, 1]

    def at(xf, dz):
        return np.array([c * xf * X[-1], s * xf * X[-1], np.interp(xf * X[-1], X, pts[:, 2]) + dz])

    crit = at(0.4, rng.uniform(0.0, 0.02))[None, :]
    sph = np.zeros((4, 8))
    sph[:3] = 1e3
    for m, xf in enumerate((0.6, 0.7, 0.8)):
        sph[:3, m] = at(xf, rng.uniform(0.06, 0.09))
        sph[3, m] = 0.03
    return target, crit, sph, r0.q


@pytest.mark.parametrize("n", [4, 16])
def test_structured_clearance_matches_ipopt(n):
    """Same problem, same start: wherever IPOPT succeeds the default succeeds, its answer passes the same
    check (tip 1e-6 m, every margin, the limits), and in at least 65 % of the cases both solve its objective is
    IPOPT's within 1e-6 rad^2 or lower (a local solver: another local optimum is possible; over 100 such cases,
    cold, 74 % at N = 4 and 95 % at N = 16: the trust box that shrinks on a creeping line search, which bounds the
    slow solves, also leads some to another optimum than IPOPT's; without it, 83 % and 97 % at an iteration limit
    of 100)."""
    arm = robots.nlink_arm(n, total_length=1.0)
    kn = KnownGeometry()
    mk = dict(n_critical=1, n_spheres=8, known=kn, clearance=MARGIN, solver_options={"ipopt.max_iter": 200})
    default, ipopt = PolynomialIK(arm, **mk), PolynomialIK(arm, solver="ipopt", **mk)
    assert default.solver_name == "structured SQP"
    free = PolynomialIK(arm)
    rng = np.random.default_rng(3 + n)
    sqp_used = both = close = 0
    for _ in range(25):
        target, crit, sph, q0 = _case(arm, rng, free)
        default.reset()
        ipopt.reset()
        rd = default.solve(target, crit, q0, spheres=sph)
        ri = ipopt.solve(target, crit, q0, spheres=sph)
        if ri.success:
            assert rd.success, rd.message
        if rd.success:  # the same honest check as IPOPT's answers: tip, every sphere and the known geometry
            assert rd.ee_error <= 1e-6
            pts = arm.chain_points(rd.q)
            d = segment_distances(pts[:-1], pts[1:], sph[:3].T) - sph[3][None, :] - arm.link_radius
            assert d.min() >= MARGIN - 1e-7
            assert kn.chain_clearance(pts, arm.link_radius, arm.shoulder_height)["floor"] >= MARGIN - 1e-7
            assert np.all(rd.q >= arm.limits.lower - 1e-9) and np.all(rd.q <= arm.limits.upper + 1e-9)
        if rd.success and ri.success:
            both += 1
            f = lambda q: float(np.sum((q - q0) ** 2))  # noqa: E731
            # a local solver of a non-convex problem: mostly IPOPT's optimum, sometimes another local one
            close += f(rd.q) <= f(ri.q) + 1e-6
        sqp_used += rd.message.startswith(SQP_CONVERGED)
    assert both >= 5
    assert close >= 0.65 * both
    assert sqp_used >= 0.3 * both  # the structured solver answered most cases itself (IPOPT the last resort)


def test_gradients_match_finite_differences():
    """dq/dt, the chain points' Jacobian and every clearance row's gradient against central differences."""
    arm = robots.nlink_arm(6, total_length=1.0)
    kn = KnownGeometry(mapped=(((0.5, 0.1, 0.2), (0.5, 0.1, 0.8), 0.05),))
    sc = StructuredClearance(arm, 1, 2, n_spheres=3, known=kn, clearance=MARGIN, delta=1e-4, samples_per_link=9,
                             weights=np.ones(arm.nq))
    rng = np.random.default_rng(0)
    target = np.array([0.55, 0.15, arm.shoulder_height - 0.1])
    q0 = float(np.arctan2(target[1], target[0]))
    c0, s0 = np.cos(q0), np.sin(q0)
    crit = np.array([[0.25 * c0, 0.25 * s0, arm.shoulder_height + 0.08]])
    sc._xn[:] = [0.0, c0 * target[0] + s0 * target[1], 0.25]
    sc._zn[:] = [0.0, target[2] - sc.h, crit[0, 2] - sc.h]
    assert interpolation_family(sc._xn, sc._zn, sc._I, sc._Nc, sc._work)
    spheres = np.array([[0.3 * c0, 0.3 * s0, 0.6, 0.03], [0.45 * c0, 0.45 * s0, 0.2, 0.02],
                        [0.2, -0.2, 0.4, 0.05]])
    lo, hi = arm.limits.lower, arm.limits.upper
    X0 = np.linspace(0.0, sc._xn[1], arm.nq)

    n, e, M = arm.nq - 1, 2, sc.K + 1 + 2
    g, G = np.zeros(sc.n_rows), np.zeros((sc.n_rows, e))

    def ev(t):
        st = dict(X=X0.copy(), q=np.zeros(n + 1), pts=np.zeros((n + 1, 3)), dX=np.zeros((e, n + 1)),
                  dZ=np.zeros((e, n + 1)), Jq=np.zeros((e, n + 1)), Jp=np.zeros((e, n + 1, 3)))
        work = [np.zeros(M), np.zeros(M)] + [np.zeros(n + 1) for _ in range(3)] + [np.zeros(n) for _ in range(3)]
        status, s, _, _ = family_chain(sc.L, sc._xn[1], st["X"], 0.0, 1e-13, 40, sc._I, sc._Nc, t, sc._Bc, sc.h,
                                       q0, lo, hi, *work, np.zeros(n + 1), np.zeros(M), st["q"], st["pts"],
                                       st["dX"], st["dZ"], st["Jq"], st["Jp"])
        assert status == CONVERGED
        m = clearance_rows(st["pts"], st["Jp"], spheres, sc.r_link, sc.floor_z, sc.has_floor, sc.base, sc.caps,
                           sc.samples, g, G)
        return st, g[:m].copy(), G[:m].copy()

    for _ in range(3):
        t = rng.normal(0.0, 0.02, 2)
        st, g, G = ev(t)
        for i in range(2):
            h = 1e-6
            tp, tm = t.copy(), t.copy()
            tp[i] += h
            tm[i] -= h
            sp, gp, _ = ev(tp)
            sm, gm, _ = ev(tm)
            np.testing.assert_allclose((sp["q"] - sm["q"]) / (2 * h), st["Jq"][i], atol=1e-6)
            np.testing.assert_allclose((sp["pts"] - sm["pts"]) / (2 * h), st["Jp"][i], atol=1e-6)
            fd = (gp - gm) / (2 * h)
            smooth = np.abs(gp - gm) < 1e-3  # the per-link nearest sample may switch between the two points
            np.testing.assert_allclose(fd[smooth], G[smooth, i], atol=1e-5)


def test_neutral_retry_catches_a_case_the_warm_start_fails():
    """Solved one after another, each warm from the previous answer: a case the warm start fails is solved
    once the neutral starts are retried, and the message says so."""
    arm = robots.nlink_arm(4)
    plain = PolynomialIK(arm, n_critical=1, neutral_retry=False)
    retry = PolynomialIK(arm, n_critical=1)
    rng = np.random.default_rng(5)
    caught = 0
    for _ in range(300):
        _, _, target, crit = random_polynomial_chain(arm, 1, rng)
        warm = plain._last["x"][: arm.nq].copy() if plain._last is not None else None
        r_plain = plain.solve(target, crit, warm)
        r_retry = retry.solve(target, crit, warm)
        if not r_plain.success and r_retry.success:
            assert "retried from a neutral start" in r_retry.message
            assert r_retry.ee_error <= 1e-6
            caught += 1
            if caught >= 2:
                break
        if not r_plain.success:
            plain.reset()
    assert caught >= 1


def test_neutral_starts_are_the_arcs_and_the_straight_arm():
    arm = robots.nlink_arm(5)
    target = np.array([0.4, 0.3, arm.shoulder_height])
    starts = neutral_starts(arm, target)
    assert len(starts) == 3
    assert np.allclose(starts[2][1:], 0.0) and np.isclose(starts[2][0], np.arctan2(0.3, 0.4))
    assert all(np.isclose(s[0], np.arctan2(0.3, 0.4)) for s in starts)


def test_retry_does_not_repeat_a_failed_sqp_solve(monkeypatch):
    """An infeasible case (a sphere around the target): the SQP fails from every start, the neutral retry runs,
    and no (start, continuity reference) pair is solved twice within one call."""
    arm = robots.nlink_arm(4, total_length=1.0)
    ik = PolynomialIK(arm, n_critical=1, n_spheres=8, known=KnownGeometry(), clearance=MARGIN,
                      solver_options={"ipopt.max_iter": 50})
    free = PolynomialIK(arm)
    target, crit, sph, q0 = _case(arm, np.random.default_rng(11), free)
    sph[:, 3] = [*target, 0.05]  # the tip must be inside it
    calls = []
    real = StructuredClearance.solve

    def recording(self, target, crit, q_start, sph, lo, hi, q_ref=None):
        calls.append(np.asarray(q_start, float).tobytes() + np.asarray(q_ref, float).tobytes())
        return real(self, target, crit, q_start, sph, lo, hi, q_ref=q_ref)

    monkeypatch.setattr(StructuredClearance, "solve", recording)
    r = ik.solve(target, crit, q0, spheres=sph)
    assert not r.success
    assert len(calls) >= 3  # the retry ran
    assert len(calls) == len(set(calls))


def test_interpreted_sqp_gives_the_compiled_answer(tmp_path):
    """POLYSHAPE_NO_NUMBA=1 runs the SQP kernel, its QP and the checks as plain Python: the same answer, the same
    iteration count, on a case whose constraints bind."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import numpy as np, robots\n"
        "from planner.core import jit\n"
        "from planner.ik import PolynomialIK\n"
        "from planner.model.known import KnownGeometry\n"
        "from tests.test_ik_clearance import _case, MARGIN\n"
        "arm = robots.nlink_arm(4, total_length=1.0)\n"
        "target, crit, sph, q0 = _case(arm, np.random.default_rng(4), PolynomialIK(arm))\n"
        "ik = PolynomialIK(arm, n_critical=1, n_spheres=8, known=KnownGeometry(), clearance=MARGIN)\n"
        "r = ik.solve(target, crit, q_init=q0, spheres=sph)\n"
        "print(jit.COMPILED, r.success, r.iterations, repr(r.q.tolist()), r.message, sep='|')\n"
    )
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "POLYSHAPE_NO_NUMBA": "1", "PYTHONPATH": str(root)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True,
                         cwd=tmp_path).stdout.strip().split("|")
    assert out[0] == "False" and out[1] == "True", out
    arm = robots.nlink_arm(4, total_length=1.0)
    target, crit, sph, q0 = _case(arm, np.random.default_rng(4), PolynomialIK(arm))
    ik = PolynomialIK(arm, n_critical=1, n_spheres=8, known=KnownGeometry(), clearance=MARGIN)
    r = ik.solve(target, crit, q_init=q0, spheres=sph)
    assert r.success and r.message.startswith(SQP_CONVERGED) and out[4].startswith(SQP_CONVERGED)
    assert int(out[2]) == r.iterations > 1
    np.testing.assert_allclose(np.array(eval(out[3])), r.q, atol=1e-9)


class _Stubborn(PolynomialIK):
    """Fails every solve that starts from or is referenced to an earlier answer (as a start left by an unrelated
    answer can), and every solve of a target in ``hopeless``."""

    hopeless: tuple = ()

    def _solve_once(self, target, critical_points=(), q_init=None, **kw):
        if self._last is not None or kw.get("reference") is not None or q_init is not None or any(
                np.array_equal(target, h) for h in self.hopeless):
            return failure(self.arm, self.degree, IKReason.SOLVER_FAILED, "stubborn")
        return super()._solve_once(target, critical_points, q_init, **kw)


def test_a_solver_warm_from_an_unrelated_answer_last_solves_cold():
    """When the start and the continuity reference were the solver's own previous answer, the last retry is the
    solve of a freshly built solver (its message says so); a failure there leaves the warm start as it was, and
    a caller's own ``q_init`` is never dropped."""
    arm = robots.nlink_arm(4)
    ik = _Stubborn(arm, n_critical=1)
    rng = np.random.default_rng(3)
    cases = [random_polynomial_chain(arm, 1, rng)[2:] for _ in range(3)]
    first = ik.solve(*cases[0])
    assert first.success and "solved cold" not in first.message
    second = ik.solve(*cases[1])
    assert second.success and "solved cold" in second.message
    assert second.ee_error <= 1e-6
    kept = ik._last["x"].copy()
    ik.hopeless = (cases[2][0],)
    third = ik.solve(*cases[2])
    assert not third.success and np.array_equal(ik._last["x"], kept)
    ik.hopeless = ()
    assert not ik.solve(*cases[2], q_init=second.q).success  # the caller's start and reference stay


def test_restart_starts_are_in_the_box_on_the_azimuth_and_deterministic():
    arm = robots.nlink_arm(8)
    target = np.array([-0.3, 0.5, 0.7])
    a, b = restart_starts(arm, target, 5), restart_starts(arm, target, 5)
    assert len(a) == 5 and all(np.array_equal(x, y) for x, y in zip(a, b))
    for q in a:
        assert np.isclose(q[0], np.arctan2(0.5, -0.3))
        assert np.all(q[1:] >= np.maximum(arm.limits.lower[1:], -np.pi / 2))
        assert np.all(q[1:] <= np.minimum(arm.limits.upper[1:], np.pi / 2))
    assert not np.array_equal(a[0], a[1])
    assert not np.array_equal(a[0], restart_starts(arm, target + [0.0, 0.0, 1e-3], 1)[0])
