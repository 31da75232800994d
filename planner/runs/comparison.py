"""Comparing the smoothing methods on the obstacle scenarios: run, measure, tabulate, draw.

For a scenario (:mod:`planner.planning.path_planner`) the comparison

1. plans the IK waypoints along the task path (:func:`planner.runs.offline.plan`),
   by default in mode ``"clearance"``: the curve passes through the critical
   points as in the paper *and* every link keeps the hard margin from the
   sensed obstacles, so the waypoints themselves are collision-free and the
   comparison measures what each *smoothing* does to a feasible plan. (In
   mode ``"paper"`` the IK path itself collides with the column, so every
   smoothing of it collides too, whatever it does to the spikes; those rows
   can be added under a distinct label, see :data:`PAPER_IK_SUFFIX`);
2. times them at a realistic nominal step: :data:`SECONDS_PER_DEGREE` s per
   degree of base angle (0.05 s/deg: 9 s for the 180 deg semicircle, whatever
   the number of waypoints), see :func:`nominal_dt`;
3. runs every method of :data:`planner.smoothing.METHODS` on the same
   waypoints and the arm's limits; ``trajopt`` also gets the arm, the task
   path, every sphere the planner sensed along the run (the passed ones included; each link at each
   constrained instant is held clear of the nearest :data:`planner.smoothing.trajopt.NEAREST_SPHERES`), the
   known floor and base and ``clearance = scenario.margin``;
4. evaluates every trajectory with :func:`planner.evaluation.metrics.evaluate` on a
   1 ms grid (peak velocity/acceleration/jerk, RNEA torque and torque rate,
   end-effector deviation from the path, coal clearance to the true scene and its floor, duration, compute
   time, limit violations) and turns it into the comparison row
   (:meth:`planner.evaluation.metrics.TrajectoryMetrics.as_row`);
5. computes the ratios ``raw / method`` of the peak acceleration and the peak
   torque rate (:func:`spike_ratios`), and draws per scenario the joint
   position/velocity/acceleration/jerk/torque grid, the end-effector paths
   (top view with the obstacles) and a bar chart of the key metrics.

The clearance columns: ``min_clearance_m`` is the true clearance's minimum over the 1 ms grid (scene and
floor), ``min_clearance_bound_m`` its certified lower bound at every instant between the samples
(:func:`planner.evaluation.metrics.min_clearance`), ``sensed_clearance_m`` the smallest clearance to the
spheres the planner sensed along the run; ``collides`` is the bound below 0, and the table, the figures and
the report mark such a method. ``limits_violated`` counts every limit of the arm (position, velocity,
acceleration, jerk, effort): ``toppra`` bounds only velocity and
acceleration, so its jerk shows up there; ``raw``, ``linearise`` and (with a
fixed sequence) ``timestep`` are not bound by any limit.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from tqdm.auto import tqdm

from planner.evaluation import metrics as mt
from planner.viz import plotting
from planner.planning.path_planner import PlannedPath
from planner.world.scenario import Scenario
from planner.planning.solvers import SolverCache
from planner.evaluation.scoring import clearance_along
from planner.runs.offline import plan
from planner import smoothing
from planner.runs.reproduction import waypoints_of
from planner.runs.results import format_table
from planner.model.trajectory import Trajectory, Waypoints
from planner.core.errors import InvalidSetting, MissingFile, SolverError

#: nominal time per degree of base angle along the path, s/deg (0.05: 9 s for the semicircle)
SECONDS_PER_DEGREE = 0.05
#: the IK mode of the compared waypoints (collision-free, through the critical points, hard clearance)
WAYPOINT_MODE = "clearance"
#: label suffix of the rows computed on paper-mode (colliding) IK waypoints
PAPER_IK_SUFFIX = "/paper-ik"
#: the keys of a comparison row, in table order
ROW_KEYS = ("scenario", "method", "peak_velocity", "peak_acceleration", "peak_jerk", "peak_torque",
            "peak_torque_rate", "ee_deviation_max_m", "ee_deviation_rms_m", "min_clearance_m",
            "min_clearance_bound_m", "sensed_clearance_m", "duration_s", "compute_time_s", "limits_violated",
            "collides")
#: the boolean columns of a row
FLAG_KEYS = ("limits_violated", "collides")
#: the metrics of the spike ratios raw / method
RATIO_KEYS = ("peak_acceleration", "peak_torque_rate")


@dataclass(frozen=True, eq=False)
class MethodRun:
    """One smoothing method on one set of waypoints: its trajectory and metrics, or why it failed."""

    method: str
    trajectory: Trajectory | None
    metrics: mt.TrajectoryMetrics | None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


@dataclass(frozen=True, eq=False)
class ScenarioComparison:
    """Every method on the waypoints of one scenario.

    Attributes:
        label: the rows' ``scenario`` value (the scenario name, plus :data:`PAPER_IK_SUFFIX` for paper waypoints).
        scenario: the scenario (arm, path, obstacles, margin).
        mode: the IK mode of the waypoints.
        planned: the IK plan.
        waypoints: the smoothers' input.
        runs: by method name, in :data:`planner.smoothing.METHODS` order.
        waypoint_clearance_m: minimum coal clearance of the IK waypoints themselves, m.
    """

    label: str
    scenario: Scenario
    mode: str
    planned: PlannedPath
    waypoints: Waypoints
    runs: dict[str, MethodRun] = field(default_factory=dict)
    waypoint_clearance_m: float = float("nan")

    def rows(self) -> list[dict]:
        """The comparison rows of the methods that produced a trajectory."""
        return [r.metrics.as_row(self.label) for r in self.runs.values() if r.ok]


def nominal_dt(scenario: Scenario, n_waypoints: int, seconds_per_degree: float = SECONDS_PER_DEGREE) -> float:
    """Nominal step between waypoints, s: ``seconds_per_degree`` times the base-angle step in degrees."""
    span_deg = abs(np.rad2deg(scenario.path.stop - scenario.path.start))
    return float(seconds_per_degree * span_deg / (n_waypoints - 1))


#: trajopt settings of the comparison: clearance constraints at 2 interior instants per knot interval
#: (with 1, the optimiser slips the arm past the thin column between constrained instants)
TRAJOPT_OPTIONS = {"clearance_subsamples": 2}


def sensed_obstacles(planned: PlannedPath) -> list[tuple]:
    """Every sphere the planner sensed along the run (its final model and the spheres it forgot as passed,
    :attr:`~planner.planning.path_planner.PlannedPath.all_sensed_spheres`) as capsules ``(c, c, rho)`` for
    trajopt, which holds each constrained instant clear of the nearest of them
    (:data:`planner.smoothing.trajopt.NEAREST_SPHERES` per link). The scene itself is the scorer's, not the
    smoother's."""
    sph = planned.all_sensed_spheres
    return [(sph[i, :3], sph[i, :3], float(sph[i, 3])) for i in range(len(sph))]


