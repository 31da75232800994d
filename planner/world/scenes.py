"""Random scenes nobody tuned for: a seeded generator over the obstacle kinds the library models.

:func:`random_scenario` draws, from one integer seed, one to three obstacles
around the paper's semicircle task (radius 0.7 m at z = 0.15 m, base angle
-90 to +90 deg) and an arm with N in ``n_links_choices`` (1 m reach):

* **column** hanging from a ceiling: azimuth in [-70, 70] deg, axis 0.25-0.75 m
  from the base axis, radius 0.012-0.09 m, bottom 0.3-0.75 m, top 1.5 m;
* **sphere**: azimuth in [-70, 70] deg, 0.25-0.8 m out, centre 0.15-0.75 m high,
  radius 0.03-0.12 m;
* **box** (axis-aligned): the same placement, half extents 0.02-0.1 m;
* **panel** hanging from a ceiling: a thin box (0.01 m thick) across the
  azimuth, 0.1-0.4 m wide, bottom 0.35-0.7 m;
* **wall**: a vertical half-space whose face is parallel to the radial line at an
  azimuth in [-60, 60] deg, 0.15 m from the base axis, facing the arm's start (it
  blocks the rest of the path).

Obstacles that would contain the base or the task path's end points, or come
within 6 cm of the arm's free-space configuration at the start or the end of
the path, are redrawn (a scene must be solvable at its ends: an arm that
starts in collision has no chance to sense anything).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import coal
import numpy as np

import robots
from planner.core.errors import InvalidSetting
from planner.ik.polynomial import initial_guess
from planner.model.obstacles import Box, Column, Scene, Sphere, Wall
from planner.planning.solvers import SolverCache
from planner.sensing.echo import EchoSensorModel
from planner.world.moving import (
    ChasingSphere,
    CrossingSphere,
    FallingBox,
    FallingSphere,
    SlidingBox,
    SlidingSphere,
    SwingingColumn,
)
from planner.world.scenario import Scenario, make_scenario
from planner.world.truth import World
from robots.arm import Arm
from robots.layout import AHEAD

KINDS = ("column", "sphere", "box", "panel", "wall")


@dataclass(frozen=True)
class SceneSpec:
    """What the generator drew: seed, N, and the obstacles."""

    seed: int
    n_links: int
    obstacles: tuple
    kinds: tuple[str, ...]


def _draw(rng: np.random.Generator, kind: str):
    az = np.deg2rad(rng.uniform(-70, 70))
    c, s = np.cos(az), np.sin(az)
    if kind == "column":
        rho = rng.uniform(0.25, 0.75)
        return Column(rho * c, rho * s, rng.uniform(0.012, 0.09), rng.uniform(0.3, 0.75), 1.5, name="column")
    if kind == "sphere":
        rho = rng.uniform(0.25, 0.8)
        return Sphere((rho * c, rho * s, rng.uniform(0.15, 0.75)), rng.uniform(0.03, 0.12), name="sphere")
    if kind == "box":
        rho = rng.uniform(0.25, 0.8)
        h = tuple(rng.uniform(0.02, 0.1, 3))
        return Box((rho * c, rho * s, rng.uniform(0.15, 0.75)), h, name="box")
    if kind == "panel":
        rho = rng.uniform(0.3, 0.7)
        w = rng.uniform(0.05, 0.2)
        bottom = rng.uniform(0.35, 0.7)
        top = 1.5
        # a radial panel (thin across the motion) centred at azimuth az
        hx, hy = (w, 0.005) if abs(c) > abs(s) else (0.005, w)
        return Box((rho * c, rho * s, 0.5 * (bottom + top)), (hx, hy, 0.5 * (top - bottom)), name="panel")
    if kind == "wall":
        az = np.deg2rad(rng.uniform(-60, 60))
        # a vertical plane parallel to the radial line at azimuth az, 0.15 m past the base axis, free
        # towards the start (decreasing azimuth): it blocks the path beyond az + asin(0.15 / R)
        n = np.array([np.sin(az), -np.cos(az), 0.0])
        return Wall(tuple(-0.15 * n), tuple(n), name="wall")
    raise InvalidSetting(f"unknown obstacle kind {kind!r}; known: {KINDS}")


def _blocks_ends(ob, n_links: int) -> bool:
    """Does the obstacle sit on the base, or within 0.12 m of the path's end points?"""
    geom, M = ob.coal_geometry()
    probes = [np.array([0.0, 0.0, 0.15]), np.array([0.0, 0.0, 0.3]),
              np.array([0.0, -0.7, 0.15]), np.array([0.0, 0.7, 0.15]), np.array([0.0, -0.35, 0.35])]
    req = coal.DistanceRequest()
    for p in probes:
        res = coal.DistanceResult()
        d = coal.distance(coal.Sphere(1e-9), coal.Transform3s(np.eye(3), p), geom,
                          coal.Transform3s(M.rotation, M.translation), req, res)
        if d < 0.12:
            return True
    return False


