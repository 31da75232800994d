"""Scenarios of the paper (Figs. 2-5) and the sense -> critical point -> IK loop along a path.

**Scenario.** An N-link arm carrying sensor triplets, a task path (the
semicircle of :mod:`planner.paths`, parameter = base angle ``s``, rad),
static obstacles, the critical-point thresholds and a safety margin.

**Loop** (:func:`plan`). For waypoints ``i = 0..M-1`` with targets ``p(s_i)``:

1. *Sense* at ``q_{i-1}``, the pose the arm is in when it fires its sensors
   (the free-space IK of waypoint 0 for ``i = 0``). Every triplet measures
   three echo ranges (:class:`planner.sensing.echo.SensorTriplet`, noisy and
   quantised like the Uno); ranges with a time-out are unusable; equal ranges
   are *saturation* (recorded as a freeze request); otherwise ``P`` is
   trilaterated (paper eqs. 5-13) in the triplet frame and carried to the
   world with the frame's placement ``oMf``. The obstacle that produced the
   echo is taken to be the scene obstacle nearest ``P`` (the simulation knows
   what it placed; a real system would cluster its points). With
   ``sensing="truth"`` the trigger is the same but ``P`` is replaced by the
   exact point of that obstacle nearest the triplet origin ``O`` (coal).
2. *Critical points*, one per obstacle at most (:class:`CriticalPointMemory`):
   among the triplets that see an obstacle, the one with the smallest
   ``|OP|`` speaks for it. Only triplets looking along the motion
   (``Scenario.approach_direction``) create; those looking back only update
   and release. A critical point ``c = oMf (P / 2)`` (midpoint of
   ``O`` and ``P``) is *created* when ``|OP| < create_below``; while the
   obstacle is seen it follows the newest measurement and is *removed* when
   ``|OP| > release_above``. When no triplet sees the obstacle any more (the
   arm's avoiding motion takes the sensors out of view of it) the point is
   *held* in the world (the obstacles are static) and removed once the
   remembered obstacle point ``P`` lies more than ``release_above`` behind the
   arm's plane (:func:`behind_plane`), the same distance a backward-looking
   triplet would have measured had it still seen the obstacle. This memory is our addition: the paper
   does not say how a critical point survives the motion it causes.
3. *IK* with the solver of the active count ``k`` (one solver per
   ``(mode, k)``, built once and reused), warm-started from and continuous
   with ``q_{i-1}``:

   * ``free``: no sensing, the parabola everywhere (degree 2);
   * ``paper``: the curve passes through every critical point, degree ``2 + k``
     (paper eqs. 1-2);
   * ``clearance`` (issue 4's clearance mode): the curve passes through every
     critical point as in the paper *and* keeps a hard minimum distance
     ``margin`` (m) between every link capsule and the capsule of every sensed
     obstacle (the scene obstacle whose echo produced the critical point: a
     stand-in for a shape fitted from the echoes). The square paper system
     leaves the clearance nothing to act on, so the polynomial gets one more
     coefficient (degree ``3 + k``, see :class:`planner.ik.PolynomialIK`);
   * ``relaxed``: degree ``2 + k`` as in the paper, but the ``k`` coefficients
     the critical points would fix are left free and chosen by the NLP under
     the same hard clearance (the curve need not pass through the points).

On leaving an obstacle region (``k`` back to 0) the IK restarts from the
nominal upward arc, so the arm returns to the free-space branch of R1
(a jump at the R2/R3 boundary, as in the paper's Fig. 6).

A failed IK is retried once from the downward-arched cold start; a failure that
remains is recorded (``success=False``, NaN configuration); the next
waypoint is warm-started from the last successful configuration.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import coal
import numpy as np
import pinocchio as pin
from tqdm.auto import tqdm

import robots
from planner import regions as reg
from planner.ik import PolynomialIK
from planner.ik.polynomial import initial_guess
from planner.ik.result import IKResult
from planner.tracking import IKSummary
from planner.obstacles import Column, Scene, Sphere
from planner.paths import SemicirclePath
from planner.sensing.critical import critical_point
from planner.sensing.echo import EchoSensorModel, SensorTriplet
from planner.sensing.trilateration import TrilaterationError, is_saturated, trilaterate
from robots.arm import Arm

MODES = ("free", "paper", "clearance", "relaxed")
SENSING = ("echo", "truth")


# --------------------------------------------------------------------------- scenarios
@dataclass(frozen=True)
class Scenario:
    """Everything a run needs.

    Attributes:
        name: label.
        arm: the arm, with the triplet frames named in ``triplets``.
        path: the task path (parameter: base angle, rad).
        obstacles: the scene's obstacles (objects with ``coal_geometry()`` and ``capsule()``).
        triplets: names of the arm's sensor-triplet frames that are fired.
        sensor: echo-sensor model of every sensor.
        create_below, release_above: critical-point thresholds on ``|OP|``, m.
        margin: clearance-mode minimum link-obstacle distance, m.
        n_waypoints: waypoints along the path (full run).
        nlp_buffer: added to ``margin`` in the NLP, m: the NLP bounds the distance at sampled link
            points to the obstacle's bounding capsule, so the exact (coal) clearance between samples
            can be a little smaller; the buffer makes the *reported* coal clearance meet ``margin``.
        approach_direction: the triplets looking this way (the direction of motion) may *create*
            critical points; the others (looking back) only update and release them, so an
            obstacle receding behind the arm is not picked up again.
    """

    name: str
    arm: Arm
    path: SemicirclePath
    obstacles: tuple
    triplets: tuple[str, ...]
    sensor: EchoSensorModel = field(default_factory=EchoSensorModel)
    create_below: float = 0.09
    release_above: float = 0.17
    margin: float = 0.03
    n_waypoints: int = 181
    approach_direction: str = "left"
    nlp_buffer: float = 3e-3

    @property
    def scene(self) -> Scene:
        return Scene(list(self.obstacles))

    def obstacle_azimuths(self) -> list[float]:
        """Azimuth (rad) of every obstacle's centre, the middle knot of eqs. 3-4."""
        out = []
        for ob in self.obstacles:
            a, b, _ = ob.capsule()
            c = 0.5 * (np.asarray(a) + np.asarray(b))
            out.append(float(np.arctan2(c[1], c[0])))
        return out


