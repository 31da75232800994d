"""``planner run``: the reactive controller on a scenario, simulated, with the board in the loop, or on a port.

    planner run --scenario paper_semicircle_column [--duration 30] [--mode clearance] [--lockstep] [--out DIR]
    planner run --random SEED [--kind sphere|pendulum|box] [--speed 0.1] [--n-links 4]
    planner run --scenario paper_semicircle_column --hil [--hil-frames 4]
    planner run --scenario paper_semicircle_column --plant mujoco
    planner run --port /dev/ttyACM0 --frame tri_2_208_left [--commands FILE] [--duration 10]

Simulated (default): :class:`planner.world.echoes.TimedEchoSimulator` fires every triplet against the world, on
the **wall clock** (:func:`planner.runs.closed_loop.simulate`, ``clock="wall"``): the obstacles move while the
controller computes, a real-time scheduler calls it every ``--period``, and a step that finishes after the next
period boundary is a deadline miss (the arm keeps following the last trajectory it was given). ``--lockstep``:
the clock stands still while the controller computes (deterministic). ``--hil``: simulated Unos run the
unmodified firmware for ``--hil-frames`` triplets (the ones nearest the middle of the chain looking along the
motion; the other triplets are simulated, unless ``--hil-only``) and the controller reads the boards' serial
streams through the reader a real port uses; on the wall clock the boards run at the firmware's own speed
(:class:`planner.world.realtime_boards.RealTimeBoards`: simavr paced to the wall clock, every echo answered at
once at the arm's latest pose), with ``--lockstep`` as a deterministic co-simulation in board time
(:func:`planner.runs.closed_loop.simulate_hil`). ``--port``: a real board on one triplet (``--frame``), always on the wall clock, through
the same scheduler; the arm is taken to follow the commands exactly (no robot driver). ``--plant mujoco``: the
simulated arm is a MuJoCo arm of the same URDF (gravity, inertia, torque-limited drives, the world's geoms:
:class:`planner.world.plant.MujocoPlant`) instead of perfect tracking, and ``metrics.json`` reports its
tracking error and its own contacts, and the commands are
written to ``--commands`` (CSV) or printed. Writes ``metrics.json`` (the scores, and how the controller kept the
clock: ``clock``, ``deadline_misses``, ``step_time_ms``, ``planner_latency_ms``, ``stale_answers``,
``rejected_answers``, ``scheduler_jitter_ms``), ``closed_loop.png`` and, simulated or with ``--hil``, the 3D
replay ``replay.html`` (the moving obstacles where they are, the sensed model, the controller's status, its
step time and deadline misses over time; needs the ``viewer`` extra) in ``--out`` (default ``./results/run``) and
prints the reaction budget. A scenario is named by its own name (``Scenario.name``); ``--mode`` is the
controller's IK mode (:data:`planner.planning.settings.MODES`).

A board that dies or hangs during ``--hil`` on the wall clock is a board fault, not an error
(:class:`planner.world.realtime_boards.BoardFault`): its triplet falls silent, the controller's watchdog brakes
and holds the arm (status ``freezing``/``frozen``, reason ``silent_triplets``), the run goes on to its
``--duration``, and ``metrics.json`` (``board_faults``: which board and triplet, when, dead or hung) and the
replay are written as after any run.

Exit status: 0 the path completed (``done``) without collision, or, with ``--hil`` or ``--port``, frames
were read (and, simulated, nothing collided) and no board failed; 1 otherwise (a collision, the path not
done, a board fault); 2 usage.
"""

from __future__ import annotations

import argparse
import csv
import math
import queue
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from planner.cli.contract import renamed
from planner.core.errors import InvalidSetting
from planner.evaluation.scoring import score_closed_loop
from planner.planning.controller import Controller
from planner.planning.reaction import reaction_budget
from planner.planning.settings import DEFAULT_MODE, MODES, ControlSettings
from planner.evaluation.metrics import realtime_metrics
from planner.runs.closed_loop import Clock, simulate, simulate_hil, simulate_realtime_boards
from planner.runs.results import results_dir, write_metrics
from planner.sensing.arduino import SerialReader
from planner.sensing.readings import TripletReading
from planner.viz import plotting
from planner.viz import replay as viz
from planner.world.board import hil_frames
from planner.world.plant import MujocoPlant
from planner.world.echoes import TimedEchoSimulator
from planner.world.scenario import Scenario, make_scenario, paper_column, two_obstacles
from planner.world.scenes import MOVING_KINDS, random_moving_scenario
from planner.world.truth import World
from planner.planning.solvers import SolverCache


def _free(n_links: int) -> Scenario:
    return make_scenario(n_links=n_links, name="free")


