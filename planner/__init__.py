"""Polynomial-shape obstacle avoidance for highly redundant arms: the front door.

Everything a user needs is importable from here::

    from planner import Column, make_scenario, plan, score

    scenario = make_scenario([Column(0.4, 0.0, 0.04, 0.48, 1.2)], n_links=8, n_waypoints=61)
    path = plan(scenario)                     # clearance mode, from the sensors alone
    print(score(scenario, path)["min_true_clearance_m"])   # true clearance, m (the scorer sees the column)

Layers (each imports only the ones before it): :mod:`planner.core`, :mod:`planner.model`,
:mod:`planner.ik`, :mod:`planner.sensing`, :mod:`planner.planning`, :mod:`planner.smoothing`,
:mod:`planner.world`, :mod:`planner.evaluation`, :mod:`planner.viz`, :mod:`planner.runs`,
:mod:`planner.cli` (``docs/design.md`` section 3). Extension points are in :mod:`planner.extend`.

The names are loaded on first use (PEP 562), so that ``import planner.core.errors`` or
``planner --help`` does not load CasADi, Pinocchio and the solvers, and so that the ``robots``
package may use :mod:`planner.core` while :mod:`planner.model` uses ``robots``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

#: where each name of the front door is defined
_SOURCES = {
    "Box": "planner.model.obstacles",
    "Capsule": "planner.model.obstacles",
    "ClosedLoopRun": "planner.runs.closed_loop",
    "Column": "planner.model.obstacles",
    "Command": "planner.planning.controller",
    "ControlLimits": "planner.planning.settings",
    "ControlSettings": "planner.planning.settings",
    "ControlStatus": "planner.planning.status",
    "Controller": "planner.planning.controller",
    "CrossingSphere": "planner.world.moving",
    "DEFAULT_MODE": "planner.planning.settings",
    "EchoReading": "planner.sensing.protocol",
    "EchoSensorModel": "planner.sensing.echo",
    "EchoSimulator": "planner.world.echoes",
    "FreezeReason": "planner.planning.status",
    "IKError": "planner.ik.result",
    "IKReason": "planner.ik.result",
    "IKResult": "planner.ik.result",
    "InvalidSetting": "planner.core.errors",
    "InvalidType": "planner.core.errors",
    "KnownGeometry": "planner.model.known",
    "LineRecorder": "planner.sensing.arduino",
    "MissingFile": "planner.core.errors",
    "Mode": "planner.planning.settings",
    "Obstacle": "planner.model.obstacles",
    "ParametricPath": "planner.model.paths",
    "PathPlanner": "planner.planning.path_planner",
    "PlannedPath": "planner.planning.path_planner",
    "PlannerError": "planner.core.errors",
    "PlannerSettings": "planner.planning.settings",
    "PolynomialIK": "planner.ik.polynomial",
    "Present": "planner.world.moving",
    "ReferenceIK": "planner.ik.reference",
    "ReplayReader": "planner.sensing.arduino",
    "Scenario": "planner.world.scenario",
    "SemicirclePath": "planner.model.paths",
    "SensingPipeline": "planner.sensing.pipeline",
    "SlidingBox": "planner.world.moving",
    "SolverCache": "planner.planning.solvers",
    "SolverError": "planner.core.errors",
    "Sphere": "planner.model.obstacles",
    "SwingingColumn": "planner.world.moving",
    "TaskPath": "planner.model.paths",
    "TimedEchoSimulator": "planner.world.echoes",
    "Trajectory": "planner.model.trajectory",
    "TrilaterationError": "planner.sensing.trilateration",
    "TrilaterationReason": "planner.sensing.trilateration",
    "TripletReading": "planner.sensing.readings",
    "UnknownName": "planner.core.errors",
    "Wall": "planner.model.obstacles",
    "WaypointStatus": "planner.planning.status",
    "World": "planner.world.truth",
    "__version__": "planner.core.version",
    "compare": "planner.runs.comparison",
    "format_line": "planner.sensing.protocol",
    "make_scenario": "planner.world.scenario",
    "nearest_in_cone": "planner.sensing.echo",
    "paper_column": "planner.world.scenario",
    "plan": "planner.runs.offline",
    "plan_waypoints": "planner.runs.comparison",
    "register": "planner.smoothing",
    "score": "planner.evaluation.scoring",
    "score_closed_loop": "planner.evaluation.scoring",
    "simulate": "planner.runs.closed_loop",
    "smooth": "planner.smoothing",
    "trilaterate": "planner.sensing.trilateration",
    "true_clearance": "planner.evaluation.scoring",
    "two_obstacles": "planner.world.scenario",
}

__all__ = [
    "DEFAULT_MODE", "Box", "Capsule", "ClosedLoopRun", "Column", "Command", "ControlLimits", "ControlSettings",
    "ControlStatus", "Controller", "CrossingSphere", "EchoReading", "EchoSensorModel", "EchoSimulator",
    "FreezeReason", "IKError", "IKReason", "IKResult", "InvalidSetting", "InvalidType", "KnownGeometry",
    "LineRecorder", "MissingFile", "Mode", "Obstacle", "ParametricPath", "PathPlanner", "PlannedPath",
    "PlannerError", "PlannerSettings", "PolynomialIK", "Present", "ReferenceIK", "ReplayReader", "Scenario",
    "SemicirclePath", "SensingPipeline", "SlidingBox", "SolverCache", "SolverError", "Sphere", "SwingingColumn",
    "TaskPath", "TimedEchoSimulator", "Trajectory", "TrilaterationError", "TrilaterationReason", "TripletReading",
    "UnknownName", "Wall", "WaypointStatus", "World", "__version__", "compare", "format_line", "make_scenario",
    "nearest_in_cone", "paper_column", "plan", "plan_waypoints", "register", "score", "score_closed_loop",
    "simulate", "smooth", "trilaterate", "true_clearance", "two_obstacles",
]


def __getattr__(name: str):
    try:
        module = _SOURCES[name]
    except KeyError:
        raise AttributeError(f"module 'planner' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # loaded once
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:  # what static tools see: the same names, imported eagerly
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
    from planner.model.trajectory import Trajectory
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
    from planner.runs.comparison import compare, plan_waypoints
    from planner.runs.offline import plan
    from planner.sensing.arduino import LineRecorder, ReplayReader
    from planner.sensing.echo import EchoSensorModel, nearest_in_cone
    from planner.sensing.pipeline import SensingPipeline
    from planner.sensing.protocol import EchoReading, format_line
    from planner.sensing.readings import TripletReading
    from planner.sensing.trilateration import TrilaterationError, TrilaterationReason, trilaterate
    from planner.smoothing import register, smooth
    from planner.world.echoes import EchoSimulator, TimedEchoSimulator
    from planner.world.moving import CrossingSphere, Present, SlidingBox, SwingingColumn
    from planner.world.scenario import Scenario, make_scenario, paper_column, two_obstacles
    from planner.world.truth import World