def _mapped(scenario: Scenario) -> list[tuple]:
    """The known geometry's mapped obstacles as capsules ``(A, B, r)``."""
    caps = scenario.known.mapped_capsules()
    return [(caps[0:3, i], caps[3:6, i], float(caps[6, i])) for i in range(caps.shape[1])]


def method_options(name: str, scenario: Scenario, trajopt_options: dict | None = None,
                   planned: PlannedPath | None = None) -> dict:
    """Keyword options of method ``name`` on ``scenario``: of the arm, the path, the sensed obstacle spheres
    of ``planned`` (:func:`sensed_obstacles`), the known geometry (``scenario.known``: the floor, the base and
    the mapped obstacles, which join the obstacles) and ``clearance = scenario.margin``, those the method declares
    (paper-mode waypoints keep no margin from what was sensed, as the paper's IK: their smoothing is not given
    the sensed spheres either, only the known geometry)
    (:func:`planner.smoothing.options_of`; of the built-in methods only ``trajopt``); for ``trajopt`` then
    :data:`TRAJOPT_OPTIONS` and ``trajopt_options``."""
    declared = smoothing.options_of(name)
    context = {"arm": lambda: scenario.arm, "path": lambda: scenario.path, "clearance": lambda: scenario.margin,
               "known": lambda: scenario.known,
               "obstacles": lambda: ((sensed_obstacles(planned) if planned is not None and planned.mode != "paper"
                                      else []) + [tuple(c) for c in _mapped(scenario)])}
    out = {k: get() for k, get in context.items() if k in declared}
    if name == "trajopt":
        out.update({**TRAJOPT_OPTIONS, **(trajopt_options or {})})
    return out


