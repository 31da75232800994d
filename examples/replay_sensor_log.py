"""Write a short sensor recording in the firmware's line protocol, play it back, print the critical points.

The board streams one line per measurement cycle, ``$ECHO,seq,millis,ta,tb,tc,status*CRC8`` (echo
times in us, 0 for a time-out; ``firmware/README.md``); ``planner sense --record`` keeps each line with
its receive time. Here a ball of radius 2 cm comes towards one triplet of the arm, from 25 cm to 7 cm, and
goes away again; the echo times are the sensor model's. The recording is then read back by the same
reader a serial port uses and fed to the one sensing pipeline as on a bench (as ``planner sense`` does:
the triplet held still at its placement on the arm): a critical point appears (half way between the
triplet's origin ``O`` and the obstacle point ``P``, in the world, m) when ``|OP|`` falls below
``create_below`` (0.09 m) and goes once the triplet sees the obstacle beyond ``release_above`` (0.17 m).

Run: ``python examples/replay_sensor_log.py``
"""

import tempfile
from pathlib import Path

import numpy as np

from planner import (
    EchoReading,
    EchoSimulator,
    LineRecorder,
    ReplayReader,
    SensingPipeline,
    Sphere,
    TripletReading,
    format_line,
    make_scenario,
)

scenario = make_scenario()  # the 4-link arm, 1 m reach, the default sensor layout
arm, q = scenario.arm, scenario.arm.neutral()  # stretched out, held still
frame = sorted(arm.sensor_frames)[0]
placement = arm.frame_placement(q, frame)  # the triplet frame in the world (its +x looks out)
distances = np.concatenate([np.linspace(0.25, 0.07, 10), np.linspace(0.07, 0.25, 10)])  # m, centre to origin

with tempfile.TemporaryDirectory() as tmp:
    log = Path(tmp) / "ball.log"
    with LineRecorder(log, overwrite=True) as recording:
        for seq, x in enumerate(distances):
            ball = Sphere(placement.act(np.array([x, 0.005, 0.0])), 0.02)
            (fired,) = EchoSimulator([ball], arm, frames=[frame]).fire(q)
            status = sum(1 << i for i, echo in enumerate(fired.echo_us) if echo == 0)  # bit i: sensor i timed out
            line = format_line(EchoReading(seq, 150 * seq, tuple(fired.echo_us), status))
            recording.write(line, t=1000.0 + 0.15 * seq)
            if seq == 0:
                print(f"the board's first line: {line!r}")
    print(f"recorded {len(distances)} lines in {log}")

    pipeline = SensingPipeline.for_arm(arm, scenario.settings, scenario.sensor, scenario.known)
    with ReplayReader(log) as reader:
        for board in reader.readings():
            reading = TripletReading(frame, board.echo_us, t=board.millis / 1000.0)
            seen = pipeline.step([pipeline.observe(reading, placement)], t=reading.t)  # no arm: the bench rule
            (observation,) = seen.observations
            points = "  ".join(np.array2string(p, precision=3) for p in seen.critical_points) or "-"
            print(f"seq {board.seq:2d}  {observation.status.value:9s}  critical points (world, m): {points}")
        print(f"reader: {reader.stats.as_dict()}")
