"""Checks of scalar arguments, shared by the library and the CLI.

Each concept validates its own arguments in one place (the sensor model its
physics, the arm builder its geometry, the reader its limits); this module
only supplies the wording, so that the library and the CLI refuse the same
values with the same sentence. Every check raises :class:`InvalidSetting`, a
``ValueError``, whose message names the argument and the value given::

    >>> positive_int("n_links", 0)
    Traceback (most recent call last):
    ...
    planner.core.validation.InvalidSetting: n_links must be a positive integer, got 0

The CLI turns an :class:`InvalidSetting` (or any ``ValueError`` raised while
a command is being set up) into one line on stderr and exit status 2.
"""

from __future__ import annotations

import math
import numbers

from planner.core.errors import InvalidSetting

__all__ = ["InvalidSetting", "integer", "positive_int", "real", "positive_real", "non_negative_real"]




def integer(name: str, value: object, *, minimum: int | None = None, maximum: int | None = None, why: str = "") -> int:
    """``value`` as an ``int``, refusing bools, floats (even ``2.0``), and values outside ``[minimum, maximum]``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise InvalidSetting(f"{name} must be an integer, got {value!r}")
    v = int(value)
    tail = f" ({why})" if why else ""
    if minimum is not None and v < minimum:
        raise InvalidSetting(f"{name} must be >= {minimum}{tail}, got {v}")
    if maximum is not None and v > maximum:
        raise InvalidSetting(f"{name} must be <= {maximum}{tail}, got {v}")
    return v


def positive_int(name: str, value: object, *, maximum: int | None = None, why: str = "") -> int:
    """``value`` as an ``int >= 1`` (and ``<= maximum`` when given)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or int(value) < 1:
        raise InvalidSetting(f"{name} must be a positive integer, got {value!r}")
    return integer(name, value, maximum=maximum, why=why)


def real(
    name: str,
    value: object,
    *,
    unit: str = "",
    above: float | None = None,
    minimum: float | None = None,
    maximum: float | None = None,
    why: str = "",
) -> float:
    """``value`` as a finite ``float``.

    Args:
        name: the argument's name in the message.
        unit: appended to numbers in the message (``"m"``, ``"deg C"``).
        above: exclusive lower bound.
        minimum, maximum: inclusive bounds.
        why: a clause explaining a bound (``"absolute zero"``).
    """
    u = f" {unit}" if unit else ""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InvalidSetting(f"{name} must be a real number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise InvalidSetting(f"{name} must be finite, got {v!r}")
    tail = f" ({why})" if why else ""
    if above is not None and not v > above:
        raise InvalidSetting(f"{name} must be > {above:g}{u}{tail}, got {v:g}{u}")
    if minimum is not None and not v >= minimum:
        raise InvalidSetting(f"{name} must be >= {minimum:g}{u}{tail}, got {v:g}{u}")
    if maximum is not None and not v <= maximum:
        raise InvalidSetting(f"{name} must be <= {maximum:g}{u}{tail}, got {v:g}{u}")
    return v


def positive_real(name: str, value: object, *, unit: str = "", maximum: float | None = None) -> float:
    """``value`` as a finite ``float > 0``."""
    return real(name, value, unit=unit, above=0.0, maximum=maximum)


def non_negative_real(name: str, value: object, *, unit: str = "", maximum: float | None = None) -> float:
    """``value`` as a finite ``float >= 0``."""
    return real(name, value, unit=unit, minimum=0.0, maximum=maximum)
