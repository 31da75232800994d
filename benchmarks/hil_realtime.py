"""The paper column's boards in real time: frame rates against the firmware's, board lag, answer latency.

The boards ``planner run --scenario paper_column --hil`` puts in the loop (``--boards`` of them, default 4,
chosen by :func:`planner.cli.run.hil_frames`) run the unmodified firmware on simavr paced to the wall clock
(:class:`planner.world.realtime_boards.RealTimeBoards`, ``echo_sim --live --realtime``) for ``--seconds`` of
wall time. A fixed pose sequence stands in for the controller: the free-IK configurations of the paper's
semicircle from -90 to +90 deg of azimuth, one every 5 deg, swept linearly in joint space over the run;
every control period (``--period``, 10 ms) the main thread polls the boards with the pose of that moment, on
the wall clock, and sleeps until the next period (``--busy MS`` burns that much Python time each period
first, as a controller would, to show what the GIL does to the answers; ``--switch-interval`` sets
``sys.setswitchinterval``, how long the answerer may wait for the GIL at most). ``--controller`` replaces the sweep
by the reactive controller itself (:class:`planner.planning.controller.Controller` of the scenario, stepped every
period on the wall clock with the boards' frames, perfect tracking; it stops at ``done``): a preview of the
wall-clock HIL run, not :func:`planner.runs.closed_loop.simulate`.

Prints, per board: frames received, frames per second of wall time, the firmware's nominal rate for those
frames (:class:`planner.sensing.timing.FirmwareTiming` of their echo times), their ratio (1.00 = the board
keeps real time), the real-time factor (board time reached over the wall time it took), the board time reached and the largest board lag (how far board time fell behind the
wall clock, ms); then the answer latency (a query's control line read to its answer written, median / p99 /
max in ms), the longest a query waited inside a harness, the periods missed (skipped: the poll came a whole period late), and the load
average before and after. With ``--json FILE`` writes every number.

Run: ``python benchmarks/hil_realtime.py [--seconds 10] [--boards 4] [--period 0.01] [--busy 0] [--scale 1]
[--switch-interval S] [--controller] [--json FILE]``
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

from planner.cli.run import hil_frames
from planner.planning.controller import Controller
from planner.planning.solvers import SolverCache
from planner.world.realtime_boards import RealTimeBoards
from planner.world.scenario import paper_column
from planner.world.truth import World


def pose_sequence(sc) -> np.ndarray:
    """(37, nq) free-IK configurations of the paper's semicircle, -90 to +90 deg of azimuth every 5 deg, rad."""
    ctl = Controller.for_scenario(sc, solvers=SolverCache.for_scenario(sc))
    return np.array([ctl.planner.start(sc.path.point(math.radians(a))).q for a in range(-90, 91, 5)])


def pose_at(poses: np.ndarray, u: float) -> np.ndarray:
    """The sequence swept linearly in joint space: ``u`` in [0, 1] from the first pose to the last, rad."""
    x = min(max(u, 0.0), 1.0) * (len(poses) - 1)
    i = min(int(x), len(poses) - 2)
    return poses[i] + (x - i) * (poses[i + 1] - poses[i])


def burn(seconds: float) -> None:
    """Busy Python for ``seconds`` of wall time (holds the GIL as a controller's step would)."""
    end = time.perf_counter() + seconds
    x = 0
    while time.perf_counter() < end:
        x += 1