#: the static scenarios by their own names (``Scenario.name``); each builder takes N (used by ``free`` only)
SCENARIOS: dict[str, Callable[[int], Scenario]] = {
    "paper_semicircle_column": lambda n_links: paper_column(),
    "two_obstacles": lambda n_links: two_obstacles(),
    "free": _free,
}
#: the scenario of ``--port`` when none is given
PORT_SCENARIO = "paper_semicircle_column"
#: how long ``--port`` waits for the reading thread to stop and close the port, s
PUMP_JOIN_S = 1.0
#: the fields of :func:`planner.evaluation.metrics.realtime_metrics` that ``metrics.json`` has at its top level
TIMING_FIELDS = ("clock", "deadline_misses", "skipped_periods", "step_time_ms", "planner_latency_ms",
                 "planner_requests", "adopted_answers", "stale_answers", "rejected_answers", "deferred_answers",
                 "retreats", "scheduler_jitter_ms")
#: what metrics.json says of the arm beside its commands (planner.evaluation.metrics.plant_metrics)
PLANT_FIELDS = ("plant", "tracking_error_rad", "plant_contact_periods", "plant_max_penetration_m")
#: the plants ``--plant`` names
PLANTS = ("perfect", "mujoco")
def _scenario(args) -> tuple[Scenario, World, str]:
    if args.random is not None:
        scen, _, world = random_moving_scenario(args.random, args.kind, args.speed, args.n_links)
        return scen, world, f"{args.kind} at {args.speed} m/s (seed {args.random}, N = {args.n_links})"
    scen = SCENARIOS[args.scenario](args.n_links)
    return scen, World(scen.obstacles), scen.name


def _check(args) -> None:
    if args.random is None and args.scenario is None and args.port is None:
        raise InvalidSetting("give --scenario NAME, --random SEED or --port PORT")
    if args.random is not None and args.scenario is not None:
        raise InvalidSetting("give one of --scenario and --random")
    if args.plant != "perfect" and (args.hil or args.port is not None):
        raise InvalidSetting("--plant drives a simulated arm: not with --hil or --port")
    if args.hil and args.port is not None:
        raise InvalidSetting("--hil simulates the board; --port reads a real one: give one")
    if args.lockstep and args.port is not None:
        raise InvalidSetting("--port reads a real board, always on the wall clock: --lockstep does not apply")
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise InvalidSetting(f"--duration must be a positive number of seconds, got {args.duration}")
    if not (math.isfinite(args.speed) and args.speed > 0):
        raise InvalidSetting(f"--speed must be a positive number of m/s, got {args.speed}")
    if args.n_links < 2 or args.n_links > 64:
        raise InvalidSetting(f"--n-links must be in 2..64, got {args.n_links}")
    if args.hil_frames < 1:
        raise InvalidSetting(f"--hil-frames must be >= 1, got {args.hil_frames}")


class SerialSource:
    """A real board on a serial port as a source of readings for :func:`planner.runs.closed_loop.simulate` (wall
    clock): a thread reads its frames from :meth:`start` on and stamps each with the loop's time at its arrival
    (s); :meth:`poll` hands over those that arrived; :attr:`exhausted` once the reader has ended (``duration``
    s of reading, or the port lost for good) and everything was handed over; :meth:`close` stops the thread
    (it closes the port itself, so never under a read in progress)."""

    #: it reads the real world as it comes (:func:`planner.runs.closed_loop.is_live`): polled at each boundary
    live = True

    def __init__(self, reader: SerialReader, frame: str, duration: float):
        self.reader, self.frame, self.duration = reader, frame, float(duration)
        self._inbox: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._ended = False
        self._thread: threading.Thread | None = None

    def start(self, now: Callable[[], float]) -> None:
        def pump():
            try:
                for r in self.reader.readings(duration=self.duration):
                    self._inbox.put(TripletReading(self.frame, tuple(r.echo_us), now()))
                    if self._stop.is_set():
                        break
            finally:
                self.reader.close()  # by the thread that reads it: never closed under a read in progress
                self._inbox.put(None)

        self._thread = threading.Thread(target=pump, daemon=True)
        self._thread.start()

    def poll(self, t: float, q: np.ndarray) -> list[TripletReading]:
        got = []
        while True:
            try:
                x = self._inbox.get_nowait()
            except queue.Empty:
                return got
            if x is None:
                self._ended = True
            else:
                got.append(x)

    @property
    def exhausted(self) -> bool:
        return self._ended

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:  # the pump stops at its next frame (a board sends one every 0.15 s at most)
            self._thread.join(timeout=PUMP_JOIN_S)


