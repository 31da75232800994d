"""A study's tasks: one seeded scene with one parameter set, and what running it means.

A task (:class:`Task`) is a scene seed, the parameters of its kind and a time
limit. :func:`run_task` runs it and returns its row (:data:`ROW_COLUMNS`, the
parameters, the scores); :func:`execute` also hands back what the run produced
(a :class:`TaskOutcome`). Two kinds:

* ``offline``: the scene of :func:`planner.world.scenes.random_scenario` with the
  task's parameters, planned by :func:`planner.runs.offline.plan` from echoes
  (noise seeded by the scene seed) and scored by
  :func:`planner.evaluation.scoring.score`; with ``smoothing``, the reached
  waypoints smoothed and scored by :func:`planner.evaluation.metrics.evaluate`
  (``smooth_*``);
* ``closed_loop``: the moving scene of
  :func:`planner.world.scenes.random_moving_scenario`, the paper's semicircle
  followed by :class:`planner.planning.controller.Controller` every control period
  through :func:`planner.runs.closed_loop.simulate` (firmware-timed echoes, noise
  seeded by the scene seed), scored by
  :func:`planner.evaluation.scoring.score_closed_loop` (collisions, minimum true
  clearance, completion, freezes, limit violations, step times) against the
  reaction budget (:func:`planner.planning.reaction.reaction_budget`, ``budget_*``).

A task is deterministic in its seed and parameters: its scores do not depend on
the worker, on what the worker ran before or on the order of tasks. Each thread
takes its IK solvers from the structure-keyed cache
(:meth:`planner.planning.solvers.SolverCache.for_scenario`; warm starts reset).

A task never raises: an exception becomes a row with ``status = "error"`` and
the error text; running past ``time_limit_s`` (:class:`Deadline`, checked
before every sensing step, before smoothing and before scoring: a single IK
solve is not interrupted, so a task overruns by at most one step's work)
becomes ``status = "timeout"``.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.core.errors import PlannerError, UnknownName
from planner.evaluation.metrics import evaluate
from planner.evaluation.scoring import score, score_closed_loop
from planner.planning.controller import Controller
from planner.planning.reaction import reaction_budget
from planner.planning.settings import PlannerSettings
from planner.planning.solvers import SolverCache
from planner.runs.closed_loop import ClosedLoopRun, simulate
from planner.runs.comparison import method_options, nominal_dt
from planner.runs.offline import plan
from planner.runs.reproduction import waypoints_of
from planner.sensing.echo import EchoSensorModel
from planner.smoothing import smooth
from planner.world.echoes import EchoSimulator, TimedEchoSimulator
from planner.world.scenario import Scenario
from planner.world.scenes import SceneSpec, random_moving_scenario, random_scenario

#: columns every row has besides the parameters and the scores
ROW_COLUMNS = ("task_id", "index", "seed", "task", "status", "error", "worker", "task_runtime_s", "finished_at")
#: task statuses
STATUSES = ("ok", "error", "timeout")
#: columns that describe the execution (differ between runs of the same task)
EXECUTION_COLUMNS = ("worker", "task_runtime_s", "finished_at", "runtime_s", "wall_s", "error", "index")


@dataclass(frozen=True)
class Task:
    """One seeded scene run.

    Attributes:
        seed: the scene seed (scene draw and echo noise).
        params: every parameter of its kind (:data:`planner.runs.study.spec.TASK_PARAMETERS`), by name.
        time_limit_s: the task's time limit, s.
        index: the task's position in its study (for ``--limit`` and ordering).
        kind: ``offline`` or ``closed_loop`` (module docstring).
    """

    seed: int
    params: dict
    time_limit_s: float = 600.0
    index: int = 0
    kind: str = "offline"

    @property
    def task_id(self) -> str:
        """A hash of the seed and the parameters (not the time limit): the task's identity in the table."""
        text = json.dumps({"seed": int(self.seed), "params": {k: self.params[k] for k in sorted(self.params)}},
                          sort_keys=True)
        return hashlib.sha1(text.encode()).hexdigest()[:16]

    def row(self, status: str = "ok", error: str = "") -> dict:
        """The row's identity, parameters and status (the scores and the execution columns come later)."""
        return {"task_id": self.task_id, "index": int(self.index), "seed": int(self.seed), "task": self.kind,
                **self.params, "status": status, "error": error}


@dataclass
class TaskOutcome:
    """What :func:`execute` returns: the task's row and, when asked for, what the run produced (the
    :class:`planner.runs.closed_loop.ClosedLoopRun` of a closed-loop task; None otherwise)."""

    row: dict
    artifact: object = None


class TaskTimeout(PlannerError, TimeoutError):
    """A task ran past its time limit."""


class Deadline:
    """A task's time limit: :meth:`check` raises :class:`TaskTimeout` once ``limit_s`` s have passed since
    ``start`` (``time.perf_counter`` s)."""

    def __init__(self, limit_s: float, start: float | None = None):
        self.limit_s = float(limit_s)
        self.at = (time.perf_counter() if start is None else start) + self.limit_s

    def check(self, where: str) -> None:
        if time.perf_counter() > self.at:
            raise TaskTimeout(f"time limit of {self.limit_s:g} s exceeded ({where})")


class _Guarded:
    """A simulator that checks the deadline before it fires (offline) or is polled (closed loop)."""

    def __init__(self, simulator, deadline: Deadline):
        self.simulator, self.deadline = simulator, deadline

    def fire(self, q):
        self.deadline.check("planning")
        return self.simulator.fire(q)

    def poll(self, t: float, q):
        self.deadline.check("closed loop")
        return self.simulator.poll(t, q)


