"""Checks shared by the closed-loop tests: the executed trajectory's limits, and the simulated board's build."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from planner.world.board import FIRMWARE_ELF, HARNESS


def assert_limits(run, limits) -> None:
    """Velocity, acceleration and (finite-difference) jerk of the executed trajectory within ``limits`` at every
    period, and the positions the integral of the velocities (perfect tracking, no teleport)."""
    assert np.all(np.abs(run.dq) <= limits.velocity * (1 + 1e-6) + 1e-9)
    assert np.all(np.abs(run.ddq) <= limits.acceleration * (1 + 1e-6) + 1e-9)
    jerk = np.diff(run.ddq, axis=0) / run.dt
    assert np.all(np.abs(jerk) <= limits.jerk * (1 + 1e-3) + 1e-6)
    dq_fd = np.diff(run.q, axis=0) / run.dt
    mid = 0.5 * (run.dq[1:] + run.dq[:-1])
    assert np.max(np.abs(dq_fd - mid)) < 0.02


def require_firmware() -> None:
    """Skip without the built firmware and live harness; with CI=true, fail instead (the tests must run)."""
    missing = [str(p) for p in (FIRMWARE_ELF, HARNESS) if not Path(p).exists()]
    if missing:
        msg = f"firmware not built ({', '.join(missing)} missing): run `make firmware`"
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(msg + " (CI=true: the firmware tests must run)")
        pytest.skip(msg)
