"""Closed loops: the controller against a simulated world, with simulated or board-in-the-loop sensing.

:func:`simulate` runs a :class:`planner.planning.controller.Controller` every control
period against a :class:`planner.world.echoes.TimedEchoSimulator` of a
:class:`planner.world.truth.World`. Tracking is perfect: the arm is where it was
commanded (position, velocity and acceleration), so the executed trajectory
is the controller's. The world is read only by the simulator and the scorer
(the true clearance at every period, coal plus the floor).

:func:`simulate_hil` closes the same loop through the firmware itself: one
simulated Uno per triplet (:class:`planner.world.board.LiveBoards`, live
lock-step mode) asks for every echo at its board time and the controller gets
the boards' frames at the first control period after each line is out.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from tqdm.auto import tqdm

from planner.core.errors import InvalidSetting, UnknownName
from planner.planning.controller import Controller
from planner.sensing.echo import SensorTriplet
from planner.sensing.readings import TripletReading
from planner.world.board import LiveBoards, Query
from planner.world.echoes import bounding_sphere, true_range


@dataclass
class ClosedLoopRun:
    """A closed-loop simulation: one row per control period (perfect tracking: the arm is where commanded).

    Attributes:
        t: (T,) times, s; q, dq, ddq: (T, nq) executed trajectory; status: (T,) statuses;
        s: (T,) path parameter; true_clearance: (T,) the world's true clearance (m; scorer only);
        sensed_clearance, n_critical, model_size: per period; step_s: controller wall time per step, s;
        readings: triplet readings delivered; reasons: freeze reasons per period;
        critical_points: per period, the (k, 3) critical points in use (m); sensed_spheres: per period, the
        sensed model as (S, 4) rows ``(cx, cy, cz, rho)`` with the inflated radii the controller keeps clear
        of (m). Both are what the controller believed, for the replay (:func:`planner.viz.replay.replay_closed_loop`).
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    status: tuple[str, ...]
    s: np.ndarray
    true_clearance: np.ndarray
    sensed_clearance: np.ndarray
    n_critical: np.ndarray
    model_size: np.ndarray
    step_s: np.ndarray
    reasons: tuple[str, ...]
    targets: np.ndarray
    n_readings: int = 0
    info: dict = field(default_factory=dict)
    critical_points: tuple[np.ndarray, ...] = ()
    sensed_spheres: tuple[np.ndarray, ...] = ()

    @property
    def done(self) -> bool:
        return bool(len(self.status)) and self.status[-1] == "done"

    @property
    def freezes(self) -> int:
        """Times the arm started freezing."""
        f = np.array([s in ("freezing", "frozen") for s in self.status])
        return int(np.sum(f[1:] & ~f[:-1]) + (1 if len(f) and f[0] else 0))

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0]) if len(self.t) > 1 else float("nan")


class _Rows:
    """The per-period rows of a :class:`ClosedLoopRun` (as :func:`simulate` records them)."""

    def __init__(self):
        self.rows = {k: [] for k in ("t", "q", "dq", "ddq", "status", "s", "true", "sensed", "k", "msize", "step",
                                     "why", "target", "crit", "spheres")}

    def add(self, controller: Controller, t: float, q, dq, ddq, cmd, true_clearance: float) -> None:
        r = self.rows
        r["t"].append(t)
        r["q"].append(q.copy())
        r["dq"].append(dq.copy())
        r["ddq"].append(ddq.copy())
        r["status"].append(cmd.status)
        r["s"].append(cmd.s)
        r["true"].append(true_clearance)
        r["sensed"].append(cmd.sensed_clearance)
        r["k"].append(cmd.n_critical)
        r["msize"].append(cmd.model_size)
        r["step"].append(cmd.compute_s)
        r["why"].append(cmd.reason)
        r["target"].append(np.asarray(controller.path.point(cmd.s), float))
        r["crit"].append(np.array(controller.critical_points, float).reshape(-1, 3))
        m = controller.model
        has = m is not None and len(m) > 0
        r["spheres"].append(np.column_stack([m.centres, m.effective_radii()]) if has else np.zeros((0, 4)))

    def run(self, n_readings: int, info: dict) -> ClosedLoopRun:
        r = self.rows
        return ClosedLoopRun(np.array(r["t"]), np.array(r["q"]), np.array(r["dq"]), np.array(r["ddq"]),
                             tuple(r["status"]), np.array(r["s"]), np.array(r["true"]), np.array(r["sensed"]),
                             np.array(r["k"]), np.array(r["msize"]), np.array(r["step"]), tuple(r["why"]),
                             np.array(r["target"]), n_readings, info, tuple(r["crit"]), tuple(r["spheres"]))


