"""The sensed obstacle model: what the arm knows of its surroundings from its echoes alone.

Every echo is a **proximity indicator**: a sensor with apex ``s``, axis ``u``
and half-angle ``alpha`` that reports the range ``r`` has an obstacle surface
point somewhere on the cap ``{s + r v : |v| = 1, angle(v, u) <= alpha}``. The
model stores, for every such echo, a sphere that contains the cap, inflated
by the sensor's uncertainty:

    centre  c = s + r (1 + cos alpha) / 2 u
    radius  rho = r sqrt(sin^2 alpha + ((1 - cos alpha) / 2)^2) + 3 sigma + tick

(m; ``sigma`` the range noise, ``tick`` the range of one timer tick). The cap
lies inside that sphere, so with probability of 3 sigma an obstacle point
lies inside every stored sphere: keeping the arm's links outside every sphere
by the margin keeps them away from every obstacle point that was measured.
Echoes farther than ``model_range`` (m) are not stored: the arm is re-measured
before it gets there (the reaction budget of the planner's settings).

Echoes that the declared **known geometry** explains (the floor seen by a
downward-looking sensor: the sphere reaches the known surface) are not
stored: the known geometry is a constraint of its own.

**Merging.** A new sphere contained in a stored one, up to a growth of
``merge_growth`` (m), enlarges the stored one just enough to contain it
(the union of the avoided volumes never shrinks); a stored sphere the new
one contains is replaced. This bounds the count for a slowly moving sensor.

**Forgetting** (the only two ways a sphere goes):

* *seen free*: a later reading's cone, up to its measured range less the
  uncertainty (the whole span for a time-out), contains the whole sphere, or
  the sensor that produced the sphere, from the same place (5 mm, 0.5 deg),
  now sees farther than the sphere's range plus the uncertainty: the cap the
  obstacle point lay on is free, so the point is no longer there (a sphere
  that absorbed others by merging is cleared only by the first rule);
* *passed*: the sphere lies, with its radius, more than ``forget_behind``
  (m) behind the arm plane against the direction of motion and farther than
  ``forget_behind`` from every link;
* *stale* (a moving world only, ``forget_after`` set): no echo has fallen
  inside the sphere for ``forget_after`` seconds, and the sphere is farther
  than ``keep_near`` from every link (beside the arm it may be an obstacle in
  a blind spot of the cones: it is kept ``keep_near_for`` seconds longer unless
  seen free). The quasi-static planner
  assumes static obstacles and never forgets this way; the reactive
  controller does, because a moving obstacle leaves spheres behind where it
  no longer is and that no cone may look at again.

No rule that a single noisy range can trigger removes a sphere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.core.jit import jit
from planner.core.packing import pack, unpack
from planner.model.geometry import segment_distances
from planner.sensing.echo import EchoSensorModel
from planner.core.errors import InvalidSetting

#: centre of an unused sphere slot: far from every arm (m); its radius is 0
FAR_AWAY = np.array([1.0e3, 1.0e3, 1.0e3])

#: the *seen free* rule's "same place": apexes within this distance (m) and axes within 0.5 deg
_SAME_APEX = 5e-3
_SAME_COS = math.cos(math.radians(0.5))
#: the ranges of a reading in which every sensor timed out
_NO_ECHO = (None, None, None)


@jit
def _seen_free_kernel(apex, axis, rng, length, centres, radii, gen, half_angle, same_cos, tol, out):  # pragma: no cover
    """The *seen free* rule (module docstring) of the spheres ``(centres, radii)`` (n,) against the cones of apexes
    ``apex`` (m, 3), unit axes ``axis`` (m, 3), measured ranges ``rng`` (m,) (NaN: a time-out) and free lengths
    ``length`` (m,) (the range less the uncertainty ``tol``, the span for a time-out); ``gen`` (n, 7) the cone
    that produced each sphere (apex, axis, range; NaN range: merged). ``out[k]``: sphere ``k`` is seen free.

    A sphere at distance ``d`` from an apex, its centre at angle ``theta`` off the axis, lies inside the cone's
    free part when ``d + rho < length``, ``d > rho`` and ``theta + asin(rho / d) < alpha``; or the cone is the one
    that produced it (apex within 5 mm, axis within 0.5 deg) and now sees farther than its range plus ``2 tol``.
    The dot products and norms are added in NumPy's order (``einsum``'s ``(x0 y0 + x2 y2) + x1 y1``, a norm's
    ``(x0^2 + x1^2) + x2^2``)."""
    for k in range(centres.shape[0]):
        cx, cy, cz, rk = centres[k, 0], centres[k, 1], centres[k, 2], radii[k]
        g_r = gen[k, 6]
        hit = False
        for i in range(apex.shape[0]):
            vx, vy, vz = cx - apex[i, 0], cy - apex[i, 1], cz - apex[i, 2]
            ux, uy, uz = axis[i, 0], axis[i, 1], axis[i, 2]
            dist = math.sqrt((vx * vx + vy * vy) + vz * vz)
            safe = max(dist, 1e-12)
            cosang = min(max(((vx * ux + vz * uz) + vy * uy) / safe, -1.0), 1.0)
            ang = math.acos(cosang) + math.asin(min(max(rk / safe, 0.0), 1.0))
            if dist + rk < length[i] and dist > rk and ang < half_angle:
                hit = True
                break
            if math.isfinite(g_r):
                gx, gy, gz = gen[k, 0] - apex[i, 0], gen[k, 1] - apex[i, 1], gen[k, 2] - apex[i, 2]
                if math.sqrt((gx * gx + gy * gy) + gz * gz) < _SAME_APEX and \
                        ((gen[k, 3] * ux + gen[k, 5] * uz) + gen[k, 4] * uy) > same_cos:
                    if math.isnan(rng[i]) or g_r + 2.0 * tol < rng[i]:
                        hit = True
                        break
        out[k] = hit


@jit
def _insert_kernel(C, R, G, S, alive, n, new_c, new_rho, new_gen, now, merge_growth):  # pragma: no cover - numba
    """Insert the spheres ``(new_c, new_rho)`` (k,) one after the other into the stored ``C, R, G, S`` (centres,
    radii, generating cones, stamps; the first ``n`` rows in use, ``alive`` marking the kept ones, room for ``k``
    more), by :meth:`SensedModel._insert`'s rule (module docstring, *Merging*): a new sphere (almost) inside a
    stored one grows the smallest such; one that contains stored ones replaces them, grown to hold them; any
    other is appended. Returns ``(rows in use, added, merged)``; a norm is added in NumPy's order."""
    added = merged = 0
    for i in range(new_c.shape[0]):
        cx, cy, cz, rho = new_c[i, 0], new_c[i, 1], new_c[i, 2], new_rho[i]
        j, rj = -1, math.inf
        for s in range(n):
            if alive[s]:
                dx, dy, dz = C[s, 0] - cx, C[s, 1] - cy, C[s, 2] - cz
                gap = math.sqrt((dx * dx + dy * dy) + dz * dz)
                if gap + rho <= R[s] + merge_growth and R[s] < rj:
                    j, rj = s, R[s]
        if j >= 0:
            dx, dy, dz = C[j, 0] - cx, C[j, 1] - cy, C[j, 2] - cz
            R[j] = max(R[j], math.sqrt((dx * dx + dy * dy) + dz * dz) + rho)
            G[j, :6] = 0.0
            G[j, 6] = math.nan
            S[j] = now
            merged += 1
            continue
        grown, contains = rho, False
        for s in range(n):
            if alive[s]:
                dx, dy, dz = C[s, 0] - cx, C[s, 1] - cy, C[s, 2] - cz
                gap = math.sqrt((dx * dx + dy * dy) + dz * dz)
                if gap + R[s] <= rho + merge_growth:
                    alive[s] = False
                    grown = max(grown, gap + R[s])
                    contains = True
        C[n, 0], C[n, 1], C[n, 2], S[n], alive[n] = cx, cy, cz, now, True
        if contains:
            R[n] = grown
            G[n, :6] = 0.0
            G[n, 6] = math.nan
            merged += 1
        else:
            R[n] = rho
            G[n, :] = new_gen[i, :]
            added += 1
        n += 1
    return n, added, merged