def plan_waypoints(scenario: Scenario, mode: str, n_waypoints: int, *, solvers: SolverCache | None = None,
                   seconds_per_degree: float = SECONDS_PER_DEGREE) -> tuple[PlannedPath, Waypoints]:
    """The IK plan of ``scenario`` in ``mode`` and its waypoints at :func:`nominal_dt`.

    Raises ``RuntimeError`` when an IK waypoint failed (the smoothers need every waypoint).
    """
    planned = plan(scenario, mode, n_waypoints=n_waypoints, solvers=solvers)
    failed = [i for i, st in enumerate(planned.status) if st == "failed"]
    if failed:
        raise SolverError(f"{scenario.name} [{mode}]: no configuration at waypoints {failed}")
    return planned, waypoints_of(scenario, planned, nominal_dt(scenario, n_waypoints, seconds_per_degree))


def compare(scenario: Scenario, planned: PlannedPath, waypoints: Waypoints, *, label: str | None = None,
            methods: Sequence[str] | None = None, trajopt_options: dict | None = None, grid_dt: float = 1e-3,
            progress: bool = True) -> ScenarioComparison:
    """Run every method on ``waypoints`` and evaluate it (module docstring, steps 3-4).

    A method that raises is recorded with its error (and has no row); nothing is retried.
    """
    label = label or scenario.name
    methods = list(methods or smoothing.METHODS)
    scene = scenario.scene
    runs: dict[str, MethodRun] = {}
    it = tqdm(methods, desc=f"{label}: methods", leave=False) if progress else methods
    for name in it:
        if progress:
            it.set_postfix_str(name)
        try:
            traj = smoothing.smooth(name, waypoints, scenario.arm.limits,
                                    **method_options(name, scenario, trajopt_options, planned))
        except Exception as exc:  # a failed method is a result to report, not a crash of the comparison
            runs[name] = MethodRun(name, None, None, f"{type(exc).__name__}: {exc}")
            continue
        runs[name] = MethodRun(name, traj, mt.evaluate(traj, scenario.arm, scenario.path, scene, grid_dt=grid_dt,
                                                          floor_z=scenario.floor_z,
                                                          sensed=planned.all_sensed_spheres))
    clear = float(np.nanmin(clearance_along(scenario, planned.q)))
    return ScenarioComparison(label=label, scenario=scenario, mode=planned.mode, planned=planned,
                              waypoints=waypoints, runs=runs, waypoint_clearance_m=clear)


