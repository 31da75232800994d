"""The one rule set of the offline planner and the controller: danger, who creates critical points, safe poses
and safe segments.

:class:`~planner.planning.path_planner.PathPlanner` and :class:`~planner.planning.controller.Controller` ask
the same :class:`Rules`, built from what they know and nothing else: the arm, the
:class:`~planner.planning.settings.PlannerSettings`, the known geometry; the sensed model comes with each
question (no world, no scene). Lengths in m, angles in rad.

* **Danger.** A triplet whose reading is saturated (a large surface facing it) and nearer than
  ``danger_distance`` (:func:`planner.sensing.pipeline.danger_reason`) freezes the arm, whichever way it
  looks, until its next reading says otherwise (:class:`DangerWatch`). A triplet looking back along the path
  counts too: the arm's links do not all move forward, and an obstacle may come after it.
* **Critical points.** Only a triplet looking along the motion (``left`` while the base angle increases,
  ``right`` while it decreases) may create a critical point, or feed one not yet in use
  (:meth:`Rules.may_create`); release is the memory's (``release_above``, and the arm past the obstacle).
* **Clearance of a pose** (:meth:`Rules.pose_clearance`): ``c_s`` to the sensed model (link capsules to
  spheres) and ``c_k`` to the known geometry (floor, base, mapped obstacles), apart.
* **Safe pose** (:meth:`Rules.safe_pose`): ``c_s >= margin - 1e-6`` and ``c_k >= margin - 1e-6 - 2 mm``
  (:data:`KNOWN_SLACK`: the NLPs keep the known geometry with smooth distances, which the exact check may
  find up to that much closer).
* **Safe segment** (:meth:`Rules.segment_clearance`, :meth:`Rules.segment_need`): every pose of a reconfiguration's
  motion keeps ``transit_margin`` from the sensed model and, apart, from the known geometry; a motion starting
  closer than that to one of them must never get closer to it than 0.1 mm less than at its start
  (:data:`CLOSER_SLACK`).
* **Safe step** (:meth:`Rules.step_need`): every pose of an ordinary step between two waypoints keeps what a
  safe pose keeps.
* **Continuously** (:meth:`Rules.safe_motion`): a motion is checked by conservative advancement
  (:func:`planner.model.sweep.sweep`) at :data:`SEGMENT_TOL` of link motion, so every pose of it, between the
  checked ones too, keeps its need less :data:`SEGMENT_TOL` (2 mm).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from planner.core.errors import InvalidSetting
from planner.model.known import KnownGeometry
from planner.model.sweep import Sweep, chain_levers, sweep
from planner.planning.settings import PlannerSettings
from planner.sensing.model import SensedModel
from planner.sensing.pipeline import danger_reason
from planner.sensing.readings import TripletObservation
from robots.arm import Arm

#: the known geometry may be this much closer than ``margin`` at a safe pose, m (the NLPs' smooth distances)
KNOWN_SLACK = 2e-3
#: rounding allowed at a safe pose, m
POSE_TOL = 1e-6
#: a motion starting closer than ``transit_margin`` may end this much closer than at its start, m
CLOSER_SLACK = 1e-4
#: the largest joint step between two checked poses of a segment, as a fraction of ``max_step``
SEGMENT_RESOLUTION = 0.25
#: the continuous check's resolution: the largest link motion (m) between two checked poses of a motion where
#: the clearance is within this of its need; every pose of a safe motion keeps its need less this
SEGMENT_TOL = 2e-3


@dataclass(frozen=True)
class PoseClearance:
    """Clearance of the arm at one pose, or the smallest along a motion (m).

    Attributes:
        sensed: to the sensed model (inf when it is empty).
        known: to the known geometry (inf without any).
    """

    sensed: float
    known: float

    @property
    def least(self) -> float:
        """The smaller of the two, m."""
        return min(self.sensed, self.known)

    def holds(self, need: PoseClearance) -> bool:
        """Each part at least ``need``'s."""
        return self.sensed >= need.sensed and self.known >= need.known


