"""``linearise`` (paper remedy 2, eqs. 3-4): piecewise-linear joint profiles inside obstacle regions.

For every contiguous run ``first..last`` of region label ``k > 0`` three
knots are taken from the IK waypoints:

* entry knot ``e = first - 1``: the last waypoint before the run (free-space
  IK at the boundary); ``e = first`` when the run starts the path;
* obstacle knot ``o``: the in-run waypoint whose path parameter is nearest
  ``obstacle_s[k]`` (the obstacle's azimuth; the run's mid-parameter when
  the waypoints give none);
* exit knot ``x = last + 1``: the first waypoint after the run; ``x = last``
  when the run ends the path.

Every joint except the base (whose angle *is* the path parameter) is
replaced on ``first..last`` by the linear interpolation in the path
parameter ``s`` (rad) between the knots:

    theta(s) = theta_e + (theta_o - theta_e) (s - s_e) / (s_o - s_e)     s_e <= s <= s_o
    theta(s) = theta_o + (theta_x - theta_o) (s - s_o) / (s_x - s_o)     s_o <= s <= s_x

Note on the paper's print. Eqs. (3)-(4) read
``theta = (theta_obs - theta_-20)/20 * theta_o + theta_obs`` and
``theta = (theta_20 - theta_obs)/20 * theta_o + theta_obs``. With the
paper's numbers (obstacle at theta_o = 0, region from -20 to +20 degrees)
they are the formulas above: at theta_o = -20 eq. (3) gives
``-(theta_obs - theta_-20) + theta_obs = theta_-20`` and at theta_o = 20
eq. (4) gives ``theta_20``, so the print is consistent for that case (we
checked, against the suspicion of a sign error). They do not generalise as
printed: ``20`` stands for ``s_o - s_e`` (resp. ``s_x - s_o``) and
``theta_o`` for ``s - s_o``; an obstacle azimuth other than 0 or an
asymmetric region needs the general form above, which is what is
implemented (tests check both against each other on the paper's geometry).

The linearised waypoints are then timed like ``raw`` (nominal step, the
clamped cubic spline :func:`~planner.smoothing.raw.servo_spline`).

Guarded (given ``arm`` and ``clearance``, with the ``obstacles`` sensed and the
``known`` geometry). The paper linearises a whole region because its IK keeps
no margin; waypoints that do (clearance mode) can lose it on the straight
segments. Then a region's linear profile is taken only where it keeps
``clearance`` (m) from the obstacles and the known geometry (or, where the
waypoints it replaces come closer, at least their clearance) at every
waypoint and at :data:`CHECKS_PER_STEP` instants between consecutive ones
(the joints interpolated linearly). Otherwise each of the region's
transitions (its entry and its exit, where the joints jump) is linearised
alone: over the widest window ``boundary - w .. boundary + w`` (``w`` from
the half-region down to 1 waypoint) whose linear profile keeps the margin,
or not at all. ``info["regions"]`` says which was done per run
(``"region"``, ``"transitions"`` with the windows, or ``"kept"``).
"""

from __future__ import annotations

import time

import numpy as np

from planner.model.geometry import chains_sphere_clearance, segment_distances
from planner.model.known import KnownGeometry
from planner.smoothing.raw import check_inputs, reject_options, servo_spline
from planner.model.trajectory import Trajectory, Waypoints
from robots.arm import JointLimits
from planner.core.errors import InvalidSetting


def region_knots(waypoints: Waypoints) -> list[tuple[int, int, int, tuple[int, ...]]]:
    """``(k, first, last, knots)`` per obstacle run; ``knots`` = sorted unique (entry, obstacle, exit) indices."""
    out = []
    s = waypoints.s
    for k, first, last in waypoints.runs():
        entry = first - 1 if first > 0 else first
        exit_ = last + 1 if last < waypoints.n - 1 else last
        s_obs = waypoints.obstacle_parameter(k, first, last)
        obstacle = first + int(np.argmin(np.abs(s[first : last + 1] - s_obs)))
        out.append((k, first, last, tuple(sorted({entry, obstacle, exit_}))))
    return out


