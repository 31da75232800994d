"""A study's spec: its task kind, its scene seeds and its parameter space, read from TOML.

A spec (:class:`StudySpec`, from TOML by :func:`load_spec`) names a task kind
(:data:`TASK_PARAMETERS`: ``offline`` or ``closed_loop``), the scene seeds and
the parameter space: ``[fixed]`` values, a ``[grid]`` (every combination) and
``[random]`` draws (one draw per scene seed, the same for every grid
combination of that seed). Each kind has its parameters (:class:`Parameter`,
SI units), a parameter left out takes its default:

* ``offline`` (:data:`PARAMETERS`): the scene generator
  (:func:`planner.world.scenes.random_scenario`: ``kinds``, ``max_obstacles``), the arm
  (``n_links``, ``reach`` m, the layout's ``sensor_spacing`` m and
  ``directions``), sensing (``noise_std`` m) and the planner's thresholds
  (``create_below``, ``release_above``, ``margin``, ``danger_distance``, m), the
  planner ``mode``, ``n_waypoints`` and an optional ``smoothing`` method;
* ``closed_loop`` (:data:`CLOSED_LOOP_PARAMETERS`): the moving obstacle of
  :func:`planner.world.scenes.random_moving` (``obstacle`` kind, top ``speed`` m/s),
  ``n_links``, the run's ``duration_limit_s`` (s) and ``clock`` (``lockstep``, the default, or
  ``wall``), the same sensing, layout and threshold parameters and the controller's ``mode``; its
  ``directions`` default to all round with a tip cap (:data:`robots.layout.ALL_ROUND_TIP`, the offline tasks':
  :data:`robots.layout.SWEEP`).

The tasks are seed-major: every combination of the first seed, then the next.
"""

from __future__ import annotations

import itertools
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from planner.core.errors import InvalidSetting
from planner.planning.settings import MODES, PlannerSettings
from planner.runs.study.tasks import CLOCKS, ORACLE, PLANTS, Task, planner_settings
from planner.sensing.echo import EchoSensorModel
from planner.smoothing import METHODS
from planner.world.scenes import KINDS, MOVING_KINDS
from robots.layout import ABOUT_THE_LINK, AHEAD, ALL_ROUND_TIP, SWEEP

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11: the same parser as the tomli package
    import tomli as tomllib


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


#: the grid key of a list of variants: tables of parameters, each one point of the grid (the other grid keys
#: combine with every variant)
VARIANTS = "variants"


def _table(*ps: Parameter) -> dict[str, Parameter]:
    return {p.name: p for p in ps}


_ST, _SENSOR = PlannerSettings(), EchoSensorModel()
_N_LINKS = Parameter("n_links", int, 4, "", "N, the arm's number of links", minimum=2)
#: the sensor layout, sensing, the planner's thresholds and mode: the same in every task kind
_SENSING = (
    Parameter("sensor_spacing", float, 0.02, "m", "sensor spacing d of every triplet", positive=True),
    Parameter("noise_std", float, _SENSOR.noise_std, "m", "echo range noise (standard deviation)", minimum=0.0),
    Parameter("create_below", float, _ST.create_below, "m", "critical point created below this |OP|", positive=True),
    Parameter("release_above", float, _ST.release_above, "m", "critical point released above this |OP|",
              positive=True),
    Parameter("margin", float, _ST.margin, "m", "link clearance the clearance modes keep", positive=True),
    Parameter("danger_distance", float, _ST.danger_distance, "m", "a saturated triplet closer than this freezes",
              positive=True),
    Parameter("mode", str, "clearance", "", "planner mode", tuple(MODES)),
)

#: the layout's viewing directions (robots.layout): the static scenes' four, the closed loop's all round (obstacles
#: that move come from anywhere about the arm)
_DIRECTIONS = Parameter("directions", str, "+".join(SWEEP), "", "viewing directions of the sensor layout "
                        "(robots.layout)", ABOUT_THE_LINK + AHEAD, multi=True)
_DIRECTIONS_ALL_ROUND = Parameter("directions", str, "+".join(ALL_ROUND_TIP), "", "viewing directions of the "
                                  "sensor layout (robots.layout; all round and a tip cap: obstacles come from "
                                  "anywhere)", ABOUT_THE_LINK + AHEAD, multi=True)

