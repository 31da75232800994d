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
  (``smooth_*``); with ``mode = "oracle"``, the same scene given to the oracle instead
  (:func:`planner.evaluation.oracle.oracle_path`: the true scene, no sensing; scored by
  :func:`planner.evaluation.oracle.score_oracle`, the same columns where they apply);
* ``closed_loop``: the moving scene of
  :func:`planner.world.scenes.random_moving_scenario`, the paper's semicircle
  followed by :class:`planner.planning.controller.Controller` every control period
  through :func:`planner.runs.closed_loop.simulate` (firmware-timed echoes, noise
  seeded by the scene seed), scored by
  :func:`planner.evaluation.scoring.score_closed_loop` (collisions, minimum true
  clearance, completion, freezes, limit violations, step times) against the
  reaction budget (:func:`planner.planning.reaction.reaction_budget`, ``budget_*``),
  on the task's ``clock`` (:data:`CLOCKS`), driving the task's ``plant`` (:data:`PLANTS`: perfect tracking, or
  :class:`planner.world.plant.MujocoPlant`: then ``tracking_error_max_rad`` and MuJoCo's own
  ``plant_contact_periods``); plus the arm's position-limit
  violations, the real clock's columns (:func:`clock_scores`) and ``in_spec``:
  every obstacle no faster than the budget's bound and no smaller than
  :data:`planner.world.scenes.DETECTABLE_SIZE`. The controller is closed at the end.

