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

from dataclasses import dataclass
from functools import lru_cache

import coal
import numpy as np

import robots
from planner.core.errors import InvalidSetting
from planner.ik.polynomial import initial_guess
from planner.model.obstacles import Box, Column, Scene, Sphere, Wall
from planner.planning.solvers import SolverCache
from planner.world.moving import CrossingSphere, SlidingBox, SwingingColumn
from planner.world.scenario import Scenario, make_scenario
from planner.world.truth import World
from robots.arm import Arm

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
MOVING_KINDS = ("sphere", "pendulum", "box")


@dataclass(frozen=True)
class MovingSpec:
    """What :func:`random_moving` drew: seed, N, the moving obstacle, its speed and when it meets the path."""

    seed: int
    n_links: int
    kind: str
    speed: float
    obstacle: object
    meet_deg: float  # azimuth of the arm's nominal pose the obstacle crosses, deg
    meet_t: float  # when the nominal arm is there, s


def _nominal_chain(n_links: int, az: float) -> np.ndarray:
    """Chain points (m) of the free-space arm (1 m reach) at the path point of azimuth ``az`` (rad)."""
    r = _free_pose(n_links, np.array([0.7 * np.cos(az), 0.7 * np.sin(az), 0.15]))
    return _free_arm(n_links).chain_points(r.q)


def random_moving(seed: int, kind: str, speed: float, n_links: int, *, rate_deg_s: float = 20.0,
                  start_deg: float = -90.0):
    """A moving obstacle that crosses the arm's way on the paper's semicircle task (module docstring).

    From ``seed``: the azimuth where it meets the arm's nominal (free-space) pose, in [-50, 50] deg, and the
    moment it gets there (the nominal arrival of the arm, at ``rate_deg_s`` from ``start_deg``, +-1 s); a
    point on the nominal arm (from 30 % of the chain out to the tip) it passes through, or next to:

    * ``sphere`` (radius 4-8 cm) crossing the arm plane through that point, horizontally or at up to 30 deg
      from the horizontal, starting 0.6 m before it;
    * ``pendulum``: a rod (radius 2-4 cm) hanging from 1.3 m above the point, swinging across the arm plane
      (amplitude 0.3-0.5 rad) with its fastest point at ``speed``;
    * ``box`` (half extents 3-7 cm) sliding horizontally from 0.6 m away into the arm plane, stopping with its
      centre at the point.

    ``speed`` (m/s) is the obstacle's top speed. Returns ``(MovingSpec, World)``: the world holds the
    obstacle alone (the floor is the known geometry).
    """
    if kind not in MOVING_KINDS:
        raise InvalidSetting(f"kind must be one of {MOVING_KINDS}, got {kind!r}")
    if not (np.isfinite(speed) and speed > 0):
        raise InvalidSetting(f"speed must be a positive number of m/s, got {speed!r}")
    rng = np.random.default_rng(seed)
    meet_deg = float(rng.uniform(-50.0, 50.0))
    az = np.radians(meet_deg)
    meet_t = (meet_deg - start_deg) / rate_deg_s + float(rng.uniform(-1.0, 1.0))
    pts = _nominal_chain(n_links, az)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    u = float(rng.uniform(0.3, 1.0)) * arc[-1]
    p = np.array([np.interp(u, arc, pts[:, k]) for k in range(3)])
    normal = np.array([-np.sin(az), np.cos(az), 0.0])  # the arm plane's normal (the motion's direction)
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    if kind == "sphere":
        radius = float(rng.uniform(0.04, 0.08))
        tilt = np.radians(rng.uniform(-30.0, 30.0))
        d = side * (np.cos(tilt) * normal + np.sin(tilt) * np.array([0.0, 0.0, 1.0]))
        start = p - 0.6 * d
        ob = CrossingSphere(tuple(start), tuple(speed * d), radius, t_start=meet_t - 0.6 / speed)
    elif kind == "pendulum":
        radius = float(rng.uniform(0.02, 0.04))
        pivot = p + np.array([0.0, 0.0, 1.3])
        length = 1.3 + float(rng.uniform(0.0, 0.1))
        amp = float(rng.uniform(0.3, 0.5))
        period = (length + radius) * amp * 2 * np.pi / speed
        # at meet_t the rod passes the vertical through p (phase 0 or pi)
        phase = -2 * np.pi * meet_t / period + (0.0 if side > 0 else np.pi)
        ob = SwingingColumn(tuple(pivot), length, radius, amp, period, tuple(normal), phase)
    else:
        h = tuple(float(x) for x in rng.uniform(0.03, 0.07, 3))
        d = side * normal
        stop = p
        start = p - 0.6 * d
        ob = SlidingBox(tuple(start), tuple(stop), h, speed, t_start=meet_t - 0.6 / speed)
    return MovingSpec(seed, n_links, kind, float(speed), ob, meet_deg, meet_t), World([], [ob])


def random_moving_scenario(seed: int, kind: str, speed: float, n_links: int, *, rate_deg_s: float = 20.0,
                           start_deg: float = -90.0, **kw) -> tuple[Scenario, MovingSpec, World]:
    """A closed-loop scene: the controller's scenario (N links, 1 m reach, the default sensor layout, the floor
    known, no static obstacle; ``kw`` to :func:`planner.world.scenario.make_scenario`) and the world of
    :func:`random_moving` (the moving obstacle of ``seed``, ``kind`` and top speed ``speed`` m/s)."""
    spec, world = random_moving(seed, kind, speed, n_links, rate_deg_s=rate_deg_s, start_deg=start_deg)
    return make_scenario(n_links=n_links, name=f"moving_{kind}_{seed}", **kw), spec, world
