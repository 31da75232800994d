"""Locate an obstacle point from three echo ranges (paper eqs. 5-13).

Geometry (paper Fig. 9, with ``d1 = d2 = d``), all lengths in m, in the
*triplet frame*: origin ``O`` on the link, ``+X`` the viewing direction,

    A = (0,  d, -d),   B = (0, -d, -d),   C = (0,  d,  d).

The sensors measure ``Ra = |AP|``, ``Rb = |BP|``, ``Rc = |CP|`` to a common
point ``P = (X, Y, Z)``. The paper goes through the medians of the three
triangles that ``P`` forms with the sensor pairs. For a triangle with sides
``a, b`` meeting at ``P`` and base ``c``, the median from ``P`` has squared
length ``(2 a^2 + 2 b^2 - c^2) / 4`` (Apollonius). With ``|AB| = |AC| = 2d``
and ``|BC| = 2 sqrt(2) d``:

    (5)  R1 = |P O1|, O1 = (0, 0, -d):   R1^2 = (2 Ra^2 + 2 Rb^2 - 4 d^2) / 4
    (6)  R2 = |P O2|, O2 = (0, d, 0):    R2^2 = (2 Ra^2 + 2 Rc^2 - 4 d^2) / 4
    (7)  R3 = |P O|,  O  = (0, 0, 0):    R3^2 = (2 Rb^2 + 2 Rc^2 - 8 d^2) / 4

(eq. 7 as printed uses ``8 d^2 = |BC|^2``, which the derivation confirms).
Expanding the distances from ``O1``, ``O2`` and ``O``:

    (8)  R1^2 = X^2 + Y^2 + Z^2 + 2 d Z + d^2
    (9)  R2^2 = X^2 + Y^2 + Z^2 - 2 d Y + d^2
    (10) R3^2 = X^2 + Y^2 + Z^2

and subtracting (10) from (8) and (9):

    (11) Y = (R3^2 + d^2 - R2^2) / (2 d)
    (12) Z = (R1^2 - R3^2 - d^2) / (2 d)
    (13) X = + sqrt(R3^2 - Y^2 - Z^2)            (P lies in front: X >= 0)

**Deviation from the print.** The paper prints eq. (12) as
``Z = (R1^2 - R3^2 + d^2) / (2 d)``. From (8), ``R1^2 - R3^2 = 2 d Z + d^2``,
so the ``d^2`` term must be *subtracted*; the printed form returns ``Z + d``
(the height above ``O1`` rather than above ``O``). The round-trip tests in
``tests/sensing/test_trilateration.py`` decide: the derived sign is used.
Equivalently (substituting 5-7), ``Y = (Rb^2 - Ra^2) / (4 d)`` and
``Z = (Ra^2 - Rc^2) / (4 d)``, which the tests also check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.core.enums import StrEnum
from planner.core.validation import non_negative_real, positive_real
from planner.core.errors import InvalidSetting

#: HC-SR04 span, m (datasheet: 2 cm to 4 m).
DEFAULT_SPAN: tuple[float, float] = (0.02, 4.0)

#: Relative tolerance used to absorb rounding in the radicand of eq. (13) and
#: in the triangle inequalities (a fraction of the largest squared range).
_REL_TOL = 1e-12


class TrilaterationReason(StrEnum):
    """Why three ranges were rejected (:attr:`TrilaterationError.reason`); each member equals its string value."""

    NON_FINITE = "non-finite"
    OUT_OF_SPAN = "out-of-span"
    BAD_SPACING = "bad-spacing"
    TRIANGLE_INEQUALITY = "triangle-inequality"
    NEGATIVE_RADICAND = "negative-radicand"


class TrilaterationError(InvalidSetting):
    """The three ranges do not describe a point in front of the triplet.

    Attributes:
        reason: a :class:`TrilaterationReason`, one of ``"non-finite"``,
            ``"out-of-span"``, ``"bad-spacing"``, ``"triangle-inequality"``,
            ``"negative-radicand"``.
    """

    REASONS = tuple(TrilaterationReason)

    def __init__(self, reason: TrilaterationReason | str, message: str) -> None:
        if reason not in self.REASONS:
            raise InvalidSetting(f"unknown TrilaterationError reason {reason!r}")
        reason = TrilaterationReason(reason)
        super().__init__(f"{reason}: {message}")
        self.reason = reason


def sensor_positions(d: float) -> np.ndarray:
    """Rows A, B, C of the sensor positions in the triplet frame, shape (3, 3), m."""
    d = float(d)
    return np.array([[0.0, d, -d], [0.0, -d, -d], [0.0, d, d]])


def ranges_to_point(p: np.ndarray, d: float) -> np.ndarray:
    """Forward model: ``(|AP|, |BP|, |CP|)`` for a point ``p`` of the triplet frame, m."""
    p = np.asarray(p, dtype=float).reshape(3)
    return np.linalg.norm(sensor_positions(d) - p, axis=1)


@dataclass(frozen=True)
class Medians:
    """Squared medians of eqs. (5)-(7), m^2: ``R1^2 = |PO1|^2``, ``R2^2 = |PO2|^2``, ``R3^2 = |PO|^2``."""

    r1_sq: float
    r2_sq: float
    r3_sq: float

    @property
    def r1(self) -> float:
        return math.sqrt(self.r1_sq)

    @property
    def r2(self) -> float:
        return math.sqrt(self.r2_sq)

    @property
    def r3(self) -> float:
        return math.sqrt(self.r3_sq)


def _check_inputs(ra: float, rb: float, rc: float, d: float, span: tuple[float, float] | None) -> tuple[float, float, float, float]:
    try:
        vals = [float(ra), float(rb), float(rc), float(d)]
    except (TypeError, ValueError) as exc:
        raise TrilaterationError("non-finite", f"ranges must be real numbers ({exc})") from None
    for name, v in zip(("Ra", "Rb", "Rc", "d"), vals):
        if not math.isfinite(v):
            raise TrilaterationError("non-finite", f"{name} = {v!r}")
    ra, rb, rc, d = vals
    if d <= 0.0:
        raise TrilaterationError("bad-spacing", f"spacing d must be positive, got {d!r} m")
    if span is not None:
        lo, hi = span
        for name, v in zip(("Ra", "Rb", "Rc"), (ra, rb, rc)):
            if not lo <= v <= hi:
                raise TrilaterationError("out-of-span", f"{name} = {v:.6g} m outside the sensor span [{lo}, {hi}] m")
    else:
        for name, v in zip(("Ra", "Rb", "Rc"), (ra, rb, rc)):
            if v < 0.0:
                raise TrilaterationError("out-of-span", f"{name} = {v!r} m is negative")
    return ra, rb, rc, d


def _check_triangles(ra: float, rb: float, rc: float, d: float, unit: float = 1.0) -> None:
    """Each pair of ranges and the baseline between the two sensors must form a triangle.

    ``unit``: the length (m) the arguments are expressed in (messages report metres).
    """
    scale = max(ra, rb, rc, d)
    tol = 1e-12 * scale
    pairs = (("A", "B", ra, rb, 2.0 * d), ("A", "C", ra, rc, 2.0 * d), ("B", "C", rb, rc, 2.0 * math.sqrt(2.0) * d))
    for n1, n2, r1, r2, base in pairs:
        if abs(r1 - r2) > base + tol:
            raise TrilaterationError(
                "triangle-inequality",
                f"|R{n1.lower()} - R{n2.lower()}| = {abs(r1 - r2) * unit:.6g} m exceeds the baseline |{n1}{n2}| = {base * unit:.6g} m",
            )
        if r1 + r2 < base - tol:
            raise TrilaterationError(
                "triangle-inequality",
                f"R{n1.lower()} + R{n2.lower()} = {(r1 + r2) * unit:.6g} m is shorter than the baseline |{n1}{n2}| = {base * unit:.6g} m",
            )


def check_spacing(d: float) -> float:
    """The triplet spacing ``d`` (m) as a float; :class:`~planner.core.validation.InvalidSetting` unless finite and > 0.

    The check a setting (CLI option, pipeline parameter) gets once; a
    per-measurement call of :func:`trilaterate` with a bad ``d`` raises
    :class:`TrilaterationError` ``bad-spacing`` instead.
    """
    return positive_real("spacing", d, unit="m")


def check_resolution(resolution: float, name: str = "resolution") -> float:
    """The saturation tolerance (m) of :func:`is_saturated`; :class:`~planner.core.validation.InvalidSetting` unless finite and >= 0.

    ``name``: the argument's name in the message.
    """
    return non_negative_real(name, resolution, unit="m")


def _median_squares(ra: float, rb: float, rc: float, d: float, unit: float = 1.0) -> tuple[float, float, float]:
    """Eqs. (5)-(7) for lengths expressed in ``unit`` m; squares in ``unit^2``."""
    _check_triangles(ra, rb, rc, d, unit)
    r1_sq = (2.0 * ra * ra + 2.0 * rb * rb - 4.0 * d * d) / 4.0  # eq. (5), base |AB| = 2d
    r2_sq = (2.0 * ra * ra + 2.0 * rc * rc - 4.0 * d * d) / 4.0  # eq. (6), base |AC| = 2d
    r3_sq = (2.0 * rb * rb + 2.0 * rc * rc - 8.0 * d * d) / 4.0  # eq. (7), base |BC| = 2 sqrt(2) d
    for name, v in (("R1^2 (eq. 5)", r1_sq), ("R2^2 (eq. 6)", r2_sq), ("R3^2 (eq. 7)", r3_sq)):
        if v < 0.0:
            raise TrilaterationError("negative-radicand", f"{name} = {v * unit * unit:.6g} m^2 < 0")
    return r1_sq, r2_sq, r3_sq


def medians(ra: float, rb: float, rc: float, d: float, *, span: tuple[float, float] | None = DEFAULT_SPAN) -> Medians:
    """Squared medians ``R1^2, R2^2, R3^2`` of eqs. (5)-(7), m^2.

    Raises:
        TrilaterationError: non-finite or out-of-span ranges, ``d <= 0``,
            triangle-inequality violations, a negative radicand, or squares
            beyond the double range (``non-finite``: ranges above about
            1e154 m; :func:`trilaterate` rescales and has no such limit).
    """
    ra, rb, rc, d = _check_inputs(ra, rb, rc, d, span)
    sq = _median_squares(ra, rb, rc, d)
    if not all(math.isfinite(v) for v in sq):
        raise TrilaterationError("non-finite", f"squared medians overflow the double range (ranges up to {max(ra, rb, rc):.3g} m)")
    return Medians(*sq)


def trilaterate(
    ra: float,
    rb: float,
    rc: float,
    d: float,
    *,
    span: tuple[float, float] | None = DEFAULT_SPAN,
) -> np.ndarray:
    """The point ``P = (X, Y, Z)`` seen by the triplet, in the triplet frame, m.

    Args:
        ra, rb, rc: ranges measured by the sensors at A, B and C, m.
        d: triplet spacing (the paper's ``d``), m.
        span: admissible range interval of the sensor, m; ``None`` accepts
            any non-negative range (for geometric tests beyond the HC-SR04).

    Returns:
        ``numpy.ndarray`` of shape (3,), with ``X >= 0`` (the solution in
        front of the triplet; the mirror solution ``(-X, Y, Z)`` is behind
        the link and discarded).

    Raises:
        TrilaterationError: with ``reason`` naming why the ranges are not
            geometry: ``non-finite``, ``out-of-span``, ``bad-spacing``,
            ``triangle-inequality`` or ``negative-radicand``.

    Saturation (all three ranges equal, :func:`is_saturated`) is *not*
    rejected here: equal ranges are geometrically valid (a point on the
    normal through the triplet's centroid); the planner must test
    :func:`is_saturated` first and freeze.
    """
    ra, rb, rc, d = _check_inputs(ra, rb, rc, d, span)
    # Work in units of a power of two near the largest length: exact scaling,
    # and the squares below cannot overflow (or underflow) whatever the unit.
    scale = math.ldexp(1.0, math.frexp(max(ra, rb, rc, d))[1])
    ra, rb, rc, d_s = ra / scale, rb / scale, rc / scale, d / scale
    r1_sq, r2_sq, r3_sq = _median_squares(ra, rb, rc, d_s, scale)
    y = (r3_sq + d_s * d_s - r2_sq) / (2.0 * d_s)  # eq. (11)
    # eq. (12): the print has "+ d^2"; derivation from (8) gives "- d^2" (see module docstring).
    z = (r1_sq - r3_sq - d_s * d_s) / (2.0 * d_s)
    x_sq = r3_sq - y * y - z * z  # radicand of eq. (13)
    tol = _REL_TOL * max(r3_sq, d_s * d_s)
    if not all(math.isfinite(v) for v in (y, z, x_sq)):
        raise TrilaterationError(
            "non-finite", f"spacing d = {d:.3g} m is too small against ranges of {scale:.3g} m for double precision"
        )
    if x_sq < -tol:
        raise TrilaterationError(
            "negative-radicand",
            f"X^2 = R3^2 - Y^2 - Z^2 = {x_sq * scale * scale:.6g} m^2 < 0 (eq. 13): the three spheres do not meet",
        )
    x = math.sqrt(max(x_sq, 0.0))  # eq. (13)
    return np.array([x, y, z]) * scale


def is_saturated(ra: float, rb: float, rc: float, resolution: float) -> bool:
    """The paper's large-obstacle case: all three ranges equal within ``resolution`` (m).

    A wall (or any obstacle much larger than the triplet) facing the
    triplet returns the same range to all three sensors; the equations
    then locate a point on the triplet's normal that is not where the
    obstacle is, and the planner must freeze instead. Non-finite input is
    not saturation (it is an invalid measurement) and returns ``False``.
    """
    vals = (float(ra), float(rb), float(rc))
    if not all(math.isfinite(v) for v in vals):
        return False
    resolution = check_resolution(resolution)
    # a relative epsilon so that a spread of exactly one resolution step counts as equal
    return max(vals) - min(vals) <= resolution * (1.0 + 1e-9)
