"""Scenarios: the arm with its sensor layout, the task path, the settings, the known geometry and
the true scene with its own floor (which only the simulator and the scorer read).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

import robots
from planner.core.errors import InvalidType
from planner.model.known import KnownGeometry
from planner.model.obstacles import Column, Scene, Sphere
from planner.model.paths import SemicirclePath, TaskPath
from planner.planning.settings import PlannerSettings
from planner.sensing.echo import EchoSensorModel
from planner.world.truth import World, check_floor
from robots.arm import Arm


@dataclass(frozen=True)
class Scenario:
    """Everything a run needs.

    Attributes:
        name: label.
        arm: the arm, with the triplet frames named in ``triplets``.
        path: the task path (a :class:`planner.model.paths.TaskPath`; parameter: base angle, rad).
        obstacles: the true scene's obstacles: for the simulator and the scorer only.
        triplets: names of the arm's sensor-triplet frames that are fired.
        sensor: echo-sensor model of every sensor.
        settings: :class:`PlannerSettings`.
        known: :class:`planner.model.known.KnownGeometry` (floor, base, mapped obstacles).
        n_waypoints: waypoints along the path (full run).
        coverage: what the sensor layout covers (:class:`robots.Coverage`), when known.
        floor_z: the height of the true scene's floor, m (None: no floor); the scorer's floor, whatever
            ``known`` tells the planner.
    """

    name: str
    arm: Arm
    path: TaskPath
    obstacles: tuple
    triplets: tuple[str, ...]
    sensor: EchoSensorModel = field(default_factory=EchoSensorModel)
    settings: PlannerSettings = field(default_factory=PlannerSettings)
    known: KnownGeometry = field(default_factory=KnownGeometry)
    n_waypoints: int = 181
    coverage: object = None
    floor_z: float | None = 0.0

    def __post_init__(self):
        object.__setattr__(self, "floor_z", check_floor(self.floor_z))

    @property
    def scene(self) -> Scene:
        """The true scene's obstacles (simulator and scorer only)."""
        return Scene(list(self.obstacles))

    @property
    def world(self) -> World:
        """The truth (:class:`planner.world.truth.World`): the scene's obstacles and its own floor, no moving
        obstacle (simulator and scorer only)."""
        return World(self.obstacles, (), self.floor_z)

    @property
    def margin(self) -> float:
        return self.settings.margin


def make_scenario(
    obstacles: Sequence = (),
    *,
    n_links: int = 4,
    reach: float | None = None,
    link_length: float | None = None,
    path=None,
    name: str = "custom",
    sensor: EchoSensorModel | None = None,
    settings: PlannerSettings | None = None,
    known: KnownGeometry | None = None,
    directions: Sequence[str] = ("left", "right", "up", "down"),
    spacing: float = 0.02,
    n_waypoints: int = 181,
    floor_z: float | None = 0.0,
) -> Scenario:
    """A scenario on any scene: the N-link arm with the default sensor layout (:func:`robots.coverage_layout`).

    Args:
        obstacles: the true scene (simulator and scorer only).
        n_links: N.
        reach: the chain's length, m (default ``N * link_length``, or 1 m when neither is given).
        link_length: each link's length, m (default ``reach / N``).
        path: the task path (default: the paper's semicircle, radius 0.7 m at z = 0.15 m, -90 to +90 deg).
        known: known geometry (default: the floor at z = 0 and the base).
        directions: the layout's viewing directions.
        spacing: the triplets' sensor spacing ``d``, m (:func:`robots.coverage_layout`).
        floor_z: the true scene's floor, m (None: none); default z = 0, where the default known floor is.
    """
    if isinstance(obstacles, (str, bytes)) or not all(hasattr(o, "coal_geometry") for o in obstacles):
        raise InvalidType(f"make_scenario takes a sequence of obstacles (Sphere, Column, Box, Capsule, Wall), got "
                          f"{obstacles!r}; the paper's scenes are paper_column() and two_obstacles()")
    if reach is None and link_length is None:
        reach = 1.0
    lengths = [float(link_length)] * n_links if link_length is not None else [float(reach) / n_links] * n_links
    sensor = sensor or EchoSensorModel()
    triplets, cov = robots.coverage_layout(lengths, spacing=spacing, half_angle=sensor.half_angle,
                                           directions=directions)
    arm = robots.nlink_arm(n_links, lengths, triplets=triplets)
    return Scenario(name=name, arm=arm, path=path or SemicirclePath(0.7, 0.15), obstacles=tuple(obstacles),
                    triplets=tuple(arm.sensor_frames), sensor=sensor, settings=settings or PlannerSettings(),
                    known=known or KnownGeometry(), n_waypoints=n_waypoints, coverage=cov, floor_z=floor_z)


def paper_column(n_waypoints: int = 181, **kw) -> Scenario:
    """Paper Figs. 4-5: the 4-link arm (0.25 m links, shoulder 0.3 m), a semicircle of radius 0.7 m at
    height 0.15 m from -90 to +90 deg, and a column hanging from a ceiling at azimuth 0, 0.40 m from the
    base axis, radius 0.04 m, from z = 0.48 m up to 1.2 m: the free parabola at azimuth 0 arches through it.
    """
    column = Column(0.40, 0.0, 0.04, 0.48, 1.2, name="column")
    return make_scenario((column,), n_links=4, link_length=0.25, name="paper_semicircle_column",
                         n_waypoints=n_waypoints, **kw)


def two_obstacles(n_waypoints: int = 181, **kw) -> Scenario:
    """Paper Fig. 3: two obstacles seen at once. The column of :func:`paper_column` and a sphere of radius
    0.05 m hanging beside link 3 (0.51 m out, z = 0.44 m) at azimuth +2 deg, so that both are within
    sensing range over part of R2 and the paper's polynomial becomes quartic there.
    """
    column = Column(0.40, 0.0, 0.04, 0.48, 1.2, name="column")
    az = np.deg2rad(2.0)
    sphere = Sphere((0.51 * np.cos(az), 0.51 * np.sin(az), 0.44), 0.05, name="sphere")
    return make_scenario((column, sphere), n_links=4, link_length=0.25, name="two_obstacles",
                         n_waypoints=n_waypoints, **kw)
