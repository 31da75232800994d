"""Obstacle sensing: echo-sensor model, trilateration, the sensing pipeline, the Arduino link.

Data flow: board (``firmware/echo_triplet``) -> serial line
(:mod:`planner.sensing.protocol`) -> reader (:mod:`planner.sensing.arduino`)
-> the one sensing pipeline (:mod:`planner.sensing.pipeline`): echo times ->
ranges, saturation test and trilateration (:mod:`planner.sensing.readings`,
:mod:`planner.sensing.trilateration`, paper eqs. 5-13) -> sensed model
(:mod:`planner.sensing.model`) and critical points
(:mod:`planner.sensing.memory`). The sensor model
(:mod:`planner.sensing.echo`) produces the same echo times in simulation.
"""

from planner.sensing.echo import (
    EchoSensorModel,
    SensorModel,
    SensorTriplet,
    first_echo_range,
    nearest_in_cone,
)
from planner.sensing.sound import echo_from_range, range_from_echo, speed_of_sound
from planner.sensing.pipeline import Perception, SensingPipeline
from planner.sensing.protocol import EchoReading, ParseError, crc8, format_line, parse_line, parse_line_detailed
from planner.sensing.readings import TripletObservation, TripletReading, TripletStatus, interpret
from planner.sensing.trilateration import (
    TrilaterationError,
    TrilaterationReason,
    is_saturated,
    medians,
    ranges_to_point,
    sensor_positions,
    trilaterate,
)

__all__ = [
    "EchoReading",
    "EchoSensorModel",
    "ParseError",
    "Perception",
    "SensingPipeline",
    "SensorModel",
    "SensorTriplet",
    "TrilaterationError",
    "TrilaterationReason",
    "TripletObservation",
    "TripletReading",
    "TripletStatus",
    "crc8",
    "echo_from_range",
    "first_echo_range",
    "format_line",
    "interpret",
    "is_saturated",
    "medians",
    "nearest_in_cone",
    "parse_line",
    "parse_line_detailed",
    "range_from_echo",
    "ranges_to_point",
    "sensor_positions",
    "speed_of_sound",
    "trilaterate",
]
