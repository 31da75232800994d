"""The echo model's nearest surface inside a cone, as one compiled kernel per call.

:func:`cone_range` is the computation of :func:`planner.sensing.echo.nearest_in_cone` (the method is
stated in :mod:`planner.sensing.echo`) for one convex primitive in its own frame:

1. ``x0``, the primitive's point nearest the apex ``p``; if it is ``p`` the range is 0, if it lies in the
   cone ``{x : angle(x - p, u) <= alpha}`` the range is ``|x0 - p|``;
2. otherwise the minimiser lies on the cone's boundary: the entry distances of the boundary rays
   ``v(phi) = cos(alpha) u + sin(alpha) (cos(phi) e1 + sin(phi) e2)`` on a fan of ``n_fan`` angles
   (eight times finer, up to 11520 rays, when no ray of the fan hits), each cyclic local minimum of
   the fan refined by Brent's bounded minimisation (golden sections and parabolic steps) in
   ``[phi_i - step, phi_i + step]`` to :data:`PHI_TOL` rad.

A primitive is a ``kind`` (:data:`SPHERE`, :data:`HALFSPACE`, :data:`BOX`, :data:`CYLINDER`,
:data:`CAPSULE`) and four parameters ``prm`` (m): the radius; the unit normal and offset ``d`` of
``{x : n.x <= d}``; the three half sides; the radius and half length along z (cylinder and capsule).
Every function is compiled by :func:`planner.core.jit.jit` when numba is available and runs as the same
Python otherwise (the tests compare both).
"""

from __future__ import annotations

import math

import numpy as np

from planner.core.jit import jit

SPHERE, HALFSPACE, BOX, CYLINDER, CAPSULE = 0, 1, 2, 3, 4
#: the fan stops refining at this many rays (180, 1440, 11520)
MAX_FAN = 6000
#: Brent's absolute tolerance on the boundary angle, rad
PHI_TOL = 1e-12
#: the refined function is capped here (m) so that a missed ray compares
_CAP = 1e9
_GOLDEN = 0.5 * (3.0 - math.sqrt(5.0))
_SQRT_EPS = math.sqrt(2.2e-16)


@jit
def _sphere_entry(r, px, py, pz, vx, vy, vz):
    """Entry distance (m) of the unit ray ``p + t v`` into the sphere of radius ``r`` at the origin."""
    b = px * vx + py * vy + pz * vz
    c = px * px + py * py + pz * pz - r * r
    if c <= 0.0:
        return 0.0
    disc = b * b - c
    if disc < 0.0 or b > 0.0:
        return math.inf
    return -b - math.sqrt(disc)


@jit
def _slab(pk, vk, half, t0, t1):
    """The ray's parameter interval ``[t0, t1]`` cut by the slab ``|x_k| <= half``; ``(t0, t1, missed)``."""
    if abs(vk) < 1e-300:
        return t0, t1, abs(pk) > half
    a = (-half - pk) / vk
    b = (half - pk) / vk
    if a > b:
        a, b = b, a
    return max(t0, a), min(t1, b), False


@jit
def _cylinder_entry(r, hl, px, py, pz, vx, vy, vz):
    """Entry distance (m) into the cylinder ``x^2 + y^2 <= r^2, |z| <= hl``."""
    t0, t1, miss = _slab(pz, vz, hl, 0.0, math.inf)
    if miss:
        return math.inf
    qa = vx * vx + vy * vy
    qb = px * vx + py * vy
    qc = px * px + py * py - r * r
    if qa < 1e-300:
        if qc > 0.0:
            return math.inf
    else:
        disc = qb * qb - qa * qc
        if disc < 0.0:
            return math.inf
        sq = math.sqrt(disc)
        t0 = max(t0, (-qb - sq) / qa)
        t1 = min(t1, (-qb + sq) / qa)
    return t0 if t0 <= t1 else math.inf


