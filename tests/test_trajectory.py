"""Waypoints validation, Trajectory sampling/resampling and CSV/NPZ round trips."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from planner.model.trajectory import Trajectory, Waypoints, time_grid


def _wp(**over):
    m = 6
    base = dict(q=np.zeros((m, 2)), t=0.1 * np.arange(m), s=np.linspace(0, 1, m),
                region=np.array([0, 0, 1, 1, 0, 2]), obstacle_s={1: 0.5})
    base.update(over)
    return Waypoints(**base)


def test_waypoints_fields_and_helpers():
    wp = _wp()
    assert wp.n == 6 and wp.nq == 2 and wp.dt == pytest.approx(0.1)
    assert list(wp.transitions) == [2, 4, 5]
    assert wp.runs() == [(1, 2, 3), (2, 5, 5)]
    assert wp.obstacle_parameter(1, 2, 3) == 0.5
    assert wp.obstacle_parameter(2, 5, 5) == pytest.approx(1.0)  # default: mid-parameter of the run
    with pytest.raises(ValueError):
        wp.q[0, 0] = 1.0  # read-only arrays: the dataclass is frozen all the way down


@pytest.mark.parametrize(
    "over, match",
    [
        (dict(q=np.zeros(6)), "shape"),
        (dict(q=np.zeros((1, 2)), t=[0.0], s=[0.0], region=[0]), "shape"),
        (dict(t=0.1 * np.arange(5)), r"Waypoints.t must have shape"),
        (dict(s=np.zeros(7)), r"Waypoints.s must have shape"),
        (dict(q=np.where(np.eye(6, 2) > 0, np.nan, 0.0)), "NaN"),
        (dict(t=np.array([0, 0.1, 0.1, 0.3, 0.4, 0.5])), "strictly increasing"),
        (dict(t=np.array([0, 0.1, 0.2, 0.35, 0.4, 0.5])), "uniform"),
        (dict(s=np.array([0, np.inf, 0, 0, 0, 0])), "NaN"),
        (dict(region=np.array([0, 0, -1, 1, 0, 0])), ">= 0"),
        (dict(region=np.array([0, 0, 0.5, 1, 0, 0])), "integer"),
        (dict(obstacle_s={0: 0.1}), "region ids > 0"),
        (dict(obstacle_s={1: np.nan}), "finite"),
    ],
)
def test_waypoints_validation(over, match):
    with pytest.raises(ValueError, match=match):
        _wp(**over)


def test_time_grid():
    g = time_grid(0.0, 1.0, 0.3)
    np.testing.assert_allclose(g, [0, 0.3, 0.6, 0.9, 1.0])
    g = time_grid(2.0, 3.0, 1e-3)
    assert len(g) == 1001 and g[-1] == 3.0 and np.allclose(np.diff(g), 1e-3)
    with pytest.raises(ValueError):
        time_grid(0, 1, 0)


def _quintic_traj(with_pp: bool, dt=0.01):
    """q_j(t) = sum c_jk t^k, a known polynomial; exactly representable both ways."""
    coef = np.array([[0.1, -0.3, 0.5, 0.2, -0.1, 0.03], [0.0, 1.0, 0.0, -0.4, 0.05, 0.0]])
    t = np.arange(0, 2.0 + dt / 2, dt)

    def ev(tt, d):
        out = np.zeros((len(tt), 2))
        for k in range(d, 6):
            f = np.prod(np.arange(k - d + 1, k + 1)) if d else 1
            out += f * coef[:, k][None, :] * tt[:, None] ** (k - d)
        return out

    if with_pp:
        pp = CubicSpline(t, ev(t, 0), axis=0)  # a cubic representation of it
        return Trajectory.from_ppoly(pp, dt, method="pp"), ev
    return Trajectory(t=t, q=ev(t, 0), qd=ev(t, 1), qdd=ev(t, 2), qddd=ev(t, 3), method="data",
                      info={"a": 1, "b": [1.0, 2.0]}), ev


def test_hermite_resampling_reproduces_a_quintic_exactly():
    tr, ev = _quintic_traj(False)
    times = np.linspace(0, 2.0, 777)
    q, qd, qdd, qddd = tr.sample(times)
    np.testing.assert_allclose(q, ev(times, 0), atol=1e-12)
    np.testing.assert_allclose(qd, ev(times, 1), atol=1e-10)
    np.testing.assert_allclose(qdd, ev(times, 2), atol=1e-8)
    # jerk: sample-and-hold of the stored values
    k = np.clip(np.searchsorted(tr.t, times, side="right") - 1, 0, len(tr.t) - 1)
    np.testing.assert_array_equal(qddd, tr.qddd[k])
    # at the stored times the stored samples come back exactly
    same = tr.resample(times=tr.t)
    for name in ("q", "qd", "qdd", "qddd"):
        np.testing.assert_allclose(getattr(same, name), getattr(tr, name), atol=1e-13, rtol=0)


def test_pp_resampling_is_exact():
    tr, _ = _quintic_traj(True)
    fine = tr.resample(dt=1e-4)
    np.testing.assert_allclose(fine.q, tr.pp(fine.t), atol=1e-15)
    np.testing.assert_allclose(fine.qddd, tr.pp(fine.t, 3), atol=1e-9)
    assert fine.duration == pytest.approx(tr.duration)
    with pytest.raises(ValueError, match="exactly one"):
        tr.resample()
    with pytest.raises(ValueError, match="lie in"):
        tr.sample([5.0])


@pytest.mark.parametrize("with_pp", [False, True])
def test_npz_round_trip(tmp_path, with_pp):
    tr, _ = _quintic_traj(with_pp)
    path = tmp_path / "traj.npz"
    tr.to_npz(path)
    back = Trajectory.from_npz(path)
    for name in ("t", "q", "qd", "qdd", "qddd"):
        np.testing.assert_array_equal(getattr(back, name), getattr(tr, name))
    assert back.method == tr.method and back.compute_time_s == tr.compute_time_s and back.info == tr.info
    assert (back.pp is None) == (not with_pp)
    if with_pp:
        times = np.linspace(0, 2, 123)
        np.testing.assert_array_equal(back.sample(times)[2], tr.sample(times)[2])


def test_csv_round_trip(tmp_path):
    tr, _ = _quintic_traj(False)
    tr = Trajectory(t=tr.t, q=tr.q, qd=tr.qd, qdd=tr.qdd, qddd=tr.qddd, method="ruckig",
                    compute_time_s=0.125, info={"cycles": np.int64(3), "x": np.float64(0.5)})
    path = tmp_path / "traj.csv"
    tr.to_csv(path)
    header = [l for l in path.read_text().splitlines() if l.startswith("#")][-1]
    assert header == "# t,q0,q1,qd0,qd1,qdd0,qdd1,qddd0,qddd1"
    back = Trajectory.from_csv(path)
    for name in ("t", "q", "qd", "qdd", "qddd"):
        np.testing.assert_array_equal(getattr(back, name), getattr(tr, name))  # %.17g is lossless
    assert back.method == "ruckig" and back.compute_time_s == 0.125 and back.info == {"cycles": 3, "x": 0.5}
    json.dumps(back.info)


def test_trajectory_validation():
    t = np.linspace(0, 1, 5)
    z = np.zeros((5, 2))
    with pytest.raises(ValueError, match="strictly increasing"):
        Trajectory(t=t[::-1], q=z, qd=z, qdd=z, qddd=z)
    with pytest.raises(ValueError, match="shape"):
        Trajectory(t=t, q=z, qd=np.zeros((5, 3)), qdd=z, qddd=z)
    with pytest.raises(ValueError, match="NaN"):
        Trajectory(t=t, q=z, qd=z, qdd=z, qddd=np.full((5, 2), np.nan))
    with pytest.raises(ValueError, match="shape"):
        Trajectory(t=t, q=np.zeros((4, 2)), qd=z, qdd=z, qddd=z)
    tr = Trajectory(t=t, q=z, qd=z, qdd=z, qddd=z)
    assert tr.duration == 1.0 and tr.nq == 2