_COMPILED: list[bool] = []


def _compile_kernels() -> None:
    """Compile (or load from numba's disk cache) the kernels the model calls every step, once per process: at
    the first model's construction, not inside a control step."""
    if _COMPILED:
        return
    z3, z = np.zeros((1, 3)), np.zeros(1)
    _seen_free_kernel(z3, z3, z, z, z3, z, np.zeros((1, 7)), 0.1, 0.9, 0.0, np.zeros(1, dtype=np.bool_))
    segment_distances(z3, z3, z3)
    _insert_kernel(np.zeros((1, 3)), np.zeros(1), np.zeros((1, 7)), np.zeros(1), np.zeros(1, dtype=np.bool_), 0,
                   np.zeros((0, 3)), np.zeros(0), np.zeros((0, 7)), 0.0, 0.0)
    _COMPILED.append(True)


def cap_sphere(apex: np.ndarray, axis: np.ndarray, r: float, sensor: EchoSensorModel) -> tuple[np.ndarray, float]:
    """The sphere (centre, radius; m) containing the cone cap at range ``r`` (module docstring)."""
    a = sensor.half_angle
    centre = np.asarray(apex, float) + r * 0.5 * (1.0 + math.cos(a)) * np.asarray(axis, float)
    rho = r * math.hypot(math.sin(a), 0.5 * (1.0 - math.cos(a))) + 3.0 * sensor.noise_std + sensor.resolution
    return centre, rho