def _tangential_triplets(links_offsets: Sequence[tuple[int, float]], spacing: float = 0.02) -> list[robots.SensorTripletFrame]:
    """A forward ("left": direction of increasing base angle) and a backward ("right") triplet at every (link, offset)."""
    out = []
    for link, off in links_offsets:
        for d in ("left", "right"):
            out.append(robots.SensorTripletFrame(f"tri_{link}_{int(round(off * 1000))}_{d}", link, off, d, spacing))
    return out


PAPER_TRIPLET_SITES = ((2, 0.15), (2, 0.22), (3, 0.05))  # (link, offset from its proximal joint, m)


def paper_column(n_waypoints: int = 181) -> Scenario:
    """Paper Figs. 4-5: the 4-link arm (0.25 m links, shoulder 0.3 m), a semicircle of radius 0.7 m at
    height 0.15 m from -90 to +90 deg, and a column hanging from a ceiling at azimuth 0, 0.40 m from the
    base axis, radius 0.04 m, from z = 0.48 m up to 1.2 m: the free parabola at azimuth 0 arches through it.
    """
    arm = robots.nlink_arm(4, triplets=_tangential_triplets(PAPER_TRIPLET_SITES))
    column = Column(0.40, 0.0, 0.04, 0.48, 1.2, name="column")
    return Scenario(name="paper_semicircle_column", arm=arm, path=SemicirclePath(0.7, 0.15),
                    obstacles=(column,), triplets=tuple(arm.sensor_frames), n_waypoints=n_waypoints)


def two_obstacles(n_waypoints: int = 181) -> Scenario:
    """Paper Fig. 3: two obstacles seen at once. The column of :func:`paper_column` and a sphere of radius
    0.05 m hanging beside link 3 (0.51 m out, z = 0.44 m) at azimuth +2 deg, so that both are within
    sensing range over part of R2 and the paper's polynomial becomes quartic there (a scan of sphere
    placements showed the smaller 0.035 m sphere leaves sensing range before the paper-mode arm gets
    within the creation threshold of it).
    """
    arm = robots.nlink_arm(4, triplets=_tangential_triplets(PAPER_TRIPLET_SITES + ((3, 0.15),)))
    column = Column(0.40, 0.0, 0.04, 0.48, 1.2, name="column")
    az = np.deg2rad(2.0)
    sphere = Sphere((0.51 * np.cos(az), 0.51 * np.sin(az), 0.44), 0.05, name="sphere")
    return Scenario(name="two_obstacles", arm=arm, path=SemicirclePath(0.7, 0.15),
                    obstacles=(column, sphere), triplets=tuple(arm.sensor_frames), n_waypoints=n_waypoints)


