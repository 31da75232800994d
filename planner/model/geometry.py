"""Distances between the arm's links and points, numerically (m).
"""

from __future__ import annotations

import numpy as np


def segment_distances(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Distances (m) from points ``c`` (S, 3) to segments ``[a_l, b_l]`` ((L, 3) each): shape (L, S)."""
    ab = b - a  # (L, 3)
    ac = c[None, :, :] - a[:, None, :]  # (L, S, 3)
    den = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-24)
    t = np.clip(np.einsum("lsj,lj->ls", ac, ab) / den[:, None], 0.0, 1.0)
    d = ac - t[..., None] * ab[:, None, :]
    return np.sqrt(np.einsum("lsj,lsj->ls", d, d))
