"""Metrics of a joint trajectory on a fine time grid: kinematics, torque, path deviation, clearance.

For a trajectory resampled at ``t_k = t_0 + k grid_dt`` (see
:func:`planner.model.trajectory.time_grid`):

* peak ``|qd|`` (rad/s), ``|qdd|`` (rad/s^2), ``|qddd|`` (rad/s^3) per joint;
* joint torques ``tau_k = RNEA(q_k, qd_k, qdd_k)`` (N m) with the model's
  gravity (Pinocchio's default ``(0, 0, -9.81)`` m/s^2 unless the model
  says otherwise) and their rates, by the chain rule on the same model

      d tau / dt = (d tau / d q) qd + (d tau / d qd) qdd + M(q) qddd      (N m / s)

  (``pin.computeRNEADerivatives``; exact for the sampled state, with no
  differencing of the torque), peak per joint;
* end-effector deviation ``path.deviation(tip(q_k))`` (m): max and RMS;
* minimum clearance ``min_k scene.min_distance(arm, q_k)`` (m; negative =
  penetration), and the floor's when one is given, see :func:`min_clearance`;
  and between the samples a certified lower bound of the true clearance at
  *every* instant (:func:`min_clearance`: the chain points move at most
  ``V dt`` between samples, ``V`` the lever bound on their speed), which is
  what says whether a trajectory collides (``collides``); optionally the
  smallest clearance to the spheres the planner sensed (its own model);
* duration, compute time of the method, and every limit violated
  (position, velocity, acceleration, jerk, effort) by more than a relative
  ``LIMIT_RTOL`` (:func:`planner.evaluation.limits.limit_violations`).

And of a closed-loop run (:func:`realtime_metrics`): how the controller kept its clock (deadline
misses, step latency, the planner's answers, the scheduler's jitter).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import pinocchio as pin

from planner.core.errors import InvalidSetting
from planner.evaluation.limits import LIMIT_RTOL, limit_violations
from planner.model.geometry import chains_sphere_clearance
from planner.model.paths import TaskPath
from planner.model.trajectory import Trajectory, time_grid
from planner.world.truth import true_clearance

__all__ = ["LIMIT_RTOL", "Scene", "TrajectoryMetrics", "evaluate", "latency_summary", "lever_arms", "limit_violations", "plant_metrics",
           "min_clearance", "realtime_metrics", "tip_positions", "torques"]


class Scene(Protocol):
    def min_distance(self, arm, q: np.ndarray) -> float:  # pragma: no cover - protocol
        ...


@dataclass(frozen=True, eq=False)
class TrajectoryMetrics:
    """Metrics of one trajectory (see module docstring). Arrays are per joint, (nq,), unless stated.

    Attributes:
        method: the trajectory's method name.
        peak_velocity, peak_acceleration, peak_jerk: max over the grid of
            ``|qd|``, ``|qdd|``, ``|qddd|`` per joint.
        peak_torque, peak_torque_rate: max of ``|tau|`` (N m) and
            ``|dtau/dt|`` (N m/s) per joint.
        ee_deviation_max_m, ee_deviation_rms_m: tip distance from the task path.
        min_clearance_m: minimum of ``scene.min_distance`` over the grid.
        min_clearance_time_s: where that minimum occurs.
        min_clearance_bound_m: certified lower bound of the true clearance at every instant, between the
            samples too (:func:`min_clearance`); NaN without a lever bound.
        sensed_clearance_m: minimum over the grid of the clearance to the sensed spheres given to
            :func:`evaluate` (inf when none).
        duration_s, compute_time_s: from the trajectory.
        violations: one message per violated limit, e.g.
            ``"velocity joint 2: 3.1 > 2"``; empty when none.
        t: (K,) the evaluation grid, s.
        torque, torque_rate: (K, nq) on the grid.
        ee_deviation: (K,) on the grid, m.
        clearance_evaluations: how many times ``scene.min_distance`` was called.
    """

    method: str
    peak_velocity: np.ndarray
    peak_acceleration: np.ndarray
    peak_jerk: np.ndarray
    peak_torque: np.ndarray
    peak_torque_rate: np.ndarray
    ee_deviation_max_m: float
    ee_deviation_rms_m: float
    min_clearance_m: float
    min_clearance_time_s: float
    duration_s: float
    compute_time_s: float
    violations: tuple[str, ...]
    t: np.ndarray
    torque: np.ndarray
    torque_rate: np.ndarray
    ee_deviation: np.ndarray
    clearance_evaluations: int
    min_clearance_bound_m: float = math.nan
    sensed_clearance_m: float = math.inf

    @property
    def limits_violated(self) -> bool:
        return len(self.violations) > 0

    @property
    def collides(self) -> bool:
        """The true clearance may be negative somewhere: its certified bound (or, without one, the grid
        minimum) is below 0."""
        bound = self.min_clearance_bound_m if math.isfinite(self.min_clearance_bound_m) else self.min_clearance_m
        return bool(bound < 0)

    def as_row(self, scenario: str) -> dict:
        """The comparison-table row: plain floats/bools/strings, JSON serialisable."""
        return {
            "scenario": str(scenario),
            "method": str(self.method),
            "peak_velocity": float(np.max(self.peak_velocity)),
            "peak_acceleration": float(np.max(self.peak_acceleration)),
            "peak_jerk": float(np.max(self.peak_jerk)),
            "peak_torque": float(np.max(self.peak_torque)),
            "peak_torque_rate": float(np.max(self.peak_torque_rate)),
            "ee_deviation_max_m": float(self.ee_deviation_max_m),
            "ee_deviation_rms_m": float(self.ee_deviation_rms_m),
            "min_clearance_m": float(self.min_clearance_m),
            "min_clearance_bound_m": float(self.min_clearance_bound_m),
            "sensed_clearance_m": float(self.sensed_clearance_m),
            "duration_s": float(self.duration_s),
            "compute_time_s": float(self.compute_time_s),
            "limits_violated": bool(self.limits_violated),
            "collides": bool(self.collides),
        }


def torques(model: pin.Model, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, qddd: np.ndarray,
            data: pin.Data | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(tau, dtau/dt)``, each (K, nv), by RNEA and its derivatives (module docstring)."""
    data = data if data is not None else model.createData()
    k, nv = qd.shape
    tau = np.empty((k, nv))
    rate = np.empty((k, nv))
    lower = np.tril_indices(nv, -1)
    for i in range(k):
        pin.computeRNEADerivatives(model, data, q[i], qd[i], qdd[i])
        tau[i] = data.tau
        m = data.M  # a view of the data's M: computeRNEADerivatives fills its upper triangle, we mirror it
        m[lower] = m.T[lower]
        rate[i] = data.dtau_dq @ qd[i] + data.dtau_dv @ qdd[i] + m @ qddd[i]
    return tau, rate