def linearise_profile(waypoints: Waypoints, *, base_joint: int = 0) -> np.ndarray:
    """The linearised joint profile, (M, nq) rad: waypoints.q with every obstacle run replaced.

    Column ``base_joint`` is returned unchanged. Raises ValueError when the
    path parameter is not strictly monotonic between a run's entry and exit
    knots (the interpolation in ``s`` would be ill-defined).
    """
    if not 0 <= base_joint < waypoints.nq:
        raise InvalidSetting(f"base_joint {base_joint} outside 0..{waypoints.nq - 1}")
    q = np.array(waypoints.q, copy=True)
    s = waypoints.s
    joints = [j for j in range(waypoints.nq) if j != base_joint]
    for k, first, last, knots in region_knots(waypoints):
        lo, hi = knots[0], knots[-1]
        ds = np.diff(s[lo : hi + 1])
        if not (np.all(ds > 0) or np.all(ds < 0)):
            raise InvalidSetting(f"region {k} (waypoints {first}..{last}): path parameter is not strictly monotonic")
        if len(knots) == 1:
            continue  # a single waypoint forming the whole path: nothing to interpolate
        ks = np.asarray(knots)
        sign = 1.0 if ds[0] > 0 else -1.0
        xp = sign * s[ks]
        x = sign * s[first : last + 1]
        for j in joints:
            q[first : last + 1, j] = np.interp(x, xp, waypoints.q[ks, j])
    return q


#: instants checked between consecutive linearised waypoints (besides the waypoints), guarded mode
CHECKS_PER_STEP = 4


class _Margin:
    """Whether joint rows keep ``clearance`` (m) from the spheres ``(c, c, rho)`` and the known geometry."""

    def __init__(self, arm, obstacles, known: KnownGeometry | None, clearance: float):
        self.arm, self.known, self.clearance = arm, known, float(clearance)
        caps = [tuple(o.capsule()) if hasattr(o, "capsule") else tuple(o) for o in obstacles]
        self.spheres = np.array([[*np.asarray(a, float), float(r)] for a, _, r in caps]).reshape(-1, 4)
        self.segments = [c for c in caps if np.linalg.norm(np.asarray(c[0]) - np.asarray(c[1])) > 1e-12]

    def _poses(self, poses: np.ndarray) -> np.ndarray:
        """The clearance (m) of each pose (K, nq): to the spheres, the other capsules and the known geometry."""
        r = float(self.arm.link_radius)
        f2 = np.linspace(0.0, 1.0, 9)[None, :, None]
        chains = np.array([self.arm.chain_points(q) for q in poses])  # (k, L+1, 3)
        best = chains_sphere_clearance(chains, self.spheres) - r  # (k,), inf without spheres
        for i, P in enumerate(chains):
            pts = (P[:-1, None, :] + f2 * (P[1:] - P[:-1])[:, None, :]).reshape(-1, 3)
            for A, B, rad in self.segments:
                d = segment_distances(np.asarray(A, float)[None], np.asarray(B, float)[None], pts)
                best[i] = min(best[i], float(np.min(d)) - rad - r)
            if self.known is not None:
                best[i] = min(best[i], self.known.min_clearance(P, r, self.arm.shoulder_height))
        return best

    def steps(self, rows: np.ndarray) -> np.ndarray:
        """Per step between consecutive rows, the smallest clearance (m) at both rows and
        :data:`CHECKS_PER_STEP` linear steps between them, (len(rows) - 1,) (one row: its own, (1,))."""
        if len(rows) < 2:
            return self._poses(rows)
        f = np.linspace(0.0, 1.0, CHECKS_PER_STEP + 2)  # both ends of each step
        dense = ((1 - f)[None, :, None] * rows[:-1, None, :] + f[None, :, None] * rows[1:, None, :])
        return self._poses(dense.reshape(-1, rows.shape[1])).reshape(len(rows) - 1, len(f)).min(axis=1)

    def of(self, rows: np.ndarray) -> float:
        """The smallest clearance (m) over the rows and :data:`CHECKS_PER_STEP` linear steps between them."""
        return float(np.min(self.steps(rows)))

    def holds(self, rows: np.ndarray, original: np.ndarray | float) -> bool:
        """``rows`` keep the margin, or at least the clearance of the ``original`` rows they replace (or that
        clearance itself, m)."""
        before = original if np.isscalar(original) else self.of(original)
        return self.of(rows) >= min(self.clearance, float(before))


