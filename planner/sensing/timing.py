"""The echo-triplet board's timing (``firmware/echo_triplet``).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class FirmwareTiming:
    """How long the board (``firmware/echo_triplet``) takes: per sensor, the trigger pulse, the sensor's
    latency to raise the echo line, the echo pulse (``2 r / c``, or ``no_echo_us`` held high by an HC-SR04
    that hears nothing), then ``guard_us`` of quiet; after the three sensors, one line of ``line_bytes`` at
    ``baud`` (10 bits a byte, 8N1). A cycle therefore lasts ``sum_i sensor_us(t_i) + line_us`` us."""

    trigger_us: float = 12.0  # the trigger pulse, us
    latency_us: float = 200.0  # from the trigger's end to the echo line's rise, us
    guard_us: float = 10_000.0  # quiet after each echo (lets the last echo die out), us
    no_echo_us: float = 38_000.0  # how long an HC-SR04 that hears nothing holds its echo line high, us
    baud: int = 115_200  # the serial line, bit/s
    line_bytes: int = 48  # one protocol line with its terminator, bytes

    def sensor_us(self, echo_us: int) -> float:
        """Time one sensor takes, us, for the reported echo time ``echo_us`` (0: no echo)."""
        return self.trigger_us + self.latency_us + (self.no_echo_us if echo_us <= 0 else echo_us) + self.guard_us

    @property
    def line_us(self) -> float:
        """Time the line takes on the wire, us: ``10 line_bytes / baud``."""
        return self.line_bytes * 10 / self.baud * 1e6

    @property
    def worst_cycle_s(self) -> float:
        """The longest triplet cycle (three time-outs and the line), s."""
        return (3 * self.sensor_us(0) + self.line_us) * 1e-6
