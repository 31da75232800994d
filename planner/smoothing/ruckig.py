"""``ruckig``: Ruckig tracks the IK waypoint stream online within velocity, acceleration and jerk limits.

Control loop (cycle ``dt_sample``, s). The arm starts at rest at the first
waypoint. The stream is first simplified into *keyframes*
(:func:`keyframes`: waypoints that linear interpolation in time reproduces
within ``keyframe_tol`` are skipped, the waypoints on both sides of a region
transition are kept, and keyframes are at most ``keyframe_span`` s apart;
the tracker looks that far ahead in the waypoint buffer). At the cycle that
starts at time ``tau`` (relative to the first waypoint's time) the target is
the next keyframe ``i`` due, the first with ``t_i - t_0 > tau`` (the last
waypoint once ``tau`` has passed its time), with

* target position ``q_i``;
* target velocity ``v_i``: the waypoint stream's velocity, estimated by
  finite differences of the waypoints *within the region of waypoint i*
  (central inside a region, one-sided at a region boundary, so that the
  jump across a transition is not mistaken for a velocity; zero for a
  one-waypoint region), clipped to ``+-v_max``; zero at the last waypoint;
* target acceleration zero;
* minimum duration ``t_i - t_0 - tau``, set once when ``i`` becomes the
  target: Ruckig may not arrive earlier than the nominal stream (it arrives
  later when the limits demand it, e.g. behind a joint jump, and catches up
  afterwards).

The input changes only when a new keyframe becomes the target; in between
Ruckig follows the trajectory it computed. Re-planning every cycle, or to
every waypoint of a dense stream, makes a time-optimal generator answer each
small correction with jerk pulses at the limit (chatter); the keyframes
avoid it (``tests/smoothing/test_smoothing_methods.py`` shows both).

Ruckig (community edition, time synchronisation by default; a cycle whose
synchronised solution fails is recomputed without synchronisation, counted
in ``info["fallback_cycles"]``) computes a
jerk-limited trajectory from the current state to that target and returns
the state one cycle later; that state is fed back (``pass_to_input``) and
the loop repeats until the last waypoint is the target and Ruckig reports
``Finished``. Between two cycles the motion is one piece of a Ruckig
trajectory, so every recorded state satisfies the velocity and
acceleration limits, and the acceleration changes by at most
``j_max dt_sample`` per cycle.

Output: ``q, qd, qdd`` are Ruckig's own ``new_position``,
``new_velocity``, ``new_acceleration`` at ``t = k dt_sample``; the jerk is
the forward difference ``qddd[k] = (qdd[k+1] - qdd[k]) / dt_sample`` (the
mean jerk over the cycle, hence bounded by ``j_max``), zero at the final
sample (the arm is at rest). The result is checked: every sample within the
velocity, acceleration and jerk limits to a relative ``1e-9``, and the
final state equal to the last waypoint at rest to ``END_TOL`` (1e-7;
Ruckig itself lands within about 2e-9 rad).
"""

from __future__ import annotations

import time

import numpy as np
import ruckig  # the Ruckig package (absolute import; this module is planner.smoothing.ruckig)

from planner.smoothing.raw import check_inputs, reject_options
from planner.model.trajectory import Trajectory, Waypoints
from robots.arm import JointLimits
from planner.core.errors import InvalidSetting, SolverError

#: relative tolerance of the final limit check
LIMIT_RTOL = 1e-9
#: final state vs the last waypoint (rad, rad/s): Ruckig lands on its target to
#: about 1e-9 rad (its own numerical precision), so 1e-7 leaves a margin
END_TOL = 1e-7

_SYNC = {
    "time": ruckig.Synchronization.Time,
    "phase": ruckig.Synchronization.Phase,
    "time_if_necessary": ruckig.Synchronization.TimeIfNecessary,
    "none": ruckig.Synchronization.No,
}


