"""Configuration polynomials in the arm plane (paper eqs. 1-2).

The arm plane is the vertical plane of the base azimuth ``q0``. A world point
``w`` (m) has in-plane coordinates, measured from the shoulder,

    X = cos(q0) w_x + sin(q0) w_y,        Z = w_z - z_shoulder.

A configuration polynomial ``Z(X) = a0 + a1 X + ... + am X^m`` carries every
joint of the arm. Its degree is ``m = 2 + k`` for ``k`` critical points
(parabola in free space, cubic with one critical point, quartic with two).
It passes through the shoulder (``a0 = 0``), the end effector and every
critical point: ``k + 2`` interpolation conditions on ``k + 3``
coefficients, which leaves exactly one free coefficient. This module writes
the family as

    Z(X) = I(X) + s * N(X),   N(X) = X (X - X*) prod_i (X - X_ci),

with ``I`` the unique degree-``k+1`` interpolant of the conditions and ``s``
(1/m^(k+1)) the free coefficient: ``N`` vanishes at every interpolation node,
so every ``s`` satisfies them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from planner.core.errors import InvalidSetting


def degree_for(n_critical: int) -> int:
    """Degree of the configuration polynomial for ``n_critical`` critical points."""
    if n_critical < 0:
        raise InvalidSetting("n_critical must be >= 0")
    return 2 + int(n_critical)


def to_plane(points: np.ndarray, q0: float, shoulder_height: float) -> np.ndarray:
    """In-plane ``(X, Z)`` of world points (shape (3,) or (K, 3)), m."""
    p = np.asarray(points, dtype=float)
    X = np.cos(q0) * p[..., 0] + np.sin(q0) * p[..., 1]
    Z = p[..., 2] - shoulder_height
    return np.stack([X, Z], axis=-1)


def from_plane(XZ: np.ndarray, q0: float, shoulder_height: float) -> np.ndarray:
    """World points of in-plane ``(X, Z)`` coordinates at azimuth ``q0``, m."""
    XZ = np.asarray(XZ, dtype=float)
    X, Z = XZ[..., 0], XZ[..., 1]
    return np.stack([np.cos(q0) * X, np.sin(q0) * X, Z + shoulder_height], axis=-1)


def out_of_plane(points: np.ndarray, q0: float) -> np.ndarray:
    """Signed distance (m) of world points from the arm plane of azimuth ``q0``."""
    p = np.asarray(points, dtype=float)
    return -np.sin(q0) * p[..., 0] + np.cos(q0) * p[..., 1]


@dataclass(frozen=True)
class ConfigurationPolynomial:
    """``Z(X) = sum_i a_i X^i`` with ``coefficients = (a0, a1, ..., am)``, lowest order first."""

    coefficients: np.ndarray

    def __post_init__(self) -> None:
        c = np.asarray(self.coefficients, dtype=float).ravel()
        if c.size < 1 or not np.all(np.isfinite(c)):
            raise InvalidSetting("coefficients must be a non-empty finite vector")
        object.__setattr__(self, "coefficients", c)

    @property
    def degree(self) -> int:
        return self.coefficients.size - 1

    def __call__(self, X: float | np.ndarray) -> np.ndarray:
        return np.polynomial.polynomial.polyval(np.asarray(X, dtype=float), self.coefficients)

    def derivative(self) -> "ConfigurationPolynomial":
        d = np.polynomial.polynomial.polyder(self.coefficients)
        return ConfigurationPolynomial(d if d.size else np.zeros(1))

    def residuals(self, XZ: np.ndarray) -> np.ndarray:
        """Vertical residuals ``Z - P(X)`` (m) of in-plane points (K, 2)."""
        XZ = np.atleast_2d(XZ)
        return XZ[:, 1] - self(XZ[:, 0])

    @staticmethod
    def interpolate(nodes: np.ndarray, degree: int | None = None) -> "ConfigurationPolynomial":
        """The polynomial of degree ``len(nodes) - 1`` (or ``degree``, least squares) through ``nodes`` (K, 2)."""
        nodes = np.atleast_2d(np.asarray(nodes, dtype=float))
        deg = nodes.shape[0] - 1 if degree is None else degree
        X, Z = nodes[:, 0], nodes[:, 1]
        if len(np.unique(np.round(X, 12))) < len(X):
            raise InvalidSetting("interpolation nodes need distinct X")
        V = np.vander(X, deg + 1, increasing=True)
        coef = np.linalg.solve(V, Z) if V.shape[0] == V.shape[1] else np.linalg.lstsq(V, Z, rcond=None)[0]
        return ConfigurationPolynomial(coef)


@dataclass(frozen=True)
class PolynomialFamily:
    """The one-parameter family ``Z(X) = I(X) + s N(X)`` through shoulder, tip and critical points.

    Attributes:
        target: in-plane end-effector position ``(X*, Z*)``, m.
        critical: in-plane critical points, shape (k, 2), m.
    """

    target: np.ndarray
    critical: np.ndarray

    @staticmethod
    def through(target_xz: Sequence[float], critical_xz: np.ndarray | Sequence = ()) -> "PolynomialFamily":
        crit = np.asarray(critical_xz, dtype=float).reshape(-1, 2)
        return PolynomialFamily(np.asarray(target_xz, dtype=float).reshape(2), crit)

    @property
    def degree(self) -> int:
        return degree_for(self.critical.shape[0])

    @property
    def nodes(self) -> np.ndarray:
        return np.vstack([[0.0, 0.0], self.target, self.critical])

    def interpolant(self) -> np.ndarray:
        """Coefficients (degree+1, lowest first, top one zero) of ``I``."""
        I = ConfigurationPolynomial.interpolate(self.nodes).coefficients
        return np.concatenate([I, np.zeros(self.degree + 1 - I.size)])

    def null(self) -> np.ndarray:
        """Coefficients (degree+1) of ``N(X) = X (X - X*) prod (X - X_ci)``."""
        return np.polynomial.polynomial.polyfromroots(self.nodes[:, 0])

    def member(self, s: float) -> ConfigurationPolynomial:
        return ConfigurationPolynomial(self.interpolant() + s * self.null())

    def free_coefficient(self, poly: ConfigurationPolynomial) -> float:
        """The ``s`` of a member of the family (its leading coefficient)."""
        c = np.concatenate([poly.coefficients, np.zeros(max(0, self.degree + 1 - poly.coefficients.size))])
        return float(c[self.degree])
