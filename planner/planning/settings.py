"""What the planner and the controller are told besides their readings: settings, modes, limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from planner.core.enums import StrEnum

import numpy as np

from robots.arm import Arm
from planner.core.errors import InvalidSetting

class Mode(StrEnum):
    """The IK problem the planner solves at a waypoint (:mod:`planner.planning.path_planner`, step 4).

    Each member equals its string value, so ``"paper"`` and ``Mode.PAPER`` are interchangeable.
    """

    #: no sensing: the free parabola (degree 2) everywhere
    FREE = "free"
    #: the paper's method: the curve through every critical point, degree ``2 + k``
    PAPER = "paper"
    #: the curve through the critical points plus one coefficient, every link ``margin`` from the sensed
    #: model and the known geometry, within the continuity bound
    CLEARANCE = "clearance"
    #: as ``clearance``, but the curve need not pass through the critical points
    RELAXED = "relaxed"


MODES = tuple(Mode)

#: the mode of :func:`planner.runs.offline.plan`, :class:`planner.planning.path_planner.PathPlanner` and
#: :class:`planner.planning.controller.Controller` when none is given: the one that keeps clearance
DEFAULT_MODE = Mode.CLEARANCE


def check_mode(mode: Mode | str) -> Mode:
    """``mode`` as a :class:`Mode`; :class:`~planner.core.errors.InvalidSetting` naming the modes otherwise."""
    try:
        return Mode(mode)
    except ValueError:
        raise InvalidSetting(f"mode must be one of {', '.join(MODES)}, got {mode!r}") from None


#: nominal execution speed of the comparison and of the continuity bound: s per degree of base angle
SECONDS_PER_DEGREE = 0.05


@dataclass(frozen=True)
class PlannerSettings:
    """What the planner is told besides its readings. Lengths in m, angles in rad, times in s.

    Attributes:
        create_below, release_above: critical-point thresholds on ``|OP|``.
        margin: minimum link clearance to sensed spheres and known geometry (clearance modes).
        nlp_buffer: added to ``margin`` inside the NLP so the checked clearance meets ``margin``.
        danger_distance: a saturated triplet closer than this freezes the arm.
        model_range: echoes farther than this are not stored in the sensed model.
        n_slots: sensed spheres imposed in the NLP at once (the nearest to the arm).
        max_critical: critical points used by the polynomial at once (the nearest).
        cluster_radius: located points this close belong to one sensed obstacle.
        seconds_per_degree: nominal execution speed (sets ``max_step``).
        transit_margin: clearance a reconfiguration's joint-space segment must keep from the sensed model
            and the known geometry (its end points keep ``margin``).
        max_sweep: the farthest any point of the arm may move between two sensing steps: the reach times
            the base-angle step. The default layout sees an obstacle 1.7 cm wide from 10 cm on, so a step
            must stay below that range less the margin (0.07 m); a coarser path is refused.
        search_solves: the most IK solves one reconfiguration search may spend (its own bound is 30: five
            starts, two problems, three model refreshes each, so the default never cuts it short).
        search_seconds: the most wall time one reconfiguration search may spend, s (None: no time limit; a
            time limit makes a plan depend on the machine's speed, so the offline planner has none by
            default).
        recovery_seconds: the global recovery (:mod:`planner.planning.recovery`, clearance modes): when a
            waypoint freezes, an OMPL search of at most this many seconds for a joint-space motion to a safe
            configuration of the family ahead (None, the default: no recovery, the method's own search only).
        recovery_planner: the OMPL planner of the recovery (:data:`planner.planning.recovery.PLANNERS`).
    """

    create_below: float = 0.09
    release_above: float = 0.17
    margin: float = 0.03
    nlp_buffer: float = 2e-3
    danger_distance: float = 0.06
    model_range: float = 0.25
    n_slots: int = 8
    max_critical: int = 3
    cluster_radius: float = 0.12
    seconds_per_degree: float = SECONDS_PER_DEGREE
    transit_margin: float = 0.015
    max_sweep: float = 0.07
    search_solves: int = 30
    search_seconds: float | None = None
    recovery_seconds: float | None = None
    recovery_planner: str = "rrtconnect"

    def __post_init__(self):
        for name in ("create_below", "release_above", "margin", "danger_distance", "model_range",
                     "cluster_radius", "seconds_per_degree", "transit_margin", "max_sweep"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InvalidSetting(f"PlannerSettings.{name} must be a positive finite number, got {v!r}")
        if self.release_above < self.create_below:
            raise InvalidSetting("PlannerSettings.release_above must be >= create_below")
        if self.transit_margin > self.margin:
            raise InvalidSetting("PlannerSettings.transit_margin must be <= margin")
        if self.n_slots < 1 or self.max_critical < 0:
            raise InvalidSetting("PlannerSettings needs n_slots >= 1 and max_critical >= 0")
        if not (isinstance(self.search_solves, int) and self.search_solves >= 1):
            raise InvalidSetting(f"PlannerSettings.search_solves must be an integer >= 1, got {self.search_solves!r}")
        if self.search_seconds is not None and not (isinstance(self.search_seconds, (int, float))
                                                    and math.isfinite(self.search_seconds) and self.search_seconds > 0):
            raise InvalidSetting(f"PlannerSettings.search_seconds must be a positive number of seconds or None, "
                                 f"got {self.search_seconds!r}")
        if self.recovery_seconds is not None and not (isinstance(self.recovery_seconds, (int, float))
                                                      and math.isfinite(self.recovery_seconds)
                                                      and self.recovery_seconds > 0):
            raise InvalidSetting(f"PlannerSettings.recovery_seconds must be a positive number of seconds or None, "
                                 f"got {self.recovery_seconds!r}")
        if self.recovery_planner not in ("rrtconnect", "rrtstar"):
            raise InvalidSetting(f"PlannerSettings.recovery_planner must be 'rrtconnect' or 'rrtstar', "
                                 f"got {self.recovery_planner!r}")


def nominal_dt(path, n_waypoints: int, seconds_per_degree: float = SECONDS_PER_DEGREE) -> float:
    """Nominal time between waypoints, s: ``seconds_per_degree`` times the base-angle step in degrees."""
    span_deg = abs(np.rad2deg(path.stop - path.start))
    return float(seconds_per_degree * span_deg / (n_waypoints - 1))


@dataclass(frozen=True)
class ControlLimits:
    """Joint limits the commanded motion keeps: velocity (rad/s), acceleration (rad/s^2), jerk (rad/s^3)."""

    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray

    @classmethod
    def of(cls, arm: Arm, scale: float = 1.0) -> ControlLimits:
        """The arm's own limits, times ``scale`` (0 < scale <= 1)."""
        if not (0 < scale <= 1):
            raise InvalidSetting(f"scale must be in (0, 1], got {scale!r}")
        lim = arm.limits
        return cls(np.asarray(lim.velocity, float) * scale, np.asarray(lim.acceleration, float) * scale,
                   np.asarray(lim.jerk, float) * scale)

    def __post_init__(self):
        for name in ("velocity", "acceleration", "jerk"):
            v = np.asarray(getattr(self, name), float)
            if v.ndim != 1 or not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise InvalidSetting(f"ControlLimits.{name} must be positive finite numbers, got {v!r}")

    def stopping(self, v: np.ndarray | float) -> tuple[float, np.ndarray]:
        """Time (s) and joint angles (rad) to brake from speed ``|v|`` per joint with a jerk-limited ramp:
        ``t = v / a + a / j`` and ``theta = v^2 / (2 a) + v a / (2 j)`` (an upper bound)."""
        v = np.abs(np.broadcast_to(np.asarray(v, float), self.velocity.shape))
        a, j = self.acceleration, self.jerk
        t = v / a + a / j
        return float(np.max(t)), v * v / (2 * a) + v * a / (2 * j)


#: where the controller's planning may run (:attr:`ControlSettings.worker`)
WORKERS = ("inline", "thread", "process")


@dataclass(frozen=True)
class ControlSettings:
    """Timing and supervision of the controller (s, rad).

    Attributes:
        period: the control period.
        ik_period: how often the IK is solved (and Ruckig re-targeted).
        path_rate: nominal rate of the path parameter, rad/s (None: one degree per ``seconds_per_degree``).
        forget_after: the sensed model forgets what was not re-sensed for this long (a moving world).
        keep_near_for: a sphere within the model range of the arm is kept this much longer (it may be an obstacle
            in a blind spot of the cones beside a link, and the arm may move there); kept for good, it froze the
            arm for good once a wall was taken away.
        slow_error, stop_error: the path slows from ``slow_error`` of IK-target error and stops at ``stop_error``.
        resume_after: hazard-free time before the path resumes.
        resume_ramp: time over which the path rate ramps back up.
        rest_speed: below this joint speed (every joint) the arm is at rest.
        n_check: poses of a new trajectory checked against the sensed model.
        done_error: the end is reached within this error.
        obstacle_speed: the fastest obstacle the controller is declared for, m/s: every sensed sphere grows at
            this rate from the time of its echo (plus one worst-case sensing cycle), so the margin holds against
            where an obstacle that fast can have got to (0: a static world).
        max_point_speed: no point of the arm is commanded faster than this, m/s (transitions, evasions and the
            way back to the path included); the reaction budget counts on it.
        separation_reaction: speed and separation near the sensed model, s (None: off). A motion along the path
            (or of a global recovery) keeps every chain point's and link midpoint's speed toward each sensed
            sphere's centre at or below ``v(c) = max(0, (c - obstacle_speed T) / (separation_reaction + T_stop /
            2))`` m/s, ``c`` its clearance to that sphere (m), ``T = separation_reaction + T_stop`` and ``T_stop``
            the jerk-limited braking time from the motion's fastest joint speed (:meth:`ControlLimits.stopping`):
            reacting within ``separation_reaction`` and braking then (a point's braking distance at most its speed
            times ``T_stop / 2``), it stops short of the sphere even if the obstacle comes on at the declared speed
            meanwhile, and short of what lies beyond the sphere and is not sensed yet (a cone sees a surface only
            where it looks). Moving along or away from a sphere is not limited; evasions are not limited. No
            trajectory keeps the bound (at 2 % of the velocity limits): the motion is not clear (an evasion
            instead). 0.03 s: the three periods the fast loop's reaction horizon adds
            (:data:`planner.planning.horizon.EXTRA_PERIODS`). Traced on the chasing sphere of
            ``experiments/moving_obstacles.py`` (N = 8, seed 12, wall clock): without it the arm went at the
            sphere along the path, braked when the sphere's near side was sensed, and hit it in 4 of 9 runs.
        watchdog_cycles: a triplet not heard (no admitted reading) for this many of the board's worst-case cycles
            (:class:`planner.sensing.watchdog.TripletWatchdog`; about 0.15 s each) is *silent*: the arm brakes and
            holds until it is heard again (None: no watchdog).
        max_gap_periods: a step more than this many control periods after the previous one is a *gap*: the
            controller brakes from its last command, starting at the measured configuration, and re-plans from
            there (5: one IK period of the default settings).
        tracking_tolerance: ``|q_measured - q_commanded|_inf`` above this (rad) re-initialises the followed
            trajectory at the measured configuration (velocity and acceleration kept: the commanded ones are the
            best estimate) and re-plans; ``tracking_resyncs`` such re-initialisations within ``tracking_window``
            seconds mean the arm does not follow: it brakes and holds (reason ``tracking_lost``) until the error
            has stayed below the tolerance for ``resume_after``. 0.01 rad moves a point 1 m out by 1 cm: below
            the transit margin.
        planning_share: the share of a request's deadline (one IK period from the request to when its answer is
            due) the planner worker may spend on it (:meth:`planner.planning.path_planner.PathPlanner.time_limit`:
            no IPOPT, the reconfiguration search cut there and resumed at the next request), the rest left for
            the evasion, the answer's way back and the fast loop's poll (one period); a request the step waits
            for (lock-step) has no limit. 0.6 of 50 ms: 30 ms.
        adoption_budget: on the real clock, a step that has run this long (s) when it looks for the planner's
            answers leaves those the next step can still adopt (due after that step's command takes effect) to
            a later step (a trajectory is spliced in at its answer's due time, one IK period after its request,
            whenever it is adopted), so that an adoption's Ruckig rebuild and check do not add to the sensing of
            many readings in the slowest steps (``ControlStats.deferred`` counts them); 0 defers every such
            answer to its last step, ``inf`` none. 1 ms: a step with the usual three to eight readings has run
            0.4-1.6 ms by then
            (``benchmarks/control_cycle.py``, N = 16, 2-core machine).
        worker: where the planning (IK, fallbacks, reconfiguration and evasion searches) runs when a step does
            not wait for it (:mod:`planner.planning.executors`): ``"inline"`` (inside the step that asks, as if
            every step waited), ``"thread"`` (a daemon thread sharing the interpreter lock with the fast loop) or
            ``"process"`` (a forked daemon process). Default ``"process"``: it holds the fast step's latency
            better. Measured with ``nice -n 10 python benchmarks/control_cycle.py --seconds 6 --warmup 2`` on the
            2-core machine under load (load average 4.8 rising to 7.6, other jobs running), fast step p99.9 / max
            in ms, thread vs process: N=4 17.6 / 18.3 vs 15.5 / 18.1; N=16 30.8 / 44.4 vs 17.3 / 19.3; N=64
            49.9 / 73.7 vs 18.7 / 20.9 (the thread's planner competes for the interpreter lock; N=128: 82.7 / 88.6
            vs 268 / 363, both far off).
    """

    period: float = 0.01
    ik_period: float = 0.05
    path_rate: float | None = None
    forget_after: float = 0.5
    slow_error: float = 0.05
    stop_error: float = 0.15
    resume_after: float = 0.3
    resume_ramp: float = 0.5
    rest_speed: float = 1e-3
    n_check: int = 12
    done_error: float = 1e-3
    obstacle_speed: float = 0.1
    max_point_speed: float = 0.35
    separation_reaction: float | None = 0.03
    keep_near_for: float = 1.0
    watchdog_cycles: float | None = 3.0
    max_gap_periods: float = 5.0
    tracking_tolerance: float = 0.01
    tracking_resyncs: int = 3
    tracking_window: float = 1.0
    planning_share: float = 0.6
    adoption_budget: float = 1e-3
    worker: str = "process"

    def __post_init__(self):
        if self.worker not in WORKERS:
            raise InvalidSetting(f"ControlSettings.worker must be one of {', '.join(WORKERS)}, got {self.worker!r}")
        for name in ("period", "ik_period", "forget_after", "slow_error", "stop_error", "resume_ramp",
                     "rest_speed", "done_error", "max_point_speed", "keep_near_for", "max_gap_periods",
                     "tracking_tolerance", "tracking_window"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InvalidSetting(f"ControlSettings.{name} must be a positive finite number, got {v!r}")
        if self.watchdog_cycles is not None and not (isinstance(self.watchdog_cycles, (int, float))
                                                     and math.isfinite(self.watchdog_cycles)
                                                     and self.watchdog_cycles > 0):
            raise InvalidSetting(f"ControlSettings.watchdog_cycles must be a positive number or None, got "
                                 f"{self.watchdog_cycles!r}")
        if int(self.tracking_resyncs) != self.tracking_resyncs or self.tracking_resyncs < 1:
            raise InvalidSetting("ControlSettings.tracking_resyncs must be an integer >= 1")
        if self.path_rate is not None and not (math.isfinite(self.path_rate) and self.path_rate > 0):
            raise InvalidSetting(f"ControlSettings.path_rate must be positive (rad/s) or None, got {self.path_rate!r}")
        if self.separation_reaction is not None and not (
                isinstance(self.separation_reaction, (int, float)) and not isinstance(self.separation_reaction, bool)
                and math.isfinite(self.separation_reaction) and self.separation_reaction >= 0):
            raise InvalidSetting(f"ControlSettings.separation_reaction must be a number of seconds >= 0 or None, "
                                 f"got {self.separation_reaction!r}")
        if not (math.isfinite(self.obstacle_speed) and self.obstacle_speed >= 0):
            raise InvalidSetting(f"ControlSettings.obstacle_speed must be >= 0 m/s, got {self.obstacle_speed!r}")
        if not (math.isfinite(self.resume_after) and self.resume_after >= 0):
            raise InvalidSetting("ControlSettings.resume_after must be >= 0 s")
        if self.stop_error <= self.slow_error:
            raise InvalidSetting("ControlSettings.stop_error must be > slow_error")
        if self.ik_period < self.period:
            raise InvalidSetting("ControlSettings.ik_period must be >= period")
        if not (isinstance(self.adoption_budget, (int, float)) and not isinstance(self.adoption_budget, bool)
                and self.adoption_budget >= 0 and not math.isnan(self.adoption_budget)):
            raise InvalidSetting(f"ControlSettings.adoption_budget must be a number of seconds >= 0 (inf: never "
                                 f"defer), got {self.adoption_budget!r}")
        if not (isinstance(self.planning_share, (int, float)) and 0 < self.planning_share <= 1):
            raise InvalidSetting(f"ControlSettings.planning_share must be in (0, 1], got {self.planning_share!r}")
        if int(self.n_check) != self.n_check or self.n_check < 2:
            raise InvalidSetting("ControlSettings.n_check must be an integer >= 2")