def stream_velocity(waypoints: Waypoints) -> np.ndarray:
    """Region-aware finite-difference velocity of the waypoint stream, (M, nq) rad/s.

    Inside a run of equal region labels: central differences; at the first
    or last waypoint of a run: the one-sided difference within the run; a
    run of one waypoint: zero.
    """
    q, t, r = waypoints.q, waypoints.t, waypoints.region
    m = waypoints.n
    v = np.zeros_like(q)
    same_prev = np.zeros(m, dtype=bool)
    same_next = np.zeros(m, dtype=bool)
    same_prev[1:] = r[1:] == r[:-1]
    same_next[:-1] = r[:-1] == r[1:]
    i = np.arange(m)
    lo = np.where(same_prev, i - 1, i)
    hi = np.where(same_next, i + 1, i)
    ok = hi > lo
    v[ok] = (q[hi[ok]] - q[lo[ok]]) / (t[hi[ok]] - t[lo[ok]])[:, None]
    return v


def keyframes(waypoints: Waypoints, tol: float, max_span: float = np.inf) -> np.ndarray:
    """Indices of the waypoints Ruckig is sent to: the stream simplified within ``tol`` rad.

    Greedy from the first waypoint: the next keyframe is the farthest
    waypoint ``b`` such that every waypoint between the current keyframe
    ``a`` and ``b`` lies within ``tol`` (rad, every joint) of the linear
    interpolation in time between ``q_a`` and ``q_b``, and no region
    boundary lies strictly inside ``(a, b)`` (the waypoints on either side
    of a transition are always keyframes), and ``t_b - t_a <= max_span``
    (s; so that an arm lagging behind a jump is sent back onto the stream
    soon, rather than at the end of a long segment). ``tol = 0`` keeps
    every waypoint.
    """
    q, t, r = waypoints.q, waypoints.t, waypoints.region
    last = waypoints.n - 1
    if tol <= 0:
        return np.arange(waypoints.n)
    keys = [0]
    a = 0
    while a < last:
        b = a + 1
        while b < last and r[b + 1] == r[a] and r[b] == r[a] and t[b + 1] - t[a] <= max_span + 1e-12:
            c = b + 1
            w = (t[a + 1 : c] - t[a]) / (t[c] - t[a])
            interp = q[a] + w[:, None] * (q[c] - q[a])
            if np.max(np.abs(interp - q[a + 1 : c])) > tol:
                break
            b = c
        keys.append(b)
        a = b
    return np.array(keys)


