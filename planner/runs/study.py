"""Studies: seeded random-scene runs over a parameter grid, executed on Dask, written as a Parquet table.

A **study** (:class:`StudySpec`, usually read from TOML by :func:`load_spec`)
is a set of scene seeds and a parameter space: ``[fixed]`` values, a
``[grid]`` (every combination) and ``[random]`` draws (one draw per scene
seed, the same for every grid combination of that seed). The parameters
(:data:`PARAMETERS`) cover

* the scene generator (:func:`planner.world.scenes.random_scenario`): ``kinds``,
  ``max_obstacles``;
* the arm: ``n_links``, ``reach`` (m), the sensor layout's ``sensor_spacing``
  (m) and ``directions``;
* sensing: ``noise_std`` (m, :class:`planner.sensing.echo.EchoSensorModel`) and
  the planner's thresholds ``create_below``, ``release_above``, ``margin``,
  ``danger_distance`` (m, :class:`planner.planning.settings.PlannerSettings`);
* the planner ``mode``, ``n_waypoints`` and an optional ``smoothing`` method.

A **task** (:class:`Task`) is one scene seed with one parameter set. Its
function :func:`run_task` builds the scene with
:func:`planner.world.scenes.random_scenario`, plans it with
:func:`planner.runs.offline.plan` (echo noise seeded by the scene seed, as in
``experiments/random_scenes.py``) and scores it with the one scoring
function, :func:`planner.evaluation.scoring.score`. A task is deterministic in its
seed and parameters: its scores do not depend on the worker, on what the
worker ran before or on the order of tasks. Each worker thread builds its
IK solvers once per arm structure and reuses them (:func:`solver_cache_for`).

A task never raises: an exception becomes a row with ``status = "error"``
and the error text; exceeding ``time_limit_s`` becomes ``status =
"timeout"``. The limit is checked before every sensing step of the
planning loop and before smoothing (a single IK solve is not interrupted,
so a task overruns its limit by at most one waypoint's work).

**Execution** (:func:`run_study`) goes through ``dask.distributed``: by default
a ``LocalCluster`` of single-threaded worker processes (one per core), or an
existing cluster given by its scheduler address (``dask scheduler`` /
``dask worker``, Kubernetes, Slurm through dask-jobqueue: the workers must be
able to import this package). Nothing in a task depends on where it runs.

**Results** are a tidy table, one row per task (:data:`ROW_COLUMNS`, the
parameters, every score of :func:`planner.evaluation.scoring.score`), appended as
Parquet part files ``part-*.parquet`` under ``results/<study>/`` every
``flush_every`` finished tasks (each file written atomically). A rerun of an
interrupted study skips every task already in the table.
:func:`load_results` reads the table, :func:`summarise` groups it.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import threading
import time
import traceback
import uuid
from collections import OrderedDict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from planner.runs.results import REPO_ROOT

from planner.runs.offline import plan
from planner.core.errors import InvalidSetting, PlannerError

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11: the same parser as the tomli package
    import tomli as tomllib

# --------------------------------------------------------------------------- parameters


@dataclass(frozen=True)
class Parameter:
    """One study parameter.

    Attributes:
        name: its column name.
        kind: ``int``, ``float`` or ``str``.
        default: its value when the spec does not set it.
        unit: SI unit of a number ("" when none).
        doc: what it sets.
        choices: the allowed values of a ``str`` parameter (``+``-joined selections allowed when ``multi``).
        multi: a ``str`` value is a ``+``-joined selection of ``choices``.
        minimum: smallest allowed number (inclusive), or None.
        positive: a number must be > 0.
    """

    name: str
    kind: type
    default: object
    unit: str
    doc: str
    choices: tuple[str, ...] = ()
    multi: bool = False
    minimum: float | None = None
    positive: bool = False

    def coerce(self, value, where: str = "") -> object:
        """``value`` as this parameter's type, checked; :class:`InvalidSetting` naming ``where`` otherwise."""
        at = f" ({where})" if where else ""
        if self.kind is str:
            if not isinstance(value, str) or not value:
                raise InvalidSetting(f"study parameter {self.name} must be a non-empty string{at}, got {value!r}")
            parts = value.split("+") if self.multi else [value]
            bad = [p for p in parts if p not in self.choices]
            if bad or (self.multi and len(set(parts)) != len(parts)):
                sel = "a '+'-joined selection of " if self.multi else "one of "
                raise InvalidSetting(f"study parameter {self.name} must be {sel}{', '.join(self.choices)}{at}, "
                                     f"got {value!r}")
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InvalidSetting(f"study parameter {self.name} must be a number{at}, got {value!r}")
        if self.kind is int:
            if isinstance(value, float) and not value.is_integer():
                raise InvalidSetting(f"study parameter {self.name} must be an integer{at}, got {value!r}")
            v = int(value)
        else:
            v = float(value)
            if not math.isfinite(v):
                raise InvalidSetting(f"study parameter {self.name} must be finite{at}, got {value!r}")
        u = f" {self.unit}" if self.unit else ""
        if self.positive and not v > 0:
            raise InvalidSetting(f"study parameter {self.name} must be > 0{u}{at}, got {v!r}")
        if self.minimum is not None and v < self.minimum:
            raise InvalidSetting(f"study parameter {self.name} must be >= {self.minimum:g}{u}{at}, got {v!r}")
        return v