def spike_ratios(rows: Sequence[dict], keys: Sequence[str] = RATIO_KEYS) -> dict[str, dict[str, dict[str, float]]]:
    """``{scenario: {method: {key: raw[key] / method[key]}}}`` for every smoothed method (> 1: raw spikes higher)."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for label in dict.fromkeys(r["scenario"] for r in rows):
        group = {r["method"]: r for r in rows if r["scenario"] == label}
        if "raw" not in group:
            continue
        raw = group["raw"]
        out[label] = {m: {k: float(raw[k] / r[k]) if r[k] > 0 else float("inf") for k in keys}
                      for m, r in group.items() if m != "raw"}
    return out


def ratio_rows(ratios: dict) -> list[dict]:
    """:func:`spike_ratios` flattened for :func:`planner.runs.results.format_table`."""
    return [{"scenario": label, "method": m, **{f"raw/{k}": v for k, v in r.items()}}
            for label, by_method in ratios.items() for m, r in by_method.items()]


def write_rows(rows: Sequence[dict], directory: Path, stem: str = "comparison") -> tuple[Path, Path]:
    """``<stem>.json`` (a list of rows; a value that is not finite, such as the sensed clearance of a run that
    sensed nothing, is ``null``) and ``<stem>.csv`` (the same table, columns :data:`ROW_KEYS`)."""
    directory = Path(directory)
    rows = [{k: r[k] for k in ROW_KEYS} for r in rows]
    jpath = directory / f"{stem}.json"
    finite = [{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()} for r in rows]
    jpath.write_text(json.dumps(finite, indent=2, allow_nan=False) + "\n")
    cpath = directory / f"{stem}.csv"
    with open(cpath, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(ROW_KEYS))
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})
    return jpath, cpath


def read_csv_rows(path: Path) -> list[dict]:
    """The rows of a :func:`write_rows` CSV with their types back (floats, bools, strings)."""
    out = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            out.append({k: (r[k] if k in ("scenario", "method") else (r[k] == "True") if k in FLAG_KEYS
                            else float(r[k])) for k in ROW_KEYS})
    return out


def file_label(label: str) -> str:
    """``label`` usable in a file name."""
    return label.replace("/", "__")


def save_trajectories(comp: ScenarioComparison, directory: Path) -> list[Path]:
    """Every trajectory as ``trajectories/<label>__<method>.npz`` (with its exact ``pp`` where it has one)."""
    d = Path(directory) / "trajectories"
    d.mkdir(parents=True, exist_ok=True)
    out = []
    for name, run in comp.runs.items():
        if run.ok:
            p = d / f"{file_label(comp.label)}__{name}.npz"
            run.trajectory.to_npz(p)
            out.append(p)
    return out


# --------------------------------------------------------------------------- figures
class _MethodColors(dict):
    """tab10 colours by method name; a method registered after this module's import gets the next one."""

    def __missing__(self, name: str):
        self[name] = plt.cm.tab10(len(self) % 10)
        return self[name]


_COLORS = _MethodColors(zip(smoothing.METHODS, plt.cm.tab10(np.arange(10))))


def joint_grid(comp: ScenarioComparison):
    """Rows: position (deg), velocity, acceleration, jerk (rad/s^k), torque (N m); columns: methods."""
    runs = [r for r in comp.runs.values() if r.ok]
    nq = comp.scenario.arm.nq
    colors = plt.cm.viridis(np.linspace(0, 0.9, nq))
    rows = [("q [deg]", lambda r: np.rad2deg(r.trajectory.q), lambda r: r.trajectory.t),
            ("qd [rad/s]", lambda r: r.trajectory.qd, lambda r: r.trajectory.t),
            ("qdd [rad/s²]", lambda r: r.trajectory.qdd, lambda r: r.trajectory.t),
            ("jerk [rad/s³]", lambda r: r.trajectory.qddd, lambda r: r.trajectory.t),
            ("torque [N m]", lambda r: r.metrics.torque, lambda r: r.metrics.t)]
    fig, axes = plt.subplots(len(rows), len(runs), figsize=(3.1 * len(runs), 2.1 * len(rows)), squeeze=False,
                             sharex="col")
    for c, run in enumerate(runs):
        for r, (ylabel, get, tget) in enumerate(rows):
            ax = axes[r, c]
            t, y = plotting.envelope(tget(run), get(run), 500)
            for j in range(nq):
                ax.plot(t, y[:, j], color=colors[j], lw=0.9, label="base" if j == 0 else f"joint {j}")
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=7)
            if c == 0:
                ax.set_ylabel(ylabel, fontsize=8)
            if r == 0:
                marks = [w for w, on in (("collides", run.metrics.collides),
                                         ("limit violated", run.metrics.limits_violated)) if on]
                ax.set_title(run.method + (f" ({', '.join(marks)})" if marks else ""), fontsize=9,
                             color="red" if run.metrics.collides else "black")
            if r == len(rows) - 1:
                ax.set_xlabel("t [s]", fontsize=8)
    axes[0, 0].legend(fontsize=6, loc="best")
    fig.suptitle(f"{comp.label}: joint profiles per smoothing method (each panel its own scale)", fontsize=10)
    fig.subplots_adjust(left=0.05, right=0.99, bottom=0.06, top=0.93, wspace=0.3, hspace=0.15)  # fixed: 30 axes
    return fig