def simulate(controller: Controller, world, simulator, q0: np.ndarray, *, duration: float,
             progress: bool | str = False, score: bool = True) -> ClosedLoopRun:
    """Run ``controller`` against ``simulator`` (a :class:`planner.world.echoes.TimedEchoSimulator` of ``world``) from
    ``q0`` at rest, for at most ``duration`` s (stops at ``done``). The world is read only by the simulator and,
    with ``score``, by the scorer (true clearance at every period)."""
    dt = controller.control.period
    n = int(math.ceil(duration / dt))
    q = np.asarray(q0, float).copy()
    rows = _Rows()
    n_read = 0
    it = range(n)
    if progress:
        it = tqdm(it, desc=progress if isinstance(progress, str) else "closed loop", leave=False)
    dq = np.zeros_like(q)
    ddq = np.zeros_like(q)
    for i in it:
        t = i * dt
        readings = simulator.poll(t, q) if simulator is not None else []
        n_read += len(readings)
        cmd = controller.step(t, q, readings, wait=True)
        rows.add(controller, t, q, dq, ddq, cmd, world.clearance(controller.arm, q, t) if score else np.nan)
        q, dq, ddq = cmd.q, cmd.dq, cmd.ddq  # perfect tracking
        if cmd.status == "done":
            break
    return rows.run(n_read, {})