def _parameters() -> dict[str, Parameter]:
    from planner.planning.settings import MODES, PlannerSettings
    from planner.world.scenes import KINDS
    from planner.sensing.echo import EchoSensorModel
    from planner.smoothing import METHODS

    st, sensor = PlannerSettings(), EchoSensorModel()
    ps = [
        Parameter("kinds", str, "+".join(KINDS), "", "obstacle kinds the generator draws from", KINDS, multi=True),
        Parameter("max_obstacles", int, 3, "", "the generator draws 1..max_obstacles obstacles", minimum=1),
        Parameter("n_links", int, 4, "", "N, the arm's number of links", minimum=2),
        Parameter("reach", float, 1.0, "m", "the chain's length (N equal links)", positive=True),
        Parameter("sensor_spacing", float, 0.02, "m", "sensor spacing d of every triplet", positive=True),
        Parameter("directions", str, "left+right+up+down", "", "viewing directions of the sensor layout",
                  ("left", "right", "up", "down"), multi=True),
        Parameter("noise_std", float, sensor.noise_std, "m", "echo range noise (standard deviation)", minimum=0.0),
        Parameter("create_below", float, st.create_below, "m", "critical point created below this |OP|",
                  positive=True),
        Parameter("release_above", float, st.release_above, "m", "critical point released above this |OP|",
                  positive=True),
        Parameter("margin", float, st.margin, "m", "link clearance the clearance modes keep", positive=True),
        Parameter("danger_distance", float, st.danger_distance, "m", "a saturated triplet closer than this freezes",
                  positive=True),
        Parameter("mode", str, "clearance", "", "planner mode", tuple(MODES)),
        Parameter("n_waypoints", int, 91, "", "waypoints along the semicircle", minimum=3),
        Parameter("smoothing", str, "none", "", "smoothing method scored after planning ('none': not smoothed)",
                  ("none", *sorted(METHODS))),
    ]
    return {p.name: p for p in ps}


#: every study parameter, by name
PARAMETERS: dict[str, Parameter] = _parameters()

#: columns every row has besides the parameters and the scores
ROW_COLUMNS = ("task_id", "index", "seed", "status", "error", "worker", "task_runtime_s", "finished_at")
#: task statuses
STATUSES = ("ok", "error", "timeout")
#: columns that describe the execution (differ between runs of the same task)
EXECUTION_COLUMNS = ("worker", "task_runtime_s", "finished_at", "runtime_s", "error", "index")


# --------------------------------------------------------------------------- tasks
@dataclass(frozen=True)
class Task:
    """One seeded scene run.

    Attributes:
        seed: the scene seed (scene draw and echo noise).
        params: every parameter of :data:`PARAMETERS`, by name.
        time_limit_s: the task's time limit, s.
        index: the task's position in its study (for ``--limit`` and ordering).
    """

    seed: int
    params: dict
    time_limit_s: float = 600.0
    index: int = 0

    @property
    def task_id(self) -> str:
        """A hash of the seed and the parameters (not the time limit): the task's identity in the table."""
        text = json.dumps({"seed": int(self.seed), "params": {k: self.params[k] for k in sorted(self.params)}},
                          sort_keys=True)
        return hashlib.sha1(text.encode()).hexdigest()[:16]


class SchedulerUnreachable(PlannerError, OSError):
    """The Dask scheduler given to :func:`run_study` does not answer."""


class TaskTimeout(PlannerError, TimeoutError):
    """A task ran past its time limit."""


_local = threading.local()
#: arm structures whose solvers one worker thread keeps
SOLVER_CACHE_SIZE = 6