@jit
def ray_entry(kind, prm, px, py, pz, vx, vy, vz):
    """Distance (m) along the unit ray ``p + t v`` (t >= 0) to its entry into the primitive; inf when it
    misses, 0 when ``p`` is inside."""
    if kind == SPHERE:
        return _sphere_entry(prm[0], px, py, pz, vx, vy, vz)
    if kind == HALFSPACE:
        depth = prm[0] * px + prm[1] * py + prm[2] * pz - prm[3]
        if depth <= 0.0:
            return 0.0
        nv = prm[0] * vx + prm[1] * vy + prm[2] * vz
        return depth / -nv if nv < 0.0 else math.inf
    if kind == BOX:
        t0, t1, m0 = _slab(px, vx, prm[0], 0.0, math.inf)
        t0, t1, m1 = _slab(py, vy, prm[1], t0, t1)
        t0, t1, m2 = _slab(pz, vz, prm[2], t0, t1)
        return math.inf if (m0 or m1 or m2 or t0 > t1) else t0
    if kind == CYLINDER:
        return _cylinder_entry(prm[0], prm[1], px, py, pz, vx, vy, vz)
    # CAPSULE: the first entry into the cylinder or either end sphere
    r, hl = prm[0], prm[1]
    best = min(_sphere_entry(r, px, py, pz - hl, vx, vy, vz), _sphere_entry(r, px, py, pz + hl, vx, vy, vz))
    if hl > 0.0:
        best = min(best, _cylinder_entry(r, hl, px, py, pz, vx, vy, vz))
    return best


@jit
def nearest_point(kind, prm, px, py, pz):
    """The primitive's point nearest ``p`` (``p`` itself when inside), m."""
    if kind == SPHERE:
        n = math.sqrt(px * px + py * py + pz * pz)
        if n <= prm[0]:
            return px, py, pz
        s = prm[0] / n
        return px * s, py * s, pz * s
    if kind == HALFSPACE:
        depth = prm[0] * px + prm[1] * py + prm[2] * pz - prm[3]
        if depth <= 0.0:
            return px, py, pz
        return px - depth * prm[0], py - depth * prm[1], pz - depth * prm[2]
    if kind == BOX:
        return (min(max(px, -prm[0]), prm[0]), min(max(py, -prm[1]), prm[1]), min(max(pz, -prm[2]), prm[2]))
    if kind == CYLINDER:
        r, hl = prm[0], prm[1]
        qx, qy = px, py
        rho = math.hypot(px, py)
        if rho > r:
            qx, qy = px * r / rho, py * r / rho
        return qx, qy, min(max(pz, -hl), hl)
    # CAPSULE
    r, hl = prm[0], prm[1]
    az = min(max(pz, -hl), hl)
    dz = pz - az
    n = math.sqrt(px * px + py * py + dz * dz)
    if n <= r:
        return px, py, pz
    s = r / n
    return px * s, py * s, az + dz * s


@jit
def _boundary_entry(kind, prm, p, u, e1, e2, ca, sa, phi):
    """Entry distance (m) of the cone's boundary ray at angle ``phi``, capped at ``_CAP``."""
    c, s = math.cos(phi), math.sin(phi)
    vx = ca * u[0] + sa * (c * e1[0] + s * e2[0])
    vy = ca * u[1] + sa * (c * e1[1] + s * e2[1])
    vz = ca * u[2] + sa * (c * e1[2] + s * e2[2])
    return min(ray_entry(kind, prm, p[0], p[1], p[2], vx, vy, vz), _CAP)