def run(seconds: float, n_boards: int, period: float, busy_s: float, scale: float, controller: bool = False) -> dict:
    sc = paper_column()
    world = World(sc.obstacles)
    frames = hil_frames(sc.arm, n_boards)
    poses = pose_sequence(sc)
    ctl = None
    if controller:  # warmed up first (compilations, first solves) by a controller sharing the solvers
        cache = SolverCache.for_scenario(sc)
        warm = Controller.for_scenario(sc, solvers=cache)
        qw = poses[0]
        for i in range(50):
            qw = warm.step(i * period, qw, ()).q
        ctl = Controller.for_scenario(sc, solvers=cache)
        ctl.start_worker()
        ctl.begin(0.0, poses[0])  # the arm taken at rest before the clock, as the closed loop's wall clock does
    q = poses[0]
    steps: list[float] = []
    status = None
    load_before = os.getloadavg()
    misses, polls, received = 0, 0, 0
    with RealTimeBoards(sc.arm, world, sc.sensor, frames, time_scale=scale) as boards:
        t0 = time.perf_counter()
        boards.start(t0, q=poses[0])
        k = 0
        while True:
            tk = k * period
            if tk > seconds:
                break
            now = time.perf_counter() - t0
            if now < tk:
                time.sleep(tk - now)
            elif now >= tk + period:  # a whole period late: the periods missed are skipped, as a controller would
                late = int((now - tk) / period)
                misses += late
                k += late
                tk = k * period
                if tk > seconds:
                    break
            if ctl is None:
                received += len(boards.poll(tk, pose_at(poses, tk / seconds)))
            else:  # the controller on the wall clock, perfect tracking: the arm is where it was commanded
                readings = boards.poll(tk, q)
                received += len(readings)
                t_step = time.perf_counter()
                cmd = ctl.step(tk, q, readings)
                steps.append(time.perf_counter() - t_step)
                q, status = cmd.q, cmd.status
            polls += 1
            if busy_s > 0:
                burn(busy_s)
            k += 1
            if status == "done":
                break
        wall = time.perf_counter() - t0
        info = boards.info()
    return {"frames": frames, "seconds": seconds, "wall_s": wall, "period_s": period, "busy_ms": busy_s * 1e3,
            "switch_interval_s": sys.getswitchinterval(), "polls": polls, "deadline_misses": misses,
            "readings": received, "load_before": load_before,
            "load_after": os.getloadavg(), "cores": os.cpu_count(), "controller": controller, "status": status,
            "step_ms": {"median": float(np.median(steps)) * 1e3, "p99": float(np.percentile(steps, 99)) * 1e3,
                        "max": float(np.max(steps)) * 1e3} if steps else None, **info}


def report(r: dict) -> str:
    head = (f"paper column, {r['boards']} board(s) in real time (scale {r['time_scale']:g}) for {r['wall_s']:.2f} s "
            f"of wall time; {r['polls']} polls every {r['period_s'] * 1e3:.0f} ms ({r['busy_ms']:.0f} ms busy), "
            f"{r['deadline_misses']} period(s) missed; {r['readings']} frames delivered")
    load = (f"load average before {r['load_before'][0]:.2f}, after {r['load_after'][0]:.2f} "
            f"({r['cores']} cores); GIL switch interval {r['switch_interval_s'] * 1e3:g} ms")
    lines = [head, load, "",
             "| board | frames | fps | nominal fps | ratio | real-time factor | board time s | lag max ms | lag end ms |",
             "|---|---|---|---|---|---|---|---|---|"]
    for i, f in enumerate(r["frames"]):
        lines.append(f"| {f} | {r['frames_per_board'][i]} | {r['fps_per_board'][i]:.2f} | "
                     f"{r['nominal_fps_per_board'][i]:.2f} | {r['rate_ratio'][i]:.2f} | {r['realtime_factor'][i]:.3f} | "
                     f"{r['board_time_s'][i]:.2f} | {r['max_lag_ms'][i]:.1f} | {r['lag_ms'][i]:.1f} |")
    lat = r["latency_ms"]
    lines += ["", (f"answer latency (query read -> answer written): median {lat['median']:.3f} ms, "
                   f"p99 {lat['p99']:.3f} ms, max {lat['max']:.3f} ms over {r['queries']} queries; "
                   f"longest wait inside a harness {max(r['max_wait_ms']):.3f} ms; "
                   f"{r['reader_bad']} rejected line(s)")]
    if r["step_ms"]:
        st = r["step_ms"]
        lines.append(f"controller step: median {st['median']:.2f} ms, p99 {st['p99']:.2f} ms, max {st['max']:.2f} ms; "
                     f"last status {r['status']}")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=10.0, help="wall time of the run, s")
    p.add_argument("--boards", type=int, default=4, help="boards (the CLI's --hil-frames)")
    p.add_argument("--period", type=float, default=0.01, help="poll period, s")
    p.add_argument("--busy", type=float, default=0.0, help="Python time burnt after every poll, ms")
    p.add_argument("--scale", type=float, default=1.0, help="board time per wall time (1: real time)")
    p.add_argument("--controller", action="store_true",
                   help="the poses are the reactive controller's commands (stepped every period) instead of the sweep")
    p.add_argument("--switch-interval", type=float, default=None,
                   help="sys.setswitchinterval for the run, s (default: Python's, 0.005)")
    p.add_argument("--json", default=None, help="write every number to this file")
    a = p.parse_args(argv)
    if a.switch_interval is not None:
        sys.setswitchinterval(a.switch_interval)
    r = run(a.seconds, a.boards, a.period, a.busy * 1e-3, a.scale, a.controller)
    print(report(r))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(r, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