def solver_cache_for(scenario):
    """This thread's :class:`planner.planning.solvers.SolverCache` for the scenario's arm structure, built once.

    The key is everything the solvers are built from (link lengths, sensor frames, NLP margin, slots, known
    geometry); the warm starts are reset before the cache is handed out, so a task's result does not depend
    on the tasks the thread ran before. The solvers are not thread-safe: each thread has its own caches
    (a Dask worker with one thread per process has one set), at most :data:`SOLVER_CACHE_SIZE` structures.
    """
    from planner.runs.offline import solver_cache

    caches: OrderedDict = getattr(_local, "caches", None)
    if caches is None:
        caches = _local.caches = OrderedDict()
    st, arm = scenario.settings, scenario.arm
    key = (tuple(np.round(arm.link_lengths, 12)), tuple(sorted(scenario.triplets)),
           round(st.margin + st.nlp_buffer, 12), st.n_slots, repr(scenario.known))
    cache = caches.get(key)
    if cache is None:
        cache = caches[key] = solver_cache(scenario)
        while len(caches) > SOLVER_CACHE_SIZE:
            caches.popitem(last=False)
    caches.move_to_end(key)
    for solver in cache._solvers.values():  # noqa: SLF001 - the warm starts must not leak between tasks
        solver.reset()
    return cache


class _Deadline:
    """The scene's echo simulator, refusing to fire past a deadline (``time.perf_counter`` s)."""

    def __init__(self, simulator, deadline: float, limit_s: float):
        self.simulator, self.deadline, self.limit_s = simulator, deadline, limit_s

    def check(self, where: str) -> None:
        if time.perf_counter() > self.deadline:
            raise TaskTimeout(f"time limit of {self.limit_s:g} s exceeded ({where})")

    def fire(self, q):
        self.check("planning")
        return self.simulator.fire(q)


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return f"local-{os.getpid()}"


def build_scenario(seed: int, params: dict):
    """The scenario and scene spec of one task (:func:`planner.world.scenes.random_scenario` with ``params``)."""
    from planner.planning.settings import PlannerSettings
    from planner.world.scenes import random_scenario
    from planner.sensing.echo import EchoSensorModel

    p = params
    settings = PlannerSettings(create_below=p["create_below"], release_above=p["release_above"], margin=p["margin"],
                               danger_distance=p["danger_distance"],
                               transit_margin=min(PlannerSettings.transit_margin, p["margin"]))
    return random_scenario(int(seed), n_links_choices=(p["n_links"],), n_waypoints=p["n_waypoints"],
                           kinds=tuple(p["kinds"].split("+")), max_obstacles=p["max_obstacles"], reach=p["reach"],
                           sensor=EchoSensorModel(noise_std=p["noise_std"]), settings=settings,
                           spacing=p["sensor_spacing"], directions=tuple(p["directions"].split("+")))


def _smoothing_scores(scenario, planned, method: str) -> dict:
    """Smooth the reached waypoints with ``method`` and score the trajectory (:func:`planner.evaluation.metrics.evaluate`)."""
    from planner import smoothing
    from planner.runs.comparison import method_options, nominal_dt
    from planner.evaluation.metrics import evaluate
    from planner.runs.reproduction import waypoints_of

    wp = waypoints_of(scenario, planned, nominal_dt(scenario, len(planned.s), scenario.settings.seconds_per_degree))
    traj = smoothing.smooth(method, wp, scenario.arm.limits, **method_options(method, scenario, None, planned))
    m = evaluate(traj, scenario.arm, scenario.path, scenario.scene)
    return {"smooth_min_clearance_m": float(m.min_clearance_m), "smooth_duration_s": float(m.duration_s),
            "smooth_ee_deviation_max_m": float(m.ee_deviation_max_m),
            "smooth_peak_jerk_rad_s3": float(np.max(m.peak_jerk)), "smooth_violations": int(len(m.violations))}


