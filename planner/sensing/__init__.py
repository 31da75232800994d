"""Obstacle sensing: echo-sensor model, trilateration, critical points, the Arduino link.

Data flow: board (``firmware/echo_triplet``) -> serial line
(:mod:`planner.sensing.protocol`) -> reader (:mod:`planner.sensing.arduino`)
-> ranges -> trilateration (:mod:`planner.sensing.trilateration`, paper
eqs. 5-13) -> critical point (:mod:`planner.sensing.critical`). The sensor
model (:mod:`planner.sensing.echo`) produces the same echo times in
simulation.
"""

from planner.sensing.critical import (
    CriticalEvent,
    CriticalPoint,
    CriticalPointTracker,
    SenseResult,
    SenseStatus,
    TripletPipeline,
    critical_point,
)
from planner.sensing.echo import (
    EchoSensorModel,
    SensorTriplet,
    TripletMeasurement,
    first_echo_range,
    nearest_in_cone,
    speed_of_sound,
)
from planner.sensing.protocol import EchoReading, ParseError, crc8, format_line, parse_line, parse_line_detailed
from planner.sensing.trilateration import (
    TrilaterationError,
    is_saturated,
    medians,
    ranges_to_point,
    sensor_positions,
    trilaterate,
)

__all__ = [
    "CriticalEvent",
    "CriticalPoint",
    "CriticalPointTracker",
    "EchoReading",
    "EchoSensorModel",
    "ParseError",
    "SenseResult",
    "SenseStatus",
    "SensorTriplet",
    "TrilaterationError",
    "TripletMeasurement",
    "TripletPipeline",
    "crc8",
    "critical_point",
    "first_echo_range",
    "format_line",
    "is_saturated",
    "medians",
    "nearest_in_cone",
    "parse_line",
    "parse_line_detailed",
    "ranges_to_point",
    "sensor_positions",
    "speed_of_sound",
    "trilaterate",
]