#: every parameter of an ``offline`` task (a planned random scene), by name
PARAMETERS: dict[str, Parameter] = _table(
    Parameter("kinds", str, "+".join(KINDS), "", "obstacle kinds the generator draws from", KINDS, multi=True),
    Parameter("max_obstacles", int, 3, "", "the generator draws 1..max_obstacles obstacles", minimum=1),
    _N_LINKS,
    Parameter("reach", float, 1.0, "m", "the chain's length (N equal links)", positive=True),
    _DIRECTIONS,
    *_SENSING,
    Parameter("mode", str, "clearance", "", "planner mode, or 'oracle': the best motion found on the true scene "
              "(planner.evaluation.oracle, the evaluation's baseline)", (*MODES, ORACLE)),
    Parameter("n_waypoints", int, 91, "", "waypoints along the semicircle", minimum=3),
    Parameter("recovery_s", float, 0.0, "s", "the global recovery's OMPL search time per freeze, clearance modes "
              "(0: no recovery; planner.planning.recovery)", minimum=0.0),
    Parameter("smoothing", str, "none", "", "smoothing method scored after planning ('none': not smoothed)",
              ("none", *sorted(METHODS))),
    Parameter("smoothing_time_s", float, 120.0, "s", "time budget of a smoothing method that has one (trajopt's "
              "time_limit); running out is a failed smoothing, smooth_status", positive=True),
)

#: every parameter of a ``closed_loop`` task (the controller against a random moving obstacle), by name
CLOSED_LOOP_PARAMETERS: dict[str, Parameter] = _table(
    Parameter("obstacle", str, "sphere", "", "the moving obstacle's kind", MOVING_KINDS),
    Parameter("speed", float, 0.1, "m/s", "the moving obstacle's top speed", positive=True),
    _N_LINKS,
    _DIRECTIONS_ALL_ROUND,
    *_SENSING,
    Parameter("duration_limit_s", float, 25.0, "s", "the run's longest duration (it stops when the path is done)",
              positive=True),
    Parameter("clock", str, "lockstep", "", "the closed loop's clock: lockstep (it waits for the controller) or "
              "wall (real time: needs cores of its own, planner.runs.study.tasks.CORES_PER_RUN)", CLOCKS),
    Parameter("plant", str, "perfect", "", "the arm the commands drive: perfect tracking, or a MuJoCo arm "
              "(planner.world.plant.MujocoPlant: gravity, inertia, torque limits; the plant extra)", PLANTS),
    Parameter("recovery_s", float, 0.0, "s", "the global recovery's OMPL search time, in the controller's planner "
              "worker (0: no recovery; planner.planning.worker)", minimum=0.0),
)

#: the parameters of each task kind
TASK_PARAMETERS: dict[str, dict[str, Parameter]] = {"offline": PARAMETERS, "closed_loop": CLOSED_LOOP_PARAMETERS}
#: every parameter of any task kind (a name means the same parameter in every kind that has it)
ALL_PARAMETERS: dict[str, Parameter] = {n: p for table in TASK_PARAMETERS.values() for n, p in table.items()}


def check_parameters(p: dict) -> None:
    """Cross-checks of one complete parameter set: the thresholds make valid planner settings, one wall."""
    try:
        planner_settings(p)
    except ValueError as exc:
        raise InvalidSetting(f"study parameters: {exc}") from None
    if p.get("mode") == ORACLE and p.get("smoothing", "none") != "none":
        raise InvalidSetting("study parameters: the oracle is not smoothed (smoothing = 'none' with mode = 'oracle')")
    if p.get("kinds") == "wall" and p.get("max_obstacles", 1) > 1:
        raise InvalidSetting("study parameters: with kinds = 'wall' max_obstacles must be 1 (one wall per scene)")