def _linear(q: np.ndarray, s: np.ndarray, a: int, b: int, joints: list[int]) -> np.ndarray:
    """``q[a..b]`` with ``joints`` interpolated linearly in ``s`` between the knots ``a`` and ``b``."""
    out = q[a : b + 1].copy()
    sign = 1.0 if s[b] >= s[a] else -1.0
    for j in joints:
        out[:, j] = np.interp(sign * s[a : b + 1], [sign * s[a], sign * s[b]], [q[a, j], q[b, j]])
    return out


def guarded_profile(waypoints: Waypoints, margin: _Margin, *, base_joint: int = 0) -> tuple[np.ndarray, list[dict]]:
    """The guarded linearisation of the module docstring: ``(profile (M, nq), what was done per run)``."""
    whole = linearise_profile(waypoints, base_joint=base_joint)
    q = np.array(waypoints.q, copy=True)
    s = waypoints.s
    joints = [j for j in range(waypoints.nq) if j != base_joint]
    done = []
    kept = margin.steps(q)  # the original profile's clearance per step, for the windows' comparison
    for k, first, last, knots in region_knots(waypoints):
        lo, hi = knots[0], knots[-1]
        if margin.holds(whole[lo : hi + 1], float(np.min(kept[lo:max(hi, lo + 1)]))):
            q[lo : hi + 1] = whole[lo : hi + 1]
            kept[lo:hi] = margin.steps(q[lo : hi + 1])
            done.append({"region": k, "first": first, "last": last, "linearised": "region"})
            continue
        windows = []
        half = max(1, (last - first + 1) // 2)
        for boundary in (first, last + 1):  # the jump lies between boundary - 1 and boundary
            if boundary <= 0 or boundary >= waypoints.n:
                continue
            for w in range(half, 0, -1):
                a, b = max(0, boundary - w), min(waypoints.n - 1, boundary + w - 1)
                if b - a < 1:
                    continue
                seg = _linear(q, s, a, b, joints)
                if margin.holds(seg, float(np.min(kept[a:max(b, a + 1)]))):
                    q[a : b + 1] = seg
                    kept[a:b] = margin.steps(seg)
                    windows.append([a, b])
                    break
        done.append({"region": k, "first": first, "last": last,
                     "linearised": "transitions" if windows else "kept", "windows": windows})
    return q, done


def smooth(
    waypoints: Waypoints,
    limits: JointLimits,
    *,
    dt_sample: float = 1e-3,
    base_joint: int = 0,
    ends: str = "rest",
    arm=None,
    obstacles=(),
    known: KnownGeometry | None = None,
    clearance: float | None = None,
    **options,
) -> Trajectory:
    """:func:`linearise_profile` timed at the nominal step (see module docstring).

    ``ends``: as for ``raw`` (``"rest"`` or ``"free"``). ``arm`` and ``clearance`` (m), with the ``obstacles``
    sensed (capsules ``(A, B, r)`` or objects with ``capsule()``) and the ``known`` geometry: the guarded
    linearisation (module docstring); without them the paper's, whole regions.

    ``info``: ``knots`` (per run: region id, first, last and the knot
    indices), ``max_change_rad`` (largest change of any joint angle),
    ``nominal_dt_s``; guarded: ``regions`` (per run what was linearised).
    """
    check_inputs(waypoints, limits, dt_sample)
    reject_options("linearise", options)
    if (arm is None) != (clearance is None):
        raise InvalidSetting("linearise: the guarded form needs both arm and clearance")
    start = time.perf_counter()
    regions = None
    if arm is None:
        q = linearise_profile(waypoints, base_joint=base_joint)
    else:
        q, regions = guarded_profile(waypoints, _Margin(arm, obstacles, known, clearance), base_joint=base_joint)
    pp = servo_spline(waypoints.t, q, ends)
    elapsed = time.perf_counter() - start
    info = {
        "knots": [{"region": k, "first": a, "last": b, "knots": list(kn)} for k, a, b, kn in region_knots(waypoints)],
        "max_change_rad": float(np.max(np.abs(q - waypoints.q))),
        "nominal_dt_s": waypoints.dt,
    }
    if regions is not None:
        info["regions"] = regions
    return Trajectory.from_ppoly(pp, dt_sample, method="linearise", compute_time_s=elapsed, info=info)
