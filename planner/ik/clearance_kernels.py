"""Kernels of the structured clearance solver: the chain on a family member, its sensitivities, the distances.

The clearance problems of :mod:`planner.ik.polynomial` (``extra_degree = e >= 1``) look for a polynomial of
degree ``K + e`` through the ``K = k + 2`` nodes (shoulder, target, ``k`` critical points, in the arm plane of
azimuth ``q0 = atan2(y*, x*)``, m). Every such polynomial is, exactly once,

    P(X) = I(X) + N(X) (s + sum_{i=1..e} t_i b_i(X)),     b_i(X) = Leg_i(2 X / R - 1) / R^(K - 1)

with ``I`` the interpolant of the nodes, ``N(X) = prod (X - X_node)``, ``Leg_i`` the Legendre polynomial
of degree ``i`` and ``R`` the arm's reach (m): the scale makes every ``t_i`` a length (m), the curve's
displacement at ``X ~ R``, and the Legendre basis keeps the directions apart on ``[0, R]`` (monomials
``X^i`` there are nearly collinear: coefficients in the thousands that cancel). For fixed free parameters
``t`` (e,), the chain on the curve is the square system of :mod:`planner.ik.chain_newton` in
``(X_1..X_{N-1}, s)`` with ``I_t = I + sum t_i b_i N`` in place of ``I``
(:func:`planner.ik.chain_newton.newton_core`): the joints ``(X_j, P(X_j))`` and the link lengths fix ``s``.

**Sensitivities** (:func:`family_chain`). With ``c_j(X, s; t) = 0`` the link equations and
``B_i(X) = b_i(X) N(X)``, the implicit function theorem gives ``(dX/dt_i, ds/dt_i)`` from
``J (dX, ds) = -dc/dt_i``, ``dc_j/dt_i = u_jz (B_i(X_j) - B_i(X_{j-1}))``: the same O(N) forward sweep as the
Newton step, one right-hand side per ``t_i``. Then ``dZ_j/dt_i = P'(X_j) dX_j + N(X_j) ds + B_i(X_j)`` and,
with ``phi_j = atan2(Z_j - Z_{j-1}, X_j - X_{j-1})`` and ``q_j = phi_{j-1} - phi_j``,
``dphi_j = (dX_j^l dZ_j^l' - dZ_j^l dX_j^l') / L_j^2`` (link components ``^l``, their derivatives ``'``).
World points: ``p_j = (X_j cos q0, X_j sin q0, h + Z_j)``.

**Distances** (:func:`clearance_rows`), the NLP's inequalities with their gradients in ``t`` (m per m):

* sphere ``(c, rho)`` and link ``[a, b]``: ``|c - a - tau (b - a)| - rho - r_link`` (``tau`` the clipped
  projection); ``d/da = n (1 - tau)``, ``d/db = n tau`` with ``n`` the unit vector from ``c`` to the nearest
  point (the envelope theorem: ``tau`` is optimal, clipped or not);
* floor: ``z_j - floor - r_link``, ``j = 1..N``;
* base capsule and mapped capsules ``(A, B, r)``: ``|p - seg| - r - r_link`` at ``samples`` points
  ``p = (1 - f) p_l + f p_{l+1}`` of every link (the base from the far joint of link 1 on), gradient
  ``n_p ((1 - f) dp_l + f dp_{l+1})``; one row per link and capsule, its nearest sample (the NLP's rows of
  one link are nearly parallel: the smallest is the one that binds, and it is exactly the NLP's least).

Everything works in caller-given arrays and is compiled by :func:`planner.core.jit.jit`.
"""

from __future__ import annotations

import math

from planner.ik.chain_newton import CONVERGED, SINGULAR, newton_core, pivot_sweep
from planner.core.jit import jit


@jit
def family_coefficients(I, Nc, t, Bc, Ip, Np):
    """``Ip = I + sum_i t_i b_i Nc`` and ``Np = Nc``, padded to ``len(Ip) = K + 1 + e`` (module docstring);
    ``Bc`` (e, e + 1) the coefficients of the ``b_i``, lowest order first."""
    M = Ip.shape[0]
    for i in range(M):
        Ip[i] = I[i] if i < I.shape[0] else 0.0
        Np[i] = Nc[i] if i < Nc.shape[0] else 0.0
    for i in range(t.shape[0]):
        for m in range(Bc.shape[1]):
            w = t[i] * Bc[i, m]
            for j in range(Nc.shape[0]):
                Ip[j + m] += w * Nc[j]


