"""The fast loop's check of the trajectory it follows, over its reaction horizon, at a bounded cost.

At time ``t`` (s), with the followed trajectory's velocity ``v`` (rad/s), the **reaction horizon** is

    H = T_stop(v) + n_extra * period,    T_stop(v) = max_j (|v_j| / a_j + a_j / j_j)

(:meth:`planner.planning.settings.ControlLimits.stopping`: an upper bound of the jerk-limited braking time) plus
``n_extra = 3`` control periods (the step that sees a hazard, the step that brakes, one for rounding). The
trajectory is sampled at ``t`` and at the absolute times ``k delta`` inside ``(t, t + H]``, where

    delta = SEGMENT_RESOLUTION max_step / max_j v_max_j

so that no joint (none faster than its velocity limit) moves more than ``max_step / 4`` between two samples, the
planner's safe-segment rule (:func:`planner.planning.rules.segment_samples`). The count is bounded by
``ceil(H_max / delta) + 2`` with ``H_max = T_stop(v_max) + n_extra period`` (25 for the default arms: 0.28 s at
12.5 ms), whatever the planner does. The samples sit on an absolute grid, so a step reuses the poses of the
previous step's samples (same trajectory version) and samples the trajectory only at the newly entered ones;
then one compiled pass (:func:`_check_kernel`) computes every sample's chain points, known-geometry clearance
and sensed clearance (the spheres that can be within ``margin`` of the samples' bounding box), the joint limits
and which pairs of samples need refining (below).

The check (:meth:`HorizonCheck.check`) passes when every sample keeps :meth:`planner.planning.rules.Rules.segment_need`
(``transit_margin`` from the sensed model and from the known geometry, or no closer than now) and stays within
the joint limits, and the clearance is certified between the samples too.

**Between the samples.** Between two samples ``h`` s apart at ``q_a`` and ``q_b`` no point of the links moves
more than ``D = sum_j lever_j (|q_b,j - q_a,j| + a_j h^2 / 2)`` (m; ``a_j`` the acceleration limit bounds how far
a joint can go beyond its net motion and come back, the levers are the chain's,
:func:`planner.model.sweep.chain_levers`), so each clearance is at least ``(c_a + c_b - D) / 2`` there. The
samples' joint velocities ``v_a``, ``v_b`` give a second bound: ``tau`` s after the first sample no point has
moved more than ``A(tau) = sum_j lever_j (|v_a,j| tau + a_j tau^2 / 2)``, and likewise ``B`` before the second,
so the clearance is at least ``min_tau max(c_a - A(tau), c_b - B(h - tau))`` (:func:`_pair_lower`; the larger of
the two is used). Near an obstacle, where the bound matters, the second halves the acceleration's share (the
arm seldom turns a joint round between two samples): on ``benchmarks/control_cycle.py``'s column the arm went
past the column at N = 4 and 16 with no brake, where with the first bound alone the check refused the evasions
it was given and the arm froze beside it. A pair
whose bound falls below the need less :data:`~planner.planning.rules.SEGMENT_TOL` (2 mm) is split at its middle
time, every such pair at once, and the halves tested again, for at most :data:`REFINE_ROUNDS` rounds and
:data:`REFINE_BUDGET` added poses per check (the cost stays bounded): a pose below the need, or a pair still
uncertain when the budget is spent, fails the check (the arm brakes). Chain points come from the planar chain's closed form (:class:`PlanarChain`, checked against
Pinocchio at construction), the known-geometry clearance from the same formulas as
:meth:`planner.model.known.KnownGeometry.chain_clearance`, batched.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.core.errors import InvalidSetting
from planner.core.jit import jit
from planner.model.geometry import SEGMENT_SAMPLES
from planner.model.known import KnownGeometry
from planner.model.sweep import chain_levers
from planner.planning.profile_table import COLUMNS, chain_state, table_state3, table_states
from planner.planning.rules import CLOSER_SLACK, SEGMENT_RESOLUTION, SEGMENT_TOL
from planner.planning.settings import ControlLimits, PlannerSettings
from planner.sensing.model import SensedModel
from robots.arm import Arm

#: control periods added to the braking time in the reaction horizon
EXTRA_PERIODS = 3
#: the most poses one check adds between its samples, and in how many batched rounds (a bounded cost: the fast
#: loop's)
REFINE_BUDGET = 24
REFINE_ROUNDS = 4


class PlanarChain:
    """Chain points of the N-link arm (base yaw ``q0``, pitch joints ``q1..qN``) for many poses at once.

    With ``phi_i = q1 + .. + qi`` (rad, the pitch joints turn about the local y axis, so a positive angle lowers
    the link), ``x_i = sum_{l<=i} L_l cos(phi_l)`` and ``z_i = h - sum_{l<=i} L_l sin(phi_l)`` in the arm plane
    (m; ``h`` the shoulder height), and the world point ``(x_i cos q0, x_i sin q0, z_i)``. Row 0 is the shoulder,
    row N the tip, as :meth:`robots.arm.Arm.chain_points`; the constructor checks the two agree (1e-9 m).
    """

    def __init__(self, arm: Arm):
        if arm.link_lengths is None or arm.shoulder_height is None:
            raise InvalidSetting(f"{arm.name} is not an N-link planar chain")
        self.lengths = np.ascontiguousarray(arm.link_lengths, dtype=float)
        self.h = float(arm.shoulder_height)
        rng = np.random.default_rng(0)
        for _ in range(3):
            q = rng.uniform(-1.0, 1.0, arm.nq)
            if not np.allclose(self.points(q[None])[0], arm.chain_points(q), atol=1e-9, rtol=0):
                raise InvalidSetting(f"{arm.name}: the planar chain's closed form disagrees with Pinocchio")

    def points(self, Q: np.ndarray) -> np.ndarray:
        """Chain points (S, N+1, 3), m, of the poses ``Q`` (S, N+1), rad (one compiled pass)."""
        Q = np.ascontiguousarray(np.atleast_2d(Q), dtype=float)
        if Q.shape[1] != len(self.lengths) + 1:
            raise InvalidSetting(f"poses of {len(self.lengths) + 1} joint angles expected, got {Q.shape[1]}")
        P = np.empty((len(Q), len(self.lengths) + 1, 3))
        _planar_points(Q, self.lengths, self.h, P)
        return P


@jit
def _point_segment(cx, cy, cz, ax, ay, az, bx, by, bz):  # pragma: no cover - numba
    """Distance (m) of the point ``c`` to the segment ``[a, b]``, with the floating-point operations of
    :func:`planner.model.geometry.segment_distances` in their order, so the very same number (NumPy's
    ``einsum`` adds a 3-term dot product as ``(x0 y0 + x2 y2) + x1 y1``)."""
    abx, aby, abz = bx - ax, by - ay, bz - az
    den = max((abx * abx + abz * abz) + aby * aby, 1e-24)
    acx, acy, acz = cx - ax, cy - ay, cz - az
    t = ((acx * abx + acz * abz) + acy * aby) / den
    t = min(max(t, 0.0), 1.0)
    dx, dy, dz = acx - t * abx, acy - t * aby, acz - t * abz
    return math.sqrt((dx * dx + dz * dz) + dy * dy)


@jit
def _sampled_to_segment(P, first, f, ax, ay, az, bx, by, bz):  # pragma: no cover - numba
    """Smallest distance (m) to ``[a, b]`` of the points ``P[l] + f_k (P[l+1] - P[l])`` of the links from row
    ``first`` of the chain ``P`` (M, 3) on, ``f`` the sample fractions (``f[0] = 0``, ``f[-1] = 1``).

    The same number as measuring every sample, for less: the links' end samples first, their minimum an upper
    bound of the result; then a link is sampled only when its lower bound, the smaller of its end distances
    less half its length (the distance is 1-Lipschitz and every point of a link is within half its length of
    an end), is below the smallest distance so far (less 1e-12 m for rounding): a link that is not cannot
    lower the minimum."""
    best = math.inf
    last = f.shape[0] - 1
    for l in range(first, P.shape[0] - 1):
        for k in (0, last):
            fk = f[k]
            px = P[l, 0] + fk * (P[l + 1, 0] - P[l, 0])
            py = P[l, 1] + fk * (P[l + 1, 1] - P[l, 1])
            pz = P[l, 2] + fk * (P[l + 1, 2] - P[l, 2])
            best = min(best, _point_segment(px, py, pz, ax, ay, az, bx, by, bz))
    for l in range(first, P.shape[0] - 1):
        ex, ey, ez = P[l + 1, 0] - P[l, 0], P[l + 1, 1] - P[l, 1], P[l + 1, 2] - P[l, 2]
        d0 = _point_segment(P[l, 0], P[l, 1], P[l, 2], ax, ay, az, bx, by, bz)
        d1 = _point_segment(P[l, 0] + f[last] * ex, P[l, 1] + f[last] * ey, P[l, 2] + f[last] * ez,
                            ax, ay, az, bx, by, bz)
        if min(d0, d1) - 0.5 * math.sqrt(ex * ex + ey * ey + ez * ez) - 1e-12 >= best:
            continue
        for k in range(1, last):
            fk = f[k]
            best = min(best, _point_segment(P[l, 0] + fk * ex, P[l, 1] + fk * ey, P[l, 2] + fk * ez,
                                            ax, ay, az, bx, by, bz))
    return best


@jit
def _known_one(Q, f, floor_z, has_floor, base, base_radius, caps, link_radius):  # pragma: no cover - numba
    """:meth:`KnownGeometry.min_clearance` (m) of one chain ``Q`` (M, 3); ``base`` (6,) the base segment (NaN:
    none), ``caps`` (7, K) the mapped capsules."""
    o = math.inf
    if has_floor:
        m = math.inf
        for i in range(1, Q.shape[0]):
            m = min(m, Q[i, 2])
        o = min(o, m - floor_z - link_radius)
    if not math.isnan(base[0]) and Q.shape[0] > 1:
        d = _point_segment(Q[1, 0], Q[1, 1], Q[1, 2], base[0], base[1], base[2], base[3], base[4], base[5])
        if Q.shape[0] > 2:
            d = min(d, _sampled_to_segment(Q, 1, f, base[0], base[1], base[2], base[3], base[4], base[5]))
        o = min(o, d - base_radius - link_radius)
    if Q.shape[0] > 1:
        for c in range(caps.shape[1]):
            d = _sampled_to_segment(Q, 0, f, caps[0, c], caps[1, c], caps[2, c], caps[3, c], caps[4, c],
                                    caps[5, c])
            o = min(o, d - caps[6, c] - link_radius)
    return o


@jit
def _known_kernel(P, f, floor_z, has_floor, base, base_radius, caps, link_radius, out):  # pragma: no cover
    """:func:`known_clearances` of the chains ``P`` (S, M, 3) into ``out`` (S,)."""
    for s in range(P.shape[0]):
        out[s] = _known_one(P[s], f, floor_z, has_floor, base, base_radius, caps, link_radius)


@jit
def _planar_points(Q, lengths, h, P):  # pragma: no cover - numba
    """:meth:`PlanarChain.points` of the poses ``Q`` (S, N+1) into ``P`` (S, N+1, 3), its sums in NumPy's
    ``cumsum`` order."""
    for s in range(Q.shape[0]):
        c0, s0 = math.cos(Q[s, 0]), math.sin(Q[s, 0])
        phi = 0.0
        x = 0.0
        dz = 0.0
        P[s, 0, 0], P[s, 0, 1], P[s, 0, 2] = 0.0 * c0, 0.0 * s0, h
        for i in range(lengths.shape[0]):
            phi += Q[s, i + 1]
            x += lengths[i] * math.cos(phi)
            dz += lengths[i] * math.sin(phi)
            P[s, i + 1, 0], P[s, i + 1, 1], P[s, i + 1, 2] = x * c0, x * s0, h - dz


@jit
def _pose_kernel(Q, lengths, h, f, floor_z, has_floor, base, base_radius, caps, link_radius, P, K):  # pragma: no cover
    """The chain points ``P`` (S, N+1, 3) and known clearances ``K`` (S,) of the poses ``Q`` (S, N+1) in one pass:
    :func:`_planar_points`, then :func:`_known_one` of every chain."""
    _planar_points(Q, lengths, h, P)
    for s in range(Q.shape[0]):
        K[s] = _known_one(P[s], f, floor_z, has_floor, base, base_radius, caps, link_radius)


_FRACTIONS = np.linspace(0.0, 1.0, SEGMENT_SAMPLES)
_NO_SPHERES, _NO_RADII = np.zeros((0, 3)), np.zeros(0)


def known_clearances(known: KnownGeometry, P: np.ndarray, link_radius: float, shoulder_height: float) -> np.ndarray:
    """:meth:`KnownGeometry.min_clearance` (m) of every chain ``P[s]`` of ``P`` (S, N+1, 3), batched: the floor
    (joints 1..N), the base capsule (joint 1, and links 1..N sampled at ``SEGMENT_SAMPLES`` points each), the
    mapped capsules (every link sampled). One compiled pass over the samples (no arrays of them), with the
    arithmetic of :func:`planner.model.geometry.segment_distances`."""
    P = np.ascontiguousarray(P, float)
    out = np.empty(len(P))
    seg = known.base_segment(shoulder_height)
    base = np.full(6, np.nan) if seg is None else np.concatenate(seg).astype(float)
    caps = np.ascontiguousarray(known.mapped_capsules(), float)
    floor = known.floor_z
    _known_kernel(P, _FRACTIONS, 0.0 if floor is None else float(floor), floor is not None, base,
                  float(known.base_radius), caps, float(link_radius), out)
    return out


@jit
def _sensed_near_kernel(P, c, r, link_radius, reach, out):  # pragma: no cover - numba
    """:func:`sensed_clearances` in one pass: the bounding box of every chain point of ``P`` (S, M, 3), the spheres
    ``(c, r)`` farther than ``reach`` (m, with their radius and the link radius) from it left out, then the
    smallest link-sphere clearance of every chain into ``out`` (S,) (+inf: none near)."""
    lo0 = lo1 = lo2 = math.inf
    hi0 = hi1 = hi2 = -math.inf
    for s in range(P.shape[0]):
        for i in range(P.shape[1]):
            lo0, hi0 = min(lo0, P[s, i, 0]), max(hi0, P[s, i, 0])
            lo1, hi1 = min(lo1, P[s, i, 1]), max(hi1, P[s, i, 1])
            lo2, hi2 = min(lo2, P[s, i, 2]), max(hi2, P[s, i, 2])
    for s in range(P.shape[0]):
        out[s] = math.inf
    for j in range(c.shape[0]):
        bx = max(0.0, max(lo0 - c[j, 0], c[j, 0] - hi0))
        by = max(0.0, max(lo1 - c[j, 1], c[j, 1] - hi1))
        bz = max(0.0, max(lo2 - c[j, 2], c[j, 2] - hi2))
        if math.sqrt((bx * bx + by * by) + bz * bz) - r[j] - link_radius > reach:
            continue
        for s in range(P.shape[0]):
            o = out[s]
            for l in range(P.shape[1] - 1):
                d = _point_segment(c[j, 0], c[j, 1], c[j, 2], P[s, l, 0], P[s, l, 1], P[s, l, 2],
                                   P[s, l + 1, 0], P[s, l + 1, 1], P[s, l + 1, 2])
                o = min(o, d - r[j] - link_radius)
            out[s] = o


@jit
def _pair_lower(ca, cb, h, qa, qb, va, vb, acc, levers):  # pragma: no cover - numba
    """A lower bound (m) of a clearance between two samples ``h`` s apart with clearances ``ca``, ``cb`` (m), joint
    positions ``qa``, ``qb`` (rad) and velocities ``va``, ``vb`` (rad/s), every joint's acceleration within
    ``acc`` (rad/s^2), ``levers`` the chain's (m/rad): the larger of (module docstring, "Between the samples")

    * ``(ca + cb - D) / 2``, ``D = sum_j lever_j (|qb_j - qa_j| + acc_j h^2 / 2)``, and
    * ``min_tau max(ca - A(tau), cb - B(h - tau))``, ``A(tau) = sum_j lever_j (|va_j| tau + acc_j tau^2 / 2)``
      (how far a point of the links can have moved ``tau`` s after the first sample) and ``B`` the same from the
      second sample backwards with ``vb``; the two terms cross where a linear equation says (the quadratic terms
      cancel), clipped to ``[0, h]``.

    Each holds because the clearance is 1-Lipschitz in the links' points."""
    d = 0.0
    a1 = 0.0
    b1 = 0.0
    a2 = 0.0
    for j in range(qa.shape[0]):
        d += (abs(qb[j] - qa[j]) + 0.5 * h * h * acc[j]) * levers[j]
        a1 += abs(va[j]) * levers[j]
        b1 += abs(vb[j]) * levers[j]
        a2 += 0.5 * acc[j] * levers[j]
    lb = (ca + cb - d) / 2
    if not (math.isfinite(ca) and math.isfinite(cb)):
        return lb
    den = a1 + b1 + 2.0 * a2 * h
    if den <= 0.0:
        return max(lb, min(ca, cb))
    tau = min(max((ca - cb + b1 * h + a2 * h * h) / den, 0.0), h)
    r = h - tau
    return max(lb, max(ca - a1 * tau - a2 * tau * tau, cb - b1 * r - a2 * r * r))