@lru_cache(maxsize=8)
def _free_arm(n_links: int) -> Arm:
    """The N-link arm of 1 m reach without triplets: the arm the generator places obstacles around."""
    return robots.nlink_arm(n_links, total_length=1.0, triplets=[])


def _free_pose(n_links: int, p: np.ndarray):
    """The free-space IK (:class:`planner.planning.solvers.SolverCache`) of :func:`_free_arm` for the tip at
    ``p`` (m), started from the arc guess."""
    arm = _free_arm(n_links)
    return SolverCache.shared(arm, 0.0).get("free", 0).solve(p, q_init=initial_guess(arm, p))


@lru_cache(maxsize=8)
def _end_poses(n_links: int):
    """The arm (1 m reach, no triplets) and its free-space configurations at the path's two ends."""
    qs = [r.q for r in (_free_pose(n_links, np.array([0.0, y, 0.15])) for y in (-0.7, 0.7)) if r.success]
    return _free_arm(n_links), qs


def _near_end_poses(ob, n_links: int, clearance: float = 0.06) -> bool:
    """Does the obstacle come within ``clearance`` (m) of the arm at the start or the end of the path?"""
    arm, qs = _end_poses(n_links)
    scene = Scene([ob])
    return any(scene.min_distance(arm, q) < clearance for q in qs)


def random_spec(seed: int, n_links_choices=(4, 8, 16), kinds=KINDS, max_obstacles: int = 3) -> SceneSpec:
    """Draw a scene from ``seed`` (module docstring). Walls are drawn with a fifth of the other kinds' weight."""
    unknown = [k for k in kinds if k not in KINDS]
    if unknown or not len(kinds):
        raise InvalidSetting(f"kinds must be a non-empty selection of {KINDS}, got {tuple(kinds)}")
    if tuple(kinds) == ("wall",) and max_obstacles > 1:
        raise InvalidSetting("a scene holds at most one wall: with kinds ('wall',) max_obstacles must be 1")
    if max_obstacles < 1:
        raise InvalidSetting(f"max_obstacles must be >= 1, got {max_obstacles}")
    rng = np.random.default_rng(seed)
    n_links = int(rng.choice(n_links_choices))
    count = int(rng.integers(1, max_obstacles + 1))
    weights = np.array([0.2 if k == "wall" else 1.0 for k in kinds])
    obs, names = [], []
    while len(obs) < count:
        kind = str(rng.choice(kinds, p=weights / weights.sum()))
        if kind == "wall" and "wall" in names:
            continue
        ob = _draw(rng, kind)
        if not _blocks_ends(ob, n_links) and not _near_end_poses(ob, n_links):
            obs.append(ob)
            names.append(kind)
    return SceneSpec(seed, n_links, tuple(obs), tuple(names))