def _run_port(args, ctl, scen, out: Path) -> int:
    """The controller on the wall clock (the scheduler of :func:`planner.runs.closed_loop.simulate`) against a
    real board on ``--port`` (one triplet, ``--frame``)."""
    if args.frame is None or args.frame not in scen.arm.sensor_frames:
        raise InvalidSetting(f"--port needs --frame, one of {sorted(scen.arm.sensor_frames)}")
    source = SerialSource(SerialReader(args.port, args.baud), args.frame, args.duration)
    ctl.watch((args.frame,))  # the one triplet on the port is the one the watchdog can hear
    q0 = ctl.planner.start(scen.path.point(scen.path.start)).q
    sink = open(args.commands, "w", newline="") if args.commands else sys.stdout
    w = csv.writer(sink)
    w.writerow(["t", "status", "s_deg", *[f"q{j}" for j in range(len(q0))]])

    def write(t: float, cmd) -> None:
        w.writerow([f"{cmd.t:.3f}", cmd.status, f"{math.degrees(cmd.s):.3f}", *[f"{x:.6f}" for x in cmd.q]])

    try:
        run = simulate(ctl, None, source, q0, duration=args.duration, clock=Clock.WALL, score=False,
                       on_command=write)
    finally:
        source.close()
        if sink is not sys.stdout:
            sink.close()
    timing = realtime_metrics(run)
    write_metrics(out, {"port": args.port, "frame": args.frame, "frames": run.n_readings,
                        "reader": source.reader.stats.as_dict(), **{k: timing[k] for k in TIMING_FIELDS},
                        "info": run.info})
    print(f"# frames={run.n_readings} steps={timing['steps']} deadline_misses={timing['deadline_misses']} "
          + ", ".join(f"{a}={b}" for a, b in source.reader.stats.as_dict().items()), file=sys.stderr)
    return 0 if run.n_readings else 1


def _timing_line(t: dict) -> str:
    st, pl = t["step_time_ms"], t["planner_latency_ms"]
    line = (f"{t['clock']} clock: {t['deadline_misses']} deadline miss(es) in {t['steps']} steps"
            f" ({t['skipped_periods']} period(s) skipped), step {st['median']:.2f} ms median / {st['p99']:.1f} p99 /"
            f" {st['p99.9']:.1f} p99.9 / {st['max']:.1f} max")
    if t["planner_requests"] or math.isfinite(pl["median"]):
        line += (f"; planner {pl['median']:.1f} ms median / {pl['max']:.1f} max, {t['stale_answers']} stale, "
                 f"{t['rejected_answers']} rejected")
    if math.isfinite(t["scheduler_jitter_ms"]["max"]):
        line += f"; scheduler jitter {t['scheduler_jitter_ms']['p99']:.2f} ms p99"
    return line


def cmd_run(args: argparse.Namespace) -> int:
    _check(args)
    if args.port is not None and args.scenario is None and args.random is None:
        args.scenario = PORT_SCENARIO
    scen, world, label = _scenario(args)
    with Controller.for_scenario(scen, mode=args.mode, control=ControlSettings(period=args.period),
                                 solvers=SolverCache.for_scenario(scen)) as ctl:
        budget = reaction_budget(ctl)
        print(budget)
        out = results_dir("run", args.out)
        if args.port is not None:
            return _run_port(args, ctl, scen, out)
        return _simulated(args, ctl, scen, world, label, budget, out)