# --------------------------------------------------------------------------- the board in the loop
def simulate_hil(controller: Controller, world, q0: np.ndarray, *, duration: float,
                 frames: Sequence[str] | None = None, temperature_c: float = 20.0, latency_us: float = 200.0,
                 progress: bool | str = False, score: bool = True, simulator=None) -> ClosedLoopRun:
    """Run ``controller`` from ``q0`` at rest with its triplets ``frames`` (default: all of the arm's) on
    simulated boards (:class:`planner.world.board.LiveBoards`, one unmodified firmware per triplet, in live
    lock-step mode), for at most ``duration`` s of simulated time (stops at ``done``).

    A co-simulation in simulated time, deterministic: the boards' clocks start at 0 with the controller's
    and their events are taken in the merged board-time order. A query of sensor ``i`` (A, B, C = the
    triplet's positions, :meth:`planner.sensing.echo.SensorTriplet.positions_world`) of board ``b`` at
    time ``t`` first runs the control periods before ``t`` (period ``k`` at ``k dt``, perfect tracking
    and scoring as in :func:`simulate`); it is answered with the noise-free range
    (:func:`planner.world.echoes.true_range`, the controller's sensor model: cone, ``max_range``; no echo beyond)
    of that sensor with the arm at the current commanded pose (the one for the next period, as the
    simulator of :func:`simulate` uses) among ``world.obstacles_at(t)``. The firmware times the echo at
    ``temperature_c`` (deg C; the controller converts with its own sensor model's temperature) after
    ``latency_us`` (us). A frame complete at board time ``t`` is delivered to the controller, as a
    :class:`~planner.sensing.readings.TripletReading` stamped ``t``, at the first control period at or
    after ``t`` (the serial reader's latency). The boards are closed in every case. ``simulator`` (a
    :class:`planner.world.echoes.TimedEchoSimulator` of the *other* triplets, or None) adds their readings every
    period, so that a few triplets on boards and the rest simulated sense the whole arm.

    ``info`` of the run: ``frames`` (received), ``queries`` (answered), ``frames_per_board``,
    ``latency_ms`` (``median``, ``p99``, ``max`` of delivery time minus the frame's board time, delivered
    frames), ``reader_bad`` (lines the boards' line classifiers rejected), ``boards``; ``n_readings`` is
    the frames delivered.
    """
    arm, sensor = controller.arm, controller.sensor
    names = tuple(frames if frames is not None else arm.sensor_frames)
    if not names:
        raise InvalidSetting("simulate_hil needs at least one triplet frame")
    for f in names:
        if f not in arm.sensor_frames:
            raise UnknownName(f"{f!r} is not a triplet frame of {arm.name}")
    triplets = [SensorTriplet.from_arm(arm, f, sensor) for f in names]
    dt = controller.control.period
    n = int(math.ceil(duration / dt))
    q = np.asarray(q0, float).copy()
    dq, ddq = np.zeros_like(q), np.zeros_like(q)
    rows = _Rows()
    pending: deque = deque()  # (board, Frame) received, not yet delivered, in board-time order
    latency: list[float] = []
    per_board = [0] * len(names)
    state = {"k": 0, "done": False, "queries": 0}
    apexes: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # board -> (apexes, axis) at the current pose
    bar = tqdm(total=n, desc=progress if isinstance(progress, str) else "closed loop (boards)",
               leave=False) if progress else None

    def run_periods_before(t: float) -> None:
        nonlocal q, dq, ddq
        while state["k"] < n and not state["done"] and state["k"] * dt < t:
            tk = state["k"] * dt
            readings = []
            while pending and pending[0][1].t <= tk:
                b, fr = pending.popleft()
                readings.append(TripletReading(names[b], tuple(fr.reading.echo_us), fr.t))
                latency.append(tk - fr.t)
            if simulator is not None:
                extra = simulator.poll(tk, q)
                state["simulated"] = state.get("simulated", 0) + len(extra)
                readings.extend(extra)
            cmd = controller.step(tk, q, readings, wait=True)
            rows.add(controller, tk, q, dq, ddq, cmd, world.clearance(arm, q, tk) if score else np.nan)
            q, dq, ddq = cmd.q, cmd.dq, cmd.ddq  # perfect tracking
            apexes.clear()
            state["k"] += 1
            state["done"] = cmd.status == "done"
            if bar is not None:
                bar.update(1)

    def measured(b: int, sensor_index: int, t: float) -> float | None:
        if b not in apexes:
            pl = arm.frame_placement(q, names[b])
            apexes[b] = (triplets[b].positions_world(pl), np.asarray(pl.rotation[:, 0], float))
        pos, axis = apexes[b]
        obstacles = world.obstacles_at(t)
        r = true_range(obstacles, pos[sensor_index], axis, sensor, [bounding_sphere(o) for o in obstacles])
        return r if math.isfinite(r) and r <= sensor.max_range else None

    boards = None
    try:
        boards = LiveBoards(len(names), temperature_c=temperature_c, latency_us=latency_us)
        while state["k"] < n and not state["done"]:
            b, ev = boards.next_event()
            if isinstance(ev, Query):
                run_periods_before(ev.t)
                if state["k"] >= n or state["done"]:
                    break
                boards.answer(measured(b, ev.sensor, ev.t))
                state["queries"] += 1
            else:
                pending.append((b, ev))
                per_board[b] += 1
        stats = [bd.stats for bd in boards.boards]
    finally:
        if boards is not None:
            boards.close()
        if bar is not None:
            bar.close()
    lat = np.asarray(latency) * 1e3
    info = {
        "frames": int(sum(per_board)),
        "queries": state["queries"],
        "frames_per_board": per_board,
        "latency_ms": {"median": float(np.median(lat)) if lat.size else math.nan,
                       "p99": float(np.percentile(lat, 99)) if lat.size else math.nan,
                       "max": float(np.max(lat)) if lat.size else math.nan},
        "reader_bad": int(sum(s.bad for s in stats)),
        "simulated_readings": int(state.get("simulated", 0)),
        "boards": len(names),
    }
    return rows.run(len(latency), info)


__all__ = ["ClosedLoopRun", "simulate", "simulate_hil"]