def tip_positions(arm, q: np.ndarray) -> np.ndarray:
    """World tip positions, (K, 3) m."""
    fid = arm.frame_id(arm.tip_frame)
    data = arm.model.createData()
    out = np.empty((len(q), 3))
    for i, qi in enumerate(q):
        pin.framesForwardKinematics(arm.model, data, qi)
        out[i] = data.oMf[fid].translation
    return out


def lever_arms(arm) -> np.ndarray | None:
    """Per velocity coordinate, an upper bound (m per rad, or 1 for prismatic) on the speed it gives any collision point.

    For revolute joint ``j``, a point of geometry ``g`` carried by joint
    ``i`` (downstream of ``j``) lies within ``sum |t(jointPlacement)|`` along
    the chain from ``j`` to ``i``, plus ``|t(g.placement)|`` and ``g``'s
    bounding radius, of the joint-``j`` origin, whatever the configuration
    (triangle inequality). Returns None for models this does not cover
    (multi-dof joints, or geometry attached to invalid joints).
    """
    model = arm.model
    if model.nq != model.nv:
        return None
    gm = arm.collision_model
    reach = np.zeros(model.njoints)  # max extent of geometry carried directly by joint i
    for go in gm.geometryObjects:
        i = int(go.parentJoint)
        if not 0 < i < model.njoints:
            return None
        geom = go.geometry
        geom.computeLocalAABB()
        r = float(np.linalg.norm(go.placement.translation)) + float(geom.aabb_radius)
        reach[i] = max(reach[i], r)
    lever = np.zeros(model.nv)
    for j in range(1, model.njoints):
        if model.joints[j].nv != 1:
            return None
        name = model.joints[j].shortname()
        if "Prismatic" in name or name.startswith("JointModelP"):
            lever[model.joints[j].idx_v] = 1.0
            continue
        best = 0.0
        for i in range(j, model.njoints):
            # walk from i up to j, summing placement offsets
            k, offset, ok = i, 0.0, False
            while k > 0:
                if k == j:
                    ok = True
                    break
                offset += float(np.linalg.norm(model.jointPlacements[k].translation))
                k = model.parents[k]
            if ok and reach[i] > 0:
                best = max(best, offset + reach[i])
        lever[model.joints[j].idx_v] = best
    return lever