def ee_paths(comp: ScenarioComparison):
    """Top view of every method's tip path with the obstacles, and the deviation from the path (mm)."""
    s = comp.scenario
    fig, (top, dev) = plt.subplots(1, 2, figsize=(13, 5))
    pts = s.path.point(np.linspace(s.path.start, s.path.stop, 400))
    top.plot(pts[:, 0], pts[:, 1], "k:", lw=1.2, label="task path")
    for ob in s.obstacles:
        plotting.draw_top(ob, top)
    for name, run in comp.runs.items():
        if not run.ok:
            continue
        tr = run.trajectory
        step = max(1, len(tr.t) // 2000)
        tips = mt.tip_positions(s.arm, tr.q[::step])
        top.plot(tips[:, 0], tips[:, 1], color=_COLORS[name], lw=1.1,
                 label=name + (" (COLLIDES)" if run.metrics.collides else ""))
        m = run.metrics
        dev.plot(m.t / m.t[-1], 1e3 * m.ee_deviation, color=_COLORS[name], lw=1.0,
                 label=f"{name} (max {1e3 * m.ee_deviation_max_m:.3g} mm)")
    top.set_aspect("equal")
    top.set_xlabel("x [m]")
    top.set_ylabel("y [m]")
    top.set_title(f"{comp.label}: end-effector paths (top view)")
    top.legend(fontsize=7)
    dev.set_yscale("symlog", linthresh=0.1)
    dev.set_xlabel("normalised time t / T")
    dev.set_ylabel("tip distance from the task path [mm]")
    dev.grid(alpha=0.3)
    dev.legend(fontsize=7)
    fig.tight_layout()
    return fig


def metric_bars(comp: ScenarioComparison):
    """Bars of the key metrics per method; log scales where the raw spikes dwarf the rest."""
    rows = comp.rows()
    names = [r["method"] for r in rows]
    panels = [("peak_acceleration", "peak |qdd| [rad/s²]", 1.0, True),
              ("peak_jerk", "peak |jerk| [rad/s³]", 1.0, True),
              ("peak_torque_rate", "peak |dτ/dt| [N m/s]", 1.0, True),
              ("peak_torque", "peak |τ| [N m]", 1.0, False),
              ("ee_deviation_max_m", "max tip deviation [mm]", 1e3, True),
              ("min_clearance_bound_m", "min clearance, certified between samples [mm]", 1e3, False),
              ("duration_s", "duration [s]", 1.0, False),
              ("compute_time_s", "compute time [s]", 1.0, True)]
    fig, axes = plt.subplots(2, 4, figsize=(16, 6.5))
    for ax, (key, title, scale, log) in zip(axes.ravel(), panels):
        vals = np.array([scale * r[key] for r in rows])
        ax.bar(names, vals, color=[_COLORS[n] for n in names])
        if log and np.all(vals > 0):
            ax.set_yscale("log")
        if key == "min_clearance_bound_m":
            ax.axhline(1e3 * comp.scenario.margin, color="b", ls="--", lw=0.8, label="margin")
            ax.axhline(0, color="k", lw=0.8)
            ax.legend(fontsize=7)
        ax.set_title(title, fontsize=9)
        ax.tick_params(axis="x", rotation=45, labelsize=8)
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(f"{comp.label}: key metrics (hatched //: some limit violated; red edge, xx: collides, the true "
                 "clearance's certified bound below 0)", fontsize=10)
    for ax in axes.ravel():
        for patch, r in zip(ax.patches, rows):
            hatch = ("//" if r["limits_violated"] else "") + ("xx" if r["collides"] else "")
            if hatch:
                patch.set_hatch(hatch)
            if r["collides"]:
                patch.set_edgecolor("red")
                patch.set_linewidth(1.5)
    fig.subplots_adjust(left=0.05, right=0.99, bottom=0.14, top=0.92, wspace=0.3, hspace=0.6)
    return fig


def figures(comp: ScenarioComparison, directory: Path) -> list[Path]:
    """``joints_<label>.png``, ``ee_paths_<label>.png``, ``metrics_<label>.png`` in ``directory``."""
    lab = file_label(comp.label)
    return [plotting.save(joint_grid(comp), Path(directory) / f"joints_{lab}.png", tight=False),
            plotting.save(ee_paths(comp), Path(directory) / f"ee_paths_{lab}.png"),
            plotting.save(metric_bars(comp), Path(directory) / f"metrics_{lab}.png", tight=False)]


# --------------------------------------------------------------------------- the whole comparison
#: the comparison's parts folder: one ``<label>.json`` per unit (:func:`run_unit`), gathered by :func:`collect`
PARTS_DIR = "parts"


@dataclass(frozen=True, eq=False)
class Unit:
    """One part of a comparison: the methods on one scenario's waypoints of one IK mode, labelled ``label``."""

    scenario: Scenario
    mode: str
    label: str


def units(scenarios: Sequence[Scenario], paper_ik: Sequence[str] = ()) -> list[Unit]:
    """The parts of a comparison, in table order: per scenario its :data:`WAYPOINT_MODE` waypoints, then its
    paper-mode waypoints (label ``<name>`` :data:`PAPER_IK_SUFFIX`) when the name is in ``paper_ik``."""
    out = []
    for s in scenarios:
        out.append(Unit(s, WAYPOINT_MODE, s.name))
        if s.name in paper_ik:
            out.append(Unit(s, "paper", s.name + PAPER_IK_SUFFIX))
    return out


def unit_settings(n_waypoints: int | None = None, trajopt_options: dict | None = None,
                  seconds_per_degree: float = SECONDS_PER_DEGREE) -> dict:
    """What a unit's rows depend on besides its scenario (parts gathered together must agree on it)."""
    return {"n_waypoints": n_waypoints, "trajopt_options": {**TRAJOPT_OPTIONS, **(trajopt_options or {})},
            "seconds_per_degree": seconds_per_degree}


def run_unit(unit: Unit, directory: Path, *, n_waypoints: int | None = None, trajopt_options: dict | None = None,
             progress: bool = True, seconds_per_degree: float = SECONDS_PER_DEGREE) -> ScenarioComparison:
    """Plan, smooth, evaluate and draw one unit; write its trajectories, figures and its part
    ``<directory>/parts/<label>.json`` (rows, summary, failures, wall time; :func:`collect` reads it).

    Units are independent: each can run in its own process (``planner experiment demo`` runs them beside the
    other experiments).
    """
    directory = Path(directory)
    t_start = time.perf_counter()
    s = unit.scenario
    planned, wp = plan_waypoints(s, unit.mode, n_waypoints or s.n_waypoints, solvers=SolverCache.for_scenario(s),
                                 seconds_per_degree=seconds_per_degree)
    comp = compare(s, planned, wp, label=unit.label, trajopt_options=trajopt_options, progress=progress)
    save_trajectories(comp, directory)
    figures(comp, directory)
    part = {"label": unit.label, "settings": unit_settings(n_waypoints, trajopt_options, seconds_per_degree),
            "rows": comp.rows(), "summary": _summary(comp),
            "failures": {f"{comp.label}/{m}": r.error for m, r in comp.runs.items() if not r.ok},
            "wall_time_s": time.perf_counter() - t_start}
    path = directory / PARTS_DIR / f"{file_label(unit.label)}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(part, indent=1) + "\n")  # NaN kept (read back by json): a part is not a deliverable
    return comp


def _summary(c: ScenarioComparison) -> dict:
    """The facts of one unit that ``metrics.json`` keeps under ``scenarios``."""
    return {
        "ik_mode": c.mode,
        "n_waypoints": c.waypoints.n,
        "nominal_dt_s": c.waypoints.dt,
        "nominal_duration_s": float(c.waypoints.t[-1] - c.waypoints.t[0]),
        "completed_fraction": c.planned.completed_fraction,
        "reconfigurations": int(sum(j.reconfiguration for j in c.planned.jumps)),
        "margin_m": c.scenario.margin,
        "waypoint_min_clearance_m": c.waypoint_clearance_m,
        "regions": [[k, float(np.rad2deg(c.waypoints.s[a])), float(np.rad2deg(c.waypoints.s[b]))]
                    for k, a, b in c.waypoints.runs()],
        "violations": {m: list(r.metrics.violations) for m, r in c.runs.items() if r.ok},
        "trajopt": _trajopt_info(c),
    }


def collect(directory: Path, labels: Sequence[str]) -> dict:
    """Gather the parts ``labels`` (:func:`run_unit`) of ``directory``: write ``comparison.json`` and
    ``comparison.csv`` (rows in ``labels`` order) and return the metrics dict (the content of the caller's
    ``metrics.json``; ``wall_time_s`` is the parts' wall times summed, the comparison's cost on one core).

    Raises:
        MissingFile: a part was not written.
        InvalidSetting: the parts were computed with different settings (waypoints, trajopt options, timing).
    """
    directory = Path(directory)
    parts = []
    for label in labels:
        path = directory / PARTS_DIR / f"{file_label(label)}.json"
        if not path.is_file():
            raise MissingFile(f"comparison part {label!r} was not written ({path} is missing)")
        parts.append(json.loads(path.read_text()))
    settings = [p["settings"] for p in parts]
    if any(x != settings[0] for x in settings):
        raise InvalidSetting(f"the comparison's parts in {directory} were computed with different settings: "
                             + "; ".join(f"{p['label']}: {p['settings']}" for p in parts))
    rows = [r for p in parts for r in p["rows"]]
    write_rows(rows, directory)
    return {
        "waypoint_mode": WAYPOINT_MODE,
        "seconds_per_degree": settings[0]["seconds_per_degree"] if parts else SECONDS_PER_DEGREE,
        "scenarios": {p["label"]: p["summary"] for p in parts},
        "trajopt_options": settings[0]["trajopt_options"] if parts else dict(TRAJOPT_OPTIONS),
        "ratios_raw_over_method": spike_ratios(rows),
        "failures": {k: v for p in parts for k, v in p["failures"].items()},
        "n_rows": len(rows),
        "wall_time_s": float(sum(p["wall_time_s"] for p in parts)),
        "parts_wall_time_s": {p["label"]: p["wall_time_s"] for p in parts},
        "settings": settings[0] if parts else unit_settings(),
    }


def run_comparison(scenarios: Sequence[Scenario], directory: Path, *, n_waypoints: int | None = None,
                   trajopt_options: dict | None = None, paper_ik: Sequence[str] = (), progress: bool = True,
                   seconds_per_degree: float = SECONDS_PER_DEGREE) -> dict:
    """Compare every method on every scenario; write rows, trajectories and figures into ``directory``.

    ``paper_ik``: names of scenarios whose paper-mode waypoints are also compared (label
    ``<name>/paper-ik``). Every :func:`units` part in turn (:func:`run_unit`), then :func:`collect`; returns
    the metrics dict (also the content of ``metrics.json`` of the caller).
    """
    todo = units(scenarios, paper_ik)
    for u in todo:
        run_unit(u, directory, n_waypoints=n_waypoints, trajopt_options=trajopt_options, progress=progress,
                 seconds_per_degree=seconds_per_degree)
    return collect(directory, [u.label for u in todo])


def _trajopt_info(comp: ScenarioComparison) -> dict | None:
    """The scalar facts of the trajopt run (build vs solve time, reuse, iterations, ...)."""
    run = comp.runs.get("trajopt")
    if run is None or not run.ok:
        return None
    return {k: v for k, v in run.trajectory.info.items() if isinstance(v, (int, float, str, bool))}


def print_report(rows: Sequence[dict], ratios: dict, failures: dict | None = None) -> None:
    """The comparison table and the spike ratios (:func:`planner.runs.results.format_table`)."""
    print("\n== smoothing comparison (results/compare_smoothing/comparison.json) ==")
    print(format_table(list(rows), list(ROW_KEYS)))
    print("\n== spikes: raw / method (> 1: raw is higher) ==")
    print(format_table(ratio_rows(ratios), floatfmt=".3g"))
    for r in rows:
        marks = [w for w, on in (("COLLIDES (certified clearance bound < 0)", r["collides"]),
                                 ("leaves a limit", r["limits_violated"])) if on]
        if marks:
            print(f"MARKED {r['scenario']}/{r['method']}: {', '.join(marks)}")
    for k, v in (failures or {}).items():
        print(f"FAILED {k}: {v}")