def segment_samples(travel: float, max_step: float, at_least: int = 2) -> int:
    """Poses to check along a motion whose joints travel at most ``travel`` rad: consecutive poses at most
    ``SEGMENT_RESOLUTION max_step`` (rad) apart in every joint, and no fewer than ``at_least``."""
    return max(int(at_least), int(math.ceil(travel / (SEGMENT_RESOLUTION * max_step))) + 1)


def linear_segment(qa: np.ndarray, qb: np.ndarray, max_step: float) -> np.ndarray:
    """The poses (n, nq) of the joint-space segment ``qa -> qb`` (rad), evenly spaced, both ends included, as many
    as :func:`segment_samples` asks for (the planner's reconfigurations, and the scorer's check of them)."""
    qa, qb = np.asarray(qa, float), np.asarray(qb, float)
    n = segment_samples(float(np.max(np.abs(qb - qa))), max_step)
    f = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - f) * qa + f * qb


class Rules:
    """The rule set of the module docstring for one arm, its settings and its known geometry."""

    def __init__(self, arm: Arm, settings: PlannerSettings, known: KnownGeometry, sensor=None):
        self.arm, self.settings, self.known, self.sensor = arm, settings, known, sensor
        self.levers = chain_levers(arm) if arm.is_planar_chain else None  # the checks need a planar chain

    # ------------------------------------------------------------------ danger
    def danger(self, observation: TripletObservation) -> str:
        """Why ``observation`` freezes the arm (a saturated reading nearer than ``danger_distance`` that the known
        geometry does not explain, given the sensor model), or ""."""
        return danger_reason(observation, self.settings.danger_distance, self.known, self.sensor)

    # ------------------------------------------------------------------ critical points
    def may_create(self, frame: str, approach_sign: float) -> bool:
        """May triplet ``frame`` create a critical point? It looks along the motion: ``left`` for
        ``approach_sign > 0`` (the base angle increases along the path), ``right`` otherwise."""
        return self.arm.sensor_frames[frame].direction == ("left" if approach_sign > 0 else "right")

    def creator(self, approach_sign: float) -> Callable[[str], bool]:
        """:meth:`may_create` for one direction of motion, as the pipeline takes it (``f(frame) -> bool``)."""
        return lambda frame: self.may_create(frame, approach_sign)

    # ------------------------------------------------------------------ poses
    def pose_clearance(self, q: np.ndarray, model: SensedModel) -> PoseClearance:
        """Clearance (m) of the arm at ``q`` (rad) to ``model`` and to the known geometry."""
        arm = self.arm
        pts = arm.chain_points(q)
        return PoseClearance(model.clearance(pts, arm.link_radius),
                             self.known.min_clearance(pts, arm.link_radius, arm.shoulder_height))

    def known_clearance(self, q: np.ndarray) -> float:
        """Clearance (m) of the arm at ``q`` (rad) to the known geometry alone."""
        arm = self.arm
        return self.known.min_clearance(arm.chain_points(q), arm.link_radius, arm.shoulder_height)

    def safe_pose(self, q: np.ndarray, model: SensedModel) -> bool:
        """Every link keeps ``margin`` from the sensed model and (less :data:`KNOWN_SLACK`) from the known
        geometry, within :data:`POSE_TOL`."""
        m = self.settings.margin - POSE_TOL
        c = self.pose_clearance(q, model)
        return c.sensed >= m and c.known >= m - KNOWN_SLACK

    # ------------------------------------------------------------------ segments
    def segment_clearance(self, poses: Iterable[np.ndarray], model: SensedModel) -> PoseClearance:
        """The smallest :meth:`pose_clearance` (m) over the sampled poses of a motion, each part apart."""
        sensed = known = math.inf
        for q in poses:
            c = self.pose_clearance(q, model)
            sensed, known = min(sensed, c.sensed), min(known, c.known)
        return PoseClearance(sensed, known)

    def segment_need(self, start: np.ndarray, model: SensedModel) -> PoseClearance:
        """What a motion from ``start`` (rad) must keep (m) from the sensed model and, apart, the known geometry:
        ``transit_margin``, or, starting closer than that, no less than now less :data:`CLOSER_SLACK`."""
        return self.need_from(self.pose_clearance(start, model))

    def need_from(self, c: PoseClearance) -> PoseClearance:
        """:meth:`segment_need` of a motion whose start has the clearance ``c`` (m)."""
        tm = self.settings.transit_margin
        return PoseClearance(*(tm if x >= tm else x - CLOSER_SLACK for x in (c.sensed, c.known)))

    def safe_segment(self, poses: Iterable[np.ndarray], start: np.ndarray, model: SensedModel) -> bool:
        """Every sampled pose of the motion from ``start`` keeps :meth:`segment_need`."""
        return self.segment_clearance(poses, model).holds(self.segment_need(start, model))

    def step_need(self) -> PoseClearance:
        """What an ordinary step between two safe waypoints keeps (m): what :meth:`safe_pose` asks."""
        m = self.settings.margin - POSE_TOL
        return PoseClearance(m, m - KNOWN_SLACK)

    def safe_motion(self, qa: np.ndarray, qb: np.ndarray, model: SensedModel,
                    need: PoseClearance) -> tuple[Sweep, PoseClearance]:
        """The straight joint-space motion ``qa -> qb`` (rad) checked continuously against ``need`` (module
        docstring): the sweep (``holds`` when every pose of the motion keeps each part of ``need`` less
        :data:`SEGMENT_TOL`; its excess is the smaller of the two parts' clearance less their need, m) and the
        smallest clearance of each part at the checked poses (m)."""
        if self.levers is None:
            raise InvalidSetting("a motion is checked on a planar N-link chain only")
        least = [math.inf, math.inf]
        sw = sweep(self.excess(model, need, least), qa, qb, self.levers, resolution=SEGMENT_TOL)
        return sw, PoseClearance(*least)

    def excess(self, model: SensedModel, need: PoseClearance, least: list | None = None):
        """``q -> `` the smaller of the two parts' clearance (:meth:`pose_clearance`) less its ``need`` (m), the
        excess the continuous check and the recovery's search keep >= 0; with ``least`` (two numbers), the
        smallest clearance of each part seen is kept in it."""
        arm, known = self.arm, self.known

        def excess(q) -> float:
            pts = arm.chain_points(q)
            cs = model.clearance(pts, arm.link_radius)
            ck = known.min_clearance(pts, arm.link_radius, arm.shoulder_height)
            if least is not None:
                least[0], least[1] = min(least[0], cs), min(least[1], ck)
            return min(cs - need.sensed, ck - need.known)

        return excess


class DangerWatch:
    """The danger rule over time: a triplet freezes the arm from a dangerous reading (:meth:`Rules.danger`)
    until its next reading is not. The offline planner reads every triplet at every step; the controller's
    readings come in one triplet at a time."""

    def __init__(self, rules: Rules):
        self.rules = rules
        self._frames: dict[str, str] = {}
        self.reason = ""

    def update(self, observations: Iterable[TripletObservation]) -> str:
        """Take one step's observations; the reason to freeze ("" when none): the first dangerous observation of
        the step, else the oldest triplet still in danger."""
        fresh = ""
        for o in observations:
            why = self.rules.danger(o)
            if why:
                self._frames[o.frame] = why
                fresh = fresh or why
            else:
                self._frames.pop(o.frame, None)
        self.reason = fresh or next(iter(self._frames.values()), "")
        return self.reason

    def reset(self) -> None:
        self._frames.clear()
        self.reason = ""

    def __bool__(self) -> bool:
        return bool(self._frames)