def _simulated(args, ctl, scen, world, label, budget, out: Path) -> int:
    q0 = ctl.planner.start(scen.path.point(scen.path.start)).q
    t0 = time.perf_counter()
    if args.hil:
        frames = hil_frames(scen.arm, args.hil_frames)
        others = [f for f in scen.triplets if f not in frames]
        sim = None if (args.hil_only or not others) else TimedEchoSimulator(
            world, scen.arm, others, scen.sensor, np.random.default_rng(args.seed))
        if args.lockstep:
            run = simulate_hil(ctl, world, q0, duration=args.duration, frames=frames,
                               progress="board in the loop", simulator=sim)
        else:  # the boards run the firmware at its own speed (simavr paced to the wall clock) beside the controller
            run = simulate_realtime_boards(ctl, world, q0, duration=args.duration, frames=frames, simulator=sim,
                                           progress="board in the loop (real time)")
    else:
        sim = TimedEchoSimulator(world, scen.arm, scen.triplets, scen.sensor, np.random.default_rng(args.seed))
        plant = MujocoPlant(scen.arm, world) if args.plant == "mujoco" else None
        run = simulate(ctl, world, sim, q0, duration=args.duration, progress=label,
                       clock=Clock.LOCKSTEP if args.lockstep else Clock.WALL, plant=plant)
    wall = time.perf_counter() - t0
    timing = realtime_metrics(run)
    faults = run.info.get("board_faults", [])
    metrics: dict[str, Any] = {"scenario": label, "hil": bool(args.hil), "wall_time_s": wall, "board_faults": faults,
                               **{k: timing[k] for k in TIMING_FIELDS},
                               **{k: run.info[k] for k in PLANT_FIELDS},
                               **score_closed_loop(run, scen.arm, ctl.limits, obstacle_speed=world.max_speed,
                                                   budget=budget),
                               "reaction_budget": budget.as_dict(), "info": run.info}
    write_metrics(out, metrics)
    plotting.save(plotting.closed_loop(run, title=f"{label}: closed loop"), out / "closed_loop.png")
    # the world's obstacles, static and moving, where they are at every frame
    viz.replay_closed_loop(out, scen.arm, run, world=world, scene=viz.ReplayScene.of_scenario(scen),
                           title=f"{label}: closed loop")
    print(f"{label}: {'done' if run.done else 'not done'} after {metrics['duration_s']:.2f} s, "
          f"min true clearance {metrics['min_true_clearance_m']:+.3f} m, {metrics['freezes']} freeze(s), "
          f"{metrics['limit_violations']} limit violation(s), {run.n_readings} readings")
    print(_timing_line(timing))
    if run.plant != "perfect":
        te = run.info["tracking_error_rad"]
        print(f"plant {run.plant}: tracking error {te['median']:.2e} rad median / {te['max']:.2e} max, "
              f"{run.info['plant_contact_periods']} period(s) with a contact "
              f"(deepest {run.info['plant_max_penetration_m'] * 1e3:.1f} mm)")
    if args.hil:
        i = run.info
        lat = i.get("latency_ms") or {}
        print(f"board in the loop: {i.get('frames')} frames from {i.get('boards')} board(s), "
              f"{i.get('reader_bad')} rejected line(s), latency median {lat.get('median', float('nan')):.2f} / "
              f"p99 {lat.get('p99', float('nan')):.2f} / max {lat.get('max', float('nan')):.2f} ms; "
              f"{i.get('simulated_readings')} readings of the other triplets simulated")
        for f in faults:
            print(f"board fault: board {f['board']} ({f['frame']}) {f['kind']} at t = {f['t_s']:.2f} s "
                  f"(last output {f['last_output_t_s']:.2f} s); the run ended {run.status[-1]}"
                  + (f" ({run.reasons[-1]})" if run.reasons[-1] else ""))
    print(f"results written to {out}")
    if metrics["collided"] or faults:
        return 1
    return 0 if (run.done or (args.hil and run.n_readings > 0)) else 1


def add_run_parser(sub: Any) -> None:
    p = sub.add_parser("run", help="run the reactive controller (simulated, board in the loop, or a port)",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", choices=tuple(SCENARIOS), default=None,
                   help=f"a static scenario by its name (with --port: default {PORT_SCENARIO})")
    p.add_argument("--random", type=int, default=None, metavar="SEED", help="a seeded moving obstacle")
    p.add_argument("--kind", choices=MOVING_KINDS, default="sphere", help="with --random")
    p.add_argument("--speed", type=float, default=0.1, help="the moving obstacle's top speed, m/s (--random)")
    p.add_argument("--n-links", type=int, default=4, help="N (--random and free; 1 m reach)")
    p.add_argument("--mode", choices=[m.value for m in MODES], default=DEFAULT_MODE.value,
                   help=f"the controller's IK mode (default {DEFAULT_MODE.value})")
    p.add_argument("--duration", type=float, default=30.0,
                   help="seconds at most (of the wall clock by default; simulated with --lockstep or --hil)")
    p.add_argument("--period", type=float, default=0.01, help="control period, s (default 0.01)")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    p.add_argument("--plant", choices=PLANTS, default="perfect",
                   help="the arm the commands drive: perfect tracking (default) or a MuJoCo arm with gravity, inertia "
                        "and torque limits (the 'plant' extra)")
    p.add_argument("--lockstep", action="store_true",
                   help="stop the clock while the controller computes (deterministic; default: the wall clock)")
    p.add_argument("--hil", action="store_true", help="the simulated board in the loop (firmware on simavr)")
    p.add_argument("--hil-frames", type=int, default=4, help="triplets on simulated boards with --hil")
    p.add_argument("--hil-only", action="store_true",
                   help="with --hil: sense with the boards' triplets only (default: the others simulated)")
    p.add_argument("--port", default=None, help="a real board's serial port (one triplet, --frame)")
    p.add_argument("--frame", default=None, help="the triplet frame the --port board is mounted as")
    p.add_argument("--baud", type=int, default=115200)
    p.add_argument("--commands", type=Path, default=None, help="with --port: write the commands here (CSV)")
    p.add_argument("--out", type=Path, default=None, help="result folder (default ./results/run)")
    renamed(p, {"--links": "--n-links", "paper_column": "paper_semicircle_column"})
    p.set_defaults(func=cmd_run)