def random_scenario(seed: int, n_links_choices=(4, 8, 16), n_waypoints: int = 91, *, kinds=KINDS,
                    max_obstacles: int = 3, reach: float = 1.0, **kw):
    """The :class:`planner.world.scenario.Scenario` of :func:`random_spec` (default sensor layout, floor known).

    ``kinds`` and ``max_obstacles`` go to :func:`random_spec`; ``reach`` (m) and ``kw`` to
    :func:`planner.world.scenario.make_scenario`.
    """
    spec = random_spec(seed, n_links_choices, kinds=kinds, max_obstacles=max_obstacles)
    return make_scenario(spec.obstacles, n_links=spec.n_links, reach=reach, name=f"random_{seed}",
                         n_waypoints=n_waypoints, **kw), spec


# --------------------------------------------------------------------------- moving obstacles, in time
#: the kinds of :func:`random_moving`
MOVING_KINDS = ("sphere", "pendulum", "box", "between", "drop", "pair", "chase")
#: the kinds a ``pair`` combines (two different ones)
PAIR_KINDS = ("sphere", "pendulum", "box")
#: the smallest obstacle in spec, m: its size (:func:`obstacle_size`: the radius of a sphere or a rod, the smallest
#: half extent of a box) at least this; the thin column (1.5 cm radius) is the thinnest obstacle
#: ``tests/test_safety.py`` shows sensed and avoided. Every obstacle :func:`random_moving` draws is larger (>= 2 cm).
DETECTABLE_SIZE = 0.015
#: how far (m) from the point it aims at an approaching obstacle starts (beyond the sensed model's 0.25 m range)
APPROACH_DISTANCE = 0.6


def obstacle_size(moving) -> float:
    """A moving obstacle's size (m): the radius of a sphere or a rod, the smallest half extent of a box."""
    if hasattr(moving, "half_extents"):
        return float(min(moving.half_extents))
    return float(moving.radius)


@dataclass(frozen=True)
class MovingSpec:
    """What :func:`random_moving` drew: seed, N, the kind, its top speed (m/s), the moving obstacle (the first one
    of ``obstacles``), the azimuth of the arm's nominal pose it meets (deg) and when the nominal arm is there (s).

    Attributes:
        obstacles: every moving obstacle of the scene (``pair``: two; the others: ``(obstacle,)``).
        frames: ``between``: the two triplet frames whose look directions it comes in between.
        approach: ``between``: the unit vector (world) from the point on the arm it aims at towards where it
            comes from (minus its velocity's direction).
    """

    seed: int
    n_links: int
    kind: str
    speed: float
    obstacle: object
    meet_deg: float  # azimuth of the arm's nominal pose the obstacle crosses, deg
    meet_t: float  # when the nominal arm is there, s
    obstacles: tuple = ()
    frames: tuple[str, ...] = ()
    approach: tuple[float, float, float] | None = None

    def __post_init__(self):
        if not self.obstacles:
            object.__setattr__(self, "obstacles", (self.obstacle,))

    @property
    def min_size(self) -> float:
        """The smallest :func:`obstacle_size` of the scene's obstacles, m."""
        return min(obstacle_size(o) for o in self.obstacles)

    @property
    def max_speed(self) -> float:
        """The fastest point of any of the scene's obstacles, m/s."""
        return max(float(o.max_speed) for o in self.obstacles)

    @property
    def in_spec_size(self) -> bool:
        """Is every obstacle at least :data:`DETECTABLE_SIZE`?"""
        return self.min_size >= DETECTABLE_SIZE


def _nominal_q(n_links: int, az: float) -> np.ndarray:
    """The free-space configuration (rad) of the arm (1 m reach) at the path point of azimuth ``az`` (rad)."""
    return _free_pose(n_links, np.array([0.7 * np.cos(az), 0.7 * np.sin(az), 0.15])).q


def _nominal_chain(n_links: int, az: float) -> np.ndarray:
    """Chain points (m) of the free-space arm (1 m reach) at the path point of azimuth ``az`` (rad)."""
    return _free_arm(n_links).chain_points(_nominal_q(n_links, az))


