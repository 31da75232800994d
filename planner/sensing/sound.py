"""The speed of sound and the one conversion between an echo time and a range.

An echo pulse of ``t`` us is the sound's way out and back, so the range is

    r = c t / 2            [m],  t in us (times 1e-6 s/us),  c in m/s,

and conversely ``t = 2 r / c``. The speed of sound in dry air is
``c = 331.3 + 0.606 T`` m/s (``T`` in deg C). Every echo time the project
turns into a range (the sensor model, the protocol's readings, the
simulated board's answers) goes through :func:`range_from_echo` and
:func:`echo_from_range`.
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


def range_from_echo(echo_us: float, speed: float) -> float:
    """Range of an echo of ``echo_us`` us at the speed of sound ``speed`` (m/s): ``r = c t / 2``, m."""
    return 0.5 * speed * float(echo_us) * 1e-6


def echo_from_range(range_m: float, speed: float) -> float:
    """Echo time of a surface at ``range_m`` m at the speed of sound ``speed`` (m/s): ``t = 2 r / c``, us."""
    return 2.0 * float(range_m) / speed * 1e6