def run_task(task: Task) -> dict:
    """Run one task; never raises. Returns its row: ids, parameters, status, error, every score, runtime, worker.

    Scores are :func:`planner.evaluation.scoring.score`'s (``runtime_s``: the planning time, s), plus ``smooth_*`` when
    ``smoothing`` is not ``none``; ``task_runtime_s`` is the whole task's time, s.
    """
    from planner.evaluation.scoring import score
    from planner.world.echoes import EchoSimulator

    t0 = time.perf_counter()
    row = {"task_id": task.task_id, "index": int(task.index), "seed": int(task.seed), **task.params,
           "status": "ok", "error": ""}
    try:
        scen, spec = build_scenario(task.seed, task.params)
        row["obstacles"] = "+".join(spec.kinds)
        cache = solver_cache_for(scen)
        sim = _Deadline(EchoSimulator(scen.scene, scen.arm, scen.triplets, scen.sensor,
                                      np.random.default_rng(int(task.seed))),
                        t0 + task.time_limit_s, task.time_limit_s)
        t1 = time.perf_counter()
        planned = plan(scen, task.params["mode"], seed=int(task.seed), solvers=cache, simulator=sim)
        row.update(score(scen, planned, time.perf_counter() - t1))
        if task.params["smoothing"] != "none":
            sim.check("before smoothing")
            row.update(_smoothing_scores(scen, planned, task.params["smoothing"]))
        sim.check("scoring")
    except TaskTimeout as exc:
        row.update(status="timeout", error=str(exc))
    except Exception as exc:  # noqa: BLE001 - a failing task is a result, not the end of the study
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" at {Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else ""
        row.update(status="error", error=f"{type(exc).__name__}: {exc}{where}")
    row["worker"] = _worker_name()
    row["task_runtime_s"] = time.perf_counter() - t0
    row["finished_at"] = time.time()
    return row


# --------------------------------------------------------------------------- the spec
@dataclass(frozen=True)
class Draw:
    """A random draw of one parameter: ``uniform = [lo, hi]`` (numbers) or ``choice = [...]`` (any)."""

    name: str
    uniform: tuple[float, float] | None = None
    choice: tuple | None = None

    def sample(self, rng: np.random.Generator):
        if self.uniform is not None:
            v = float(rng.uniform(*self.uniform))
            return int(round(v)) if PARAMETERS[self.name].kind is int else v
        return self.choice[int(rng.integers(len(self.choice)))]


@dataclass(frozen=True)
class StudySpec:
    """A study: scene seeds x parameter space (module docstring).

    Attributes:
        name: the study's name (results go to ``results/<name>/``).
        seeds: the scene seeds.
        fixed: parameter values set for every task.
        grid: parameter -> values; every combination is run on every seed.
        draws: parameters drawn at random, once per scene seed.
        draw_seed: seeds the draws (with the scene seed).
        time_limit_s: each task's time limit, s.
    """

    name: str
    seeds: tuple[int, ...]
    fixed: dict = field(default_factory=dict)
    grid: dict = field(default_factory=dict)
    draws: tuple[Draw, ...] = ()
    draw_seed: int = 0
    time_limit_s: float = 600.0

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name or "/" in self.name or self.name.startswith("."):
            raise InvalidSetting(f"study name must be a non-empty file name, got {self.name!r}")
        if not self.seeds:
            raise InvalidSetting("a study needs at least one scene seed")
        if not (isinstance(self.time_limit_s, (int, float)) and self.time_limit_s > 0):
            raise InvalidSetting(f"time_limit_s must be > 0 s, got {self.time_limit_s!r}")
        names = [*self.fixed, *self.grid, *(d.name for d in self.draws)]
        unknown = [n for n in names if n not in PARAMETERS]
        if unknown:
            raise InvalidSetting(f"unknown study parameter {unknown[0]!r}; known: {', '.join(PARAMETERS)}")
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise InvalidSetting(f"study parameter {twice[0]!r} is set in more than one of fixed, grid, random")
        for n, v in self.fixed.items():
            PARAMETERS[n].coerce(v, "fixed")
        for n, vs in self.grid.items():
            if not isinstance(vs, (list, tuple)) or not vs:
                raise InvalidSetting(f"grid parameter {n} needs a non-empty list of values, got {vs!r}")
            for v in vs:
                PARAMETERS[n].coerce(v, "grid")
        for d in self.draws:
            p = PARAMETERS[d.name]
            if (d.uniform is None) == (d.choice is None):
                raise InvalidSetting(f"random parameter {d.name} needs exactly one of uniform = [lo, hi], choice = [...]")
            if d.uniform is not None:
                if p.kind is str or len(d.uniform) != 2 or not d.uniform[0] <= d.uniform[1]:
                    raise InvalidSetting(f"random parameter {d.name}: uniform needs numbers [lo, hi] with lo <= hi")
                for v in d.uniform:
                    p.coerce(v, "random")
            else:
                if not d.choice:
                    raise InvalidSetting(f"random parameter {d.name}: choice needs a non-empty list")
                for v in d.choice:
                    p.coerce(v, "random")
        for combo in self._combinations():  # cross-checks (thresholds, modes) once per combination
            p = self._params(combo, {})
            if not self.draws:
                _check_combination(p)

    def _combinations(self) -> list[dict]:
        keys = list(self.grid)
        return [dict(zip(keys, vals)) for vals in itertools.product(*(self.grid[k] for k in keys))]

    def _params(self, combo: dict, drawn: dict) -> dict:
        p = {n: par.default for n, par in PARAMETERS.items()}
        p.update({n: PARAMETERS[n].coerce(v) for n, v in {**self.fixed, **combo, **drawn}.items()})
        return p

    @property
    def n_tasks(self) -> int:
        return len(self.seeds) * len(self._combinations())

    def tasks(self, limit: int | None = None) -> list[Task]:
        """The tasks, seed-major (every combination of the first seed, then the next): the first ``limit``."""
        combos = self._combinations()
        out: list[Task] = []
        for seed in self.seeds:
            rng = np.random.default_rng([int(self.draw_seed), int(seed)])
            drawn = {d.name: d.sample(rng) for d in self.draws}
            for combo in combos:
                if limit is not None and len(out) >= limit:
                    return out
                out.append(Task(int(seed), self._params(combo, drawn), float(self.time_limit_s), len(out)))
        return out

    def varied(self) -> list[str]:
        """The parameters that differ between tasks (grid and random)."""
        return [*self.grid, *(d.name for d in self.draws)]