@lru_cache(maxsize=8)
def _layout_arm(n_links: int, directions: tuple[str, ...] = robots.ALL_ROUND_TIP) -> Arm:
    """The N-link arm of 1 m reach with the sensor layout of ``directions`` (what :func:`make_scenario` builds;
    default: the all-round layout of :func:`random_moving_scenario`)."""
    lengths = [1.0 / n_links] * n_links
    triplets, _ = robots.coverage_layout(lengths, half_angle=EchoSensorModel().half_angle, directions=directions)
    return robots.nlink_arm(n_links, lengths, triplets=triplets)


def _meeting(rng: np.random.Generator, rate_deg_s: float, start_deg: float) -> tuple[float, float, float]:
    """``(meet_deg, az, meet_t)``: the azimuth (deg, rad) of the nominal pose an obstacle meets, in [-50, 50] deg,
    and when (s): the nominal arrival of the arm, at ``rate_deg_s`` from ``start_deg``, +-1 s."""
    meet_deg = float(rng.uniform(-50.0, 50.0))
    return meet_deg, float(np.radians(meet_deg)), (meet_deg - start_deg) / rate_deg_s + float(rng.uniform(-1.0, 1.0))


def _arm_point(rng: np.random.Generator, n_links: int, az: float) -> np.ndarray:
    """A point (m) of the nominal arm at azimuth ``az`` (rad), from 30 % of the chain's length out to the tip."""
    pts = _nominal_chain(n_links, az)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    u = float(rng.uniform(0.3, 1.0)) * arc[-1]
    return np.array([np.interp(u, arc, pts[:, k]) for k in range(3)])


def _crossing(kind: str, rng: np.random.Generator, p: np.ndarray, az: float, side: float, speed: float,
              meet_t: float):
    """One obstacle of the first three kinds through (or into) the point ``p`` (m) at ``meet_t`` (s), from the
    ``side`` (+1 or -1) of the arm plane at azimuth ``az`` (rad), at top speed ``speed`` (m/s): the
    :func:`random_moving` docstring."""
    normal = np.array([-np.sin(az), np.cos(az), 0.0])  # the arm plane's normal (the motion's direction)
    if kind == "sphere":
        radius = float(rng.uniform(0.04, 0.08))
        tilt = np.radians(rng.uniform(-30.0, 30.0))
        d = side * (np.cos(tilt) * normal + np.sin(tilt) * np.array([0.0, 0.0, 1.0]))
        start = p - APPROACH_DISTANCE * d
        return CrossingSphere(tuple(start), tuple(speed * d), radius, t_start=meet_t - APPROACH_DISTANCE / speed)
    if kind == "pendulum":
        radius = float(rng.uniform(0.02, 0.04))
        pivot = p + np.array([0.0, 0.0, 1.3])
        length = 1.3 + float(rng.uniform(0.0, 0.1))
        amp = float(rng.uniform(0.3, 0.5))
        period = (length + radius) * amp * 2 * np.pi / speed
        # at meet_t the rod passes the vertical through p (phase 0 or pi)
        phase = -2 * np.pi * meet_t / period + (0.0 if side > 0 else np.pi)
        return SwingingColumn(tuple(pivot), length, radius, amp, period, tuple(normal), phase)
    h = tuple(float(x) for x in rng.uniform(0.03, 0.07, 3))
    start = p - APPROACH_DISTANCE * side * normal
    return SlidingBox(tuple(start), tuple(p), h, speed, t_start=meet_t - APPROACH_DISTANCE / speed)


#: how far a ``chase`` sphere travels, m: the approach and 0.3 m past the nominal tip
CHASE_DISTANCE = APPROACH_DISTANCE + 0.3