@jit
def _basis(Bc, i, x):
    """``b_i(x)`` (Horner on row ``i`` of ``Bc``)."""
    v = 0.0
    for m in range(Bc.shape[1] - 1, -1, -1):
        v = v * x + Bc[i, m]
    return v


@jit
def family_chain(L, xstar, X, s, tol, max_iter, I, Nc, t, Bc, h, q0, lo, hi,
                 Ip, Np, P, dP, Nv, c, alpha, beta, Xt, coef, q, pts, dX, dZ, Jq, Jp):
    """The chain on the family member ``t`` (m), its angles, points and sensitivities (module docstring).

    ``X`` (N+1,) and ``s`` start the Newton solve (``X`` updated in place). On convergence fills ``coef`` (the
    polynomial, lowest order first), ``q`` (N+1,) rad, ``pts`` (N+1, 3) m, ``dX, dZ`` (e, N+1), ``Jq``
    (e, N+1) rad/m and ``Jp`` (e, N+1, 3). Returns ``(status, s, min X step m, joint-limit excess rad)``:
    status a :mod:`planner.ik.chain_newton` code; the excess ``max(lo - q, q - hi, 0)`` over the joints.
    """
    n = L.shape[0]
    e = t.shape[0]
    family_coefficients(I, Nc, t, Bc, Ip, Np)
    status, it, s, res = newton_core(L, xstar, X, s, tol, max_iter, Ip, Np, P, dP, Nv, c, alpha, beta, Xt, coef)
    if status != CONVERGED:
        return status, s, -math.inf, math.inf
    c0 = math.cos(q0)
    s0 = math.sin(q0)
    # angles and points
    q[0] = q0
    phi_prev = 0.0
    dmin = math.inf
    for j in range(n + 1):
        pts[j, 0] = c0 * X[j]
        pts[j, 1] = s0 * X[j]
        pts[j, 2] = h + P[j]
    for j in range(1, n + 1):
        lx = X[j] - X[j - 1]
        dmin = min(dmin, lx)
        phi = math.atan2(P[j] - P[j - 1], lx)
        q[j] = -(phi - phi_prev)
        phi_prev = phi
    excess = 0.0
    for j in range(n + 1):
        excess = max(excess, lo[j] - q[j], q[j] - hi[j])
    # the sweep at the solution, one right-hand side dc/dt_i per free parameter (c is free work by now)
    for i in range(e):
        for j in range(1, n + 1):
            lx = X[j] - X[j - 1]
            lz = P[j] - P[j - 1]
            c[j - 1] = lz / math.sqrt(lx * lx + lz * lz) * (Nv[j] * _basis(Bc, i, X[j])
                                                            - Nv[j - 1] * _basis(Bc, i, X[j - 1]))
        ds = pivot_sweep(X, P, dP, Nv, c, alpha, beta)
        if not (ds == ds):
            return SINGULAR, s, dmin, excess
        dX[i, 0] = 0.0
        dX[i, n] = 0.0
        for j in range(1, n):
            dX[i, j] = alpha[j] + beta[j] * ds
        for j in range(n + 1):
            dZ[i, j] = dP[j] * dX[i, j] + Nv[j] * ds + Nv[j] * _basis(Bc, i, X[j])
        dphi_prev = 0.0
        Jq[i, 0] = 0.0
        for j in range(1, n + 1):
            lx = X[j] - X[j - 1]
            lz = P[j] - P[j - 1]
            dlx = dX[i, j] - dX[i, j - 1]
            dlz = dZ[i, j] - dZ[i, j - 1]
            dphi = (lx * dlz - lz * dlx) / (lx * lx + lz * lz)
            Jq[i, j] = -(dphi - dphi_prev)
            dphi_prev = dphi
        for j in range(n + 1):
            Jp[i, j, 0] = c0 * dX[i, j]
            Jp[i, j, 1] = s0 * dX[i, j]
            Jp[i, j, 2] = dZ[i, j]
    return CONVERGED, s, dmin, excess