@jit
def _pair_flag(sa, sb, ka, kb, h, qa, qb, va, vb, acc, levers, need_s, need_k, tol):  # pragma: no cover - numba
    """One pair of samples ``h`` s apart: 1 when the sensed clearance (``sa``, ``sb``) is not certified between
    them (:func:`_pair_lower` below the need less ``tol``), 2 the known one (``ka``, ``kb``), 3 both, 0 neither."""
    flag = 0
    if _pair_lower(sa, sb, h, qa, qb, va, vb, acc, levers) < need_s - tol:
        flag += 1
    if _pair_lower(ka, kb, h, qa, qb, va, vb, acc, levers) < need_k - tol:
        flag += 2
    return flag


@jit
def _pair_flags(ta, tb, qa, qb, va, vb, sa, sb, ka, kb, acc, levers, need_s, need_k, tol, bad):  # pragma: no cover
    """Per pair ``i`` of samples (rows of the arrays), ``bad[i]``: :func:`_pair_flag`."""
    for i in range(ta.shape[0]):
        bad[i] = _pair_flag(sa[i], sb[i], ka[i], kb[i], tb[i] - ta[i], qa[i], qb[i], va[i], vb[i], acc, levers,
                            need_s, need_k, tol)


@jit
def _check_kernel(T, Q, V, lengths, h, f, floor_z, has_floor, base, base_radius, caps, link_radius, centres, radii,
                  reach, lower, upper, acc, levers, tm, slack, tol, P, K, S, bad):  # pragma: no cover - numba
    """:meth:`HorizonCheck.check`'s samples in one pass: the chain points ``P`` and known clearances ``K`` of the
    poses ``Q`` (S, nq) at the times ``T`` (S,) (velocities ``V``), their sensed clearances ``S`` to the spheres
    ``(centres, radii)`` (those within ``reach`` of the samples' bounding box), the needs (``tm``, or no closer
    than at ``T[0]`` less ``slack``), and per consecutive pair ``bad[i]`` (:func:`_pair_flags`). Returns
    ``(need_s, need_k, smallest sensed, smallest known, some pose outside the joint limits)``."""
    _planar_points(Q, lengths, h, P)
    for s in range(Q.shape[0]):
        K[s] = _known_one(P[s], f, floor_z, has_floor, base, base_radius, caps, link_radius)
    _sensed_near_kernel(P, centres, radii, link_radius, reach, S)
    need_s = tm if S[0] >= tm else S[0] - slack
    need_k = tm if K[0] >= tm else K[0] - slack
    s_min, k_min, outside = math.inf, math.inf, False
    for s in range(Q.shape[0]):
        s_min, k_min = min(s_min, S[s]), min(k_min, K[s])
        for j in range(Q.shape[1]):
            if Q[s, j] < lower[j] - 1e-9 or Q[s, j] > upper[j] + 1e-9:
                outside = True
    n = Q.shape[0] - 1
    _pair_flags(T[:n], T[1:], Q[:n], Q[1:], V[:n], V[1:], S[:n], S[1:], K[:n], K[1:], acc, levers, need_s, need_k,
                tol, bad)
    return need_s, need_k, s_min, k_min, outside