# --------------------------------------------------------------------------- sensing
@dataclass(frozen=True)
class Observation:
    """One triplet's located obstacle point.

    Attributes:
        frame: triplet frame name.
        obstacle: index of the scene obstacle that produced the echo.
        p_local: ``P`` in the triplet frame, m.
        p_world: ``P`` in the world, m.
        origin_world: the triplet origin ``O`` in the world, m.
        critical_world: the critical point ``oMf (P/2)``, m.
        distance: ``|OP|``, m.
    """

    frame: str
    obstacle: int
    may_create: bool
    p_local: np.ndarray
    p_world: np.ndarray
    origin_world: np.ndarray
    critical_world: np.ndarray
    distance: float


@dataclass(frozen=True)
class SenseReport:
    """All triplets fired once: usable observations, saturated triplets, and the triplets whose ranges were rejected."""

    observations: tuple[Observation, ...]
    saturated: tuple[str, ...]
    rejected: tuple[tuple[str, str], ...]  # (frame, reason)


def _nearest_point(obstacle, point: np.ndarray) -> tuple[float, np.ndarray]:
    """Distance (m) from ``point`` to ``obstacle`` and the obstacle's nearest point (coal)."""
    geom, M = obstacle.coal_geometry()
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    d = coal.distance(coal.Sphere(1e-9), coal.Transform3s(np.eye(3), np.asarray(point, float)),
                      geom, coal.Transform3s(M.rotation, M.translation), req, res)
    return float(d), np.asarray(res.getNearestPoint2(), dtype=float).copy()


class Sensors:
    """The scenario's triplets, fired at a configuration (see the module docstring, step 1)."""

    def __init__(self, scenario: Scenario, sensing: str = "echo", rng: np.random.Generator | None = None):
        if sensing not in SENSING:
            raise ValueError(f"sensing must be one of {SENSING}, got {sensing!r}")
        self.scenario = scenario
        self.sensing = sensing
        self.rng = rng
        self.triplets = [SensorTriplet.from_arm(scenario.arm, f, scenario.sensor) for f in scenario.triplets]

    def origins(self, q: np.ndarray) -> np.ndarray:
        """World positions of every triplet origin ``O`` at ``q``, (n_triplets, 3), m."""
        return np.array([self.scenario.arm.frame_placement(q, t.frame).translation for t in self.triplets])

    def fire(self, q: np.ndarray) -> SenseReport:
        arm, obstacles = self.scenario.arm, list(self.scenario.obstacles)
        obs, sat, rej = [], [], []
        for t in self.triplets:
            placement: pin.SE3 = arm.frame_placement(q, t.frame)
            m = t.measure(placement, obstacles, self.rng)
            ranges = m.ranges
            if any(r is None for r in ranges):
                if not all(r is None for r in ranges):
                    rej.append((t.frame, "partial"))
                continue
            if is_saturated(*ranges, 2 * t.sensor.resolution):
                sat.append(t.frame)
                continue
            try:
                p = trilaterate(*ranges, t.spacing)
            except TrilaterationError as exc:
                rej.append((t.frame, exc.reason))
                continue
            p_world = np.asarray(placement.act(p), dtype=float).copy()
            owner = int(np.argmin([_nearest_point(ob, p_world)[0] for ob in obstacles]))
            if self.sensing == "truth":
                _, p_world = _nearest_point(obstacles[owner], placement.translation)
                p = np.asarray(placement.actInv(p_world), dtype=float).copy()
            cp = critical_point(p, placement, t.frame)
            may_create = arm.sensor_frames[t.frame].direction == self.scenario.approach_direction
            obs.append(Observation(frame=t.frame, obstacle=owner, may_create=may_create, p_local=p, p_world=p_world,
                                   origin_world=placement.translation.copy(), critical_world=cp.point_world,
                                   distance=cp.distance))
        return SenseReport(tuple(obs), tuple(sat), tuple(rej))


@dataclass(frozen=True)
class ActivePoint:
    """An active critical point of one obstacle."""

    obstacle: int
    critical_world: np.ndarray
    p_world: np.ndarray
    distance: float
    frame: str
    seen: bool  # measured at this step (False: held from memory)