def _check_combination(p: dict) -> None:
    from planner.planning.settings import PlannerSettings

    try:
        PlannerSettings(create_below=p["create_below"], release_above=p["release_above"], margin=p["margin"],
                        danger_distance=p["danger_distance"],
                        transit_margin=min(PlannerSettings.transit_margin, p["margin"]))
    except ValueError as exc:
        raise InvalidSetting(f"study parameters: {exc}") from None
    if p["kinds"] == "wall" and p["max_obstacles"] > 1:
        raise InvalidSetting("study parameters: with kinds = 'wall' max_obstacles must be 1 (one wall per scene)")


def parse_spec(data: dict, source: str = "spec") -> StudySpec:
    """A :class:`StudySpec` from the TOML tables ``[study]``, ``[fixed]``, ``[grid]``, ``[random]``.

    ``[study]``: ``name``, ``scenes`` (count; seeds ``first_seed`` .. ``first_seed + scenes - 1``) or
    ``seeds`` (a list), ``first_seed`` (0), ``time_limit_s`` (600 s), ``draw_seed`` (0).
    ``[random]``: ``param = {uniform = [lo, hi]}`` or ``param = {choice = [...]}``.
    """
    extra = sorted(set(data) - {"study", "fixed", "grid", "random"})
    if extra:
        raise InvalidSetting(f"{source}: unknown table [{extra[0]}]; expected [study], [fixed], [grid], [random]")
    st = data.get("study")
    if not isinstance(st, dict):
        raise InvalidSetting(f"{source}: needs a [study] table with name and scenes")
    known = {"name", "scenes", "seeds", "first_seed", "time_limit_s", "draw_seed"}
    if set(st) - known:
        raise InvalidSetting(f"{source}: unknown [study] key {sorted(set(st) - known)[0]!r}; known: {sorted(known)}")
    if ("scenes" in st) == ("seeds" in st):
        raise InvalidSetting(f"{source}: [study] needs exactly one of scenes = COUNT, seeds = [...]")
    if "scenes" in st:
        n, first = st["scenes"], st.get("first_seed", 0)
        if isinstance(n, bool) or not isinstance(n, int) or n < 1 or isinstance(first, bool) or not isinstance(first, int):
            raise InvalidSetting(f"{source}: scenes must be a positive integer and first_seed an integer")
        seeds = tuple(range(first, first + n))
    else:
        seeds = st["seeds"]
        if not isinstance(seeds, list) or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
            raise InvalidSetting(f"{source}: seeds must be a list of integers")
        seeds = tuple(seeds)
    draws = []
    for n, d in data.get("random", {}).items():
        if not isinstance(d, dict) or set(d) - {"uniform", "choice"}:
            raise InvalidSetting(f"{source}: random parameter {n} must be {{uniform = [lo, hi]}} or {{choice = [...]}}")
        draws.append(Draw(n, tuple(d["uniform"]) if "uniform" in d else None,
                          tuple(d["choice"]) if "choice" in d else None))
    return StudySpec(name=st.get("name", ""), seeds=seeds, fixed=dict(data.get("fixed", {})),
                     grid={k: list(v) if isinstance(v, list) else v for k, v in data.get("grid", {}).items()},
                     draws=tuple(draws), draw_seed=st.get("draw_seed", 0), time_limit_s=st.get("time_limit_s", 600.0))