@jit
def _between_kernel(T, Q, V, S, K, flags, starts, tables, lengths, h, f, floor_z, has_floor, base, base_radius,
                    caps, link_radius, centres, radii, reach, acc, levers, need_s, need_k, tol, budget,
                    rounds):  # pragma: no cover - numba
    """:meth:`HorizonCheck._between` in one compiled pass, the trajectory sampled from its profile tables
    (``starts``, ``tables``: :func:`planner.planning.profile_table.chain_state`'s). Returns ``(code, poses added,
    smallest sensed, smallest known)``, ``code`` 0: certified; 1, 2: a pose below the sensed, known need; 3, 4:
    pairs still uncertain when the budget was spent, some for the sensed clearance (3) or only the known (4)."""
    nq = Q.shape[1]
    cap = T.shape[0] + budget
    TT, QQ, VV, SS, KK = np.empty(cap), np.empty((cap, nq)), np.empty((cap, nq)), np.empty(cap), np.empty(cap)
    n = T.shape[0]
    TT[:n] = T
    QQ[:n] = Q
    VV[:n] = V
    SS[:n] = S
    KK[:n] = K
    # the uncertain pairs: pose indices and flags
    pa, pb, pf = np.empty(2 * cap, np.int64), np.empty(2 * cap, np.int64), np.empty(2 * cap, np.int8)
    nb = 0
    for i in range(n - 1):
        if flags[i] != 0:
            pa[nb], pb[nb], pf[nb] = i, i + 1, flags[i]
            nb += 1
    added, s_min, k_min, m = 0, math.inf, math.inf, n
    for _ in range(rounds):
        if nb == 0:
            return 0, added, s_min, k_min
        if added + nb > budget:
            break
        for i in range(nb):
            TT[m + i] = 0.5 * (TT[pa[i]] + TT[pb[i]])
            chain_state(starts, tables, TT[m + i], QQ[m + i], VV[m + i])
        P = np.empty((nb, nq, 3))
        _planar_points(QQ[m:m + nb], lengths, h, P)
        for i in range(nb):
            KK[m + i] = _known_one(P[i], f, floor_z, has_floor, base, base_radius, caps, link_radius)
        _sensed_near_kernel(P, centres, radii, link_radius, reach, SS[m:m + nb])
        added += nb
        for i in range(nb):
            s_min, k_min = min(s_min, SS[m + i]), min(k_min, KK[m + i])
        if s_min < need_s:
            return 1, added, s_min, k_min
        if k_min < need_k:
            return 2, added, s_min, k_min
        # the two halves of every split pair, the uncertain kept
        na, nbb, nf, k = pa.copy(), pb.copy(), pf.copy(), 0
        for half in range(2):
            for i in range(nb):
                a, b = (pa[i], m + i) if half == 0 else (m + i, pb[i])
                flag = _pair_flag(SS[a], SS[b], KK[a], KK[b], TT[b] - TT[a], QQ[a], QQ[b], VV[a], VV[b], acc, levers,
                                  need_s, need_k, tol)
                if flag:
                    na[k], nbb[k], nf[k] = a, b, flag
                    k += 1
        m += nb
        pa, pb, pf, nb = na, nbb, nf, k
    if nb == 0:
        return 0, added, s_min, k_min
    for i in range(nb):
        if pf[i] & 1:
            return 3, added, s_min, k_min
    return 4, added, s_min, k_min