A task is deterministic in its seed and parameters: its scores do not depend on
the worker, on what the worker ran before or on the order of tasks (a closed
loop on the ``wall`` clock excepted: its timing, and so what the controller
does when, is the machine's; it needs :data:`CORES_PER_RUN` cores to itself). Each thread
takes its IK solvers from the structure-keyed cache
(:meth:`planner.planning.solvers.SolverCache.for_scenario`; warm starts reset). Offline tasks that
differ only in what acts after planning (:data:`AFTER_PLANNING`: the smoothing method and its budget)
share one plan per worker (the last :data:`PLANS_KEPT` are kept), so a smoothing study plans each scene
once per worker, not once per method.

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
import pickle
import threading
import time
import traceback
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.core.errors import InvalidSetting, PlannerError, UnknownName
from planner.evaluation.limits import outside
from planner.evaluation.metrics import evaluate
from planner.evaluation.oracle import oracle_path, score_oracle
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
from planner.smoothing import options_of, smooth
from planner.world.echoes import EchoSimulator, TimedEchoSimulator
from planner.world.plant import MujocoPlant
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
    :class:`planner.runs.closed_loop.ClosedLoopRun` of a closed-loop task; None otherwise).

    :func:`execute` hands the artifact over pickled (``packed``: bytes, made in the task's own thread), and
    :meth:`unpacked` restores it: a Dask worker sends bytes without holding the interpreter, while pickling a
    run's trace in its event loop thread held it for milliseconds at a time inside the next task's control
    steps (a wall-clock study's steps of 2 ms took up to 25 ms, ``experiments/moving_obstacles.py``)."""

    row: dict
    artifact: object = None
    packed: bool = False

    def unpacked(self) -> TaskOutcome:
        """This outcome with its artifact as the object it was made from."""
        if not self.packed:
            return self
        return TaskOutcome(self.row, pickle.loads(self.artifact))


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
    """The planner's settings of a parameter set (thresholds and margin, m; the transit margin no larger; the
    global recovery's time, s, 0 or absent: none)."""
    return PlannerSettings(create_below=p["create_below"], release_above=p["release_above"], margin=p["margin"],
                           danger_distance=p["danger_distance"],
                           transit_margin=min(PlannerSettings.transit_margin, p["margin"]),
                           recovery_seconds=p.get("recovery_s") or None)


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


#: what a smoothed trajectory scores, ``smooth_*`` (NaN when the method failed, ``smooth_status``)
SMOOTHING_SCORES = ("smooth_min_clearance_m", "smooth_min_clearance_bound_m", "smooth_collides",
                    "smooth_sensed_clearance_m", "smooth_duration_s", "smooth_ee_deviation_max_m",
                    "smooth_peak_jerk_rad_s3", "smooth_peak_torque_rate_nm_s", "smooth_peak_torque_nm",
                    "smooth_violations", "smooth_compute_time_s")


def _smoothing_scores(scenario: Scenario, planned, method: str, time_limit: float) -> dict:
    """Smooth the reached waypoints with ``method`` and score the trajectory (m, s, rad/s^3, N m, N m/s).

    ``smooth_status`` is ``ok``, or ``failed`` when the method raised a :class:`PlannerError` (trajopt not
    converging, or running out of ``time_limit`` s): then ``smooth_error`` says why, ``smooth_compute_time_s``
    is the time spent and the other scores are NaN. A method's ``time_limit`` option, if it has one, is
    ``time_limit``.
    """
    wp = waypoints_of(scenario, planned, nominal_dt(scenario, len(planned.s), scenario.settings.seconds_per_degree))
    opts = method_options(method, scenario, None, planned)
    if "time_limit" in options_of(method):
        opts["time_limit"] = time_limit
    t0 = time.perf_counter()
    try:
        traj = smooth(method, wp, scenario.arm.limits, **opts)
    except PlannerError as e:
        return {**{k: float("nan") for k in SMOOTHING_SCORES}, "smooth_collides": None, "smooth_violations": None,
                "smooth_status": "failed", "smooth_error": f"{type(e).__name__}: {e}"[:500],
                "smooth_compute_time_s": time.perf_counter() - t0}
    m = evaluate(traj, scenario.arm, scenario.path, scenario.scene, floor_z=scenario.floor_z,
                 sensed=planned.all_sensed_spheres)
    return {"smooth_status": "ok", "smooth_error": "",
            "smooth_min_clearance_m": float(m.min_clearance_m),
            "smooth_min_clearance_bound_m": float(m.min_clearance_bound_m), "smooth_collides": bool(m.collides),
            "smooth_sensed_clearance_m": float(m.sensed_clearance_m), "smooth_duration_s": float(m.duration_s),
            "smooth_ee_deviation_max_m": float(m.ee_deviation_max_m),
            "smooth_peak_jerk_rad_s3": float(np.max(m.peak_jerk)),
            "smooth_peak_torque_rate_nm_s": float(np.max(m.peak_torque_rate)),
            "smooth_peak_torque_nm": float(np.max(m.peak_torque)),
            "smooth_violations": int(len(m.violations)), "smooth_compute_time_s": float(traj.compute_time_s)}


#: the offline mode that is not a planner: the oracle on the true scene (:mod:`planner.evaluation.oracle`, the
#: evaluation's baseline); ``recovery_s`` is its search time per waypoint (0: :data:`ORACLE_SECONDS`)
ORACLE = "oracle"
ORACLE_SECONDS = 2.0

#: parameters that act after planning: tasks differing only in these share one plan (:data:`_PLANS`)
AFTER_PLANNING = ("smoothing", "smoothing_time_s")
#: the plans a worker made last, by scene seed and planning parameters (a study's tasks are seed-major, so the
#: smoothing methods of one scene find its plan here): ``key -> (scenario, scene spec, plan, plan scores)``
_PLANS: OrderedDict[str, tuple] = OrderedDict()
#: plans kept per worker
PLANS_KEPT = 2
_PLANS_LOCK = threading.Lock()


def _plan_key(task: Task) -> str:
    return json.dumps({"seed": int(task.seed), **{k: v for k, v in sorted(task.params.items())
                                                   if k not in AFTER_PLANNING}}, sort_keys=True)


def _planned(task: Task, deadline: Deadline) -> tuple:
    """The task's scenario, scene spec, plan and plan scores; made once per scene and planning parameters in a
    worker (a plan is deterministic in them, so sharing it changes no score; ``runtime_s`` is the time it
    took when it was made)."""
    key = _plan_key(task)
    with _PLANS_LOCK:
        if key in _PLANS:
            _PLANS.move_to_end(key)
            return _PLANS[key]
    scen, spec = build_scenario(task.seed, task.params)
    if task.params["mode"] == ORACLE:  # the baseline: the true scene, no sensing (planner.evaluation.oracle)
        found = oracle_path(scen, seconds=task.params.get("recovery_s") or ORACLE_SECONDS, seed=int(task.seed))
        made = (scen, spec, found, score_oracle(scen, found))
    else:
        sim = _Guarded(EchoSimulator(scen.scene, scen.arm, scen.triplets, scen.sensor,
                                     np.random.default_rng(int(task.seed))), deadline)
        cache = SolverCache.for_scenario(scen)
        t1 = time.perf_counter()
        planned = plan(scen, task.params["mode"], seed=int(task.seed), solvers=cache, simulator=sim)
        made = (scen, spec, planned, score(scen, planned, time.perf_counter() - t1))
    with _PLANS_LOCK:
        _PLANS[key] = made
        while len(_PLANS) > PLANS_KEPT:
            _PLANS.popitem(last=False)
    return made


def _offline(task: Task, deadline: Deadline) -> tuple[dict, None]:
    scen, spec, planned, scores = _planned(task, deadline)
    row = {"obstacles": "+".join(spec.kinds), **scores}
    if task.params["smoothing"] != "none":
        deadline.check("before smoothing")
        row.update(_smoothing_scores(scen, planned, task.params["smoothing"], task.params["smoothing_time_s"]))
    return row, None


#: the closed loop's clocks (:func:`planner.runs.closed_loop.simulate`): ``lockstep`` stops while the controller
#: computes; ``wall`` is real time (the fast control loop keeps its period, the planner answers when it can)
CLOCKS = ("lockstep", "wall")
#: the arms a closed-loop task may drive (:mod:`planner.world.plant`)
PLANTS = ("perfect", "mujoco")
#: the cores one closed-loop task needs to itself on each clock: a wall-clock run has its fast control loop and
#: its planner worker, and neither may wait for a core (a shared core is a deadline miss that is not the
#: controller's); a lock-step run waits for whatever it computes
CORES_PER_RUN = {"lockstep": 1, "wall": 2}
#: a world's top speed within this (relative) of the reaction budget's bound is at it: ``|speed d|`` of a unit
#: direction ``d`` rounds to 0.1 + 2e-17
SPEED_RTOL = 1e-9


def workers_for(clock: str, cores: int | None = None) -> int:
    """How many closed-loop tasks on ``clock`` may run at once on ``cores`` cores (default: this machine's):
    ``cores // CORES_PER_RUN[clock]``, at least 1 (2 cores, wall clock: 1)."""
    if clock not in CORES_PER_RUN:
        raise UnknownName(f"unknown clock {clock!r}; known: {', '.join(CORES_PER_RUN)}")
    return max(1, int(cores or os.cpu_count() or 1) // CORES_PER_RUN[clock])


def _nan_or(value, kind=float):
    return float("nan") if value is None else kind(value)


def clock_scores(info: dict, step_s) -> dict:
    """The real-clock columns of a closed-loop row from the run's ``info`` (what
    :func:`planner.runs.closed_loop.simulate` reports of its clock: ``deadline_misses``, ``step_time_ms``
    ``{median, p99, p99.9, max}``, ``planner_latency_ms`` ``{median, p99, max}``, ``stale_answers``,
    ``rejected_answers``, ``deferred_answers``, ``retreats``; ms): ``deadline_misses``, ``step_time_ms_p999``,
    ``step_time_ms_max``, ``planner_latency_ms_median``, ``_p99``, ``_max``, ``stale_answers``,
    ``rejected_answers``, ``deferred_answers``, ``retreats``. A field the run does not report is NaN, but for the step time:
    without it, the quantiles of ``step_s`` (the controller's time per step, s; what a lock-step run measures)."""
    st = info.get("step_time_ms") or {}
    lat = info.get("planner_latency_ms") or {}
    ms = np.asarray(step_s, float) * 1e3
    ms = ms[np.isfinite(ms)]
    own = {"p99.9": float(np.percentile(ms, 99.9)) if ms.size else None, "max": float(np.max(ms)) if ms.size else None}
    return {"deadline_misses": _nan_or(info.get("deadline_misses"), int),
            "step_time_ms_p999": _nan_or(st.get("p99.9", own["p99.9"])),
            "step_time_ms_max": _nan_or(st.get("max", own["max"])),
            "planner_latency_ms_median": _nan_or(lat.get("median")),
            "planner_latency_ms_p99": _nan_or(lat.get("p99")),
            "planner_latency_ms_max": _nan_or(lat.get("max")),
            "stale_answers": _nan_or(info.get("stale_answers"), int),
            "rejected_answers": _nan_or(info.get("rejected_answers"), int),
            "deferred_answers": _nan_or(info.get("deferred_answers"), int),
            "retreats": _nan_or(info.get("retreats"), int)}


def _closed_loop(task: Task, deadline: Deadline) -> tuple[dict, ClosedLoopRun]:
    p = task.params
    clock = p.get("clock", "lockstep")
    if clock not in CLOCKS:
        raise UnknownName(f"unknown clock {clock!r}; known: {', '.join(CLOCKS)}")
    scen, spec, world = random_moving_scenario(int(task.seed), p["obstacle"], p["speed"], p["n_links"],
                                               **_scenario_options(p))
    ctl = Controller.for_scenario(scen, mode=p["mode"], solvers=SolverCache.for_scenario(scen))
    try:
        budget = reaction_budget(ctl)
        sim = _Guarded(TimedEchoSimulator(world, scen.arm, scen.triplets, scen.sensor,
                                          np.random.default_rng(int(task.seed))), deadline)
        q0 = ctl.planner.start(scen.path.point(scen.path.start)).q
        t1 = time.perf_counter()
        plant = MujocoPlant(scen.arm, world) if p.get("plant", "perfect") == "mujoco" else None
        run = simulate(ctl, world, sim, q0, duration=p["duration_limit_s"], clock=clock, plant=plant)
        wall = time.perf_counter() - t1
    finally:
        ctl.close()
    ran_on = run.info["clock"]
    if ran_on != clock:
        raise InvalidSetting(f"the closed loop ran on the {ran_on} clock, the task asked for {clock}")
    lim = scen.arm.limits
    below, above = outside(np.reshape(run.q, (-1, scen.arm.nq)), lim.lower, lim.upper)
    row = {"meet_deg": round(spec.meet_deg, 2), "meet_t": float(spec.meet_t), "n_obstacles": len(spec.obstacles),
           "min_size_m": float(spec.min_size), "frames": "+".join(spec.frames),
           # velocity, acceleration and jerk against the arm's own limits (the controller's are no larger)
           **score_closed_loop(run, scen.arm, lim, obstacle_speed=world.max_speed, budget=budget),
           "position_violations": int(np.sum(np.any(below | above, axis=1))),
           **clock_scores(run.info, run.step_s),
           # the arm beside its commands: how far it lagged them, and MuJoCo's own collision check
           "tracking_error_max_rad": float(run.info["tracking_error_rad"]["max"]),
           "plant_contact_periods": int(run.info["plant_contact_periods"]),
           "recoveries": int(ctl.stats.recoveries),  # global recoveries completed (the path resumed at their goal)
           "wall_s": wall, **{f"budget_{k}": v for k, v in budget.as_dict().items()}}
    # in spec: no faster than the budget's bound (to rounding) and no smaller than the detection limit
    row["in_spec"] = bool(budget.in_spec(world.max_speed * (1.0 - SPEED_RTOL)) and spec.in_spec_size)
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
    if keep and row["status"] == "ok" and artifact is not None:
        return TaskOutcome(row, pickle.dumps(artifact, protocol=pickle.HIGHEST_PROTOCOL), packed=True)
    return TaskOutcome(row)


def run_task(task: Task) -> dict:
    """Run one task (:func:`execute`); never raises. Returns its row: ids, parameters, status, error, every
    score, runtime, worker."""
    return execute(task).row