@dataclass(frozen=True)
class ModelUpdate:
    """What one sensing step did to the model (counts)."""

    added: int
    merged: int
    explained: int
    seen_free: int
    passed: int
    stale: int = 0


class SensedModel:
    """Spheres around every echo the arm measured (module docstring).

    Args:
        sensor: the echo-sensor model (cone, noise, resolution).
        model_range: echoes beyond this range are not stored, m.
        merge_growth: largest radius growth of a merge, m.
        forget_behind: the *passed* distance, m.
        known: known geometry (anything with ``point_clearance(points) -> (n,)``, m) that explains echoes.
        max_spheres: hard bound on the count; beyond it the spheres farthest from the arm go first.
        forget_after: seconds after which a sphere no echo has confirmed is forgotten (None: never).

    Attributes set after construction: ``inflation_rate`` (m/s), ``inflation_offset`` (s) and
    ``inflation_cap`` (m), see :meth:`effective_radii`; ``keep_near`` (m) and ``keep_near_for`` (s), see *stale*.
    """

    def __init__(self, sensor: EchoSensorModel, *, model_range: float = 0.4, merge_growth: float = 0.004,
                 forget_behind: float = 0.25, known=None, max_spheres: int = 5000, forget_after: float | None = None):
        if not (model_range > 0 and merge_growth >= 0 and forget_behind > 0 and max_spheres > 0):
            raise InvalidSetting("SensedModel needs model_range > 0, merge_growth >= 0, forget_behind > 0, max_spheres > 0")
        if forget_after is not None and not (math.isfinite(forget_after) and forget_after > 0):
            raise InvalidSetting(f"SensedModel.forget_after must be a positive number of seconds or None, got {forget_after!r}")
        self.forget_after = None if forget_after is None else float(forget_after)
        #: growth of every sphere with its age, m/s (a moving world; 0: static), and the latency added to the age, s
        self.inflation_rate = 0.0
        self.inflation_offset = 0.0
        #: the growth stops at this many m; stale spheres closer than ``keep_near`` (m) to the arm are kept
        self.inflation_cap = math.inf
        self.keep_near = 0.0
        self.keep_near_for = 0.0
        self.sensor = sensor
        self.model_range = float(model_range)
        self.merge_growth = float(merge_growth)
        self.forget_behind = float(forget_behind)
        self.known = known
        self.max_spheres = int(max_spheres)
        self.centres = np.zeros((0, 3))
        self.radii = np.zeros(0)
        #: spheres forgotten as *passed* (not seen free): the obstacles are still there, the arm is past them
        self.passed = np.zeros((0, 4))
        # the cone that produced each sphere: apex, axis, range (NaN range: merged, no single cone)
        self._gen = np.zeros((0, 7))
        #: time of the last echo inside each sphere, s
        self.stamps = np.zeros(0)
        self._now = 0.0
        _compile_kernels()

    def __len__(self) -> int:
        return len(self.radii)

    def __reduce__(self):
        """Pickled with every array attribute in one byte string (:func:`planner.core.packing.pack`): the
        sensed model crosses to the planner worker with every request."""
        state = vars(self)
        names = tuple(k for k, v in state.items() if type(v) is np.ndarray and v.dtype == np.float64)
        shapes, data = pack(*(state[k] for k in names))
        rest = {k: v for k, v in state.items() if k not in names}
        return _model_from_wire, (type(self), rest, names, shapes, data)

    # ------------------------------------------------------------------ update
    def _seen_free(self, observations) -> np.ndarray:
        """Mask of stored spheres inside the observed free space of any cone of ``observations``."""
        n = len(self.radii)
        if n == 0 or not observations:
            return np.zeros(n, dtype=bool)
        tol = 3.0 * self.sensor.noise_std + self.sensor.resolution
        apex = np.ascontiguousarray(np.concatenate([o.apexes for o in observations]), dtype=float)  # (m, 3)
        axis = np.ascontiguousarray(np.repeat(np.array([o.axis for o in observations], float), 3, axis=0))
        rng = np.array([np.nan if r is None else r for o in observations for r in o.ranges], float)
        length = np.where(np.isnan(rng), self.sensor.max_range, rng - tol)  # (m,)
        out = np.zeros(n, dtype=np.bool_)
        _seen_free_kernel(apex, axis, rng, length, np.ascontiguousarray(self.centres, dtype=float),
                          np.ascontiguousarray(self.radii, dtype=float), np.ascontiguousarray(self._gen, dtype=float),
                          float(self.sensor.half_angle), _SAME_COS, float(tol), out)
        return out

    def _keep(self, keep: np.ndarray) -> None:
        self.centres, self.radii, self._gen = self.centres[keep], self.radii[keep], self._gen[keep]
        self.stamps = self.stamps[keep]

    def update(self, observations, chain_points: np.ndarray | None = None, q0: float | None = None,
               approach_sign: float = 1.0, t: float | None = None) -> ModelUpdate:
        """Feed one sensing step (all triplets), taken with the arm at ``chain_points`` ((N+1, 3), m) and azimuth ``q0``.

        ``t`` (s) stamps the step's echoes (default: the previous stamp); with ``forget_after`` set, the
        spheres no echo has confirmed since ``t - forget_after`` are forgotten first.
        """
        observations = list(observations)
        if t is not None:
            self._now = max(self._now, float(t))
        stale = 0
        if self.forget_after is not None and len(self.radii) and \
                float(self.stamps.min()) < self._now - self.forget_after:
            old = self.stamps < self._now - self.forget_after
            if chain_points is not None and self.keep_near > 0:
                # a sphere beside the arm may be an obstacle in a blind spot of the cones: kept keep_near_for
                # seconds longer, unless seen free
                d = segment_distances(chain_points[:-1], chain_points[1:], self.centres).min(axis=0) - self.radii
                near = (d <= self.keep_near) & (self.stamps >= self._now - self.forget_after - self.keep_near_for)
                old &= ~near
            stale = int(old.sum())
            if stale:
                self._keep(~old)
        mask = self._seen_free(observations)
        seen_free = int(mask.sum())
        if seen_free:
            self._keep(~mask)
        added = merged = explained = 0
        caps = [(cap_sphere(apex, o.axis, r, self.sensor), apex, o.axis, r) for o in observations
                if o.ranges != _NO_ECHO for apex, r in zip(o.apexes, o.ranges)
                if r is not None and r <= self.model_range]
        if caps and self.known is not None:  # the echoes the known geometry explains, in one query
            d = self.known.point_clearance(np.array([c for (c, _), *_ in caps]))
            explained = int(np.sum(d <= np.array([rho for (_, rho), *_ in caps])))
            caps = [cap for cap, di in zip(caps, d) if not float(di) <= cap[0][1]]
        if caps:
            added, merged = self._insert_many(np.array([c for (c, _), *_ in caps]),
                                              np.array([rho for (_, rho), *_ in caps], float),
                                              np.array([[*apex, *axis, r] for _, apex, axis, r in caps], float))
        passed = 0
        if chain_points is not None and q0 is not None and len(self.radii):
            behind = -np.sign(approach_sign or 1.0) * (-np.sin(q0) * self.centres[:, 0] + np.cos(q0) * self.centres[:, 1])
            far_behind = behind - self.radii > self.forget_behind
            many = len(self.radii) > self.max_spheres
            if far_behind.any() or many:  # (the distances are needed only then)
                d = segment_distances(chain_points[:-1], chain_points[1:], self.centres).min(axis=0) - self.radii
                gone = far_behind & (d > self.forget_behind)
                passed = int(gone.sum())
                if passed:
                    self.passed = np.vstack([self.passed, np.column_stack([self.centres[gone], self.radii[gone]])])
                    self._keep(~gone)
                if len(self.radii) > self.max_spheres:
                    self._keep(np.argsort(d[~gone])[: self.max_spheres])
        return ModelUpdate(added, merged, explained, seen_free, passed, stale)

    def _insert_many(self, c: np.ndarray, rho: np.ndarray, gen: np.ndarray) -> tuple[int, int]:
        """:meth:`_insert` of the spheres ``(c, rho)`` ((k, 3), (k,); m) with their generating cones ``gen``
        (k, 7), one after the other, in one compiled pass: ``(added, merged)``."""
        n, k = len(self.radii), len(rho)
        C = np.empty((n + k, 3))
        R, S, G = np.empty(n + k), np.empty(n + k), np.empty((n + k, 7))
        C[:n], R[:n], S[:n], G[:n] = self.centres, self.radii, self.stamps, self._gen
        alive = np.zeros(n + k, dtype=np.bool_)
        alive[:n] = True
        used, added, merged = _insert_kernel(C, R, G, S, alive, n, np.ascontiguousarray(c, dtype=float),
                                             np.ascontiguousarray(rho, dtype=float),
                                             np.ascontiguousarray(gen, dtype=float), float(self._now),
                                             float(self.merge_growth))
        keep = alive[:used]
        self.centres, self.radii, self.stamps, self._gen = C[:used][keep], R[:used][keep], S[:used][keep], \
            G[:used][keep]
        return int(added), int(merged)

    def _insert(self, c: np.ndarray, rho: float, gen: np.ndarray | None = None) -> tuple[int, int]:
        merged = np.concatenate([np.zeros(6), [np.nan]])
        gen = merged if gen is None else gen
        if len(self.radii):
            gap = np.linalg.norm(self.centres - c, axis=1)
            inside = gap + rho <= self.radii + self.merge_growth  # the new one is (almost) inside a stored one
            if np.any(inside):
                j = int(np.flatnonzero(inside)[np.argmin(self.radii[inside])])
                self.radii[j] = max(self.radii[j], gap[j] + rho)
                self._gen[j] = merged
                self.stamps[j] = self._now
                return 0, 1
            contains = gap + self.radii <= rho + self.merge_growth
            if np.any(contains):
                keep = ~contains
                grown = max(rho, float(np.max(gap[contains] + self.radii[contains])))
                self._keep(keep)
                self.centres = np.vstack([self.centres, c])
                self.radii = np.append(self.radii, grown)
                self._gen = np.vstack([self._gen, merged])
                self.stamps = np.append(self.stamps, self._now)
                return 0, 1
        self.centres = np.vstack([self.centres, c])
        self.radii = np.append(self.radii, rho)
        self._gen = np.vstack([self._gen, gen])
        self.stamps = np.append(self.stamps, self._now)
        return 1, 0

    def add_sphere(self, centre, radius: float) -> None:
        """Store a sphere directly (centre in m, radius in m), e.g. from a replayed model or a test."""
        self._insert(np.asarray(centre, float).reshape(3), float(radius))

    # ------------------------------------------------------------------ queries
    def advance(self, t: float) -> None:
        """The model's clock (s): with an ``inflation_rate`` the spheres grow with the time since their echo."""
        self._now = max(self._now, float(t))

    def snapshot(self, t: float) -> SensedModel:
        """A copy for the planner's queries (every array copied; the clearances, :meth:`nearest`,
        :meth:`effective_radii`), advanced to ``t`` (s): the caller goes on updating its own. It leaves out what
        only updates and reports use: the known geometry (None: the planner holds its own) and the spheres
        forgotten as *passed* (a list that grows with the run)."""
        m = object.__new__(type(self))
        for k, v in vars(self).items():
            setattr(m, k, v.copy() if isinstance(v, np.ndarray) else v)
        m.known = None
        m.passed = np.zeros((0, 4))
        m.advance(t)
        return m

    def effective_radii(self) -> np.ndarray:
        """Radii the queries use, m: ``rho + inflation_rate (now - stamp + inflation_offset)``. In a moving world
        (``inflation_rate`` the fastest obstacle speed assumed, m/s; ``inflation_offset`` the sensing latency, s)
        a sphere holds every place an obstacle point it saw can have reached since; 0 rate: the radii."""
        if not self.inflation_rate:
            return self.radii
        grow = self.inflation_rate * (self._now - self.stamps + self.inflation_offset)
        return self.radii + np.minimum(grow, self.inflation_cap)

    def link_clearances(self, chain_points: np.ndarray, link_radius: float) -> np.ndarray:
        """Clearance (m) of every link capsule to every sphere, (N, S): ``|c - seg| - rho - r_link``."""
        if not len(self.radii):
            return np.full((len(chain_points) - 1, 0), np.inf)
        d = segment_distances(chain_points[:-1], chain_points[1:], self.centres)
        return d - self.effective_radii()[None, :] - float(link_radius)

    def clearance(self, chain_points: np.ndarray, link_radius: float) -> float:
        """Smallest link-sphere clearance, m (+inf for an empty model)."""
        c = self.link_clearances(chain_points, link_radius)
        return float(c.min()) if c.size else math.inf

    def nearest(self, chain_points: np.ndarray, link_radius: float, k: int) -> np.ndarray:
        """The ``k`` spheres nearest the arm as columns ``(c, rho)``, (4, k); unused columns far away with radius 0."""
        out = np.zeros((4, k))
        out[:3, :] = FAR_AWAY[:, None]
        if len(self.radii) and k:
            c = self.link_clearances(chain_points, link_radius).min(axis=0)
            idx = np.argsort(c)[:k]
            out[:3, : len(idx)] = self.centres[idx].T
            out[3, : len(idx)] = self.effective_radii()[idx]
        return out

    def swept_clearance(self, chain_points_seq, link_radius: float) -> float:
        """Smallest clearance (m) over a sequence of chain poses (a densely sampled motion)."""
        return min((self.clearance(p, link_radius) for p in chain_points_seq), default=math.inf)


def _model_from_wire(cls, rest: dict, names: tuple, shapes: tuple, data: bytes) -> SensedModel:
    """The model of :meth:`SensedModel.__reduce__`."""
    m = object.__new__(cls)
    vars(m).update(rest)
    vars(m).update(zip(names, unpack(shapes, data)))
    return m