@jit
def _point_segment(px, py, pz, ax, ay, az, bx, by, bz):
    """Distance (m) from ``p`` to ``[a, b]``, the clipped projection ``tau`` and the unit vector from the nearest
    point of the segment to ``p`` (zero when they coincide)."""
    ux = bx - ax
    uy = by - ay
    uz = bz - az
    den = ux * ux + uy * uy + uz * uz
    tau = ((px - ax) * ux + (py - ay) * uy + (pz - az) * uz) / den if den > 1e-24 else 0.0
    tau = min(1.0, max(0.0, tau))
    dx = px - (ax + tau * ux)
    dy = py - (ay + tau * uy)
    dz = pz - (az + tau * uz)
    d = math.sqrt(dx * dx + dy * dy + dz * dz)
    if d > 0.0:
        return d, tau, dx / d, dy / d, dz / d
    return d, tau, 0.0, 0.0, 0.0


@jit
def clearance_rows(pts, Jp, spheres, r_link, floor_z, has_floor, base, caps, samples, g, G):
    """Every clearance of the NLP at the chain ``pts`` (N+1, 3) and its gradient in ``t`` (module docstring).

    ``spheres`` (S, 4) rows ``(c, rho)``; ``floor_z`` used when ``has_floor``; ``base`` (0 or 1, 7) and
    ``caps`` (n, 7) capsule rows ``(A, B, r)``; ``samples`` points per link. Writes the clearances (m) into
    ``g`` and their gradients (m/m) into ``G`` (rows, e); returns the number of rows written, in the order
    spheres (sphere-major, then links), floor (joints 1..N), base (links 2..N), mapped (capsule-major).
    """
    n = pts.shape[0] - 1
    e = Jp.shape[0]
    row = 0
    for si in range(spheres.shape[0]):
        cx, cy, cz, rho = spheres[si, 0], spheres[si, 1], spheres[si, 2], spheres[si, 3]
        for l in range(n):
            d, tau, nx, ny, nz = _point_segment(cx, cy, cz, pts[l, 0], pts[l, 1], pts[l, 2],
                                                pts[l + 1, 0], pts[l + 1, 1], pts[l + 1, 2])
            g[row] = d - rho - r_link
            # n above points from the segment to c: the distance grows as the segment moves against it
            for i in range(e):
                va = nx * Jp[i, l, 0] + ny * Jp[i, l, 1] + nz * Jp[i, l, 2]
                vb = nx * Jp[i, l + 1, 0] + ny * Jp[i, l + 1, 1] + nz * Jp[i, l + 1, 2]
                G[row, i] = -((1.0 - tau) * va + tau * vb)
            row += 1
    if has_floor:
        for j in range(1, n + 1):
            g[row] = pts[j, 2] - floor_z - r_link
            for i in range(e):
                G[row, i] = Jp[i, j, 2]
            row += 1
    for kind in range(2):
        arr = base if kind == 0 else caps
        first = 1 if kind == 0 else 0
        for o in range(arr.shape[0]):
            ax, ay, az, bx, by, bz, rad = arr[o, 0], arr[o, 1], arr[o, 2], arr[o, 3], arr[o, 4], arr[o, 5], arr[o, 6]
            for l in range(first, n):
                best = math.inf
                for m in range(samples):
                    f = m / (samples - 1) if samples > 1 else 0.0
                    px = (1.0 - f) * pts[l, 0] + f * pts[l + 1, 0]
                    py = (1.0 - f) * pts[l, 1] + f * pts[l + 1, 1]
                    pz = (1.0 - f) * pts[l, 2] + f * pts[l + 1, 2]
                    d, tau, nx, ny, nz = _point_segment(px, py, pz, ax, ay, az, bx, by, bz)
                    if d < best:  # the nearest sample of the link: the row (the others are nearly parallel)
                        best = d
                        g[row] = d - rad - r_link
                        for i in range(e):
                            va = nx * Jp[i, l, 0] + ny * Jp[i, l, 1] + nz * Jp[i, l, 2]
                            vb = nx * Jp[i, l + 1, 0] + ny * Jp[i, l + 1, 1] + nz * Jp[i, l + 1, 2]
                            G[row, i] = (1.0 - f) * va + f * vb
                row += 1
    return row


def row_count(n_links: int, n_spheres: int, has_floor: bool, n_base: int, n_caps: int, samples: int) -> int:
    """Rows :func:`clearance_rows` writes for N links (its order)."""
    return n_spheres * n_links + (n_links if has_floor else 0) + n_base * (n_links - 1) + n_caps * n_links