def _chaser(rng: np.random.Generator, n_links: int, az: float, speed: float, meet_t: float) -> ChasingSphere:
    """The ``chase`` sphere of :func:`random_moving`: towards the nominal tip at azimuth ``az`` (rad)."""
    tip = _nominal_chain(n_links, az)[-1]
    normal = np.array([-np.sin(az), np.cos(az), 0.0])
    radius = float(rng.uniform(0.04, 0.08))
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    elev = np.radians(rng.uniform(0.0, 30.0))  # it comes from level to 30 deg above the tip
    d = side * np.cos(elev) * normal - np.sin(elev) * np.array([0.0, 0.0, 1.0])  # its heading at the start
    start = tip - APPROACH_DISTANCE * d
    return ChasingSphere(tuple(start), radius, speed, t_start=meet_t - APPROACH_DISTANCE / speed,
                         chase_distance=CHASE_DISTANCE)


def look_pairs(arm: Arm, q: np.ndarray) -> list[tuple[str, str, np.ndarray, np.ndarray, np.ndarray]]:
    """The neighbouring look directions of the arm's triplets at ``q`` (rad): per triplet site (a link and an
    offset along it), every two of its frames whose look directions (the frames' +X, world) make the smallest
    angle there (0 < angle < 180 deg; :data:`robots.layout.SWEEP`: left-up, up-right, right-down, down-left, 90
    deg; :data:`robots.layout.ALL_ROUND`: every direction with its two diagonal neighbours, 45 deg; a tip cap's
    directions, :data:`robots.layout.AHEAD`, are left out).

    Returns ``(frame_i, frame_j, u_i, u_j, a)`` per pair: the names, the unit look directions and the point of
    the link's axis at the site, ``a`` (m; a frame sits on the link's surface, ``link_radius`` out along its look
    direction)."""
    sites: dict[tuple[int, float], list[str]] = {}
    for name, f in arm.sensor_frames.items():
        if f.direction in AHEAD:  # the tip cap looks ahead of the link, not about it
            continue
        sites.setdefault((int(f.link), round(float(f.offset), 9)), []).append(name)
    out = []
    for names in sites.values():
        pls = {n: arm.frame_placement(q, n) for n in names}
        u = {n: np.asarray(pls[n].rotation[:, 0], float) for n in names}
        pairs = [(i, j, float(np.arccos(np.clip(u[i] @ u[j], -1.0, 1.0))))
                 for k, i in enumerate(names) for j in names[k + 1:]]
        pairs = [x for x in pairs if 1e-6 < x[2] < np.pi - 1e-6]
        if not pairs:
            continue
        smallest = min(x[2] for x in pairs)
        for i, j, ang in pairs:
            if ang <= smallest + 1e-6:
                a = np.asarray(pls[i].translation, float) - float(arm.link_radius) * u[i]  # on the surface
                out.append((i, j, u[i], u[j], a))
    return out


def _between(rng: np.random.Generator, arm: Arm, n_links: int, az: float, speed: float, meet_t: float):
    """The ``between`` sphere (:func:`random_moving`): ``(obstacle, (frame_i, frame_j), approach)``."""
    q = _nominal_q(n_links, az)
    pts = arm.chain_points(q)
    total = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
    radius = float(rng.uniform(0.04, 0.08))
    cands = []
    for i, j, ui, uj, a in look_pairs(arm, q):
        f = arm.sensor_frames[i]
        along = float(np.sum(arm.link_lengths[:f.link - 1])) + float(f.offset)
        b = (ui + uj) / np.linalg.norm(ui + uj)
        start = a + APPROACH_DISTANCE * b
        if along >= 0.3 * total and start[2] - radius >= 0.05:  # out along the chain, starting above the floor
            cands.append((i, j, a, b, start))
    if not cands:
        raise InvalidSetting(f"{arm.name}: no two neighbouring triplet look directions to come in between "
                             "(a layout with one viewing direction, or every bisector from below the floor)")
    i, j, a, b, start = cands[int(rng.integers(len(cands)))]
    # through the aimed point and on, at most 0.3 m, never into the floor (centre >= radius above z = 0)
    after = 0.3 if b[2] <= 0 else min(0.3, max(0.0, (a[2] - radius) / b[2]))
    stop = a - after * b
    ob = SlidingSphere(tuple(start), tuple(stop), radius, speed, t_start=meet_t - APPROACH_DISTANCE / speed,
                       name="between sphere")
    return ob, (i, j), tuple(float(x) for x in b)


