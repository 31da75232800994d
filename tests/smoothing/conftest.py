"""Fixtures of the smoothing tests (the waypoints themselves are built in smoothing_cases.py)."""

from __future__ import annotations

import pytest
from smoothing_cases import paper_waypoints

import robots
from planner import smoothing


@pytest.fixture(scope="session")
def arm():
    return robots.nlink_arm(4)


@pytest.fixture(scope="session")
def waypoints():
    return paper_waypoints()


@pytest.fixture(scope="session")
def trajectories(waypoints, arm):
    # trajopt needs the arm and the task path: tests/smoothing/test_trajopt.py covers it
    return {name: smoothing.smooth(name, waypoints, arm.limits) for name in smoothing.METHODS if name != "trajopt"}