def min_clearance(arm, scene: Scene, t: np.ndarray, q: np.ndarray, qd: np.ndarray,
                  *, stride: int = 16, floor_z: float | None = None, qdd: np.ndarray | None = None,
                  bound: bool = False) -> tuple:
    """Exact minimum of the true clearance ``d_k`` over all grid samples, with few evaluations.

    ``d_k`` is :func:`planner.world.truth.true_clearance` (the scorer's): ``scene.min_distance(arm, q_k)``
    and, given a floor ``floor_z`` (m), the floor plane's clearance (the chain points are collision points, so
    the bound below holds for it too).

    Coarse pass on every ``stride``-th sample (and the last); then every
    coarse interval ``[t_a, t_b]`` whose guaranteed lower bound

        min(d_a, d_b) - V (t_b - t_a) / 2,    V = max_k sum_j |qd_kj| lever_j

    (``V`` bounds the speed of every collision point, so bounds the rate of
    the distance) lies below the best value found is evaluated sample by
    sample. The result equals the brute-force minimum over the grid (up to
    the bound's validity between samples). Without a lever bound
    (:func:`lever_arms` returns None) every sample is evaluated.

    With ``bound=True`` (``qdd`` given, rad/s^2), also a certified lower bound of the clearance at every
    instant of ``[t_0, t_K]``, between the samples too. On an interval ``[t_a, t_b]`` every collision point
    moves at most at ``W = max(V_a, ..., V_b) + A (t_b - t_a) / 2`` (``V_k`` as above, ``A = max_k sum_j
    |qdd_kj| lever_j`` over the interval, the speed's growth between samples; jerk neglected), so the
    distance, 1-Lipschitz in the points, is at least ``(d_a + d_b - W (t_b - t_a)) / 2`` there; the bound is
    the smallest of these over the evaluated intervals and the coarse ones left out. NaN without a lever bound.

    Returns ``(min distance m, time of the minimum s, evaluations)``, and the bound (m) with ``bound=True``.
    """
    k = len(t)
    lever = lever_arms(arm)
    values = np.full(k, np.nan)

    def ev(idx: np.ndarray) -> None:
        for i in idx:
            if np.isnan(values[i]):
                values[i] = true_clearance(arm, q[i], scene, floor_z)

    if lever is None or k <= 2 * stride:
        ev(np.arange(k))
    else:
        coarse = np.unique(np.append(np.arange(0, k, stride), k - 1))
        ev(coarse)
        speed = np.abs(qd) @ lever  # (K,) bound on collision-point speed, m/s
        a, b = coarse[:-1], coarse[1:]
        vmax = np.array([speed[i : j + 1].max() for i, j in zip(a, b)])
        lower = np.minimum(values[a], values[b]) - vmax * (t[b] - t[a]) / 2
        best = np.nanmin(values)
        for idx in np.argsort(lower):
            if lower[idx] >= best:
                break
            ev(np.arange(a[idx] + 1, b[idx]))
            best = np.nanmin(values)
    i_min = int(np.nanargmin(values))
    out = (float(values[i_min]), float(t[i_min]), int(np.sum(~np.isnan(values))))
    if not bound:
        return out
    if lever is None or k < 2:
        return (*out, math.nan)
    speed = np.abs(qd) @ lever
    accel = np.abs(qdd) @ lever if qdd is not None else np.zeros(k)
    idx = np.flatnonzero(~np.isnan(values))  # consecutive evaluated samples bound the interval between them
    a, b = idx[:-1], idx[1:]
    vmax = np.array([speed[i : j + 1].max() for i, j in zip(a, b)])
    amax = np.array([accel[i : j + 1].max() for i, j in zip(a, b)])
    dt = t[b] - t[a]
    w = vmax + amax * dt / 2
    return (*out, float(np.min((values[a] + values[b] - w * dt) / 2)))