def behind_plane(point: np.ndarray, q0: float, approach_sign: float = 1.0) -> float:
    """How far (m) ``point`` lies behind the vertical arm plane of azimuth ``q0``, counted against the motion.

    The plane's normal in the direction of increasing base angle is ``n = (-sin q0, cos q0, 0)``;
    with ``approach_sign = +1`` (the base angle increases along the path) the result is ``-n . point``.
    """
    p = np.asarray(point, dtype=float)
    return float(-approach_sign * (-np.sin(q0) * p[0] + np.cos(q0) * p[1]))


class CriticalPointMemory:
    """At most one critical point per obstacle, created / moved / held / removed as in the module docstring (step 2)."""

    def __init__(self, create_below: float, release_above: float, approach_sign: float = 1.0):
        if not 0 < create_below <= release_above:
            raise ValueError("need 0 < create_below <= release_above")
        self.approach_sign = 1.0 if approach_sign >= 0 else -1.0
        self.create_below = float(create_below)
        self.release_above = float(release_above)
        self.active: dict[int, ActivePoint] = {}

    def update(self, report: SenseReport, q0: float) -> list[ActivePoint]:
        """Feed one sensing step taken with the arm plane at azimuth ``q0`` (rad). Returns the active points by obstacle index."""
        best: dict[int, Observation] = {}
        for o in report.observations:
            if not o.may_create and o.obstacle not in self.active:
                continue  # a receding obstacle seen from behind does not create a critical point
            if o.obstacle not in best or o.distance < best[o.obstacle].distance:
                best[o.obstacle] = o
        for k, o in best.items():
            was = k in self.active
            if (not was and o.distance < self.create_below) or (was and o.distance <= self.release_above):
                self.active[k] = ActivePoint(k, o.critical_world, o.p_world, o.distance, o.frame, True)
            elif was:
                del self.active[k]
        for k in list(self.active):
            if k in best:
                continue
            held = self.active[k]
            if behind_plane(held.p_world, q0, self.approach_sign) > self.release_above:
                del self.active[k]
            else:
                self.active[k] = ActivePoint(k, held.critical_world, held.p_world, held.distance, held.frame, False)
        return [self.active[k] for k in sorted(self.active)]


# --------------------------------------------------------------------------- planning
@dataclass(frozen=True)
class PlannedPath(IKSummary):
    """The outcome of :func:`plan` (``success``, ``success_rate``, ``solve_times`` from :class:`IKSummary`).

    Attributes:
        scenario_name, mode, sensing: what was run.
        s: base angles of the waypoints, (M,), rad.
        targets: end-effector targets, (M, 3), m.
        q: configurations, (M, nq), rad (NaN rows where the IK failed).
        n_critical: active critical points per waypoint, (M,).
        degrees: polynomial degree per waypoint, (M,).
        critical_points: per waypoint, the (k, 3) world critical points used, m.
        sensed_obstacles: per waypoint, the obstacle indices of the active critical points.
        results: per waypoint IK result.
        n_saturated: per waypoint, saturated triplets (a real controller would freeze).
    """

    scenario_name: str
    mode: str
    sensing: str
    s: np.ndarray
    targets: np.ndarray
    q: np.ndarray
    n_critical: np.ndarray
    degrees: np.ndarray
    critical_points: tuple[np.ndarray, ...]
    sensed_obstacles: tuple[tuple[int, ...], ...]
    results: tuple[IKResult, ...]
    n_saturated: np.ndarray

    @property
    def regions(self) -> list[reg.Region]:
        return reg.find_regions(self.s, self.n_critical)

    @property
    def transitions(self) -> list[reg.Transition]:
        return reg.transitions(self.s, self.n_critical, self.q)

    def on_off_deg(self) -> list[tuple[float, float | None]]:
        return [(np.rad2deg(a), None if b is None else np.rad2deg(b)) for a, b in reg.on_off(self.s, self.n_critical)]


class SolverCache:
    """One :class:`PolynomialIK` per ``(mode, k)``, built on first use and reused."""

    def __init__(self, arm: Arm, margin: float):
        self.arm = arm
        self.margin = float(margin)
        self._solvers: dict[tuple[str, int], PolynomialIK] = {}

    def get(self, mode: str, k: int) -> PolynomialIK:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        key = ("free", 0) if (mode == "free" or k == 0) else (mode, k)
        if key not in self._solvers:
            if key[0] == "free":
                s = PolynomialIK(self.arm)
            elif mode == "paper":
                s = PolynomialIK(self.arm, n_critical=k)
            elif mode == "relaxed":
                s = PolynomialIK(self.arm, n_critical=0, n_obstacles=k, clearance=self.margin, extra_degree=k)
            else:
                s = PolynomialIK(self.arm, n_critical=k, n_obstacles=k, clearance=self.margin)
            self._solvers[key] = s
        return self._solvers[key]

    def __len__(self) -> int:
        return len(self._solvers)


