"""The named extension points, in one place (each is defined in the module of its concept).

What a user adds, and the protocol it implements (``docs/extending.md``, whose examples import the
same names from the front door, :mod:`planner`):

* an obstacle shape: :class:`~planner.model.obstacles.Obstacle` (``coal_geometry()``, ``capsule()``,
  ``name``), what the echo model (:class:`~planner.sensing.echo.HasCoalGeometry`, with a geometry of
  :data:`~planner.sensing.echo.SUPPORTED_GEOMETRIES`), the scorer and the viewers use; figures draw it
  with :func:`~planner.viz.plotting.draw_top` / :func:`~planner.viz.plotting.draw_side` (``.register`` a drawing
  of its own). In time: :class:`~planner.model.obstacles.MovingObstacle`;
* a task path: :class:`~planner.model.paths.TaskPath`, or a subclass of :class:`~planner.model.paths.ParametricPath`
  that defines ``point`` only;
* a smoothing method: :class:`~planner.smoothing.SmoothingMethod`, added with
  :func:`~planner.smoothing.register`; its options are its keyword-only parameters
  (:func:`~planner.smoothing.options_of`);
* a sensor model: :class:`~planner.sensing.echo.SensorModel`.

And the enums of the statuses and failure reasons (each member equals its string value):
:class:`~planner.ik.result.IKReason`, :class:`~planner.planning.status.WaypointStatus`,
:class:`~planner.planning.status.FreezeReason`, :class:`~planner.planning.status.ControlStatus`,
:class:`~planner.sensing.trilateration.TrilaterationReason`.
"""

from __future__ import annotations

from planner.ik.result import IKReason
from planner.model.obstacles import SUPPORTED_GEOMETRIES, HasCoalGeometry, MovingObstacle, Obstacle
from planner.model.paths import ParametricPath, TaskPath
from planner.planning.status import ControlStatus, FreezeReason, WaypointStatus
from planner.sensing.echo import SensorModel
from planner.sensing.trilateration import TrilaterationReason
from planner.smoothing import SmoothingMethod, options_of, register
from planner.viz.plotting import draw_side, draw_top

__all__ = ["ControlStatus", "FreezeReason", "HasCoalGeometry", "IKReason", "MovingObstacle", "Obstacle",
           "ParametricPath", "SUPPORTED_GEOMETRIES", "SensorModel", "SmoothingMethod", "TaskPath",
           "TrilaterationReason", "WaypointStatus", "draw_side", "draw_top", "options_of", "register"]