def sensed_clearances(model: SensedModel, P: np.ndarray, link_radius: float, reach: float) -> np.ndarray:
    """Smallest link-sphere clearance (m) of every chain ``P[s]`` (S, N+1, 3) to ``model`` (+inf when empty), as
    :meth:`SensedModel.clearance`, batched over the poses. Only spheres that can be within ``reach`` (m) of a link
    are measured (the others are farther than that from the bounding box of every chain point); a pose whose
    clearance exceeds ``reach`` may be reported as +inf. One compiled pass, the arithmetic of
    :func:`planner.model.geometry.segment_distances`."""
    out = np.full(len(P), np.inf)
    if not len(model) or not len(P):
        return out
    _sensed_near_kernel(np.ascontiguousarray(P, dtype=float), np.ascontiguousarray(model.centres, dtype=float),
                        np.ascontiguousarray(model.effective_radii(), dtype=float), float(link_radius), float(reach),
                        out)
    return out


@dataclass(frozen=True)
class HorizonResult:
    """The fast loop's check of the followed trajectory (module docstring).

    Attributes:
        ok: every sample keeps the need and the joint limits.
        horizon: H, s; samples: poses checked.
        sensed, known: the smallest clearance over the samples (m; +inf beyond the reach of the check).
        need_sensed, need_known: what they had to keep, m.
        reason: why not ("" when ok).
    """

    ok: bool
    horizon: float
    samples: int
    sensed: float
    known: float
    need_sensed: float
    need_known: float
    reason: str = ""


