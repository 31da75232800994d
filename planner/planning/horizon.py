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
12.5 ms), whatever the planner does. The samples sit on an absolute grid, so a step reuses the poses, chain points
and known-geometry clearances of the previous step's samples (same trajectory version) and only computes the
newly entered ones (their chain points and known clearances in one compiled pass); the sensed clearance is
recomputed for every sample (the model changes every step), in one compiled pass over the samples' links and
the spheres that can be within ``margin`` of the swept chain's bounding box.

The check (:meth:`HorizonCheck.check`) passes when every sample keeps :meth:`planner.planning.rules.Rules.segment_need`
(``transit_margin`` from the sensed model and from the known geometry, or no closer than now) and stays within
the joint limits, and the clearance is certified between the samples too.

**Between the samples.** Between two samples ``h`` s apart at ``q_a`` and ``q_b`` no point of the links moves
more than ``D = sum_j lever_j (|q_b,j - q_a,j| + a_j h^2 / 2)`` (m; ``a_j`` the acceleration limit bounds how far
a joint can go beyond its net motion and come back, the levers are the chain's,
:func:`planner.model.sweep.chain_levers`), so each clearance is at least ``(c_a + c_b - D) / 2`` there. A pair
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
    ``first`` of the chain ``P`` (M, 3) on, ``f`` the sample fractions."""
    best = math.inf
    for l in range(first, P.shape[0] - 1):
        for k in range(f.shape[0]):
            fk = f[k]
            px = P[l, 0] + fk * (P[l + 1, 0] - P[l, 0])
            py = P[l, 1] + fk * (P[l + 1, 1] - P[l, 1])
            pz = P[l, 2] + fk * (P[l + 1, 2] - P[l, 2])
            best = min(best, _point_segment(px, py, pz, ax, ay, az, bx, by, bz))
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
        self.lower = np.asarray(arm.limits.lower, float)
        self.upper = np.asarray(arm.limits.upper, float)
        self._a, self._aj = np.asarray(limits.acceleration, float), np.asarray(limits.acceleration / limits.jerk, float)
        self.levers = chain_levers(arm)
        # the known geometry's arrays, once (a KnownGeometry is frozen)
        seg = known.base_segment(arm.shoulder_height)
        self._base = np.full(6, np.nan) if seg is None else np.concatenate(seg).astype(float)
        self._caps = np.ascontiguousarray(known.mapped_capsules(), dtype=float)
        self._floor = (0.0, False) if known.floor_z is None else (float(known.floor_z), True)
        #: the most poses one check adds between its samples to certify the clearance there
        self.refine_budget = REFINE_BUDGET
        self._key = None
        self._cache: dict[int, tuple[np.ndarray, np.ndarray, float]] = {}
        # compile the kernels now (numba, or load them from its disk cache), not in the first step
        P, _ = self._chains(np.zeros((1, arm.nq)))
        known_clearances(known, P, arm.link_radius, arm.shoulder_height)
        _sensed_near_kernel(P, np.zeros((1, 3)), np.zeros(1), 0.0, 0.0, np.empty(1))

    def _chains(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Chain points (S, N+1, 3) and known clearances (S,) of the poses ``Q`` (S, nq), in one compiled pass."""
        Q = np.ascontiguousarray(Q, dtype=float)
        P, K = np.empty((len(Q), self.arm.nq, 3)), np.empty(len(Q))
        _pose_kernel(Q, self.chain.lengths, self.chain.h, _FRACTIONS, self._floor[0], self._floor[1], self._base,
                     float(self.known.base_radius), self._caps, float(self.arm.link_radius), P, K)
        return P, K

    @staticmethod
    def _positions(traj, times) -> np.ndarray:
        """The positions (len(times), nq) of ``traj`` at ``times`` (its ``positions`` when it has one)."""
        many = getattr(traj, "positions", None)
        if many is not None:
            return many(times)
        return np.array([traj.at(float(x))[0] for x in times], float)

    def horizon(self, dq: np.ndarray) -> float:
        """H (s) from the velocity ``dq`` (rad/s)."""
        # ControlLimits.stopping's time, t = max_j |v_j| / a_j + a_j / j_j, without its angles
        return min(self.h_max, float(np.max(np.abs(dq) / self._a + self._aj)) + EXTRA_PERIODS * self.period)

    def _poses(self, traj, version, t: float, horizon: float):
        """Sampled poses (S, nq), chain points (S, N+1, 3) and known clearances (S,) of ``traj`` (``at(t)``) at
        ``t`` and on the grid inside ``(t, t + horizon]``; grid samples are cached per trajectory ``version`` (any
        key that names one motion; None: no cache)."""
        if version is None or self._key != version:
            self._key, self._cache = version, {}
        k0 = int(math.floor(t / self.delta)) + 1
        k1 = int(math.floor((t + horizon) / self.delta))
        ks = list(range(k0, max(k0, k1 + 1)))
        missing = [k for k in ks if k not in self._cache]
        for k in list(self._cache):
            if k < k0:
                del self._cache[k]
        times = [t] + [k * self.delta for k in missing]
        Q = self._positions(traj, times)
        P, K = self._chains(Q)
        for i, k in enumerate(missing, start=1):
            self._cache[k] = (Q[i], P[i], K[i])
        rows = [self._cache[k] for k in ks]
        Qs = np.vstack([Q[:1]] + [r[0][None] for r in rows])
        Ps = np.concatenate([P[:1]] + [r[1][None] for r in rows])
        Ks = np.concatenate([K[:1], np.array([r[2] for r in rows])])
        return np.array([t] + [k * self.delta for k in ks]), Qs, Ps, Ks

    def _motion(self, qa: np.ndarray, qb: np.ndarray, h: np.ndarray) -> np.ndarray:
        """Bounds (m) on how far any point of the links moves between pairs of samples ``h`` s apart at ``qa``
        and ``qb`` (rows): per joint its path is at most ``|qb - qa| + a h^2 / 2`` (with its acceleration within
        ``a``, a joint goes beyond its net motion and back by at most ``a h^2 / 4``), times the chain's lever
        (:func:`planner.model.sweep.chain_levers`)."""
        return (np.abs(qb - qa) + 0.5 * np.outer(h * h, self._a)) @ self.levers

    def _uncertain(self, ta, tb, qa, qb, sa, sb, ka, kb, need_s: float, need_k: float):
        """The pairs whose lower bound ``(c_a + c_b - D) / 2`` of either clearance falls below its need less
        :data:`SEGMENT_TOL`: a boolean mask per pair, and which part is uncertain ("sensed", "known")."""
        d = self._motion(qa, qb, tb - ta)
        bad_s = (sa + sb - d) / 2 < need_s - SEGMENT_TOL
        bad_k = (ka + kb - d) / 2 < need_k - SEGMENT_TOL
        return bad_s | bad_k, bad_s, bad_k

    def _between(self, traj, T, Q, S, K, need_s: float, need_k: float, model):
        """Certify the clearance between consecutive samples (module docstring, "Between the samples"), splitting
        the uncertain pairs at their middle time, all of them at once, for at most :data:`REFINE_ROUNDS` rounds
        and :data:`REFINE_BUDGET` added poses: ``(ok, reason, poses added, smallest sensed, smallest known)``."""
        ta, tb, qa, qb = T[:-1], T[1:], Q[:-1], Q[1:]
        sa, sb, ka, kb = S[:-1], S[1:], K[:-1], K[1:]
        bad, bad_s, bad_k = self._uncertain(ta, tb, qa, qb, sa, sb, ka, kb, need_s, need_k)
        added, s_min, k_min = 0, math.inf, math.inf
        reach = self.settings.margin
        for _ in range(REFINE_ROUNDS):
            if not np.any(bad):
                return True, "", added, s_min, k_min
            ta, tb, qa, qb, sa, sb, ka, kb = (x[bad] for x in (ta, tb, qa, qb, sa, sb, ka, kb))
            if added + len(ta) > self.refine_budget:
                break
            tm = 0.5 * (ta + tb)
            qm = self._positions(traj, tm)
            pm, km = self._chains(qm)
            sm = sensed_clearances(model, pm, self.arm.link_radius, reach) if model is not None else np.full(len(tm), np.inf)
            added += len(tm)
            s_min, k_min = min(s_min, float(sm.min())), min(k_min, float(km.min()))
            if s_min < need_s:
                return False, f"the followed trajectory comes within {s_min:.3f} m of the sensed model between its samples", added, s_min, k_min
            if k_min < need_k:
                return False, f"the followed trajectory comes within {k_min:.3f} m of the known geometry between its samples", added, s_min, k_min
            # the two halves of every split pair
            ta, tb = np.concatenate([ta, tm]), np.concatenate([tm, tb])
            qa, qb = np.concatenate([qa, qm]), np.concatenate([qm, qb])
            sa, sb = np.concatenate([sa, sm]), np.concatenate([sm, sb])
            ka, kb = np.concatenate([ka, km]), np.concatenate([km, kb])
            bad, bad_s, bad_k = self._uncertain(ta, tb, qa, qb, sa, sb, ka, kb, need_s, need_k)
        if not np.any(bad):
            return True, "", added, s_min, k_min
        part = "sensed model" if np.any(bad_s) else "known geometry"
        return (False, f"the followed trajectory is not certified to keep the transit margin from the {part} "
                f"between its samples ({added} poses added)", added, s_min, k_min)

    def check(self, traj, version, t: float, model: SensedModel | None, horizon: float | None = None) -> HorizonResult:
        """Check ``traj`` (anything with ``at(t) -> (q, dq, ddq)`` in absolute time) from ``t`` over ``horizon``
        (default: H from its velocity at ``t``) against ``model`` and the known geometry (module docstring)."""
        if horizon is None:
            horizon = self.horizon(traj.at(t)[1])
        horizon = min(float(horizon), self.h_max + self.period)
        T, Q, P, K = self._poses(traj, version, t, horizon)
        tm = self.settings.transit_margin
        reach = self.settings.margin  # only what is within the margin can matter (need <= transit_margin)
        S = sensed_clearances(model, P, self.arm.link_radius, reach) if model is not None else np.full(len(P), np.inf)
        need_s = tm if S[0] >= tm else S[0] - CLOSER_SLACK
        need_k = tm if K[0] >= tm else K[0] - CLOSER_SLACK
        s_min, k_min = float(S.min()), float(K.min())
        reason, added = "", 0
        if s_min < need_s:
            reason = f"the followed trajectory comes within {s_min:.3f} m of the sensed model within {horizon:.2f} s"
        elif k_min < need_k:
            reason = f"the followed trajectory comes within {k_min:.3f} m of the known geometry within {horizon:.2f} s"
        elif np.any(Q < self.lower - 1e-9) or np.any(Q > self.upper + 1e-9):
            reason = f"the followed trajectory leaves the joint limits within {horizon:.2f} s"
        else:
            ok, why, added, s_mid, k_mid = self._between(traj, T, Q, S, K, need_s, need_k, model)
            s_min, k_min = min(s_min, s_mid), min(k_min, k_mid)
            reason = "" if ok else why + f" within {horizon:.2f} s"
        return HorizonResult(not reason, horizon, len(Q) + added, s_min, k_min, float(need_s), float(need_k), reason)


__all__ = ["EXTRA_PERIODS", "HorizonCheck", "HorizonResult", "PlanarChain", "known_clearances", "sensed_clearances"]