@jit
def _refine(kind, prm, p, u, e1, e2, ca, sa, lo, hi):
    """The least boundary entry (m) over ``phi`` in ``[lo, hi]``: Brent's bounded minimisation (a golden
    section where a parabola through the three best points is not acceptable), to :data:`PHI_TOL` rad."""
    a, b = lo, hi
    x = a + _GOLDEN * (b - a)
    w = v = x
    fx = _boundary_entry(kind, prm, p, u, e1, e2, ca, sa, x)
    fw = fv = fx
    d = 0.0
    e = 0.0
    for _ in range(500):
        xm = 0.5 * (a + b)
        tol1 = _SQRT_EPS * abs(x) + PHI_TOL / 3.0
        tol2 = 2.0 * tol1
        if abs(x - xm) <= tol2 - 0.5 * (b - a):
            break
        golden = True
        if abs(e) > tol1:
            r = (x - w) * (fx - fv)
            q = (x - v) * (fx - fw)
            pp = (x - v) * q - (x - w) * r
            q = 2.0 * (q - r)
            if q > 0.0:
                pp = -pp
            q = abs(q)
            e_prev = e
            e = d
            if abs(pp) < abs(0.5 * q * e_prev) and pp > q * (a - x) and pp < q * (b - x):
                golden = False
                d = pp / q
                if (x + d - a) < tol2 or (b - x - d) < tol2:
                    d = tol1 if xm >= x else -tol1
        if golden:
            e = (a - x) if x >= xm else (b - x)
            d = _GOLDEN * e
        step = d if abs(d) >= tol1 else (tol1 if d >= 0.0 else -tol1)
        xu = x + step
        fu = _boundary_entry(kind, prm, p, u, e1, e2, ca, sa, xu)
        if fu <= fx:
            if xu >= x:
                a = x
            else:
                b = x
            v, fv = w, fw
            w, fw = x, fx
            x, fx = xu, fu
        else:
            if xu < x:
                a = xu
            else:
                b = xu
            if fu <= fw or w == x:
                v, fv = w, fw
                w, fw = xu, fu
            elif fu <= fv or v == x or v == w:
                v, fv = xu, fu
    return fx


@jit
def cone_range(kind, prm, p, u, half_angle, n_fan):
    """Distance (m) from the apex ``p`` to the primitive's nearest point inside the cone of unit axis ``u``
    and half-angle ``half_angle`` (rad), both in the primitive's frame; inf when none (module docstring)."""
    x0, y0, z0 = nearest_point(kind, prm, p[0], p[1], p[2])
    wx, wy, wz = x0 - p[0], y0 - p[1], z0 - p[2]
    dist0 = math.sqrt(wx * wx + wy * wy + wz * wz)
    if dist0 == 0.0:
        return 0.0
    ca, sa = math.cos(half_angle), math.sin(half_angle)
    if wx * u[0] + wy * u[1] + wz * u[2] >= dist0 * ca:
        return dist0
    # e1 = u x h (h the x axis, or the y axis when u is near it), e2 = u x e1
    e1 = np.empty(3)
    e2 = np.empty(3)
    if abs(u[0]) < 0.9:
        e1[0], e1[1], e1[2] = 0.0, u[2], -u[1]
    else:
        e1[0], e1[1], e1[2] = -u[2], 0.0, u[0]
    n1 = math.sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2])
    e1 /= n1
    e2[0] = u[1] * e1[2] - u[2] * e1[1]
    e2[1] = u[2] * e1[0] - u[0] * e1[2]
    e2[2] = u[0] * e1[1] - u[1] * e1[0]
    n = n_fan
    while True:
        step = 2.0 * math.pi / n
        vals = np.empty(n)
        hit = False
        for i in range(n):
            vals[i] = _boundary_entry(kind, prm, p, u, e1, e2, ca, sa, i * step)
            hit = hit or vals[i] < _CAP
        if hit:
            break
        if n >= MAX_FAN:
            return math.inf
        n *= 8
    best = math.inf
    for i in range(n):
        f = vals[i]
        if f < best:
            best = f
        if f < _CAP and f <= vals[i - 1] and f <= vals[(i + 1) % n]:
            best = min(best, _refine(kind, prm, p, u, e1, e2, ca, sa, i * step - step, i * step + step))
    return best if best < _CAP else math.inf
