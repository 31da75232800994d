"""Joint waypoints (what inverse kinematics produces) and joint trajectories (what a smoother produces).

Units: time in s, joint positions in rad, velocities in rad/s, accelerations
in rad/s^2, jerks in rad/s^3; the path parameter ``s`` in the path's own unit
(for the paper's semicircle: the base angle in rad).

A :class:`Trajectory` stores samples ``t, q, qd, qdd, qddd`` on a time grid and,
when the smoothing method has one, the exact continuous representation of
``q(t)`` as a :class:`scipy.interpolate.PPoly` (piecewise polynomial in t).

* With a ``pp``: :meth:`Trajectory.sample` evaluates ``pp`` and its first three
  derivatives, so resampling is exact and ``qd, qdd, qddd`` are the exact
  derivatives of ``q``.
* Without one (e.g. Ruckig's online stream): ``q, qd, qdd`` between two
  stored samples are the C2 quintic Hermite interpolant of the stored
  ``(q, qd, qdd)`` at both ends (exact at the stored times, and exact for any
  motion that is a polynomial of degree <= 5 between them, such as Ruckig's
  constant-jerk pieces); ``qddd`` is sample-and-hold of the stored jerk, whose
  convention is the forward difference ``qddd[k] = (qdd[k+1] - qdd[k]) / h_k``
  (the mean jerk over ``[t_k, t_k+1]``), which is the exact derivative of the
  interpolated ``qdd`` wherever the motion between the two samples is cubic.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.interpolate import PPoly
from planner.core.errors import InvalidSetting, InvalidType

#: relative tolerance used when checking the uniform nominal step of waypoints
UNIFORM_STEP_RTOL = 1e-6


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


def time_grid(t0: float, t1: float, dt: float) -> np.ndarray:
    """Times ``t0 + k dt`` up to ``t1``, always ending exactly at ``t1``.

    The last interval is shorter than ``dt`` when ``t1 - t0`` is not a
    multiple of ``dt``; a remainder below ``1e-6 dt`` is absorbed by moving
    the last grid time onto ``t1``.
    """
    if not (np.isfinite(dt) and dt > 0):
        raise InvalidSetting(f"dt must be positive and finite, got {dt}")
    if not t1 >= t0:
        raise InvalidSetting(f"t1 ({t1}) must not precede t0 ({t0})")
    n = int(np.floor((t1 - t0) / dt + 1e-9))
    grid = t0 + np.arange(n + 1) * dt
    if t1 - grid[-1] > 1e-6 * dt:
        grid = np.append(grid, t1)
    else:
        grid[-1] = t1
    if len(grid) == 1:
        grid = np.array([t0, t1]) if t1 > t0 else grid
    return grid


@dataclass(frozen=True, eq=False)
class Waypoints:
    """Joint waypoints from the IK, the input of every smoother.

    Attributes:
        q: (M, nq) joint positions, rad.
        t: (M,) nominal time stamps, s: strictly increasing with a uniform
            nominal step ``dt`` (relative tolerance :data:`UNIFORM_STEP_RTOL`).
        s: (M,) path parameter of each waypoint (the base angle, rad, for the
            semicircle).
        region: (M,) integer region label: 0 = free space (parabolic IK),
            ``k > 0`` = obstacle region ``k``.
        obstacle_s: path parameter of the obstacle's azimuth for region ids
            (the middle knot of eqs. 3-4). A region id without an entry uses
            the mid-parameter of each of its runs.
    """

    q: np.ndarray
    t: np.ndarray
    s: np.ndarray
    region: np.ndarray
    obstacle_s: dict[int, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        q = np.asarray(self.q, dtype=float)
        if q.ndim != 2 or q.shape[0] < 2 or q.shape[1] < 1:
            raise InvalidSetting(f"Waypoints.q must have shape (M >= 2, nq >= 1), got {q.shape}")
        m = q.shape[0]
        t = np.asarray(self.t, dtype=float)
        s = np.asarray(self.s, dtype=float)
        region_in = np.asarray(self.region)
        for name, a in (("t", t), ("s", s), ("region", region_in)):
            if a.shape != (m,):
                raise InvalidSetting(f"Waypoints.{name} must have shape ({m},), got {a.shape}")
        for name, a in (("q", q), ("t", t), ("s", s)):
            if not np.all(np.isfinite(a)):
                raise InvalidSetting(f"Waypoints.{name} contains NaN or inf")
        steps = np.diff(t)
        if np.any(steps <= 0):
            raise InvalidSetting("Waypoints.t must be strictly increasing")
        if np.max(np.abs(steps - steps.mean())) > UNIFORM_STEP_RTOL * steps.mean():
            raise InvalidSetting(
                f"Waypoints.t must have a uniform nominal step; steps range from {steps.min()} to {steps.max()} s"
            )
        if region_in.dtype.kind not in "iub":
            if region_in.dtype.kind == "f" and np.all(np.isfinite(region_in)) and np.all(region_in == np.round(region_in)):
                pass
            else:
                raise InvalidSetting("Waypoints.region must hold integer labels")
        region = region_in.astype(int)
        if np.any(region < 0):
            raise InvalidSetting("Waypoints.region labels must be >= 0 (0 = free space)")
        obstacle_s: dict[int, float] = {}
        for k, v in dict(self.obstacle_s).items():
            if int(k) != k or int(k) <= 0:
                raise InvalidSetting(f"Waypoints.obstacle_s keys must be region ids > 0, got {k!r}")
            if not np.isfinite(v):
                raise InvalidSetting(f"Waypoints.obstacle_s[{k}] must be finite, got {v}")
            obstacle_s[int(k)] = float(v)
        object.__setattr__(self, "q", _readonly(q))
        object.__setattr__(self, "t", _readonly(t))
        object.__setattr__(self, "s", _readonly(s))
        object.__setattr__(self, "region", _readonly(region))
        object.__setattr__(self, "obstacle_s", obstacle_s)

    @classmethod
    def uniform(
        cls,
        q: np.ndarray,
        dt: float,
        s: np.ndarray,
        region: np.ndarray | None = None,
        obstacle_s: dict[int, float] | None = None,
        t0: float = 0.0,
    ) -> "Waypoints":
        """Waypoints at ``t0 + i dt``; ``region`` defaults to free space everywhere."""
        q = np.asarray(q, dtype=float)
        if not (np.isfinite(dt) and dt > 0):
            raise InvalidSetting(f"dt must be positive, got {dt}")
        m = q.shape[0] if q.ndim >= 1 else 0
        region = np.zeros(m, dtype=int) if region is None else region
        return cls(q=q, t=t0 + dt * np.arange(m), s=s, region=region, obstacle_s=dict(obstacle_s or {}))

    @property
    def n(self) -> int:
        """Number of waypoints M."""
        return self.q.shape[0]

    @property
    def nq(self) -> int:
        return self.q.shape[1]

    @property
    def dt(self) -> float:
        """Nominal time step, s."""
        return float((self.t[-1] - self.t[0]) / (self.n - 1))

    @property
    def transitions(self) -> np.ndarray:
        """Indices ``i`` where ``region[i] != region[i-1]`` (the first waypoint of the new region)."""
        return np.flatnonzero(self.region[1:] != self.region[:-1]) + 1

    def runs(self) -> list[tuple[int, int, int]]:
        """Contiguous runs of an obstacle region: ``(k, first, last)`` with inclusive indices, ``k > 0``."""
        bounds = np.concatenate([[0], self.transitions, [self.n]])
        return [
            (int(self.region[a]), int(a), int(b - 1))
            for a, b in zip(bounds[:-1], bounds[1:])
            if self.region[a] > 0
        ]

    def obstacle_parameter(self, k: int, first: int, last: int) -> float:
        """``obstacle_s[k]``, or the mid-parameter of the run ``first..last`` when absent."""
        if k in self.obstacle_s:
            return self.obstacle_s[k]
        return 0.5 * float(self.s[first] + self.s[last])


def _hermite5(t: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> PPoly:
    """C2 quintic Hermite PPoly matching ``(q, qd, qdd)`` at every ``t``.

    On ``u in [0, h]`` with ``D = q1 - q0 - v0 h - a0 h^2/2``,
    ``Dv = v1 - v0 - a0 h``, ``Da = a1 - a0``:
    ``p = q0 + v0 u + a0 u^2/2 + c3 u^3 + c4 u^4 + c5 u^5`` with
    ``c3 = (10 D - 4 Dv h + Da h^2/2)/h^3``, ``c4 = (-15 D + 7 Dv h - Da h^2)/h^4``,
    ``c5 = (6 D - 3 Dv h + Da h^2/2)/h^5``.
    """
    h = np.diff(t)[:, None]
    q0, q1, v0, v1, a0, a1 = q[:-1], q[1:], qd[:-1], qd[1:], qdd[:-1], qdd[1:]
    d = q1 - q0 - v0 * h - 0.5 * a0 * h**2
    dv = v1 - v0 - a0 * h
    da = a1 - a0
    c3 = (10 * d - 4 * dv * h + 0.5 * da * h**2) / h**3
    c4 = (-15 * d + 7 * dv * h - da * h**2) / h**4
    c5 = (6 * d - 3 * dv * h + 0.5 * da * h**2) / h**5
    c = np.stack([c5, c4, c3, 0.5 * a0, v0, q0])  # descending powers, shape (6, K-1, nq)
    return PPoly(c, t, extrapolate=False)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A time-stamped joint trajectory with its derivatives.

    Attributes:
        t: (K,) sample times, s, strictly increasing.
        q, qd, qdd, qddd: (K, nq) positions (rad), velocities (rad/s),
            accelerations (rad/s^2) and jerks (rad/s^3) at ``t``.
        method: name of the smoothing method that produced it.
        compute_time_s: wall-clock time of the method's own work, s.
        info: method-specific facts (JSON-serialisable values).
        pp: optional exact continuous representation of ``q(t)``; see the
            module docstring for how samples are interpolated without it.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    qddd: np.ndarray
    method: str = ""
    compute_time_s: float = 0.0
    info: dict = field(default_factory=dict)
    pp: PPoly | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=float)
        if t.ndim != 1 or len(t) < 2:
            raise InvalidSetting(f"Trajectory.t must be 1-D with >= 2 samples, got shape {t.shape}")
        if np.any(np.diff(t) <= 0):
            raise InvalidSetting("Trajectory.t must be strictly increasing")
        arrays = {}
        q = np.asarray(self.q, dtype=float)
        if q.ndim != 2 or q.shape[0] != len(t):
            raise InvalidSetting(f"Trajectory.q must have shape ({len(t)}, nq), got {q.shape}")
        for name in ("q", "qd", "qdd", "qddd"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != q.shape:
                raise InvalidSetting(f"Trajectory.{name} must have shape {q.shape}, got {a.shape}")
            arrays[name] = a
        for name, a in [("t", t), *arrays.items()]:
            if not np.all(np.isfinite(a)):
                raise InvalidSetting(f"Trajectory.{name} contains NaN or inf")
        if self.pp is not None:
            if self.pp.c.ndim != 3 or self.pp.c.shape[2] != q.shape[1]:
                raise InvalidSetting("Trajectory.pp must be a PPoly with one output per joint")
            if self.pp.x[0] > t[0] + 1e-9 or self.pp.x[-1] < t[-1] - 1e-9:
                raise InvalidSetting("Trajectory.pp does not cover the sample times")
        object.__setattr__(self, "t", _readonly(t))
        for name, a in arrays.items():
            object.__setattr__(self, name, _readonly(a))
        object.__setattr__(self, "info", dict(self.info))
        object.__setattr__(self, "compute_time_s", float(self.compute_time_s))

    # ------------------------------------------------------------------ basics
    @property
    def nq(self) -> int:
        return self.q.shape[1]

    @property
    def duration(self) -> float:
        """``t[-1] - t[0]``, s."""
        return float(self.t[-1] - self.t[0])

    @classmethod
    def from_ppoly(
        cls,
        pp: PPoly,
        dt_sample: float,
        *,
        method: str,
        compute_time_s: float = 0.0,
        info: dict | None = None,
    ) -> "Trajectory":
        """Sample ``pp`` (and its derivatives) on :func:`time_grid` over its whole interval."""
        times = time_grid(float(pp.x[0]), float(pp.x[-1]), dt_sample)
        q, qd, qdd, qddd = _eval_ppoly(pp, times)
        return cls(t=times, q=q, qd=qd, qdd=qdd, qddd=qddd, method=method,
                   compute_time_s=compute_time_s, info=dict(info or {}), pp=pp)

    # -------------------------------------------------------------- sampling
    def sample(self, times: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(q, qd, qdd, qddd)`` at ``times`` (each (len(times), nq)); see the module docstring."""
        times = np.atleast_1d(np.asarray(times, dtype=float))
        tol = 1e-9 * max(1.0, abs(self.t[-1]))
        if np.any(times < self.t[0] - tol) or np.any(times > self.t[-1] + tol) or not np.all(np.isfinite(times)):
            raise InvalidSetting(f"sample times must lie in [{self.t[0]}, {self.t[-1]}] s")
        times = np.clip(times, self.t[0], self.t[-1])
        if self.pp is not None:
            return _eval_ppoly(self.pp, times)
        pp = _hermite5(self.t, self.q, self.qd, self.qdd)
        q = pp(times)
        qd = pp(times, 1)
        qdd = pp(times, 2)
        k = np.clip(np.searchsorted(self.t, times, side="right") - 1, 0, len(self.t) - 1)
        qddd = self.qddd[k]
        return q, qd, qdd, qddd

    def resample(self, dt: float | None = None, times: np.ndarray | None = None) -> "Trajectory":
        """The same motion sampled at ``times``, or on :func:`time_grid` with step ``dt``.

        Exact when the trajectory has a ``pp``; otherwise the interpolation of
        the module docstring (which reproduces the stored samples exactly at
        the stored times).
        """
        if (dt is None) == (times is None):
            raise InvalidSetting("give exactly one of dt or times")
        if times is None:
            times = time_grid(float(self.t[0]), float(self.t[-1]), float(dt))
        times = np.asarray(times, dtype=float)
        q, qd, qdd, qddd = self.sample(times)
        return Trajectory(t=times, q=q, qd=qd, qdd=qdd, qddd=qddd, method=self.method,
                          compute_time_s=self.compute_time_s, info=self.info, pp=self.pp)

    # ---------------------------------------------------------------- export
    def _columns(self) -> list[str]:
        names = ["t"]
        for prefix in ("q", "qd", "qdd", "qddd"):
            names += [f"{prefix}{j}" for j in range(self.nq)]
        return names

    def to_csv(self, path: str | Path) -> None:
        """Write ``t, q0.., qd0.., qdd0.., qddd0..`` with full precision; metadata in '#' lines."""
        data = np.column_stack([self.t, self.q, self.qd, self.qdd, self.qddd])
        header = (
            f"method={self.method}\ncompute_time_s={self.compute_time_s!r}\n"
            f"info={json.dumps(self.info, default=_json_default)}\n" + ",".join(self._columns())
        )
        np.savetxt(path, data, delimiter=",", header=header, comments="# ", fmt="%.17g")

    @classmethod
    def from_csv(cls, path: str | Path) -> "Trajectory":
        """Read a file written by :meth:`to_csv` (samples only: no ``pp``)."""
        meta: dict[str, str] = {}
        with open(path) as f:
            for line in f:
                if not line.startswith("#"):
                    break
                body = line[2:].rstrip("\n")
                if "=" in body:
                    key, value = body.split("=", 1)
                    meta[key] = value
        data = np.loadtxt(path, delimiter=",", comments="#", ndmin=2)
        nq = (data.shape[1] - 1) // 4
        if data.shape[1] != 1 + 4 * nq:
            raise InvalidSetting(f"{path}: expected 1 + 4 nq columns, got {data.shape[1]}")
        cols = [data[:, 1 + i * nq : 1 + (i + 1) * nq] for i in range(4)]
        return cls(t=data[:, 0], q=cols[0], qd=cols[1], qdd=cols[2], qddd=cols[3],
                   method=meta.get("method", ""), compute_time_s=float(meta.get("compute_time_s", 0.0)),
                   info=json.loads(meta.get("info", "{}")))

    def to_npz(self, path: str | Path) -> None:
        """Write every field (including ``pp`` when present) to a NumPy ``.npz`` archive."""
        extra = {}
        if self.pp is not None:
            extra = {"pp_x": self.pp.x, "pp_c": self.pp.c}
        np.savez(path, t=self.t, q=self.q, qd=self.qd, qdd=self.qdd, qddd=self.qddd,
                 method=np.array(self.method), compute_time_s=np.array(self.compute_time_s),
                 info=np.array(json.dumps(self.info, default=_json_default)), **extra)

    @classmethod
    def from_npz(cls, path: str | Path) -> "Trajectory":
        """Read a file written by :meth:`to_npz`."""
        with np.load(path, allow_pickle=False) as z:
            pp = PPoly(z["pp_c"], z["pp_x"], extrapolate=False) if "pp_x" in z.files else None
            return cls(t=z["t"], q=z["q"], qd=z["qd"], qdd=z["qdd"], qddd=z["qddd"],
                       method=str(z["method"]), compute_time_s=float(z["compute_time_s"]),
                       info=json.loads(str(z["info"])), pp=pp)


def _eval_ppoly(pp: PPoly, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``pp`` and its first three derivatives at ``times`` (clipped into the breakpoints)."""
    times = np.clip(times, pp.x[0], pp.x[-1])
    q = pp(times)
    qd, qdd, qddd = (pp.derivative(n)(times) for n in (1, 2, 3))
    return q, qd, qdd, qddd


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise InvalidType(f"{type(o).__name__} is not JSON serialisable")