def _solve(solver: PolynomialIK, mode: str, target, crit, q_init, obstacles) -> IKResult:
    if solver.n_critical == 0 and solver.n_obstacles == 0:
        return solver.solve(target, (), q_init=q_init)
    if mode == "paper":
        return solver.solve(target, crit, q_init=q_init)
    if mode == "relaxed":
        return solver.solve(target, (), q_init=q_init, obstacles=obstacles)
    return solver.solve(target, crit, q_init=q_init, obstacles=obstacles)


def plan(
    scenario: Scenario,
    mode: str = "paper",
    *,
    sensing: str = "echo",
    n_waypoints: int | None = None,
    seed: int | None = 0,
    solvers: SolverCache | None = None,
    progress: bool = False,
) -> PlannedPath:
    """Run the sense -> critical point -> IK loop of the module docstring along the scenario's path.

    ``seed`` seeds the sensor noise (None: noise-free, ranges rounded to the tick).
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    arm = scenario.arm
    solvers = solvers if solvers is not None else SolverCache(arm, scenario.margin + scenario.nlp_buffer)
    s, targets = scenario.path.samples(n_waypoints or scenario.n_waypoints)
    sensors = Sensors(scenario, sensing, None if seed is None else np.random.default_rng(seed))
    sign = 1.0 if scenario.path.stop > scenario.path.start else -1.0
    memory = CriticalPointMemory(scenario.create_below, scenario.release_above, sign)
    results, ks, degs, cps, owners, nsat = [], [], [], [], [], []
    # the start pose must not depend on what a shared solver solved before: cold start, upward arc
    q_prev = solvers.get("free", 0).solve(targets[0], q_init=initial_guess(arm, targets[0])).q
    it = range(len(s))
    if progress:
        it = tqdm(it, desc=f"{scenario.name} [{mode}]", leave=False)
    for i in it:
        active: list[ActivePoint] = []
        if mode != "free":
            report = sensors.fire(q_prev)
            active = memory.update(report, float(q_prev[0]))
            nsat.append(len(report.saturated))
        else:
            nsat.append(0)
        k = len(active)
        crit = np.array([a.critical_world for a in active]).reshape(k, 3)
        obst = [scenario.obstacles[a.obstacle] for a in active]
        solver = solvers.get(mode, k)
        q_start = q_prev
        if k == 0 and ks and ks[-1] > 0:
            # leaving an obstacle region: back to the nominal free-space branch (the upward arc of the
            # first waypoint), so that R3 mirrors R1 as in the paper's Fig. 6 instead of staying on
            # whatever branch the avoidance needed
            q_start = initial_guess(arm, targets[i])
        r = _solve(solver, mode, targets[i], crit, q_start, obst)
        if not r.success and mode != "free":
            # a local NLP can be stuck on the far side of the constraint from the warm start:
            # retry once from the downward-arched cold start (recorded in the result's iterations/time)
            r2 = _solve(solver, mode, targets[i], crit, initial_guess(arm, targets[i], bulge=-1.0), obst)
            if r2.success:
                r = r2
        results.append(r)
        ks.append(k)
        degs.append(r.degree)
        cps.append(crit)
        owners.append(tuple(a.obstacle for a in active))
        if r.success:
            q_prev = r.q
    q = np.array([r.q if r.success else np.full(arm.nq, np.nan) for r in results])
    return PlannedPath(scenario_name=scenario.name, mode=mode, sensing=sensing, s=s, targets=targets, q=q,
                       n_critical=np.array(ks), degrees=np.array(degs), critical_points=tuple(cps),
                       sensed_obstacles=tuple(owners), results=tuple(results), n_saturated=np.array(nsat))


def clearance_along(scenario: Scenario, q: np.ndarray) -> np.ndarray:
    """Minimum signed arm-obstacle distance (coal, m) per waypoint; NaN where ``q`` is NaN."""
    scene = scenario.scene
    return np.array([scene.min_distance(scenario.arm, qi) if np.all(np.isfinite(qi)) else np.nan for qi in q])
