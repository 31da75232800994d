"""Distances between the arm's links, segments and points, numerically (m).

One point-to-segment distance serves every numeric user (the sensed model, the critical-point memory, the
known geometry): for a segment ``[a, b]`` and a point ``c``,

    t* = clip((c - a) . (b - a) / |b - a|^2, 0, 1),    d = |c - a - t* (b - a)|      (m)

(a degenerate segment, ``a = b``, is the point ``a``). The symbolic (CasADi) twin of this formula, for the
NLPs, is :func:`planner.model.obstacles.segment_point_distance`.
"""

from __future__ import annotations

import math

import numpy as np

from planner.core.errors import InvalidSetting
from planner.core.jit import jit

#: points taken along a segment by the sampled segment-to-segment distance
SEGMENT_SAMPLES = 17
#: chains per batch of :func:`chains_sphere_clearance`
CHAINS_PER_BATCH = 256


@jit
def _segment_distances_kernel(a, b, c, out):  # pragma: no cover - numba
    """``out[l, s]`` = the distance (m) of ``c[s]`` to ``[a[l], b[l]]``: the module's formula, every dot product
    of three terms added as NumPy's ``einsum`` adds it, ``(x0 y0 + x2 y2) + x1 y1``, so the same number."""
    for l in range(a.shape[0]):
        ax, ay, az = a[l, 0], a[l, 1], a[l, 2]
        abx, aby, abz = b[l, 0] - ax, b[l, 1] - ay, b[l, 2] - az
        den = max((abx * abx + abz * abz) + aby * aby, 1e-24)
        for s in range(c.shape[0]):
            acx, acy, acz = c[s, 0] - ax, c[s, 1] - ay, c[s, 2] - az
            t = min(max(((acx * abx + acz * abz) + acy * aby) / den, 0.0), 1.0)
            dx, dy, dz = acx - t * abx, acy - t * aby, acz - t * abz
            out[l, s] = math.sqrt((dx * dx + dz * dz) + dy * dy)


def segment_distances(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Distances (m) from points ``c`` (S, 3) to segments ``[a_l, b_l]`` ((L, 3) each): shape (L, S).

    One compiled pass (:func:`planner.core.jit.jit`), no temporary arrays: the sensed model, the memory and the
    fast loop call it every control period on a few links and spheres, where NumPy's per-call overhead was
    most of the cost."""
    a = np.ascontiguousarray(a, dtype=float).reshape(-1, 3)
    b = np.ascontiguousarray(b, dtype=float).reshape(-1, 3)
    c = np.ascontiguousarray(c, dtype=float).reshape(-1, 3)
    if len(a) != len(b):
        raise InvalidSetting(f"segment_distances: {len(a)} segment starts but {len(b)} ends")
    out = np.empty((len(a), len(c)))
    _segment_distances_kernel(a, b, c, out)
    return out


def chains_sphere_clearance(chains: np.ndarray, spheres: np.ndarray) -> np.ndarray:
    """Per chain of ``chains`` (k, L+1, 3), the smallest surface distance (m) from its links to the spheres
    ``(c, rho)`` (S, 4): ``min_l,s |c_s - link_l| - rho_s`` (the formula of :func:`segment_distances`,
    batched over the chains): (k,); inf without spheres."""
    P = np.asarray(chains, float)
    sph = np.asarray(spheres, float).reshape(-1, 4)
    out = np.full(len(P), np.inf)
    if not len(sph):
        return out
    for i in range(0, len(P), CHAINS_PER_BATCH):  # bounded memory: (batch, L, S, 3) floats at a time
        a, ab = P[i : i + CHAINS_PER_BATCH, :-1], np.diff(P[i : i + CHAINS_PER_BATCH], axis=1)  # (k, L, 3)
        ac = sph[None, None, :, :3] - a[:, :, None, :]  # (k, L, S, 3)
        den = np.maximum(np.einsum("klj,klj->kl", ab, ab), 1e-24)
        t = np.clip(np.einsum("klsj,klj->kls", ac, ab) / den[..., None], 0.0, 1.0)
        d = np.linalg.norm(ac - t[..., None] * ab[:, :, None, :], axis=3) - sph[None, None, :, 3]
        out[i : i + CHAINS_PER_BATCH] = d.min(axis=(1, 2))
    return out


def point_segment_distances(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances (m) from points ``p`` (n, 3) to the one segment ``[a, b]``: shape (n,)."""
    a = np.asarray(a, float).reshape(1, 3)
    b = np.asarray(b, float).reshape(1, 3)
    return segment_distances(a, b, np.atleast_2d(np.asarray(p, float)))[0]


@jit
def point_segment(px, py, pz, ax, ay, az, bx, by, bz):  # pragma: no cover - numba
    """The distance (m) of the point ``p`` to ``[a, b]``, the module's formula on scalars."""
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = px - ax, py - ay, pz - az
    den = max((abx * abx + abz * abz) + aby * aby, 1e-24)
    t = min(max(((acx * abx + acz * abz) + acy * aby) / den, 0.0), 1.0)
    dx, dy, dz = acx - t * abx, acy - t * aby, acz - t * abz
    return math.sqrt((dx * dx + dz * dz) + dy * dy)


@jit
def links_segment_min(P, first, a, b, samples):  # pragma: no cover - numba
    """The smallest distance (m) from the links ``P[j] -> P[j+1]``, ``j >= first``, each sampled at ``samples``
    evenly spaced points (both ends), to the segment ``[a, b]``; inf when there is no such link."""
    best = math.inf
    for j in range(first, P.shape[0] - 1):
        for m in range(samples):
            f = m / (samples - 1) if samples > 1 else 0.0
            best = min(best, point_segment(P[j, 0] + f * (P[j + 1, 0] - P[j, 0]),
                                           P[j, 1] + f * (P[j + 1, 1] - P[j, 1]),
                                           P[j, 2] + f * (P[j + 1, 2] - P[j, 2]),
                                           a[0], a[1], a[2], b[0], b[1], b[2]))
    return best


def links_segment_distance(chain_points: np.ndarray, a: np.ndarray, b: np.ndarray,
                           samples: int = SEGMENT_SAMPLES) -> float:
    """Smallest distance (m) between the links ``P[j] -> P[j+1]`` of a chain ``P`` (N+1, 3) and the segment
    ``[a, b]``: every link sampled at ``samples`` evenly spaced points (both ends included), each projected on
    the segment (:func:`links_segment_min`). The sampled value is an upper bound of the exact distance, by at
    most half a sample spacing of the longest link; inf for a chain of one point."""
    P = np.ascontiguousarray(chain_points, dtype=float).reshape(-1, 3)
    return float(links_segment_min(P, 0, np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel(),
                                   int(samples)))


def segment_segment_distance(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray,
                             samples: int = SEGMENT_SAMPLES) -> float:
    """Distance (m) between the segments ``[a0, a1]`` and ``[b0, b1]``, the first sampled as in
    :func:`links_segment_distance` (a chain of one link)."""
    return links_segment_distance(np.array([a0, a1], float), b0, b1, samples)