def load_spec(path: str | os.PathLike) -> StudySpec:
    """Read a study spec from a TOML file (:func:`parse_spec`); :class:`InvalidSetting` when malformed."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise InvalidSetting(f"{path}: not valid TOML: {exc}") from None
    return parse_spec(data, str(path))


# --------------------------------------------------------------------------- the table
def _arrow_table(rows: list[dict]):
    import pyarrow as pa

    cols = list(dict.fromkeys(k for r in rows for k in r))
    arrays, fields = [], []
    for c in cols:
        vals = [r.get(c) for r in rows]
        present = [v for v in vals if v is not None]
        if c in PARAMETERS:
            typ = {int: pa.int64(), float: pa.float64(), str: pa.string()}[PARAMETERS[c].kind]
        elif present and all(isinstance(v, (bool, np.bool_)) for v in present):
            typ = pa.bool_()
        elif present and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in present):
            typ = pa.int64()
        elif present and all(isinstance(v, (int, float, np.number)) for v in present):
            typ = pa.float64()
            vals = [None if v is None else float(v) for v in vals]
        else:
            typ = pa.string()
            vals = [None if v is None else str(v) for v in vals]
        arrays.append(pa.array(vals, type=typ))
        fields.append(pa.field(c, typ))
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields))


class ResultWriter:
    """Appends rows to ``directory`` as Parquet part files, each written to a temporary name and renamed."""

    def __init__(self, directory: Path, flush_every: int = 8):
        self.directory = Path(directory)
        self.flush_every = int(flush_every)
        self.run_id = f"{time.strftime('%Y%m%dT%H%M%S')}-{uuid.uuid4().hex[:6]}"
        self._rows: list[dict] = []
        self._parts = 0

    def add(self, row: dict) -> None:
        self._rows.append(row)
        if len(self._rows) >= self.flush_every:
            self.flush()

    def flush(self) -> Path | None:
        """Write the buffered rows as one part file; returns its path (None when nothing was buffered)."""
        import pyarrow.parquet as pq

        if not self._rows:
            return None
        path = self.directory / f"part-{self.run_id}-{self._parts:05d}.parquet"
        tmp = path.with_name(f".{path.name}.tmp")
        pq.write_table(_arrow_table(self._rows), tmp)
        os.replace(tmp, path)
        self._parts += 1
        self._rows = []
        return path


def load_results(directory: str | os.PathLike):
    """The study table of ``directory`` as a ``pandas.DataFrame`` (a task recorded twice: its latest row).

    Raises:
        InvalidSetting: no such directory, or no ``part-*.parquet`` in it.
    """
    import pandas as pd
    import pyarrow.parquet as pq

    d = Path(directory)
    if not d.is_dir():
        raise InvalidSetting(f"study results directory {str(d)!r} does not exist")
    parts = sorted(d.glob("part-*.parquet"))
    if not parts:
        raise InvalidSetting(f"no study results (part-*.parquet) in {str(d)!r}")
    df = pd.concat([pq.read_table(p).to_pandas() for p in parts], ignore_index=True)
    df = df.sort_values("finished_at").drop_duplicates("task_id", keep="last")
    return df.sort_values(["index", "task_id"]).reset_index(drop=True)


def done_task_ids(directory: Path, retry_failed: bool = False) -> set[str]:
    """Task ids already in the table of ``directory`` (with ``retry_failed``: only those with status ``ok``)."""
    try:
        df = load_results(directory)
    except InvalidSetting:
        return set()
    if retry_failed:
        df = df[df["status"] == "ok"]
    return set(df["task_id"])


def score_columns(df) -> list[str]:
    """The columns of the table that are results of the computation (scores), not parameters or execution."""
    skip = set(PARAMETERS) | set(ROW_COLUMNS) | set(EXECUTION_COLUMNS)
    return [c for c in df.columns if c not in skip]


# --------------------------------------------------------------------------- running
@dataclass(frozen=True)
class StudyReport:
    """What :func:`run_study` did.

    Attributes:
        out_dir: the results directory.
        n_tasks: tasks of the spec (after ``limit``).
        n_skipped: tasks already in the table.
        n_ok, n_error, n_timeout: tasks run now, by status.
        wall_time_s: from the start of the cluster to the last row written, s.
        dashboard: the Dask dashboard address ("" when none).
        workers: the cluster's worker count when the tasks were submitted.
    """

    out_dir: Path
    n_tasks: int
    n_skipped: int
    n_ok: int
    n_error: int
    n_timeout: int
    wall_time_s: float
    dashboard: str
    workers: int

    @property
    def n_run(self) -> int:
        return self.n_ok + self.n_error + self.n_timeout


def study_dir(spec: StudySpec, out_dir: str | os.PathLike | None = None) -> Path:
    """``out_dir`` or ``<repo>/results/<study name>``, created; refuses a directory that holds another study."""
    d = Path(out_dir) if out_dir is not None else REPO_ROOT / "results" / spec.name
    d.mkdir(parents=True, exist_ok=True)
    meta = d / "study.json"
    if meta.exists():
        try:
            other = json.loads(meta.read_text()).get("name")
        except (json.JSONDecodeError, AttributeError):
            other = None
        if other != spec.name:
            raise InvalidSetting(f"{str(d)!r} holds the results of study {other!r}, not {spec.name!r}; choose another --out")
    meta.write_text(json.dumps({"name": spec.name, "varied": spec.varied(), "n_tasks": spec.n_tasks,
                                "time_limit_s": spec.time_limit_s}, indent=2) + "\n")
    return d


def _lost_row(task: Task, exc: BaseException) -> dict:
    return {"task_id": task.task_id, "index": int(task.index), "seed": int(task.seed), **task.params,
            "status": "error", "error": f"worker lost: {type(exc).__name__}: {exc}", "worker": "",
            "task_runtime_s": float("nan"), "finished_at": time.time()}


def run_study(spec: StudySpec, out_dir: str | os.PathLike | None = None, *, scheduler: str | None = None,
              workers: int | None = None, limit: int | None = None, tasks: Sequence[Task] | None = None,
              retry_failed: bool = False, flush_every: int = 8, progress: bool = True,
              log: Callable[[str], None] = print) -> StudyReport:
    """Run the study's missing tasks on Dask and append their rows to the table (module docstring).

    Args:
        spec: the study.
        out_dir: results directory (default ``results/<name>/``).
        scheduler: address of an existing Dask scheduler (``tcp://HOST:8786``); default: a ``LocalCluster``.
        workers: local worker processes (one thread each; default: one per core). Local cluster only.
        limit: run only the first ``limit`` tasks of the spec.
        tasks: run these tasks instead of the spec's (tests, custom sweeps); ``limit`` still applies.
        retry_failed: also rerun tasks recorded with status ``error`` or ``timeout``.
        flush_every: rows per Parquet part file.
        progress: show a progress bar (tqdm).
        log: where the cluster and dashboard lines go.

    Raises:
        InvalidSetting: ``workers`` with ``scheduler``, ``workers`` or ``limit`` < 1.
        OSError: the scheduler cannot be reached.
    """
    from distributed import Client, LocalCluster, as_completed

    if scheduler is not None and workers is not None:
        raise InvalidSetting("--workers sizes the local cluster; with --scheduler the cluster has its own workers")
    for name, v in (("workers", workers), ("limit", limit), ("flush_every", flush_every)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
            raise InvalidSetting(f"{name} must be a positive integer, got {v!r}")
    all_tasks = list(tasks) if tasks is not None else spec.tasks(limit)
    if tasks is not None and limit is not None:
        all_tasks = all_tasks[:limit]
    out = study_dir(spec, out_dir)
    done = done_task_ids(out, retry_failed)
    todo = [t for t in all_tasks if t.task_id not in done]
    counts = {s: 0 for s in STATUSES}
    t0 = time.perf_counter()
    log(f"study {spec.name}: {len(all_tasks)} tasks, {len(all_tasks) - len(todo)} already done, "
        f"{len(todo)} to run; results in {out}")
    if not todo:
        return StudyReport(out, len(all_tasks), len(all_tasks) - len(todo), 0, 0, 0, 0.0, "", 0)
    cluster = None
    writer = ResultWriter(out, flush_every)
    futures: dict = {}
    try:
        if scheduler is None:
            import logging

            cluster = LocalCluster(n_workers=workers or (os.cpu_count() or 1), threads_per_worker=1, processes=True,
                                   host="127.0.0.1", dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)
            client = Client(cluster)
        else:
            try:
                client = Client(scheduler, timeout="15s")
            except (OSError, ValueError) as exc:
                raise SchedulerUnreachable(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
        n_workers = len(client.scheduler_info(n_workers=-1)["workers"])
        dashboard = client.dashboard_link or ""
        log(f"dask: {'local cluster' if cluster else 'cluster ' + scheduler}, {n_workers} worker(s); "
            f"dashboard: {dashboard or 'none'}")
        run_token = uuid.uuid4().hex[:8]
        for t in todo:
            futures[client.submit(run_task, t, key=f"{spec.name}-{t.task_id}-{run_token}", retries=0)] = t
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(todo), desc=spec.name, unit="task")
        for fut in as_completed(list(futures)):
            task = futures.pop(fut)
            if fut.status == "finished":
                row = fut.result()
            else:  # the task never returned (its worker died, or the cluster cancelled it)
                try:
                    exc = fut.exception()
                except Exception as lost:  # noqa: BLE001 - a cancelled future raises instead of returning
                    exc = lost
                row = _lost_row(task, exc)
            fut.release()
            counts[row["status"]] += 1
            writer.add(row)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(error=counts["error"], timeout=counts["timeout"], refresh=False)
        if bar is not None:
            bar.close()
    finally:
        writer.flush()
        if futures:
            try:
                client.cancel(list(futures))
            except Exception:  # noqa: BLE001 - best effort while shutting down
                pass
        if "client" in locals():
            client.close()
        if cluster is not None:
            cluster.close()
    return StudyReport(out, len(all_tasks), len(all_tasks) - len(todo), counts["ok"], counts["error"],
                       counts["timeout"], time.perf_counter() - t0, dashboard, n_workers)


# --------------------------------------------------------------------------- summary
def summarise(df, by: Iterable[str] | None = None):
    """Rates and quantiles per group of ``by`` (default: the parameters that vary in the table).

    Columns: ``tasks``; ``errors``, ``timeouts`` (counts); over the ``ok`` tasks: ``collision_rate``
    (tasks with a colliding waypoint), ``silent_rate`` (a collision at an ``ok`` waypoint),
    ``freeze_rate`` (tasks that froze), ``completed_mean`` and ``completed_p10`` (completed fraction),
    ``clearance_p10_m`` and ``clearance_median_m`` (per-task minimum true clearance, m), ``runtime_median_s``.
    """
    import pandas as pd

    if by is None:
        by = [c for c in PARAMETERS if c in df.columns and df[c].nunique(dropna=False) > 1]
    by = list(by)
    unknown = [c for c in by if c not in df.columns]
    if unknown:
        raise InvalidSetting(f"cannot group by {unknown[0]!r}: not a column; columns: {', '.join(df.columns)}")

    def one(g) -> dict:
        ok = g[g["status"] == "ok"]
        n = len(ok)

        def rate(mask) -> float:
            return float(mask.sum() / n) if n else float("nan")

        def q(col, p) -> float:
            v = ok[col].dropna() if col in ok else []
            return float(np.quantile(v, p)) if len(v) else float("nan")

        return {"tasks": len(g), "errors": int((g["status"] == "error").sum()),
                "timeouts": int((g["status"] == "timeout").sum()),
                "collision_rate": rate(ok["colliding_waypoints"] > 0) if n else float("nan"),
                "silent_rate": rate(ok["silent_collisions"] > 0) if n else float("nan"),
                "freeze_rate": rate(ok["freezes"] > 0) if n else float("nan"),
                "completed_mean": float(ok["completed_fraction"].mean()) if n else float("nan"),
                "completed_p10": q("completed_fraction", 0.1),
                "clearance_p10_m": q("min_true_clearance_m", 0.1),
                "clearance_median_m": q("min_true_clearance_m", 0.5),
                "runtime_median_s": q("runtime_s", 0.5)}

    if "colliding_waypoints" not in df.columns:  # every task failed: no score columns at all
        for c in ("colliding_waypoints", "silent_collisions", "freezes", "completed_fraction",
                  "min_true_clearance_m", "runtime_s"):
            df = df.assign(**{c: np.nan})
    if not by:
        return pd.DataFrame([one(df)])
    rows = [{**dict(zip(by, key if isinstance(key, tuple) else (key,))), **one(g)}
            for key, g in df.groupby(by, sort=True, dropna=False)]
    return pd.DataFrame(rows)


def format_markdown(table) -> str:
    """A ``pandas.DataFrame`` as a Markdown table (floats to 3 significant digits)."""
    def cell(v) -> str:
        if isinstance(v, (float, np.floating)):
            return "" if not np.isfinite(v) else f"{float(v):.3g}"
        return str(v)

    cols = list(table.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in table.itertuples(index=False)]
    return "\n".join(lines)
