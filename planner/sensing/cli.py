"""``planner sense``: read the echo-triplet board (or a recording) and print what it sees.

    planner sense --port /dev/ttyACM0 [--baud 115200] [--record run.log]
    planner sense --replay run.log [--realtime]

For every valid frame it prints the three ranges, the trilaterated point
``P`` (triplet frame, m), and the critical point when one is active (world
frame when ``--frame``/``--q`` place the triplet on the N-link arm,
otherwise the triplet frame). At the end it prints the reader's counters.
Exit status: 0 when at least one valid frame was read, 1 otherwise, 2 on a
usage error.

Until ``planner/cli.py`` registers :func:`add_sense_parser`, run it as
``python -m planner.sensing.cli sense ...`` (the ``sense`` word is optional).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from typing import Any

import numpy as np
import pinocchio as pin

from planner.sensing.arduino import ReplayReader, SerialReader
from planner.sensing.critical import CriticalEvent, SenseStatus, TripletPipeline


def _fmt(v: float | None) -> str:
    return "   --  " if v is None else f"{v:7.4f}"


def _vec(v: np.ndarray) -> str:
    return "(" + ", ".join(f"{x:+.4f}" for x in v) + ")"


def _placement(args: argparse.Namespace) -> tuple[pin.SE3, str]:
    if args.frame is None:
        if args.q is not None:
            raise SystemExit("planner sense: --q needs --frame")
        return pin.SE3.Identity(), "triplet"
    import robots

    arm = robots.nlink_arm(n_links=args.n_links)
    if args.frame not in arm.sensor_frames:
        raise SystemExit(f"planner sense: {arm.name} has no triplet frame {args.frame!r} (has {sorted(arm.sensor_frames)})")
    q = arm.neutral() if args.q is None else np.array([float(x) for x in args.q.split(",")])
    if q.shape != (arm.nq,):
        raise SystemExit(f"planner sense: --q needs {arm.nq} comma-separated joint angles (rad)")
    if args.spacing is None:
        args.spacing = arm.sensor_frames[args.frame].spacing
    return arm.frame_placement(q, args.frame), args.frame


def run_sense(args: argparse.Namespace) -> int:
    """Body of ``planner sense``; returns the exit status."""
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if (args.port is None) == (args.replay is None):
        print("planner sense: give exactly one of --port or --replay", file=sys.stderr)
        return 2
    placement, frame = _placement(args)
    pipe = TripletPipeline(
        spacing=args.spacing if args.spacing is not None else 0.02,
        create_below=args.threshold,
        release_above=args.release,
        temperature_c=args.temperature,
        resolution=args.resolution,
        frame=frame,
        placement=placement,
    )
    where = "world" if args.frame is not None else "triplet"
    if args.replay is not None:
        reader: Any = ReplayReader(args.replay, realtime=args.realtime)
        stream = reader.readings(max_lines=args.max_lines, duration=args.duration)
    else:
        reader = SerialReader(args.port, args.baud, record=args.record)
        stream = reader.readings(max_lines=args.max_lines, duration=args.duration, max_readings=args.max_readings)
    n = 0
    out = sys.stdout
    try:
        for reading in stream:
            res = pipe.process(reading)
            n += 1
            if args.json:
                rec: dict[str, Any] = {
                    "seq": reading.seq,
                    "millis": reading.millis,
                    "echo_us": list(reading.echo_us),
                    "ranges": list(res.ranges),
                    "status": res.status.value,
                    "point": None if res.point is None else res.point.tolist(),
                    "reason": res.reason,
                    "freeze": res.freeze,
                    "critical_event": res.critical.event.value,
                    "critical_world": None if res.critical.point is None else res.critical.point.point_world.tolist(),
                }
                out.write(json.dumps(rec) + "\n")
            else:
                ra, rb, rc = res.ranges
                line = f"seq={reading.seq:<6d} t={reading.millis / 1000:9.3f}s  Ra={_fmt(ra)} Rb={_fmt(rb)} Rc={_fmt(rc)} m  "
                if res.status is SenseStatus.OK:
                    line += f"P={_vec(res.point)} |OP|={np.linalg.norm(res.point):.4f} m"  # type: ignore[arg-type]
                elif res.status is SenseStatus.SATURATED:
                    line += "SATURATED (large obstacle): freeze"
                elif res.status is SenseStatus.INVALID:
                    line += f"rejected: {res.reason}"
                else:
                    line += res.status.value.replace("_", " ")
                if res.critical.event is not CriticalEvent.NONE:
                    cp = res.critical.point
                    line += f"  critical {res.critical.event.value}"
                    if cp is not None:
                        line += f" at {_vec(cp.point_world)} ({where})"
                out.write(line + "\n")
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
    p.add_argument("--record", metavar="FILE", help="write every raw line received to FILE (with --port)")
    p.add_argument("--realtime", action="store_true", help="replay at the recorded pace")
    p.add_argument("--spacing", type=float, default=None, help="triplet spacing d in m (default 0.02, or the arm frame's)")
    p.add_argument("--threshold", type=float, default=0.3, help="create a critical point when |OP| < THRESHOLD m (default 0.3)")
    p.add_argument("--release", type=float, default=None, help="remove it when |OP| > RELEASE m (default 1.2 x threshold)")
    p.add_argument("--temperature", type=float, default=20.0, help="air temperature in deg C (default 20)")
    p.add_argument("--resolution", type=float, default=None, help="saturation tolerance in m (default two 4 us ticks, 1.37 mm)")
    p.add_argument("--frame", default=None, help="triplet frame of the N-link arm (e.g. triplet_2): report critical points in the world")
    p.add_argument("--n-links", type=int, default=4, help="links of the N-link arm for --frame (default 4)")
    p.add_argument("--q", default=None, help="arm configuration for --frame, comma-separated rad (default neutral)")
    p.add_argument("--max-lines", type=int, default=None, help="stop after this many raw lines")
    p.add_argument("--max-readings", type=int, default=None, help="stop after this many valid readings")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--json", action="store_true", help="one JSON object per reading")
    p.add_argument("-v", "--verbose", action="store_true", help="log every rejected line")
    p.set_defaults(func=run_sense)


def add_sense_parser(subparsers: Any) -> None:
    """Add the ``sense`` subcommand to an argparse ``subparsers`` object."""
    p = subparsers.add_parser("sense", help="read the echo-triplet board or a recording", description=__doc__.split("\n\n")[0])
    configure_parser(p)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "sense":
        argv = argv[1:]
    p = argparse.ArgumentParser(prog="planner sense", description=__doc__.split("\n\n")[0])
    configure_parser(p)
    args = p.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
