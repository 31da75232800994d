"""``planner sense``: read the echo-triplet board (or a recording) and print what it sees.

    planner sense --port /dev/ttyACM0 [--baud 115200] [--record run.log]
    planner sense --replay run.log [--realtime]

Every valid frame goes through the one sensing pipeline
(:class:`planner.sensing.pipeline.SensingPipeline`, the planner's own) as a
:class:`~planner.sensing.readings.TripletReading` of a single triplet on a
bench (no arm: the critical point is created when ``|OP| < --create-below`` and released when the triplet sees its
obstacle beyond ``--release-above``, elsewhere, or nothing). For each frame
it prints the three ranges, the reading's status (``no_echo``, ``partial``,
``saturated``, ``located``, ``invalid``), the obstacle point ``P`` (triplet
frame, m; trilaterated, or on the axis of a saturated reading), and the
critical point when one is active (world frame when ``--frame``/``--q``
place the triplet on the N-link arm, otherwise the triplet frame). A
saturated reading (a large obstacle) is a freeze (with ``--danger-distance``: only
closer than that, as in the planner). At the end it prints the
reader's counters. Exit status: 0 when at least one valid frame was read, 1
otherwise, 2 on a usage error or an invalid setting (one line on stderr),
decided before the source is opened or a recording touched: a port that
cannot be opened, a missing recording, an impossible temperature, spacing or
threshold. The checks are the library's own (sensor physics, trilateration,
critical-point memory, reader); this module only parses. The options are the
library's names: ``--create-below``, ``--release-above``, ``--danger-distance``
and ``--saturation-tolerance`` are :class:`~planner.sensing.pipeline.SensingPipeline`'s
fields, ``--temperature-c`` the sensor model's, ``--spacing`` the triplet's.

``python -m planner.cli.sense sense ...`` runs it alone (the ``sense`` word is optional).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from typing import Any

import numpy as np
import pinocchio as pin

import robots
from planner.cli.contract import CliParser, renamed, run
from planner.core.errors import InvalidSetting
from planner.sensing.arduino import ReplayReader, SerialReader, check_limits, check_record_path
from planner.sensing.echo import EchoSensorModel
from planner.sensing.pipeline import Perception, SensingPipeline
from planner.sensing.protocol import EchoReading
from planner.sensing.readings import TripletObservation, TripletReading, TripletStatus
from planner.sensing.sound import check_temperature
from planner.sensing.trilateration import check_resolution, check_spacing

#: the bench triplet's spacing ``d`` without ``--spacing`` or ``--frame``, m
BENCH_SPACING = 0.02
#: ``--release-above`` without the option: this times ``--create-below``
RELEASE_FACTOR = 1.2
#: the options renamed to the library's names (old -> new)
RENAMED = {"--threshold": "--create-below", "--release": "--release-above", "--danger": "--danger-distance",
           "--resolution": "--saturation-tolerance", "--temperature": "--temperature-c"}


def _fmt(v: float | None) -> str:
    return "   --  " if v is None else f"{v:7.4f}"


def _vec(v: np.ndarray) -> str:
    return "(" + ", ".join(f"{x:+.4f}" for x in v) + ")"


def _joint_angles(text: str, nq: int) -> np.ndarray:
    """``--q``: ``nq`` comma-separated finite joint angles, rad."""
    try:
        q = np.array([float(x) for x in text.split(",")])
    except ValueError:
        q = np.zeros(0)
    if q.shape != (nq,) or not np.all(np.isfinite(q)):
        raise InvalidSetting(f"--q needs {nq} comma-separated finite joint angles in rad, got {text!r}")
    return q


def _placement(args: argparse.Namespace) -> tuple[pin.SE3, str]:
    if args.frame is None:
        if args.q is not None:
            raise InvalidSetting("--q needs --frame")
        return pin.SE3.Identity(), "triplet"
    arm = robots.nlink_arm(n_links=args.n_links)
    if args.frame not in arm.sensor_frames:
        raise InvalidSetting(f"{arm.name} has no triplet frame {args.frame!r} (has {sorted(arm.sensor_frames)})")
    q = arm.neutral() if args.q is None else _joint_angles(args.q, arm.nq)
    if args.spacing is None:
        args.spacing = arm.sensor_frames[args.frame].spacing
    return arm.frame_placement(q, args.frame), args.frame


def _source_options(args: argparse.Namespace) -> None:
    if (args.port is None) == (args.replay is None):
        raise InvalidSetting("give exactly one of --port or --replay")
    if args.replay is not None and args.record is not None:
        raise InvalidSetting("--record applies to --port (a replay is already a recording)")
    if args.port is not None and args.realtime:
        raise InvalidSetting("--realtime applies to --replay")
    if args.overwrite and args.record is None:
        raise InvalidSetting("--overwrite applies to --record")


def _pipeline(args: argparse.Namespace, frame: str) -> SensingPipeline:
    """The bench pipeline of one triplet ``frame`` (every setting checked by the library)."""
    sensor = EchoSensorModel(temperature_c=args.temperature_c)
    spacing = check_spacing(args.spacing if args.spacing is not None else BENCH_SPACING)
    release = RELEASE_FACTOR * args.create_below if args.release_above is None else args.release_above
    danger = {} if args.danger_distance is None else {"danger_distance": args.danger_distance}
    return SensingPipeline(sensor, {frame: spacing}, create_below=args.create_below, release_above=release,
                           saturation_tolerance=args.saturation_tolerance, **danger)


def triplet_reading(reading: EchoReading, frame: str) -> TripletReading:
    """The board's reading as the pipeline's: a timed-out sensor is a 0 us echo; ``t = millis / 1000`` s."""
    echo = tuple(0 if to else int(t) for t, to in zip(reading.echo_us, reading.timed_out))
    return TripletReading(frame, echo, t=reading.millis / 1000.0)  # type: ignore[arg-type]


def critical_event(perception: Perception) -> tuple[str, np.ndarray | None]:
    """What the step did to the (single) triplet's critical point, and the active point (world, m).

    ``created`` (a new one, also when it replaces one released at the same step: the obstacle moved
    elsewhere), ``updated`` (active and measured at this step), ``held`` (active, not measured: a
    partial or rejected reading), ``removed``, ``none``.
    """
    active = {a.obstacle: a for a in perception.active}
    new = [i for i in perception.created if i in active]
    if new:
        return "created", active[new[-1]].critical_world
    if active:
        a = min(active.values(), key=lambda a: a.distance)
        return ("updated" if a.seen else "held"), a.critical_world
    if perception.released:
        return "removed", None
    return "none", None


def _record(reading: EchoReading, obs: TripletObservation, freeze: bool, event: str,
            world: np.ndarray | None) -> dict[str, Any]:
    return {
        "seq": reading.seq,
        "millis": reading.millis,
        "echo_us": list(reading.echo_us),
        "ranges": list(obs.ranges),
        "status": obs.status.value,
        "point": None if obs.p_local is None else obs.p_local.tolist(),
        "reason": obs.reason,
        "freeze": freeze,
        "critical_event": event,
        "critical_world": None if world is None else world.tolist(),
    }


def _line(reading: EchoReading, obs: TripletObservation, freeze: bool, event: str, world: np.ndarray | None,
          where: str) -> str:
    ra, rb, rc = obs.ranges
    line = f"seq={reading.seq:<6d} t={reading.millis / 1000:9.3f}s  Ra={_fmt(ra)} Rb={_fmt(rb)} Rc={_fmt(rc)} m  "
    if obs.status is TripletStatus.LOCATED:
        line += f"P={_vec(obs.p_local)} |OP|={obs.distance:.4f} m"  # type: ignore[arg-type]
    elif obs.status is TripletStatus.SATURATED:
        line += f"SATURATED (large obstacle){': freeze' if freeze else ''}, |OP|={obs.distance:.4f} m on the axis"
    elif obs.status is TripletStatus.INVALID:
        line += f"rejected: {obs.reason}"
    else:
        line += obs.status.value.replace("_", " ")
    if event != "none":
        line += f"  critical {event}"
        if world is not None:
            line += f" at {_vec(world)} ({where})"
    return line


def run_sense(args: argparse.Namespace) -> int:
    """Body of ``planner sense``; returns the exit status.

    Raises:
        ValueError, OSError: an invalid setting, a recording that cannot be
            read or written, a port that cannot be opened (exit status 2 in
            :func:`planner.cli.contract.run`), all before anything is read or written.
    """
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    _source_options(args)
    check_limits(args.max_lines, args.duration, args.max_readings)
    check_temperature(args.temperature_c)
    if args.saturation_tolerance is not None:
        check_resolution(args.saturation_tolerance, "saturation_tolerance")
    placement, frame = _placement(args)
    pipe = _pipeline(args, frame)
    where = "world" if args.frame is not None else "triplet"
    if args.replay is not None:
        reader: Any = ReplayReader(args.replay, realtime=args.realtime)
        stream = reader.readings(max_lines=args.max_lines, duration=args.duration, max_readings=args.max_readings)
    else:
        if args.record is not None:
            check_record_path(args.record)
        reader = SerialReader(args.port, args.baud, record=args.record, overwrite=args.overwrite)
        try:
            # opens the port (PortError at once when it cannot), then the recording
            stream = reader.readings(max_lines=args.max_lines, duration=args.duration, max_readings=args.max_readings)
        except BaseException:
            reader.close()
            raise
    n = 0
    out = sys.stdout
    try:
        for reading in stream:
            obs = pipe.observe(triplet_reading(reading, frame), placement)
            perception = pipe.step([obs], t=reading.millis / 1000.0)  # no arm: the bench release rule
            n += 1
            event, world = critical_event(perception)
            # a large obstacle: at any range, or (--danger-distance) closer than the planner's danger distance
            freeze = obs.status is TripletStatus.SATURATED if args.danger_distance is None else bool(perception.danger)
            if args.json:
                out.write(json.dumps(_record(reading, obs, freeze, event, world)) + "\n")
            else:
                out.write(_line(reading, obs, freeze, event, world, where) + "\n")
            out.flush()
            if args.max_readings is not None and n >= args.max_readings:
                break
    except KeyboardInterrupt:
        pass
    finally:
        if hasattr(reader, "close"):
            reader.close()
    st = reader.stats
    summary = ", ".join(f"{k}={v}" for k, v in st.as_dict().items())
    print(f"# readings={n} {summary}", file=sys.stderr if args.json else out)
    return 0 if n > 0 else 1


def configure_parser(p: argparse.ArgumentParser) -> None:
    src = p.add_argument_group("source (exactly one)")
    src.add_argument("--port", help="serial device or pyserial URL of the board (e.g. /dev/ttyACM0, a pty)")
    src.add_argument("--replay", metavar="FILE", help="play back a recording made with --record")
    p.add_argument("--baud", type=int, default=115200, help="line speed (default 115200)")
    p.add_argument("--record", metavar="FILE",
                   help="append every raw line received to FILE (with --port; opened once the port is)")
    p.add_argument("--overwrite", action="store_true", help="truncate the --record FILE instead of appending")
    p.add_argument("--realtime", action="store_true", help="replay at the recorded pace")
    p.add_argument("--spacing", type=float, default=None,
                   help=f"triplet spacing d in m (default {BENCH_SPACING}, or the arm frame's)")
    p.add_argument("--create-below", type=float, default=0.3,
                   help="create a critical point when |OP| < CREATE_BELOW m (default 0.3)")
    p.add_argument("--release-above", type=float, default=None,
                   help="release it when the triplet sees its obstacle beyond RELEASE_ABOVE m, elsewhere, or nothing "
                        f"(default {RELEASE_FACTOR} x create-below)")
    p.add_argument("--temperature-c", type=float, default=20.0, help="air temperature in deg C (default 20)")
    p.add_argument("--saturation-tolerance", type=float, default=None,
                   help="three ranges this close (m) are a large obstacle (default the sensor model's: "
                        "two 4 us ticks + 3 sqrt(2) x 2 mm noise, 9.9 mm at 20 C)")
    p.add_argument("--danger-distance", type=float, default=None,
                   help="freeze only on a saturated reading closer than DANGER_DISTANCE m (the planner's; "
                        "default: every saturated reading)")
    p.add_argument("--frame", default=None, help="triplet frame of the N-link arm (e.g. tri_2_125_up: link 2, 125 mm along it, looking up): report critical points in the world")
    p.add_argument("--n-links", type=int, default=4, help="links of the N-link arm for --frame (default 4)")
    p.add_argument("--q", default=None, help="arm configuration for --frame, comma-separated rad (default neutral)")
    p.add_argument("--max-lines", type=int, default=None, help="stop after this many raw lines")
    p.add_argument("--max-readings", type=int, default=None, help="stop after this many valid readings")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--json", action="store_true", help="one JSON object per reading")
    p.add_argument("-v", "--verbose", action="store_true", help="log every rejected line (else a summary every 5 s)")
    p.add_argument("--debug", dest="sense_debug", action="store_true", help="show the traceback of an error")
    renamed(p, RENAMED)
    p.set_defaults(func=run_sense)


_EPILOG = ("exit status: 0 at least one valid frame read; 1 none; 2 usage error or invalid setting "
           "(missing recording, port that cannot be opened, impossible value), before anything is read or written")


def add_sense_parser(subparsers: Any) -> None:
    """Add the ``sense`` subcommand to an argparse ``subparsers`` object."""
    p = subparsers.add_parser("sense", help="read the echo-triplet board or a recording", description=__doc__.split("\n\n")[0],
                              epilog=_EPILOG)
    configure_parser(p)


def main(argv: list[str] | None = None) -> int:
    """``planner sense`` alone, under the exit-status contract of :func:`planner.cli.contract.run`."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "sense":
        argv = argv[1:]
    p = CliParser(prog="planner sense", description=__doc__.split("\n\n")[0], epilog=_EPILOG)
    configure_parser(p)
    return run(p, argv)


if __name__ == "__main__":
    sys.exit(main())
