"""The speed of sound: what turns an echo time into a range (``r = c t / 2``).
"""

from __future__ import annotations

from planner.core.validation import real


#: Air temperatures the speed-of-sound law accepts, deg C: above absolute
#: zero, and at most 200 deg C (far beyond an HC-SR04's -15..70 deg C
#: operating range; the linear law is an approximation near room temperature).
TEMPERATURE_RANGE_C: tuple[float, float] = (-273.15, 200.0)


def check_temperature(temperature_c: float) -> float:
    """``temperature_c`` (deg C) as a float, or :class:`~planner.core.validation.InvalidSetting`
    when it is not finite, at or below absolute zero, or above 200 deg C."""
    lo, hi = TEMPERATURE_RANGE_C
    t = real("temperature", temperature_c, unit="deg C", above=lo, why="absolute zero is -273.15 deg C")
    return real("temperature", t, unit="deg C", maximum=hi, why="beyond the speed-of-sound law")


def speed_of_sound(temperature_c: float = 20.0) -> float:
    """Speed of sound in dry air, m/s: ``c = 331.3 + 0.606 T`` (``T`` in deg C, checked by :func:`check_temperature`)."""
    return 331.3 + 0.606 * check_temperature(temperature_c)
