"""A Ruckig trajectory's profiles as one array, sampled in compiled code (the fast loop's check samples many).

Ruckig (community edition, one section: no intermediate waypoints) gives every degree of freedom ``j`` a
*profile*: an optional two-phase brake of duration ``b_j`` (a start outside the limits brought back inside),
then seven phases of constant jerk ``j_k`` with durations ``t_k`` and the position, velocity and acceleration
``p_k, v_k, a_k`` at the start of each (and at the end, ``k = 7``). At the trajectory's time ``tau`` (s) the
state of the degree of freedom is the constant-jerk integral from the start of the phase ``tau`` falls in,

    p = p_k + d (v_k + d (a_k / 2 + d j_k / 6)),    v = v_k + d (a_k + d j_k / 2),    a = a_k + d j_k,

``d = tau - T_{k-1}`` (``T`` the cumulative phase ends after the brake; the phase is the first whose end is
after ``tau``); past the last phase the state goes on at its final acceleration (``j = 0``), as Ruckig's
``Trajectory.at_time`` extrapolates. :class:`ProfileTable` holds the numbers of every degree of freedom in one
``(n, 49)`` array, read once from the trajectory; :func:`table_states` samples it at many times in one compiled
pass. ``tests/test_profile_table.py`` checks it against ``at_time`` (1e-9) on random trajectories,
braking starts among them.

Reading the table costs as much as many ``at_time`` calls (pybind11 builds a Python list per array of every degree of
freedom), so the fast loop does not read it: the courier of a process worker does, as an answer arrives
(:class:`planner.planning.controller.FollowedTrajectory` ``table``); trajectories made in the fast loop are
sampled with ``at_time``.
"""

from __future__ import annotations

from itertools import accumulate

import numpy as np
import ruckig

from planner.core.jit import jit

#: columns of a table row: brake duration; brake phase durations (2), jerks, accelerations, velocities,
#: positions (2 each); cumulative phase ends (7), jerks (7); accelerations, velocities, positions (8 each)
_BD, _BT, _BJ, _BA, _BV, _BP = 0, 1, 3, 5, 7, 9
_TS, _J, _A, _V, _P = 11, 18, 25, 33, 41
COLUMNS = 49
_NO_BRAKE = [0.0] * _TS


class ProfileTable:
    """The profiles of a one-section Ruckig trajectory (module docstring).

    Attributes:
        rows: (n, 49) float array, one row per degree of freedom.
        duration: the trajectory's duration, s.
    """

    __slots__ = ("rows", "duration")

    def __init__(self, rows: np.ndarray, duration: float):
        self.rows, self.duration = rows, float(duration)

    @classmethod
    def of(cls, traj: ruckig.Trajectory) -> ProfileTable | None:
        """The table of ``traj``, or None when it has more than one section or a profile this table does not
        hold (an acceleration pre-phase): sample those with ``at_time``."""
        sections = traj.profiles
        if len(sections) != 1:
            return None
        rows = []
        for pr in sections[0]:
            if pr.accel.duration > 0.0:
                return None
            b = pr.brake
            bd = b.duration
            head = [bd, *b.t, *b.j, *b.a, *b.v, *b.p] if bd > 0.0 else _NO_BRAKE
            rows.append(head + list(accumulate(pr.t)) + pr.j + pr.a + pr.v + pr.p)
        rows = np.array(rows, dtype=float).reshape(len(rows), COLUMNS)
        return cls(rows, traj.duration)

    def at(self, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration (each (n,)) at the trajectory's time ``tau`` (s, clipped at 0)."""
        n = len(self.rows)
        q, v, a = np.empty(n), np.empty(n), np.empty(n)
        table_state3(self.rows, float(tau), q, v, a)
        return q, v, a

    def states(self, times) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities (each (len(times), n)) at the trajectory's times ``times`` (s, clipped at 0)."""
        times = np.ascontiguousarray(times, dtype=float)
        Q, V = np.empty((len(times), len(self.rows))), np.empty((len(times), len(self.rows)))
        table_states(self.rows, times, Q, V)
        return Q, V


@jit
def _dof_phase(row, tau):  # pragma: no cover - numba
    """The phase of one degree of freedom (its table ``row``) that the trajectory's time ``tau`` (s) falls in:
    ``(p_k, v_k, a_k, j_k, d)``, its start state, its jerk and the time since its start (past the last phase,
    the end state with no jerk)."""
    bd = row[_BD]
    if bd > 0.0:
        if tau < bd:
            k = 0 if tau < row[_BT] else 1
            d = tau - row[_BT] if k == 1 else tau
            return row[_BP + k], row[_BV + k], row[_BA + k], row[_BJ + k], d
        tau -= bd
    if tau >= row[_TS + 6]:
        return row[_P + 7], row[_V + 7], row[_A + 7], 0.0, tau - row[_TS + 6]
    k = 0
    while row[_TS + k] <= tau:
        k += 1
    d = tau - row[_TS + k - 1] if k > 0 else tau
    return row[_P + k], row[_V + k], row[_A + k], row[_J + k], d


@jit
def _dof_state(row, tau):  # pragma: no cover - numba
    """Position and velocity of one degree of freedom at the trajectory's time ``tau`` (s): the constant-jerk
    integral over its phase (module docstring)."""
    p0, v0, a0, j, d = _dof_phase(row, tau)
    return p0 + d * (v0 + d * (a0 / 2 + d * j / 6)), v0 + d * (a0 + d * j / 2)


@jit
def table_state(rows, tau, q, v):  # pragma: no cover - numba
    """The state of every degree of freedom at the trajectory's time ``tau`` (s, clipped at 0) into ``q``, ``v``."""
    tau = max(0.0, tau)
    for i in range(rows.shape[0]):
        q[i], v[i] = _dof_state(rows[i], tau)


@jit
def table_state3(rows, tau, q, v, a):  # pragma: no cover - numba
    """:func:`table_state` with the accelerations into ``a`` too."""
    tau = max(0.0, tau)
    for i in range(rows.shape[0]):
        p0, v0, a0, j, d = _dof_phase(rows[i], tau)
        q[i] = p0 + d * (v0 + d * (a0 / 2 + d * j / 6))
        v[i] = v0 + d * (a0 + d * j / 2)
        a[i] = a0 + d * j


@jit
def table_states(rows, times, Q, V):  # pragma: no cover - numba
    """:func:`table_state` at every time of ``times`` into the rows of ``Q``, ``V``."""
    for s in range(times.shape[0]):
        table_state(rows, times[s], Q[s], V[s])


@jit
def chain_state(starts, tables, t, q, v):  # pragma: no cover - numba
    """The state at the absolute time ``t`` (s) of a spliced trajectory: ``tables[i]`` from ``starts[i]`` on,
    newest first (the last holds before every start, clipped at its own), into ``q``, ``v``."""
    i = 0
    while i < starts.shape[0] - 1 and t < starts[i]:
        i += 1
    table_state(tables[i], t - starts[i], q, v)


__all__ = ["COLUMNS", "ProfileTable", "chain_state", "table_state", "table_state3", "table_states"]