@dataclass(frozen=True)
class Draw:
    """A random draw of one parameter: ``uniform = [lo, hi]`` (numbers) or ``choice = [...]`` (any)."""

    name: str
    uniform: tuple[float, float] | None = None
    choice: tuple | None = None

    def sample(self, rng: np.random.Generator):
        if self.uniform is not None:
            v = float(rng.uniform(*self.uniform))
            return int(round(v)) if ALL_PARAMETERS[self.name].kind is int else v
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
        task: the task kind (:data:`TASK_PARAMETERS`).
    """

    name: str
    seeds: tuple[int, ...]
    fixed: dict = field(default_factory=dict)
    grid: dict = field(default_factory=dict)
    draws: tuple[Draw, ...] = ()
    draw_seed: int = 0
    time_limit_s: float = 600.0
    task: str = "offline"

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name or "/" in self.name or self.name.startswith("."):
            raise InvalidSetting(f"study name must be a non-empty file name, got {self.name!r}")
        if self.task not in TASK_PARAMETERS:
            raise InvalidSetting(f"study task must be one of {', '.join(TASK_PARAMETERS)}, got {self.task!r}")
        if not self.seeds:
            raise InvalidSetting("a study needs at least one scene seed")
        if not (isinstance(self.time_limit_s, (int, float)) and self.time_limit_s > 0):
            raise InvalidSetting(f"time_limit_s must be > 0 s, got {self.time_limit_s!r}")
        table = self.parameters
        self._check_variants(table)
        names = [*self.fixed, *(n for n in self.grid if n != VARIANTS), *self._variant_names(),
                 *(d.name for d in self.draws)]
        unknown = [n for n in names if n not in table]
        if unknown:
            raise InvalidSetting(f"unknown study parameter {unknown[0]!r}; known: {', '.join(table)}")
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise InvalidSetting(f"study parameter {twice[0]!r} is set in more than one of fixed, grid, random")
        for n, v in self.fixed.items():
            table[n].coerce(v, "fixed")
        for n, vs in self.grid.items():
            if n == VARIANTS:
                continue
            if not isinstance(vs, (list, tuple)) or not vs:
                raise InvalidSetting(f"grid parameter {n} needs a non-empty list of values, got {vs!r}")
            for v in vs:
                table[n].coerce(v, "grid")
        for d in self.draws:
            self._check_draw(d, table[d.name])
        if not self.draws:  # cross-checks (thresholds, modes) once per combination
            for combo in self._combinations():
                check_parameters(self._params(combo, {}))

    def _check_variants(self, table: dict[str, Parameter]) -> None:
        vs = self.grid.get(VARIANTS)
        if vs is None:
            return
        if not isinstance(vs, (list, tuple)) or not vs or not all(isinstance(v, dict) and v for v in vs):
            raise InvalidSetting(f"grid {VARIANTS} needs a non-empty list of non-empty tables of parameters, "
                                 f"e.g. [{{mode = \"paper\"}}, {{mode = \"clearance\", recovery_s = 2.0}}]; got {vs!r}")
        for v in vs:
            for n, x in v.items():
                if n not in table:
                    raise InvalidSetting(f"unknown study parameter {n!r} in a grid variant; known: {', '.join(table)}")
                table[n].coerce(x, "grid variant")

    def _variant_names(self) -> list[str]:
        """The parameters the grid's variants set (each once, in order of appearance)."""
        out: list[str] = []
        for v in self.grid.get(VARIANTS, ()):
            out.extend(n for n in v if n not in out)
        return out

    @staticmethod
    def _check_draw(d: Draw, p: Parameter) -> None:
        if (d.uniform is None) == (d.choice is None):
            raise InvalidSetting(f"random parameter {d.name} needs exactly one of uniform = [lo, hi], choice = [...]")
        if d.uniform is not None:
            if p.kind is str or len(d.uniform) != 2 or not d.uniform[0] <= d.uniform[1]:
                raise InvalidSetting(f"random parameter {d.name}: uniform needs numbers [lo, hi] with lo <= hi")
            values = d.uniform
        else:
            if not d.choice:
                raise InvalidSetting(f"random parameter {d.name}: choice needs a non-empty list")
            values = d.choice
        for v in values:
            p.coerce(v, "random")

    @property
    def parameters(self) -> dict[str, Parameter]:
        """The parameters of this study's task kind."""
        return TASK_PARAMETERS[self.task]

    def _combinations(self) -> list[dict]:
        """Every combination of the grid's values; a variant (grid ``variants``) sets its own parameters, and
        a parameter it leaves out takes its fixed value or its default."""
        keys = list(self.grid)
        out = []
        for vals in itertools.product(*(self.grid[k] for k in keys)):
            combo: dict = {}
            for k, v in zip(keys, vals):
                if k == VARIANTS:
                    combo.update(v)
                else:
                    combo[k] = v
            out.append(combo)
        return out

    def _params(self, combo: dict, drawn: dict) -> dict:
        table = self.parameters
        p = {n: par.default for n, par in table.items()}
        p.update({n: table[n].coerce(v) for n, v in {**self.fixed, **combo, **drawn}.items()})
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
                out.append(Task(int(seed), self._params(combo, drawn), float(self.time_limit_s), len(out), self.task))
        return out

    def varied(self) -> list[str]:
        """The parameters that differ between tasks (grid and random)."""
        return [*(n for n in self.grid if n != VARIANTS), *self._variant_names(), *(d.name for d in self.draws)]