class HorizonCheck:
    """The reaction-horizon check of one arm (module docstring).

    Args:
        arm, settings, known: the controller's; limits: its Ruckig limits; period: its control period, s;
        max_step: the planner's trust region, rad.
    """

    def __init__(self, arm: Arm, settings: PlannerSettings, known: KnownGeometry, limits: ControlLimits,
                 period: float, max_step: float):
        self.arm, self.settings, self.known, self.limits = arm, settings, known, limits
        self.chain = PlanarChain(arm)
        self.period = float(period)
        self.delta = SEGMENT_RESOLUTION * float(max_step) / float(np.max(limits.velocity))
        self.h_max = limits.stopping(limits.velocity)[0] + EXTRA_PERIODS * self.period
        #: the most poses one check samples
        self.max_samples = int(math.ceil(self.h_max / self.delta)) + 2
        self.lower = np.ascontiguousarray(arm.limits.lower, dtype=float)
        self.upper = np.ascontiguousarray(arm.limits.upper, dtype=float)
        self._a = np.ascontiguousarray(limits.acceleration, dtype=float)
        self._aj = np.asarray(limits.acceleration / limits.jerk, float)
        self.levers = np.ascontiguousarray(chain_levers(arm), dtype=float)
        # the known geometry's arrays, once (a KnownGeometry is frozen)
        seg = known.base_segment(arm.shoulder_height)
        self._base = np.full(6, np.nan) if seg is None else np.concatenate(seg).astype(float)
        self._caps = np.ascontiguousarray(known.mapped_capsules(), dtype=float)
        self._floor = (0.0, False) if known.floor_z is None else (float(known.floor_z), True)
        #: the most poses one check adds between its samples to certify the clearance there
        self.refine_budget = REFINE_BUDGET
        self._key = None
        #: the cached grid poses of the trajectory ``_key``: row ``i`` is grid point ``_k_first + i``
        self._k_first = 0
        self._grid = np.zeros((0, arm.nq))
        self._grid_v = np.zeros((0, arm.nq))  # their joint velocities
        # compile the kernels now (numba, or load them from its disk cache), not in the first step
        P, _ = self._chains(np.zeros((1, arm.nq)))
        known_clearances(known, P, arm.link_radius, arm.shoulder_height)
        _sensed_near_kernel(P, np.zeros((1, 3)), np.zeros(1), 0.0, 0.0, np.empty(1))
        _check_kernel(np.zeros(2), np.zeros((2, arm.nq)), np.zeros((2, arm.nq)), self.chain.lengths, self.chain.h, _FRACTIONS,
                      self._floor[0], self._floor[1], self._base, 0.0, self._caps, 0.0, _NO_SPHERES, _NO_RADII, 0.0,
                      self.lower, self.upper, self._a, self.levers, 0.0, 0.0, 0.0, np.empty((2, arm.nq, 3)),
                      np.empty(2), np.empty(2), np.empty(1, np.int8))
        _pair_flags(np.zeros(1), np.ones(1), np.zeros((1, arm.nq)), np.zeros((1, arm.nq)), np.zeros((1, arm.nq)),
                    np.zeros((1, arm.nq)), np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1), self._a, self.levers,
                    0.0, 0.0, 0.0, np.empty(1, np.int8))
        tables = np.zeros((1, arm.nq, COLUMNS))
        table_states(tables[0], np.zeros(1), np.empty((1, arm.nq)), np.empty((1, arm.nq)))
        table_state3(tables[0], 0.0, np.empty(arm.nq), np.empty(arm.nq), np.empty(arm.nq))
        _between_kernel(np.arange(2.0), np.zeros((2, arm.nq)), np.zeros((2, arm.nq)), np.zeros(2), np.zeros(2),
                        np.ones(1, np.int8), np.zeros(1), tables, self.chain.lengths, self.chain.h, _FRACTIONS,
                        self._floor[0], self._floor[1], self._base, 0.0, self._caps, 0.0, _NO_SPHERES, _NO_RADII, 0.0,
                        self._a, self.levers, 0.0, 0.0, 0.0, 2, 1)

    def _chains(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Chain points (S, N+1, 3) and known clearances (S,) of the poses ``Q`` (S, nq), in one compiled pass."""
        Q = np.ascontiguousarray(Q, dtype=float)
        P, K = np.empty((len(Q), self.arm.nq, 3)), np.empty(len(Q))
        _pose_kernel(Q, self.chain.lengths, self.chain.h, _FRACTIONS, self._floor[0], self._floor[1], self._base,
                     float(self.known.base_radius), self._caps, float(self.arm.link_radius), P, K)
        return P, K

    @staticmethod
    def _states(traj, times) -> tuple[np.ndarray, np.ndarray]:
        """The positions and velocities (each len(times), nq) of ``traj`` at ``times`` (its ``states`` when it has
        one)."""
        many = getattr(traj, "states", None)
        if many is not None:
            return many(times)
        got = [traj.at(float(x)) for x in times]
        return np.array([g[0] for g in got], float), np.array([g[1] for g in got], float)

    def horizon(self, dq: np.ndarray) -> float:
        """H (s) from the velocity ``dq`` (rad/s)."""
        # ControlLimits.stopping's time, t = max_j |v_j| / a_j + a_j / j_j, without its angles
        return min(self.h_max, float(np.max(np.abs(dq) / self._a + self._aj)) + EXTRA_PERIODS * self.period)

    def _samples(self, traj, version, t: float, horizon: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The sample times (S,), poses (S, nq) and joint velocities (S, nq) of ``traj`` at ``t`` and on the grid
        inside ``(t, t + horizon]``; the grid's states are cached per trajectory ``version`` (any key that names one
        motion; None: no cache). A trajectory with ``prefilled = (delta, k, Q, V)`` (its states at the grid points
        ``k, k + 1, ...`` of this grid, computed elsewhere: the courier of a process worker) starts its cache
        with them."""
        if version is None or self._key != version:
            self._key, self._k_first, self._grid, self._grid_v = version, 0, self._grid[:0], self._grid_v[:0]
            pre = getattr(traj, "prefilled", None)
            if version is not None and pre is not None and pre[0] == self.delta:
                self._k_first, self._grid, self._grid_v = int(pre[1]), pre[2], pre[3]
        k0 = int(math.floor(t / self.delta)) + 1
        k1 = max(k0 - 1, int(math.floor((t + horizon) / self.delta)))
        grid = np.arange(k0, k1 + 1)
        times = np.concatenate(([float(t)], grid * self.delta))
        # the cached grid points among k0..k1 (the cache holds one run of consecutive grid points)
        kf, m = self._k_first, len(self._grid)
        lo, hi = max(k0, kf), min(k1, kf + m - 1)
        n = len(times)
        if lo > hi:
            Q, V = self._states(traj, times)
        else:
            rows = 1 + np.arange(lo - k0, hi - k0 + 1)
            need = np.ones(n, bool)
            need[rows] = False
            Qn, Vn = self._states(traj, times[need])
            Q, V = np.empty((n, Qn.shape[1])), np.empty((n, Qn.shape[1]))
            Q[need], V[need] = Qn, Vn
            Q[rows], V[rows] = self._grid[lo - kf:hi - kf + 1], self._grid_v[lo - kf:hi - kf + 1]
        if version is not None:
            if lo <= hi and hi == k1 and kf + m - 1 > k1:  # cached points past the horizon are kept
                self._k_first = k0
                self._grid = np.concatenate((Q[1:], self._grid[k1 + 1 - kf:]))
                self._grid_v = np.concatenate((V[1:], self._grid_v[k1 + 1 - kf:]))
            else:
                self._k_first, self._grid, self._grid_v = k0, Q[1:], V[1:]
        return times, np.ascontiguousarray(Q), np.ascontiguousarray(V)

    def grid_states(self, traj, t0: float, until: float) -> tuple[float, int, np.ndarray, np.ndarray]:
        """``(delta, k, Q, V)``: the states of ``traj`` (positions and velocities, as its ``states`` gives them) at
        the grid points ``k delta, (k + 1) delta, ...`` from the first at or after ``t0`` to ``until`` (s): what a
        trajectory's ``prefilled`` holds (:meth:`_samples`)."""
        ks = np.arange(int(math.floor(t0 / self.delta)), int(math.floor(until / self.delta)) + 1)
        times = ks * self.delta
        ks, times = ks[times >= t0], times[times >= t0]
        Q, V = self._states(traj, times)
        return self.delta, int(ks[0]) if len(ks) else 0, Q, V

    def _between(self, traj, T, Q, V, S, K, need_s: float, need_k: float, model, flags: np.ndarray):
        """Certify the clearance between consecutive samples (module docstring, "Between the samples"), splitting
        the uncertain pairs (``flags``, :func:`_check_kernel`'s) at their middle time, all of them at once, for at
        most :data:`REFINE_ROUNDS` rounds and :data:`REFINE_BUDGET` added poses: ``(ok, reason, poses added,
        smallest sensed, smallest known)``."""
        reach = self.settings.margin
        if model is not None and len(model):
            centres = np.ascontiguousarray(model.centres, dtype=float)
            radii = np.ascontiguousarray(model.effective_radii(), dtype=float)
        else:
            centres, radii = _NO_SPHERES, _NO_RADII
        chain = getattr(traj, "chain", None)
        chain = chain(float(T[0])) if chain is not None else None
        if chain is not None:  # the trajectory's profiles as tables: the whole refinement compiled
            code, added, s_min, k_min = _between_kernel(
                T, Q, V, S, K, flags, chain[0], chain[1], self.chain.lengths, self.chain.h, _FRACTIONS,
                self._floor[0], self._floor[1], self._base, float(self.known.base_radius), self._caps,
                float(self.arm.link_radius), centres, radii, float(reach), self._a, self.levers, float(need_s),
                float(need_k), SEGMENT_TOL, int(self.refine_budget), REFINE_ROUNDS)
            return self._between_outcome(code, added, s_min, k_min)
        ta, tb, qa, qb, va, vb = T[:-1], T[1:], Q[:-1], Q[1:], V[:-1], V[1:]
        sa, sb, ka, kb = S[:-1], S[1:], K[:-1], K[1:]
        bad = flags != 0
        added, s_min, k_min = 0, math.inf, math.inf
        for _ in range(REFINE_ROUNDS):
            if not np.any(bad):
                return True, "", added, s_min, k_min
            ta, tb, qa, qb, va, vb, sa, sb, ka, kb = (x[bad] for x in (ta, tb, qa, qb, va, vb, sa, sb, ka, kb))
            if added + len(ta) > self.refine_budget:
                break
            tm = 0.5 * (ta + tb)
            qm, vm = self._states(traj, tm)
            pm, km = self._chains(qm)
            sm = np.full(len(tm), np.inf)
            if model is not None and len(model):
                _sensed_near_kernel(pm, centres, radii, float(self.arm.link_radius), float(reach), sm)
            added += len(tm)
            s_min, k_min = min(s_min, float(sm.min())), min(k_min, float(km.min()))
            if s_min < need_s:
                return self._between_outcome(1, added, s_min, k_min)
            if k_min < need_k:
                return self._between_outcome(2, added, s_min, k_min)
            # the two halves of every split pair
            ta, tb = np.concatenate([ta, tm]), np.concatenate([tm, tb])
            qa, qb = np.concatenate([qa, qm]), np.concatenate([qm, qb])
            va, vb = np.concatenate([va, vm]), np.concatenate([vm, vb])
            sa, sb = np.concatenate([sa, sm]), np.concatenate([sm, sb])
            ka, kb = np.concatenate([ka, km]), np.concatenate([km, kb])
            flags = np.empty(len(ta), np.int8)
            _pair_flags(ta, tb, qa, qb, va, vb, sa, sb, ka, kb, self._a, self.levers, need_s, need_k, SEGMENT_TOL,
                        flags)
            bad = flags != 0
        if not np.any(bad):
            return True, "", added, s_min, k_min
        return self._between_outcome(3 if np.any(flags[bad] & 1) else 4, added, s_min, k_min)

    @staticmethod
    def _between_outcome(code: int, added: int, s_min: float, k_min: float):
        """:meth:`_between`'s answer from :func:`_between_kernel`'s code."""
        if code == 0:
            return True, "", added, s_min, k_min
        if code == 1:
            why = f"the followed trajectory comes within {s_min:.3f} m of the sensed model between its samples"
        elif code == 2:
            why = f"the followed trajectory comes within {k_min:.3f} m of the known geometry between its samples"
        else:
            part = "sensed model" if code == 3 else "known geometry"
            why = (f"the followed trajectory is not certified to keep the transit margin from the {part} between "
                   f"its samples ({added} poses added)")
        return False, why, added, s_min, k_min

    def check(self, traj, version, t: float, model: SensedModel | None, horizon: float | None = None) -> HorizonResult:
        """Check ``traj`` (anything with ``at(t) -> (q, dq, ddq)`` in absolute time) from ``t`` over ``horizon``
        (default: H from its velocity at ``t``) against ``model`` and the known geometry (module docstring)."""
        if horizon is None:
            horizon = self.horizon(traj.at(t)[1])
        horizon = min(float(horizon), self.h_max + self.period)
        T, Q, V = self._samples(traj, version, t, horizon)
        n = len(T)
        P, K, S, flags = np.empty((n, Q.shape[1], 3)), np.empty(n), np.empty(n), np.empty(n - 1, np.int8)
        if model is not None and len(model):
            centres, radii = model.centres, np.ascontiguousarray(model.effective_radii(), dtype=float)
        else:
            centres, radii = _NO_SPHERES, _NO_RADII
        need_s, need_k, s_min, k_min, outside = _check_kernel(
            T, Q, V, self.chain.lengths, self.chain.h, _FRACTIONS, self._floor[0], self._floor[1], self._base,
            float(self.known.base_radius), self._caps, float(self.arm.link_radius),
            np.ascontiguousarray(centres, dtype=float), radii, float(self.settings.margin), self.lower, self.upper,
            self._a, self.levers, float(self.settings.transit_margin), CLOSER_SLACK, SEGMENT_TOL, P, K, S, flags)
        reason, added = "", 0
        if s_min < need_s:
            reason = f"the followed trajectory comes within {s_min:.3f} m of the sensed model within {horizon:.2f} s"
        elif k_min < need_k:
            reason = f"the followed trajectory comes within {k_min:.3f} m of the known geometry within {horizon:.2f} s"
        elif outside:
            reason = f"the followed trajectory leaves the joint limits within {horizon:.2f} s"
        elif flags.any():
            ok, why, added, s_mid, k_mid = self._between(traj, T, Q, V, S, K, need_s, need_k, model, flags)
            s_min, k_min = min(s_min, s_mid), min(k_min, k_mid)
            reason = "" if ok else why + f" within {horizon:.2f} s"
        return HorizonResult(not reason, horizon, len(Q) + added, s_min, k_min, float(need_s), float(need_k), reason)


__all__ = ["EXTRA_PERIODS", "HorizonCheck", "HorizonResult", "PlanarChain", "known_clearances", "sensed_clearances"]