def smooth(
    waypoints: Waypoints,
    limits: JointLimits,
    *,
    dt_sample: float = 1e-3,
    synchronization: str = "time",
    max_duration_factor: float = 20.0,
    keyframe_tol: float = 1e-3,
    keyframe_span: float = 0.5,
    **options,
) -> Trajectory:
    """Track the waypoint stream with Ruckig (see module docstring).

    Args:
        dt_sample: the control cycle, s.
        synchronization: ``"time"`` (default), ``"phase"``,
            ``"time_if_necessary"`` or ``"none"``.
        max_duration_factor: give up (RuntimeError) when the motion lasts
            longer than this multiple of the nominal duration plus 10 s.
        keyframe_tol: simplification tolerance of the stream, rad (see
            :func:`keyframes`; 0 sends every waypoint).
        keyframe_span: longest time between two keyframes, s.

    ``info``: ``cycles``, ``nominal_duration_s``, ``added_time_s``,
    ``max_lag_rad`` (largest distance of a joint from the nominal stream's
    current target), ``fallback_cycles`` (cycles where the chosen
    synchronisation failed and ``"none"`` was used).
    """
    check_inputs(waypoints, limits, dt_sample)
    reject_options("ruckig", options)
    if synchronization not in _SYNC:
        raise InvalidSetting(f"synchronization must be one of {sorted(_SYNC)}, got {synchronization!r}")
    start = time.perf_counter()
    n = waypoints.nq
    q_wp = waypoints.q
    t_rel = waypoints.t - waypoints.t[0]
    vmax = np.asarray(limits.velocity, dtype=float)
    amax = np.asarray(limits.acceleration, dtype=float)
    jmax = np.asarray(limits.jerk, dtype=float)
    v_target = np.clip(stream_velocity(waypoints), -vmax, vmax)
    v_target[-1] = 0.0

    otg = ruckig.Ruckig(n, dt_sample)
    inp = ruckig.InputParameter(n)
    out = ruckig.OutputParameter(n)
    inp.current_position = q_wp[0].tolist()
    inp.current_velocity = [0.0] * n
    inp.current_acceleration = [0.0] * n
    inp.target_acceleration = [0.0] * n
    inp.max_velocity = vmax.tolist()
    inp.max_acceleration = amax.tolist()
    inp.max_jerk = jmax.tolist()
    inp.synchronization = _SYNC[synchronization]

    max_cycles = int(np.ceil((max_duration_factor * t_rel[-1] + 10.0) / dt_sample))
    pos = [q_wp[0].copy()]
    vel = [np.zeros(n)]
    acc = [np.zeros(n)]
    last = waypoints.n - 1
    fallback_cycles = 0
    max_lag = 0.0
    finished = False
    target_index = -1
    keys = keyframes(waypoints, keyframe_tol, keyframe_span)
    t_key = t_rel[keys]
    for k in range(max_cycles):
        tau = k * dt_sample
        j = int(np.searchsorted(t_key, tau + 1e-12 * max(1.0, tau), side="right"))
        i = int(keys[min(j, len(keys) - 1)])
        if i != target_index:
            # a new waypoint becomes the target: plan to it once; until the next one is due, Ruckig
            # follows that plan (re-setting the remaining duration every cycle would make it
            # re-plan every cycle, with bang-bang jerk pulses at the limit)
            target_index = i
            inp.target_position = q_wp[i].tolist()
            inp.target_velocity = v_target[i].tolist()
            inp.minimum_duration = max(float(t_rel[i] - tau), 0.0)
        result = _update(otg, inp, out)
        if result not in (ruckig.Result.Working, ruckig.Result.Finished) and synchronization != "none":
            inp.synchronization = ruckig.Synchronization.No
            result = _update(otg, inp, out)
            inp.synchronization = _SYNC[synchronization]
            fallback_cycles += 1
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            raise SolverError(f"ruckig: update failed at t = {tau:.6f} s with {result}")
        pos.append(np.array(out.new_position))
        vel.append(np.array(out.new_velocity))
        acc.append(np.array(out.new_acceleration))
        max_lag = max(max_lag, float(np.max(np.abs(pos[-1] - q_wp[i]))))
        out.pass_to_input(inp)
        if i == last and result == ruckig.Result.Finished:
            finished = True
            break
    if not finished:
        raise SolverError(f"ruckig: not finished after {max_cycles} cycles ({max_cycles * dt_sample:.3f} s)")
    q = np.array(pos)
    qd = np.array(vel)
    qdd = np.array(acc)
    qddd = np.zeros_like(qdd)
    qddd[:-1] = np.diff(qdd, axis=0) / dt_sample
    elapsed = time.perf_counter() - start

    t = waypoints.t[0] + dt_sample * np.arange(len(q))
    _verify(q, qd, qdd, qddd, q_wp[-1], vmax, amax, jmax)
    info = {
        "cycles": len(q) - 1,
        "nominal_duration_s": float(t_rel[-1]),
        "added_time_s": float(t[-1] - waypoints.t[-1]),
        "max_lag_rad": max_lag,
        "fallback_cycles": fallback_cycles,
        "synchronization": synchronization,
        "keyframes": len(keys),
    }
    return Trajectory(t=t, q=q, qd=qd, qdd=qdd, qddd=qddd, method="ruckig", compute_time_s=elapsed, info=info)


def _update(otg, inp, out):
    try:
        return otg.update(inp, out)
    except (RuntimeError, ruckig.RuckigError) as exc:  # errors may be raised instead of returned
        return exc


def _verify(q, qd, qdd, qddd, q_end, vmax, amax, jmax) -> None:
    for name, x, lim in (("velocity", qd, vmax), ("acceleration", qdd, amax), ("jerk", qddd, jmax)):
        ratio = np.max(np.abs(x) / lim)
        if ratio > 1 + LIMIT_RTOL:
            raise SolverError(f"ruckig: sampled {name} reaches {ratio:.12g} x its limit")
    if np.max(np.abs(q[-1] - q_end)) > END_TOL or np.max(np.abs(qd[-1])) > END_TOL:
        raise SolverError("ruckig: did not finish at rest at the last waypoint")