#: the keys of the ``[study]`` table
STUDY_KEYS = ("name", "task", "scenes", "seeds", "first_seed", "time_limit_s", "draw_seed")


def _seeds(st: dict, source: str) -> tuple[int, ...]:
    if ("scenes" in st) == ("seeds" in st):
        raise InvalidSetting(f"{source}: [study] needs exactly one of scenes = COUNT, seeds = [...]")
    if "scenes" in st:
        n, first = st["scenes"], st.get("first_seed", 0)
        if isinstance(n, bool) or not isinstance(n, int) or n < 1 or isinstance(first, bool) or not isinstance(first, int):
            raise InvalidSetting(f"{source}: scenes must be a positive integer and first_seed an integer")
        return tuple(range(first, first + n))
    seeds = st["seeds"]
    if not isinstance(seeds, list) or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
        raise InvalidSetting(f"{source}: seeds must be a list of integers")
    return tuple(seeds)


def parse_spec(data: dict, source: str = "spec") -> StudySpec:
    """A :class:`StudySpec` from the TOML tables ``[study]``, ``[fixed]``, ``[grid]``, ``[random]``.

    ``[study]``: ``name``, ``task`` (``offline``, the default, or ``closed_loop``), ``scenes`` (count; seeds
    ``first_seed`` .. ``first_seed + scenes - 1``) or ``seeds`` (a list), ``first_seed`` (0), ``time_limit_s``
    (600 s), ``draw_seed`` (0). ``[grid]``: ``param = [values]``, and ``variants = [{param = value, ...}, ...]``
    (each table one point; the other grid keys combine with each). ``[random]``: ``param = {uniform = [lo, hi]}``
    or ``param = {choice = [...]}``.
    """
    extra = sorted(set(data) - {"study", "fixed", "grid", "random"})
    if extra:
        raise InvalidSetting(f"{source}: unknown table [{extra[0]}]; expected [study], [fixed], [grid], [random]")
    st = data.get("study")
    if not isinstance(st, dict):
        raise InvalidSetting(f"{source}: needs a [study] table with name and scenes")
    if set(st) - set(STUDY_KEYS):
        raise InvalidSetting(f"{source}: unknown [study] key {sorted(set(st) - set(STUDY_KEYS))[0]!r}; "
                             f"known: {sorted(STUDY_KEYS)}")
    seeds = _seeds(st, source)
    draws = []
    for n, d in data.get("random", {}).items():
        if not isinstance(d, dict) or set(d) - {"uniform", "choice"}:
            raise InvalidSetting(f"{source}: random parameter {n} must be {{uniform = [lo, hi]}} or {{choice = [...]}}")
        draws.append(Draw(n, tuple(d["uniform"]) if "uniform" in d else None,
                          tuple(d["choice"]) if "choice" in d else None))
    return StudySpec(name=st.get("name", ""), seeds=seeds, fixed=dict(data.get("fixed", {})),
                     grid={k: list(v) if isinstance(v, list) else v for k, v in data.get("grid", {}).items()},
                     draws=tuple(draws), draw_seed=st.get("draw_seed", 0), time_limit_s=st.get("time_limit_s", 600.0),
                     task=st.get("task", "offline"))


def load_spec(path: str | os.PathLike) -> StudySpec:
    """Read a study spec from a TOML file (:func:`parse_spec`); :class:`InvalidSetting` when malformed."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise InvalidSetting(f"{path}: not valid TOML: {exc}") from None
    return parse_spec(data, str(path))