def planner_settings(p: dict) -> PlannerSettings:
    """The planner's settings of a parameter set (thresholds and margin, m; the transit margin no larger)."""
    return PlannerSettings(create_below=p["create_below"], release_above=p["release_above"], margin=p["margin"],
                           danger_distance=p["danger_distance"],
                           transit_margin=min(PlannerSettings.transit_margin, p["margin"]))


def _scenario_options(p: dict) -> dict:
    """What a parameter set tells :func:`planner.world.scenario.make_scenario`: sensor, settings, layout."""
    return {"sensor": EchoSensorModel(noise_std=p["noise_std"]), "settings": planner_settings(p),
            "spacing": p["sensor_spacing"], "directions": tuple(p["directions"].split("+"))}


def build_scenario(seed: int, params: dict) -> tuple[Scenario, SceneSpec]:
    """The scenario and scene spec of one offline task (:func:`planner.world.scenes.random_scenario`)."""
    p = params
    return random_scenario(int(seed), n_links_choices=(p["n_links"],), n_waypoints=p["n_waypoints"],
                           kinds=tuple(p["kinds"].split("+")), max_obstacles=p["max_obstacles"], reach=p["reach"],
                           **_scenario_options(p))


def _smoothing_scores(scenario: Scenario, planned, method: str) -> dict:
    """Smooth the reached waypoints with ``method`` and score the trajectory (m, s, rad/s^3)."""
    wp = waypoints_of(scenario, planned, nominal_dt(scenario, len(planned.s), scenario.settings.seconds_per_degree))
    traj = smooth(method, wp, scenario.arm.limits, **method_options(method, scenario, None, planned))
    m = evaluate(traj, scenario.arm, scenario.path, scenario.scene)
    return {"smooth_min_clearance_m": float(m.min_clearance_m), "smooth_duration_s": float(m.duration_s),
            "smooth_ee_deviation_max_m": float(m.ee_deviation_max_m),
            "smooth_peak_jerk_rad_s3": float(np.max(m.peak_jerk)), "smooth_violations": int(len(m.violations))}


def _offline(task: Task, deadline: Deadline) -> tuple[dict, None]:
    scen, spec = build_scenario(task.seed, task.params)
    row = {"obstacles": "+".join(spec.kinds)}
    sim = _Guarded(EchoSimulator(scen.scene, scen.arm, scen.triplets, scen.sensor,
                                 np.random.default_rng(int(task.seed))), deadline)
    cache = SolverCache.for_scenario(scen)
    t1 = time.perf_counter()
    planned = plan(scen, task.params["mode"], seed=int(task.seed), solvers=cache, simulator=sim)
    row.update(score(scen, planned, time.perf_counter() - t1))
    if task.params["smoothing"] != "none":
        deadline.check("before smoothing")
        row.update(_smoothing_scores(scen, planned, task.params["smoothing"]))
    return row, None


def _closed_loop(task: Task, deadline: Deadline) -> tuple[dict, ClosedLoopRun]:
    p = task.params
    scen, spec, world = random_moving_scenario(int(task.seed), p["obstacle"], p["speed"], p["n_links"],
                                               **_scenario_options(p))
    ctl = Controller.for_scenario(scen, mode=p["mode"], solvers=SolverCache.for_scenario(scen))
    budget = reaction_budget(ctl)
    sim = _Guarded(TimedEchoSimulator(world, scen.arm, scen.triplets, scen.sensor,
                                      np.random.default_rng(int(task.seed))), deadline)
    q0 = ctl.planner.start(scen.path.point(scen.path.start)).q
    t1 = time.perf_counter()
    run = simulate(ctl, world, sim, q0, duration=p["duration_limit_s"])
    row = {"meet_deg": round(spec.meet_deg, 2), "meet_t": float(spec.meet_t),
           **score_closed_loop(run, scen.arm, ctl.limits, obstacle_speed=world.max_speed, budget=budget),
           "wall_s": time.perf_counter() - t1, **{f"budget_{k}": v for k, v in budget.as_dict().items()}}
    return row, run


#: what a task of each kind runs: ``(task, deadline) -> (scores, artifact)``
RUNNERS: dict[str, Callable[[Task, Deadline], tuple[dict, object]]] = {"offline": _offline,
                                                                      "closed_loop": _closed_loop}


def worker_name() -> str:
    """The Dask worker's address, or ``local-<pid>`` outside a worker."""
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return f"local-{os.getpid()}"


def execute(task: Task, keep: bool = False) -> TaskOutcome:
    """Run one task; never raises. Its row, and with ``keep`` what the run produced (module docstring).

    Scores: the kind's scorer's (``runtime_s``: the planning time, s; ``wall_s``: the closed loop's, s);
    ``task_runtime_s`` is the whole task's time, s.
    """
    t0 = time.perf_counter()
    row = task.row()
    artifact = None
    deadline = Deadline(task.time_limit_s, t0)
    try:
        runner = RUNNERS.get(task.kind)
        if runner is None:
            raise UnknownName(f"unknown task kind {task.kind!r}; known: {', '.join(RUNNERS)}")
        scores, artifact = runner(task, deadline)
        row.update(scores)
        deadline.check("scoring")
    except TaskTimeout as exc:
        row.update(status="timeout", error=str(exc))
    except Exception as exc:  # noqa: BLE001 - a failing task is a result, not the end of the study
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" at {Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else ""
        row.update(status="error", error=f"{type(exc).__name__}: {exc}{where}")
    row["worker"] = worker_name()
    row["task_runtime_s"] = time.perf_counter() - t0
    row["finished_at"] = time.time()
    return TaskOutcome(row, artifact if keep and row["status"] == "ok" else None)


def run_task(task: Task) -> dict:
    """Run one task (:func:`execute`); never raises. Returns its row: ids, parameters, status, error, every
    score, runtime, worker."""
    return execute(task).row
