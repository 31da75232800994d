"""Statuses and reasons: what became of a waypoint or a control step, and why.
"""

from __future__ import annotations

from planner.core.enums import StrEnum
from planner.core.errors import InvalidSetting


class WaypointStatus(StrEnum):
    """What became of a waypoint (module docstring, step 6); each member equals its string value."""

    #: reached, every constraint the planner knows of holds
    OK = "ok"
    #: the arm holds its last safe configuration
    FROZEN = "frozen"
    #: no safe configuration yet (the configuration is NaN)
    FAILED = "failed"
    #: moving along the global recovery's joint-space motion, the tip off the path
    RECOVERING = "recovering"


STATUSES = tuple(WaypointStatus)


class FreezeReason(StrEnum):
    """Why a waypoint is not ``ok``: the kind of :attr:`PlannedPath.reasons` (``""`` when it is ``ok``)."""

    NONE = ""
    #: a saturated triplet closer than ``danger_distance`` (a large surface facing it)
    DANGER = "danger"
    #: the IK of the free or paper curve failed (``free``/``paper`` modes)
    IK_FAILED = "ik_failed"
    #: the paper curve crosses the known geometry, floor or base (``paper`` mode)
    CROSSES_KNOWN_GEOMETRY = "crosses_known_geometry"
    #: frozen, between two retries of the reconfiguration search (``retry_every`` of :class:`PathPlanner`)
    WAITING_TO_RETRY = "waiting_to_retry"
    #: no IK answer keeps the margin from the sensed model and the known geometry
    NO_SAFE_IK = "no_safe_ik"
    #: safe answers exist, but no reconfiguration to any of them keeps ``transit_margin`` on the way
    NO_CLEAR_RECONFIGURATION = "no_clear_reconfiguration"
    #: the safe IK answer's step from the held configuration comes closer than the margin between the two
    #: waypoints (checked continuously, :meth:`~planner.planning.rules.Rules.safe_motion`), and no
    #: reconfiguration was found
    STEP_NOT_CLEAR = "step_not_clear"
    #: moving along the global recovery's motion to a waypoint ahead (status ``recovering``)
    RECOVERING = "recovering"
    #: the freeze's own reason, and the global recovery found no motion within its time (the message says both)
    NO_RECOVERY = "no_recovery"
    #: no safe start configuration (status ``failed``)
    NO_SAFE_START = "no_safe_start"
    #: the reconfiguration search ran out of its budget (``PlannerSettings.search_solves``/``search_seconds``)
    #: before it found a clear reconfiguration
    SEARCH_BUDGET = "search_budget"
    #: the controller: triplets not heard within their watchdog's timeout (their cones are unknown)
    SILENT_TRIPLETS = "silent_triplets"
    #: the controller: a gap between two steps longer than ``ControlSettings.max_gap_periods`` periods
    STEP_GAP = "step_gap"
    #: the controller: the measured configuration kept leaving the commanded one (``tracking_tolerance``)
    TRACKING_LOST = "tracking_lost"


class Reason(str):
    """A reason message (a plain ``str``, for people) that carries its :class:`FreezeReason` as ``code``."""

    code: FreezeReason

    def __new__(cls, code: FreezeReason | str, message: str) -> Reason:
        self = super().__new__(cls, message)
        self.code = FreezeReason(code)
        return self

    def __reduce__(self):
        return (Reason, (self.code, str(self)))

    def __repr__(self) -> str:
        return f"Reason({self.code.name}, {str(self)!r})"


def reason_code(reason: str) -> FreezeReason:
    """The :class:`FreezeReason` of a reason message (``NONE`` for ``""``; a :class:`Reason` carries its own)."""
    code = getattr(reason, "code", None)
    if code is not None:
        return code
    if not reason:
        return FreezeReason.NONE
    raise InvalidSetting(f"no reason code for the plain string {reason!r}")


class ControlStatus(StrEnum):
    """The controller's state in a :class:`Command` (module docstring); each member equals its string value."""

    #: following the path, nothing sensed near
    MOVING = "moving"
    #: following the path (or evading) with critical points or sensed spheres near
    AVOIDING = "avoiding"
    #: braking to a stop within the limits
    FREEZING = "freezing"
    #: holding, at rest
    FROZEN = "frozen"
    #: hazard-free again, the path ramping back up
    RESUMING = "resuming"
    #: at the end of the path, at rest
    DONE = "done"


CONTROL_STATUSES = tuple(ControlStatus)
