"""Shared fixtures and generators for the test suite."""

from __future__ import annotations

import logging
import os
import tempfile

# built solvers and compiled kernels are cached across runs; a test run keeps its own in a temp dir, empty when
# the run starts and shared by its pytest-xdist workers (they inherit the environment of the process that starts
# them, which loads this file first): a kernel is compiled once per run, not once per worker
if not (os.environ.get("PYTEST_XDIST_WORKER") and os.environ.get("POLYSHAPE_TEST_RUN_CACHE")):
    os.environ["POLYSHAPE_TEST_RUN_CACHE"] = tempfile.mkdtemp(prefix="polyshape-test-cache-")
os.environ["POLYSHAPE_CACHE_DIR"] = os.environ["POLYSHAPE_TEST_RUN_CACHE"]

import matplotlib  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")

import robots  # noqa: E402
from planner.ik import PolynomialIK, ReferenceIK  # noqa: E402
from planner.model.known import KnownGeometry  # noqa: E402
from planner.model.obstacles import Sphere  # noqa: E402
from planner.model.shape import from_plane  # noqa: E402
from planner.sensing.echo import nearest_in_cone  # noqa: E402


@pytest.fixture(scope="session")
def arm4():
    return robots.nlink_arm(4)


def _compile_structured_ik() -> None:
    """The free structured IK's numba kernels (planner.ik.structured, chain_newton, chain_check)."""
    arm = robots.nlink_arm(4)
    PolynomialIK(arm).solve(np.array([0.5, 0.2, arm.shoulder_height]), ())


def _compile_clearance_and_echo() -> None:
    """The clearance SQP's numba kernels (planner.ik.clearance_kernels: its constructor solves once) and the
    echo model's (planner.sensing.cone_kernel)."""
    PolynomialIK(robots.nlink_arm(4), n_critical=1, n_spheres=8, known=KnownGeometry(), clearance=0.03)
    nearest_in_cone(Sphere(np.array([1.0, 0.2, 0.0]), 0.1), np.zeros(3), np.array([1.0, 0.0, 0.0]), 0.13,
                    max_range=4.0)


@pytest.fixture(scope="session", autouse=True)
def _compiled_kernels():
    """Under pytest-xdist with several workers (``make test``), every worker compiles the numba kernels before its
    first test, in two groups (about 6.5 s and 3.5 s of compiling, measured cold) in an order that alternates
    between workers: the first two compile different groups at once, and each then loads what the other has
    finished from the run's shared cache (``POLYSHAPE_CACHE_DIR`` above) instead of compiling it again. Without xdist each kernel is compiled by
    the first test that calls it."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")  # not the worker_id fixture: it needs the xdist plugin
    if int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")) < 2 or not worker.startswith("gw"):
        return
    groups = [_compile_structured_ik, _compile_clearance_and_echo]
    k = int(worker[2:]) % len(groups)
    for compile_group in groups[k:] + groups[:k]:
        compile_group()


@pytest.fixture(scope="session")
def dask_scheduler():
    """The address of the test run's one Dask cluster: two single-threaded worker processes on 127.0.0.1,
    started by the first test that asks for it and closed at the end of the session (the study engine and
    the experiments on it reach it with ``scheduler=``)."""
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)
    try:
        yield cluster.scheduler_address
    finally:
        cluster.close()


def random_polynomial_chain(arm, n_critical, rng, max_slope=1.3, lateral=0.03):
    """A ground-truth configuration whose joints lie on a random polynomial of degree 2 + k.

    The chain is laid on the curve with the reference method's circle-curve
    placement; the target is its tip and the ``k`` critical points are
    points of the same curve (shifted off the arm plane by ``lateral`` m, so
    that the projection into the plane matters). Returns
    ``(q_true, coefficients, target, critical_points)``.
    """
    ref = ReferenceIK(arm)
    m = 2 + n_critical
    while True:
        a = np.concatenate([[0.0], rng.normal(0, 1.0, m) * np.array([1.0] + [2.0] * (m - 1))])
        pts = ref.place(a)
        if pts is None or pts[-1, 0] < 0.3 * arm.reach:
            continue
        if np.any(np.abs(np.arctan2(np.diff(pts[:, 1]), np.diff(pts[:, 0]))) > max_slope):
            continue
        az = rng.uniform(-1.5, 1.5)
        q = ref.configuration(pts, az)
        if not arm.limits.contains(q):
            continue
        target = arm.tip_position(q)
        Xc = np.sort(rng.uniform(0.15, 0.85, n_critical)) * pts[-1, 0]
        crit = from_plane(np.stack([Xc, np.polynomial.polynomial.polyval(Xc, a)], -1), az, arm.shoulder_height)
        crit = crit.reshape(-1, 3) + lateral * np.array([-np.sin(az), np.cos(az), 0.0])
        return q, a, target, crit