def _sphere_clearances(arm, q: np.ndarray, sph: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Per configuration of ``q`` (K, nq), ``min_l,s dist(c_s, link_l) - rho_s - r_link`` (m): (K,)."""
    out = np.empty(len(q))
    for i in range(0, len(q), chunk):
        out[i : i + chunk] = chains_sphere_clearance(np.array([arm.chain_points(qi) for qi in q[i : i + chunk]]), sph)
    return out - float(arm.link_radius)


def sensed_clearance(arm, q: np.ndarray, spheres: np.ndarray, *, t: np.ndarray | None = None,
                     qd: np.ndarray | None = None, stride: int = 16) -> float:
    """Smallest clearance (m) of the links over the configurations ``q`` (K, nq) to the spheres ``(c, rho)``
    (S, 4): ``min_k,l,s dist(c_s, link_l(q_k)) - rho_s - r_link``; inf without spheres. With the samples' times
    ``t`` (s) and velocities ``qd`` (rad/s), as :func:`min_clearance`: every ``stride``-th sample first, then
    only the intervals whose lever bound may hold a smaller value (the same minimum, fewer evaluations)."""
    sph = np.asarray(spheres, float).reshape(-1, 4)
    if not len(sph) or not len(q):
        return math.inf
    lever = lever_arms(arm) if t is not None and qd is not None else None
    k = len(q)
    if lever is None or k <= 2 * stride:
        return float(np.min(_sphere_clearances(arm, q, sph)))
    coarse = np.unique(np.append(np.arange(0, k, stride), k - 1))
    values = np.full(k, np.nan)
    values[coarse] = _sphere_clearances(arm, q[coarse], sph)
    speed = np.abs(qd) @ lever
    a, b = coarse[:-1], coarse[1:]
    vmax = np.array([speed[i : j + 1].max() for i, j in zip(a, b)])
    lower = np.minimum(values[a], values[b]) - vmax * (t[b] - t[a]) / 2
    best = float(np.nanmin(values))
    for idx in np.argsort(lower):
        if lower[idx] >= best:
            break
        inner = np.arange(a[idx] + 1, b[idx])
        if len(inner):
            values[inner] = _sphere_clearances(arm, q[inner], sph)
            best = float(np.nanmin(values))
    return best


def evaluate(traj: Trajectory, arm, path: TaskPath, scene: Scene, *, grid_dt: float = 1e-3,
             floor_z: float | None = None, sensed: np.ndarray | None = None) -> TrajectoryMetrics:
    """All metrics of ``traj`` after resampling it on the ``grid_dt`` grid (see module docstring); the clearance
    includes the floor plane ``z = floor_z`` (m) when one is given (:func:`min_clearance`, with its certified
    bound between the samples); ``sensed``: the spheres ``(c, rho)`` (S, 4) the planner sensed, for
    ``sensed_clearance_m`` (:func:`sensed_clearance`)."""
    if traj.nq != arm.model.nq or arm.model.nq != arm.model.nv:
        raise InvalidSetting(f"trajectory has {traj.nq} joints, arm {arm.name} has nq={arm.model.nq}, nv={arm.model.nv}")
    grid = time_grid(float(traj.t[0]), float(traj.t[-1]), grid_dt)
    fine = traj.resample(times=grid)
    tau, rate = torques(arm.model, fine.q, fine.qd, fine.qdd, fine.qddd)
    dev = np.asarray(path.deviation(tip_positions(arm, fine.q)), dtype=float)
    clear, t_clear, n_eval, clear_bound = min_clearance(arm, scene, fine.t, fine.q, fine.qd, floor_z=floor_z,
                                                        qdd=fine.qdd, bound=True)
    return TrajectoryMetrics(
        method=traj.method,
        peak_velocity=np.max(np.abs(fine.qd), axis=0),
        peak_acceleration=np.max(np.abs(fine.qdd), axis=0),
        peak_jerk=np.max(np.abs(fine.qddd), axis=0),
        peak_torque=np.max(np.abs(tau), axis=0),
        peak_torque_rate=np.max(np.abs(rate), axis=0),
        ee_deviation_max_m=float(np.max(dev)),
        ee_deviation_rms_m=float(np.sqrt(np.mean(dev**2))),
        min_clearance_m=clear,
        min_clearance_time_s=t_clear,
        duration_s=traj.duration,
        compute_time_s=traj.compute_time_s,
        violations=tuple(limit_violations(fine, arm.limits, tau)),
        t=fine.t,
        torque=tau,
        torque_rate=rate,
        ee_deviation=dev,
        clearance_evaluations=n_eval,
        min_clearance_bound_m=clear_bound,
        sensed_clearance_m=(sensed_clearance(arm, fine.q, sensed, t=fine.t, qd=fine.qd) if sensed is not None
                            else math.inf),
    )


def latency_summary(seconds, quantiles: tuple[float, ...] = (50.0, 99.0)) -> dict:
    """``{"median", "p99", ..., "max"}`` in ms of the finite values of ``seconds`` (s): the percentiles
    ``quantiles`` (50 is named ``median``, 99.9 ``p99.9``; linear interpolation) and the maximum; every value
    ``nan`` when there is none."""
    x = np.asarray(seconds, float).ravel()
    x = x[np.isfinite(x)] * 1e3
    out = {}
    for p in quantiles:
        key = "median" if p == 50.0 else f"p{p:g}"
        out[key] = float(np.percentile(x, p)) if x.size else float("nan")
    out["max"] = float(np.max(x)) if x.size else float("nan")
    return out


def deadline_missed(late, overrun, step_s, dt: float) -> np.ndarray:
    """Which steps missed their deadline: those whose command came after the next period boundary (``late``),
    but for those the simulated world made start late (``overrun``: the harness's) unless the step itself took
    longer than the period ``dt`` (s; ``step_s``, s, NaN where no step ran): such a step would have missed it from
    an on-time start too."""
    late = np.asarray(late, bool)
    overrun = np.zeros_like(late) if overrun is None else np.asarray(overrun, bool)
    with np.errstate(invalid="ignore"):
        slow = np.asarray(step_s, float) > dt
    return late & (~overrun | slow)


def realtime_metrics(run) -> dict:
    """How a closed-loop run (:class:`planner.runs.closed_loop.ClosedLoopRun`) kept its clock; times in ms.

    * ``clock``: ``"wall"`` or ``"lockstep"``; ``scheduling``: the wall-clock loop's scheduling class, ``"fifo"``
      (real-time) or ``"normal"`` (``"none"`` in lock-step);
    * ``deadline_misses``: steps whose command came after the next period boundary ``t_k + dt`` (wall clock:
      measured, but for the steps the simulated world made start late and that took less than a period
      themselves; lock-step: steps whose wall time exceeded ``dt``, the deadline they would have missed;
      :func:`deadline_missed`); ``simulator_overruns``: boundaries at which the simulation of
      the world up to them (the plant, the echoes: computed in the slack before each boundary) was not done in
      time (wall clock; the harness, not the controller, fell behind the clock there);
      ``skipped_periods``: boundaries at which no step ran (a late step was still computing; wall clock only);
      ``steps``: steps that ran;
    * ``step_time_ms``: the fast step's wall time (``Command.compute_s``) over the steps: ``median``, ``p99``,
      ``p99.9``, ``max``;
    * ``planner_latency_ms``: every planner answer's request-to-arrival time: ``median``, ``p99``, ``max``;
    * ``planner_requests``, ``adopted_answers``, ``stale_answers``, ``rejected_answers``: the planner's answers;
      ``deferred_answers``: those a busy step left to a later one before their due time; ``retreats``: the
      fast loop's own retreats while the planner was late (:mod:`planner.planning.retreat`);
    * ``scheduler_jitter_ms``: how late the real-time scheduler woke for a step (``median``, ``p99``, ``max``;
      ``nan`` in lock-step, where there is no scheduler).
    """
    stepped = np.asarray(run.stepped, bool)
    step_s = np.asarray(run.step_s, float)[stepped]
    late = np.asarray(run.late, bool)
    overrun = getattr(run, "overrun", None)
    overrun = np.zeros_like(late) if overrun is None else np.asarray(overrun, bool)
    t = np.asarray(getattr(run, "t", ()), float)
    period = float(t[1] - t[0]) if len(t) > 1 else math.inf
    return {
        "clock": str(run.clock),
        "scheduling": str(getattr(run, "scheduling", "none")),
        "deadline_misses": int(np.sum(deadline_missed(late, overrun, run.step_s, period))),
        "simulator_overruns": int(np.sum(overrun)),
        "skipped_periods": int(np.sum(~stepped)),
        "steps": int(np.sum(stepped)),
        "step_time_ms": latency_summary(step_s, (50.0, 99.0, 99.9)),
        "planner_latency_ms": latency_summary(run.planner_latency_s),
        "planner_requests": int(run.planner_requests),
        "adopted_answers": int(run.adopted_answers),
        "stale_answers": int(run.stale_answers),
        "rejected_answers": int(run.rejected_answers),
        "deferred_answers": int(getattr(run, "deferred_answers", 0)),
        "retreats": int(getattr(run, "retreats", 0)),
        "scheduler_jitter_ms": latency_summary(run.jitter_s),
    }


def plant_metrics(run) -> dict:
    """What the arm did beside what it was told, over a closed-loop run
    (:class:`planner.runs.closed_loop.ClosedLoopRun`; :mod:`planner.world.plant`):

    * ``plant``: ``"perfect"`` or the plant's name (``"mujoco"``);
    * ``tracking_error_rad``: ``max_j |q_j - q_ref_j|`` at the period boundaries: ``median``, ``p99``, ``max``
      (rad; 0 with perfect tracking);
    * ``plant_contact_periods``: boundaries at which the plant itself reported an arm-to-world contact (MuJoCo's
      collision check, independent of the scorer's coal distances), and ``plant_max_penetration_m`` (m).
    """
    err = np.asarray(run.tracking_error, float)
    finite = err[np.isfinite(err)]
    summary = {k: float(np.percentile(finite, p)) if finite.size else math.nan
               for k, p in (("median", 50.0), ("p99", 99.0), ("max", 100.0))}
    contacts = np.asarray(run.plant_contacts, int)
    depth = np.asarray(run.plant_penetration, float)
    return {"plant": str(run.plant), "tracking_error_rad": summary,
            "plant_contact_periods": int(np.sum(contacts > 0)),
            "plant_max_penetration_m": float(np.max(depth)) if depth.size else 0.0}