def _drop(rng: np.random.Generator, n_links: int, az: float, speed: float, meet_t: float):
    """The ``drop`` body (:func:`random_moving`)."""
    p = _arm_point(rng, n_links, az)
    start = tuple(p + np.array([0.0, 0.0, APPROACH_DISTANCE]))
    if rng.uniform() < 0.5:
        radius = float(rng.uniform(0.04, 0.08))
        ob = FallingSphere(start=start, rest_z=float(p[2]), speed=speed, radius=radius)
    else:
        h = tuple(float(x) for x in rng.uniform(0.03, 0.07, 3))
        ob = FallingBox(start=start, rest_z=float(p[2]), speed=speed, half_extents=h)
    return replace(ob, t_start=meet_t - ob.time_to_fall(APPROACH_DISTANCE))


def random_moving(seed: int, kind: str, speed: float, n_links: int, *, rate_deg_s: float = 20.0,
                  start_deg: float = -90.0, arm: Arm | None = None):
    """Moving obstacles that cross the arm's way on the paper's semicircle task; geometry in m, speeds in m/s,
    times in s.

    From ``seed``: the azimuth where the obstacle meets the arm's nominal (free-space) pose, in [-50, 50] deg,
    and the moment it gets there (the nominal arrival of the arm, at ``rate_deg_s`` from ``start_deg``, +-1 s);
    a point on the nominal arm (from 30 % of the chain out to the tip) it passes through, or next to:

    * ``sphere`` (radius 4-8 cm) crossing the arm plane through that point, horizontally or at up to 30 deg
      from the horizontal, starting 0.6 m before it;
    * ``pendulum``: a rod (radius 2-4 cm) hanging from 1.3 m above the point, swinging across the arm plane
      (amplitude 0.3-0.5 rad) with its fastest point at ``speed``;
    * ``box`` (half extents 3-7 cm) sliding horizontally from 0.6 m away into the arm plane, stopping with its
      centre at the point;
    * ``between`` (radius 4-8 cm): a sphere coming in between two neighbouring triplets' look directions
      (:func:`look_pairs` of ``arm``, default: the all-round layout's, at the nominal pose of the meeting azimuth,
      the start pose turned about the base axis), the hardest approach for the cones: along the unit bisector
      ``b = (u_i + u_j) / |u_i + u_j|`` (22.5 deg from each for the all-round layout, 45 deg for the four
      directions of :data:`robots.layout.SWEEP`, both outside the 7.5 deg
      cones) at the point ``a`` of the link's axis at a site from 30 % of the chain out. It starts at
      ``a + 0.6 b``, slides along ``-b`` at ``speed`` through ``a`` at the meeting time and on for at most
      0.3 m (its centre no lower than its radius above the floor), then stays; sites whose start would be
      within 5 cm of the floor are not drawn;
    * ``drop``: a sphere (radius 4-8 cm) or a box (half extents 3-7 cm), even odds, hanging 0.6 m above the
      point and falling straight down onto it, from rest at 9.81 m/s^2 until it falls at ``speed``, then at
      ``speed`` (:class:`planner.world.moving.FallingSphere`), coming to rest with its centre at the point at
      the meeting time (in the arm's way, as the box: it stops where the arm would be; one that fell on
      through to the floor would pin an arm that stopped under it, an obstacle that keeps coming at it);
    * ``pair``: two obstacles at once, two different kinds of sphere, pendulum and box, from opposite sides
      of the arm plane at the same meeting azimuth, each through its own point of the arm, the second
      arriving within 0.25 s of the first;
    * ``chase`` (radius 4-8 cm): a sphere that chases the arm's tip (:class:`planner.world.moving.ChasingSphere`,
      an obstacle that keeps coming): it starts 0.6 m from the nominal tip at the meeting azimuth, from either
      side of the arm plane and from level to 30 deg above, sets off so as to reach the nominal tip at the meeting
      time (at the run's start when that is sooner than 0.6 m at ``speed``: it is never nearer at the start),
      and heads for wherever the tip is at ``speed`` for 0.9 m of travel (0.3 m past reaching it), then
      stays where it got. Its motion depends on the arm: the closed loop moves it
      (:meth:`planner.world.truth.World.advance`).

    Every point of every obstacle is at most ``speed`` fast (``max_speed``). Returns ``(MovingSpec, World)``:
    the world holds the moving obstacles alone (the floor is the known geometry).
    """
    if kind not in MOVING_KINDS:
        raise InvalidSetting(f"kind must be one of {MOVING_KINDS}, got {kind!r}")
    if not (np.isfinite(speed) and speed > 0):
        raise InvalidSetting(f"speed must be a positive number of m/s, got {speed!r}")
    rng = np.random.default_rng(seed)
    meet_deg, az, meet_t = _meeting(rng, rate_deg_s, start_deg)
    frames, approach = (), None
    if kind in PAIR_KINDS:
        p = _arm_point(rng, n_links, az)
        side = 1.0 if rng.uniform() < 0.5 else -1.0
        obs = (_crossing(kind, rng, p, az, side, speed, meet_t),)
    elif kind == "pair":
        kinds = [PAIR_KINDS[int(k)] for k in rng.choice(len(PAIR_KINDS), 2, replace=False)]
        side = 1.0 if rng.uniform() < 0.5 else -1.0
        lag = float(rng.uniform(-0.25, 0.25))
        obs = tuple(_crossing(k, rng, _arm_point(rng, n_links, az), az, s, speed, meet_t + dt)
                    for k, s, dt in zip(kinds, (side, -side), (0.0, lag)))
    elif kind == "between":
        arm = _layout_arm(n_links) if arm is None else arm
        if arm.n_links != n_links or abs(float(np.sum(arm.link_lengths)) - 1.0) > 1e-9:
            raise InvalidSetting(f"random_moving: the arm must have {n_links} links and 1 m reach, got {arm.name}")
        ob, frames, approach = _between(rng, arm, n_links, az, speed, meet_t)
        obs = (ob,)
    elif kind == "chase":
        obs = (_chaser(rng, n_links, az, speed, meet_t),)
    else:
        obs = (_drop(rng, n_links, az, speed, meet_t),)
    spec = MovingSpec(seed, n_links, kind, float(speed), obs[0], meet_deg, meet_t, obs, frames, approach)
    return spec, World([], list(obs))


def random_moving_scenario(seed: int, kind: str, speed: float, n_links: int, *, rate_deg_s: float = 20.0,
                           start_deg: float = -90.0, **kw) -> tuple[Scenario, MovingSpec, World]:
    """A closed-loop scene: the controller's scenario (N links, 1 m reach, the floor known, no static obstacle;
    ``kw`` to :func:`planner.world.scenario.make_scenario`; the layout looks all round with a tip cap,
    :data:`robots.layout.ALL_ROUND_TIP`, unless ``directions`` says otherwise) and the world of
    :func:`random_moving` (the moving obstacles of ``seed``, ``kind`` and top speed ``speed`` m/s; ``between`` comes
    in between the look directions of this scenario's arm)."""
    kw.setdefault("directions", robots.ALL_ROUND_TIP)
    scen = make_scenario(n_links=n_links, name=f"moving_{kind}_{seed}", **kw)
    spec, world = random_moving(seed, kind, speed, n_links, rate_deg_s=rate_deg_s, start_deg=start_deg, arm=scen.arm)
    return scen, spec, world
