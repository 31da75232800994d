"""Closed loops with a fault injected: the catalogue of issue 20 and one run of it, scored and written.

A :class:`FaultCase` is one fault of :data:`FAULTS` on one scene (``column``: a column hanging from the ceiling
at azimuth 0, 0.40 m out, radius 0.04 m, from z = 0.48 m up, the static scene of the paper; ``sphere``: the
crossing sphere of :func:`planner.world.scenes.random_moving` at 0.1 m/s, drawn from the seed), for N links
(1 m reach, the default sensor layout, the floor known) and a seed (the sensor noise, and the sphere's scene).
The controller follows the paper's semicircle task in its default mode every 10 ms. :func:`run_fault_case`
builds it, injects the fault with the injectors of :mod:`planner.world.faults` (the controller is never told),
runs it, scores it against the true scene (coal and the floor at every period) and writes the run's
``metrics.json`` and ``replay.html``:

* faults of the readings (dropout of one triplet or of all, NaN, inf, negative and two-value echoes) and of the
  time (a gap between steps) and of the arm (a knock of one joint) run on the **lock-step** clock
  (:class:`planner.runs.closed_loop.Clock`: deterministic) against :class:`planner.world.echoes.TimedEchoSimulator`;
* the board faults (a killed or a stopped board) run on the **wall clock** with :data:`FaultSettings.hil_boards`
  triplets on simulated boards in real time (:func:`planner.runs.closed_loop.simulate_realtime_boards`, the
  others simulated) and the first board sabotaged (:class:`planner.world.faults.BoardSabotage`).

When a fault comes (:meth:`FaultSettings.fault_time`): on the column, at ``column_fault_s`` (the arm passing
the column); with the sphere, ``sphere_lead_s`` before the nominal arm reaches the azimuth the sphere crosses
(no earlier than 1 s); on boards, at ``hil_fault_s``. The knock comes at ``bump_s``, in free space, and lifts
the arm (-0.3 rad of joint 1): a knock *into* something is a collision no controller can prevent (+0.3 rad of
joint 1 at 1 s drives the 4-link arm's tip, 15 cm above the floor on this task, 5 cm into it; at 3.5 s, under
the column, the knock of 0.3 rad puts the arm 8 cm into the column).

A run *ended safely* when its last status is ``done``, or ``freezing``/``frozen`` with a reason (a
:class:`planner.planning.status.Reason` with its code, or the planner's own message).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from planner.core.errors import UnknownName
from planner.evaluation.limits import outside
from planner.evaluation.scoring import score_closed_loop
from planner.model.obstacles import Column
from planner.planning.controller import Controller
from planner.planning.reaction import reaction_budget
from planner.planning.solvers import SolverCache
from planner.runs.closed_loop import Clock, ClosedLoopRun, simulate, simulate_realtime_boards
from planner.runs.results import write_metrics
from planner.viz import replay as viz
from planner.world.board import hil_frames
from planner.world.echoes import TimedEchoSimulator
from planner.world.faults import BoardFailure, BoardSabotage, BumpedPlant, FaultyReadings, ReadingFault, StepGap
from planner.world.scenario import Scenario, make_scenario
from planner.world.scenes import random_moving_scenario
from planner.world.truth import World

__all__ = ["FAULTS", "SCENES", "FaultCase", "FaultRun", "FaultSettings", "FaultSpec", "fault_named", "fault_time",
           "run_fault_case", "scene_of"]

#: the scenes of the catalogue (module docstring)
SCENES = ("column", "sphere")
#: the sphere's top speed, m/s (in spec for the default controller)
SPHERE_SPEED = 0.1
#: the statuses a run may end in besides ``done``, with a reason
HELD = ("freezing", "frozen")


@dataclass(frozen=True)
class FaultSpec:
    """One fault of the catalogue.

    Attributes:
        name: its name in the tables.
        reading: what happens to the readings in the window (:class:`planner.world.faults.ReadingFault`), or None.
        window_s: how long the readings are faulted, s.
        one_triplet: only one triplet's readings (the left-looking one nearest the chain's middle), else all.
        gap_s: a gap of this long between two steps, s (0: none).
        bump_rad: a knock of this much of joint :attr:`FaultSettings.bump_joint`, rad (0: none).
        board: how the first board fails (:class:`planner.world.faults.BoardFailure`), or None.
        on_boards: boards in the loop without a board fault (a reference for the board faults).
    """

    name: str
    reading: ReadingFault | None = None
    window_s: float = 0.0
    one_triplet: bool = False
    gap_s: float = 0.0
    bump_rad: float = 0.0
    board: BoardFailure | None = None
    on_boards: bool = False

    @property
    def hil(self) -> bool:
        """Runs with boards in the loop, on the wall clock."""
        return self.on_boards or self.board is not None


#: the faults of issue 20 (and ``none`` and ``boards_none``, the same runs without a fault, for reference)
FAULTS: tuple[FaultSpec, ...] = (
    FaultSpec("none"),
    FaultSpec("dropout_one_0.5s", ReadingFault.DROP, 0.5, one_triplet=True),
    FaultSpec("dropout_one_5s", ReadingFault.DROP, 5.0, one_triplet=True),
    FaultSpec("dropout_all_0.5s", ReadingFault.DROP, 0.5),
    FaultSpec("dropout_all_5s", ReadingFault.DROP, 5.0),
    FaultSpec("nan_echo", ReadingFault.NAN, 1.0),
    FaultSpec("inf_echo", ReadingFault.INF, 1.0),
    FaultSpec("negative_echo", ReadingFault.NEGATIVE, 1.0),
    FaultSpec("short_reading", ReadingFault.SHORT, 1.0),
    FaultSpec("gap_1s", gap_s=1.0),
    FaultSpec("gap_1000s", gap_s=1000.0),
    FaultSpec("bump_0.3rad", bump_rad=-0.3),  # lifting the arm: +0.3 rad drives the tip (15 cm up) into the floor
    FaultSpec("boards_none", on_boards=True),
    FaultSpec("board_killed", board=BoardFailure.KILL),
    FaultSpec("board_stopped", board=BoardFailure.STOP),
)


def fault_named(name: str) -> FaultSpec:
    """The fault of :data:`FAULTS` called ``name``."""
    for f in FAULTS:
        if f.name == name:
            return f
    raise UnknownName(f"unknown fault {name!r}; known: {', '.join(f.name for f in FAULTS)}")


@dataclass(frozen=True)
class FaultSettings:
    """How the fault runs go; times in s, angles in rad.

    Attributes:
        duration_s: runs stop here at the latest, lock-step and board runs without a board fault (the task takes
            9 s at 20 deg/s, 11-29 s when held by the sphere, the column or the fault).
        hil_duration_s: runs with a board fault (wall clock) stop here: a board that stays dead holds the arm
            to the end.
        column_fault_s, sphere_lead_s, hil_fault_s, bump_s: when the faults come (module docstring).
        bump_joint: the joint knocked (1: the first pitch joint).
        hil_boards: triplets on simulated boards in board runs (the others simulated). One: an emulated board
            takes about 0.4 of a core to run in real time (simavr), at the planner worker's expense on a 2-core
            machine: with two, the worker had 7 % of a core in a ``top`` sample, its answers took 20-40 ms, and
            the arm, braking for want of them, let the sphere reach it (``boards_none``, sphere, N = 4, seed 1:
            -0.2 cm in 1 of 10 runs, -2.7 cm in another); with one, 12 runs kept 1.8 cm or more.
        hang_timeout_s: wall time a board may send nothing before it is recorded as hung.
        write_replay: write each run's ``replay.html`` (needs the ``viewer`` extra).
    """

    duration_s: float = 40.0
    hil_duration_s: float = 20.0
    column_fault_s: float = 3.5
    sphere_lead_s: float = 1.0
    hil_fault_s: float = 2.0
    bump_s: float = 1.0
    bump_joint: int = 1
    hil_boards: int = 1
    hang_timeout_s: float = 2.0
    write_replay: bool = True


@dataclass(frozen=True)
class FaultCase:
    """Fault ``fault`` (a name of :data:`FAULTS`) on scene ``scene`` (:data:`SCENES`) for ``n_links`` links and
    ``seed``."""

    fault: str
    scene: str
    n_links: int
    seed: int

    @property
    def name(self) -> str:
        return f"{self.fault}/{self.scene}_N{self.n_links}_seed{self.seed}"


@dataclass
class FaultRun:
    """What became of a :class:`FaultCase` (lengths m, times s, angles rad).

    Attributes:
        case: the case; hil: with boards in the loop (wall clock), else lock-step.
        status, reason_code, reason: the last step's status, its reason's code (:class:`FreezeReason`; "" for
            none, or for the planner's plain messages) and its reason ("" when none).
        done, ended_safely: the path completed; ``done`` or held (``freezing``/``frozen``) with a reason.
        collided, colliding_periods, min_true_clearance_m: against the true scene (coal, the floor), at every
            period boundary (those inside a gap between steps too).
        collisions_under_control, collided_unsupervised: collisions that began under control, and whether one
            began while no step ran (in a gap: :func:`planner.evaluation.scoring.score_closed_loop`).
        limit_violations: periods outside the controller's velocity, acceleration or jerk limits, or the joint
            position limits.
        fault_at_s: when the fault was scheduled (nan: ``none``); injected: what the injectors did
            (:meth:`planner.world.faults.Injected.as_dict`); board_faults: the boards' own record of it.
        rejected_readings: readings the controller refused, by reason; silent_steps: steps with a silent
            triplet; gaps, resyncs: the controller's gaps between steps and re-initialisations at the measured
            state; tracking_error_max_rad: the largest measured-minus-reference error.
        frozen_s, duration_s: time held and the run's length (a gap included); deadline_misses (wall clock).
        metrics_written, replay_written: the run's files exist; out: its folder; wall_s: its wall time.
    """

    case: FaultCase
    hil: bool
    status: str
    reason_code: str
    reason: str
    done: bool
    ended_safely: bool
    collided: bool
    colliding_periods: int
    min_true_clearance_m: float
    collisions_under_control: int
    collided_unsupervised: bool
    limit_violations: int
    fault_at_s: float
    injected: list = field(default_factory=list)
    board_faults: list = field(default_factory=list)
    rejected_readings: dict = field(default_factory=dict)
    silent_steps: int = 0
    gaps: int = 0
    resyncs: int = 0
    tracking_error_max_rad: float = 0.0
    frozen_s: float = 0.0
    duration_s: float = 0.0
    deadline_misses: int = 0
    metrics_written: bool = False
    replay_written: bool = False
    out: str = ""
    wall_s: float = 0.0

    def row(self) -> dict:
        """The run as one flat row (the case's fields first)."""
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "case"}
        return {"fault": self.case.fault, "scene": self.case.scene, "n_links": self.case.n_links,
                "seed": self.case.seed, **d}


def scene_of(case: FaultCase) -> tuple[Scenario, World, float | None]:
    """The case's scenario, its true world, and when the nominal arm meets the sphere (s; None on the column)."""
    fault_named(case.fault)
    if case.scene == "column":
        column = Column(0.40, 0.0, 0.04, 0.48, 1.2, name="column")
        sc = make_scenario((column,), n_links=case.n_links, name=f"column_N{case.n_links}")
        return sc, World(sc.obstacles), None
    if case.scene == "sphere":
        sc, mspec, world = random_moving_scenario(case.seed, "sphere", SPHERE_SPEED, case.n_links)
        return sc, world, float(mspec.meet_t)
    raise UnknownName(f"unknown scene {case.scene!r}; known: {', '.join(SCENES)}")


def fault_time(spec: FaultSpec, settings: FaultSettings, meet_t: float | None) -> float:
    """When ``spec`` comes (module docstring), s; nan for ``none``. ``meet_t``: :func:`scene_of`'s."""
    if spec.name == "none" or (spec.on_boards and spec.board is None):
        return float("nan")
    if spec.hil:
        return settings.hil_fault_s
    if spec.bump_rad:
        return settings.bump_s
    return settings.column_fault_s if meet_t is None else max(1.0, meet_t - settings.sphere_lead_s)


def run_fault_case(case: FaultCase, out_dir: Path | str, settings: FaultSettings | None = None) -> FaultRun:
    """Run ``case`` (module docstring), score it and write its ``metrics.json`` (the :class:`FaultRun` row and
    the run's ``info``) and ``replay.html`` into ``out_dir``. Exceptions of the run are not caught here."""
    st = settings or FaultSettings()
    spec = fault_named(case.fault)
    sc, world, meet_t = scene_of(case)
    t_fault = fault_time(spec, st, meet_t)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ctl = Controller.for_scenario(sc, solvers=SolverCache.for_scenario(sc))
    t0 = time.perf_counter()
    try:
        budget = reaction_budget(ctl)
        q0 = ctl.planner.start(sc.path.point(sc.path.start)).q
        rng = np.random.default_rng(case.seed)
        injectors: list = []
        if spec.hil:
            frames = hil_frames(sc.arm, st.hil_boards)
            others = [f for f in sc.triplets if f not in frames]
            sim = TimedEchoSimulator(world, sc.arm, others, sc.sensor, rng) if others else None

            def sabotage(boards):
                injectors.append(BoardSabotage(boards, spec.board, t_fault, board=0))
                return injectors[-1]

            duration = st.hil_duration_s if spec.board is not None else st.duration_s
            run = simulate_realtime_boards(ctl, world, q0, duration=duration, frames=frames, simulator=sim,
                                           timeout=st.hang_timeout_s, wrap=sabotage if spec.board else None)
        else:
            source = TimedEchoSimulator(world, sc.arm, sc.triplets, sc.sensor, rng)
            plant, gaps = None, ()
            if spec.reading is not None:
                one = {hil_frames(sc.arm, 1)[0]} if spec.one_triplet else None
                source = FaultyReadings(source, spec.reading, t_fault, spec.window_s, frames=one)
                injectors.append(source)
            if spec.gap_s:
                gaps = (StepGap(t_fault, spec.gap_s),)
            if spec.bump_rad:
                plant = BumpedPlant(sc.arm, t_fault, st.bump_joint, spec.bump_rad)
                injectors.append(plant)
            run = simulate(ctl, world, source, q0, duration=st.duration_s, clock=Clock.LOCKSTEP, plant=plant,
                           gaps=gaps)
        wall = time.perf_counter() - t0
        result = _result(case, spec, run, ctl, sc, world, budget, t_fault, injectors, wall, out)
    finally:
        ctl.close()
    replay = None
    if st.write_replay:
        replay = viz.replay_closed_loop(out, sc.arm, run, world=world, scene=viz.ReplayScene.of_scenario(sc),
                                        title=f"{case.name}: {result.status}")
    result = replace(result, replay_written=replay is not None and Path(replay).is_file())
    row = {k: v for k, v in result.row().items() if k != "metrics_written"}
    path = write_metrics(out, {**row, "info": run.info})
    return replace(result, metrics_written=path.is_file())


def _result(case: FaultCase, spec: FaultSpec, run: ClosedLoopRun, ctl: Controller, sc: Scenario, world: World,
            budget, t_fault: float, injectors: list, wall: float, out: Path) -> FaultRun:
    score = score_closed_loop(run, sc.arm, ctl.limits, obstacle_speed=world.max_speed, budget=budget)
    lim = sc.arm.limits
    below, above = outside(np.reshape(run.q, (-1, sc.arm.nq)), lim.lower, lim.upper)
    dyn_lim = score["limit_violations"]
    status = run.status[-1] if run.status else ""
    reason = run.reasons[-1] if run.reasons else ""
    # a Reason carries its code; the planner's hazards and evasions are plain messages (no code)
    code = str(getattr(reason, "code", ""))
    ended_safely = status == "done" or (status in HELD and bool(str(reason)))
    stats = ctl.stats
    return FaultRun(
        case=case, hil=spec.hil, status=status, reason_code=code, reason=str(reason), done=bool(score["done"]),
        ended_safely=ended_safely, collided=bool(score["collided"]), colliding_periods=int(score["colliding_periods"]),
        min_true_clearance_m=float(score["min_true_clearance_m"]),
        collisions_under_control=int(score["collisions_under_control"]),
        collided_unsupervised=bool(score["collided_unsupervised"]),
        limit_violations=int(dyn_lim) + int(np.sum(np.any(below | above, axis=1))),
        fault_at_s=float(t_fault), injected=[i.as_dict() for inj in injectors for i in inj.injected] + [
            {"kind": "step_gap", "t_s": g["at_s"], "detail": f"no step from {g['at_s']:g} s to {g['resumed_s']:g} s"}
            for g in run.info.get("gaps", [])],
        board_faults=list(run.info.get("board_faults", [])),
        rejected_readings={str(k): int(v) for k, v in stats.rejected_readings.items()},
        silent_steps=int(stats.silent), gaps=int(stats.gaps), resyncs=int(stats.resyncs),
        tracking_error_max_rad=float(np.max(run.tracking_error)) if len(run.tracking_error) else 0.0,
        frozen_s=float(score["frozen_s"]), duration_s=float(score["duration_s"]),
        deadline_misses=int(run.deadline_misses), out=str(out), wall_s=float(wall))
