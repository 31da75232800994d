"""Polynomial-shape obstacle avoidance for highly redundant arms: the front door.

Everything a user needs is importable from here::

    from planner import make_scenario, plan, score, Column

    scenario = make_scenario([Column(0.4, 0.0, 0.04, 0.48, 1.2)], n_links=8)
    path = plan(scenario)                     # clearance mode, from the sensors alone
    print(score(scenario, path).min_clearance)

Layers (each imports only the ones before it): :mod:`planner.core`, :mod:`planner.model`,
:mod:`planner.ik`, :mod:`planner.sensing`, :mod:`planner.planning`, :mod:`planner.smoothing`,
:mod:`planner.world`, :mod:`planner.evaluation`, :mod:`planner.viz`, :mod:`planner.runs`,
:mod:`planner.cli`. Extension points are in :mod:`planner.extend`.
"""

from planner.core.errors import (
    InvalidSetting,
    InvalidType,
    MissingFile,
    PlannerError,
    SolverError,
    UnknownName,
)
from planner.core.version import __version__
from planner.evaluation.scoring import score, score_closed_loop, true_clearance
from planner.ik.polynomial import PolynomialIK
from planner.ik.reference import ReferenceIK
from planner.ik.result import IKError, IKReason, IKResult
from planner.model.known import KnownGeometry
from planner.model.obstacles import Box, Capsule, Column, Obstacle, Sphere, Wall
from planner.model.paths import ParametricPath, SemicirclePath, TaskPath
from planner.planning.controller import Command, Controller
from planner.planning.path_planner import PathPlanner, PlannedPath
from planner.planning.settings import (
    DEFAULT_MODE,
    ControlLimits,
    ControlSettings,
    Mode,
    PlannerSettings,
)
from planner.planning.solvers import SolverCache
from planner.planning.status import ControlStatus, FreezeReason, WaypointStatus
from planner.runs.closed_loop import ClosedLoopRun, simulate
from planner.runs.offline import plan
from planner.sensing.echo import EchoSensorModel
from planner.sensing.trilateration import TrilaterationError, TrilaterationReason, trilaterate
from planner.smoothing import smooth
from planner.world.echoes import EchoSimulator, TimedEchoSimulator
from planner.world.moving import CrossingSphere, Present, SlidingBox, SwingingColumn
from planner.world.scenario import Scenario, make_scenario, paper_column, two_obstacles
from planner.world.truth import World

__all__ = [
    "DEFAULT_MODE", "Box", "Capsule", "ClosedLoopRun", "Column", "Command", "ControlLimits", "ControlSettings",
    "ControlStatus", "Controller", "CrossingSphere", "EchoSensorModel", "EchoSimulator", "FreezeReason",
    "IKError", "IKReason", "IKResult", "InvalidSetting", "InvalidType", "KnownGeometry", "MissingFile", "Mode",
    "Obstacle", "ParametricPath", "PathPlanner", "PlannedPath", "PlannerError", "PlannerSettings",
    "PolynomialIK", "Present", "ReferenceIK", "Scenario", "SemicirclePath", "SlidingBox", "SolverCache",
    "SolverError", "Sphere", "SwingingColumn", "TaskPath", "TimedEchoSimulator", "TrilaterationError",
    "TrilaterationReason", "UnknownName", "Wall", "WaypointStatus", "World", "__version__", "make_scenario",
    "paper_column", "plan", "score", "score_closed_loop", "simulate", "smooth", "trilaterate", "true_clearance",
    "two_obstacles",
]
