"""The one sensing pipeline: readings -> observations -> sensed model and critical points.

Every user of the sensors goes through :class:`SensingPipeline`: the
quasi-static planner (:class:`planner.planning.path_planner.PathPlanner`), the reactive
controller (:class:`planner.planning.controller.Controller`) and the board reader
(``planner sense``). One sensing step is

1. *observe*: each :class:`~planner.sensing.readings.TripletReading` (echo
   times, us) is interpreted at the world placement its triplet had when it
   fired (:func:`~planner.sensing.readings.interpret`): ranges, the located
   point ``P`` (trilateration, paper eqs. 5-13, or the axis point of a
   saturated reading), proximity from every echo;
2. *sensed model* (:class:`~planner.sensing.model.SensedModel`): a sphere
   around every echo within ``model_range``;
3. *critical points* (:class:`~planner.sensing.memory.CriticalPointMemory`):
   one per sensed obstacle, at most ``max_critical`` (the nearest) used;
4. *danger*: a saturated triplet (a large surface facing it) closer than
   ``danger_distance`` (m) is reported: the caller freezes.

Nothing here knows the scene; only readings and placements come in.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from planner.sensing.echo import SensorModel
from planner.sensing.memory import ActivePoint, CriticalPointMemory
from planner.sensing.model import ModelUpdate, SensedModel, cap_sphere
from planner.sensing.readings import TripletObservation, TripletReading, TripletStatus, interpret
from planner.sensing.trilateration import check_resolution
from planner.core.errors import InvalidSetting, UnknownName


@dataclass(frozen=True)
class Perception:
    """What one sensing step amounts to.

    Attributes:
        observations: the step's interpreted readings.
        active: the critical points in use (at most ``max_critical``, the nearest), by cluster id.
        created, released: cluster ids whose critical point appeared / went at this step.
        n_saturated, n_partial: counts of saturated and partial readings.
        danger: why the arm must freeze (a saturated triplet closer than ``danger_distance``), or "".
        model: what the step did to the sensed model.
    """

    observations: tuple[TripletObservation, ...]
    active: tuple[ActivePoint, ...]
    created: tuple[int, ...] = ()
    released: tuple[int, ...] = ()
    n_saturated: int = 0
    n_partial: int = 0
    danger: str = ""
    model: ModelUpdate | None = None

    @property
    def critical_points(self) -> np.ndarray:
        """(k, 3) critical points in the world, m."""
        return np.array([a.critical_world for a in self.active]).reshape(len(self.active), 3)


def danger_reason(observation: TripletObservation, distance: float, known=None,
                  sensor: SensorModel | None = None) -> str:
    """Why ``observation`` is a danger: saturated (a large surface facing the triplet) and nearer than
    ``distance`` (m), and not explained by the known geometry; "" otherwise. The one test of the danger flag here
    and of the planner's and the controller's danger rule (:meth:`planner.planning.rules.Rules.danger`).

    With ``known`` (anything with ``point_clearance(points) -> (n,)``, m) and ``sensor``: a saturated reading
    whose every echo is explained by the known geometry (its cone cap's sphere reaches a known surface, the test
    by which the sensed model does not store an echo, :func:`explained`) is no danger: the surface is a declared
    one (the floor, a mapped obstacle), and the planner keeps its margin from it by its own constraint."""
    if observation.status is TripletStatus.SATURATED and observation.min_range < distance:
        if known is not None and sensor is not None and explained(observation, known, sensor):
            return ""
        return f"saturated triplet {observation.frame} at {observation.min_range:.3f} m"
    return ""


def explained(observation: TripletObservation, known, sensor: SensorModel) -> bool:
    """Is every echo of ``observation`` explained by the known geometry (:func:`planner.sensing.model.cap_sphere`'s
    sphere reaches a known surface: ``known.point_clearance(centre) <= radius``)? False without an echo."""
    caps = [cap_sphere(apex, observation.axis, r, sensor) for apex, r in zip(observation.apexes, observation.ranges)
            if r is not None]
    if not caps:
        return False
    centres = np.array([c for c, _ in caps])
    return bool(np.all(np.asarray(known.point_clearance(centres), float) <= np.array([rho for _, rho in caps])))


def location_uncertainty(sensor: SensorModel, create_below: float, spacing: float) -> float:
    """``u`` (m): 3-sigma lateral error of a point trilaterated at ``create_below`` with baseline ``2 spacing``,
    plus one tick: ``3 sqrt(2) sigma create_below / (2 d) + tick``."""
    return 3 * math.sqrt(2) * sensor.noise_std * create_below / (2 * spacing) + sensor.resolution


@dataclass
class SensingPipeline:
    """Readings -> observations -> sensed model + critical-point memory (module docstring).

    Attributes:
        sensor: the sensor model (interprets echo times): an :class:`~planner.sensing.echo.EchoSensorModel`
            or any :class:`~planner.sensing.echo.SensorModel`.
        spacings: triplet spacing ``d`` (m) of every triplet frame the readings may name.
        create_below, release_above: critical-point thresholds on ``|OP|``, m.
        cluster_radius: located points this close belong to one sensed obstacle, m.
        model_range: echoes farther than this are not stored in the model, m.
        danger_distance: a saturated triplet closer than this is a danger, m.
        max_critical: critical points used at once (the nearest).
        known: known geometry that explains echoes (the floor), or None.
        forget_after: a moving world: forget what was not re-sensed for this long, s (None: static world).
        saturation_tolerance: three ranges this close are a saturated reading, m (None: the sensor's
            :func:`~planner.sensing.readings.saturation_tolerance`, from its noise and tick).
        release: the critical points' release rule (:data:`planner.sensing.memory.RELEASE_RULES`): ``"past"``
            (the arm past the obstacle, the safe rule) or ``"paper"`` (the paper's: while a triplet looking
            along the motion senses it within ``release_above``, held while unseen).
    """

    sensor: SensorModel
    spacings: Mapping[str, float]
    create_below: float = 0.09
    release_above: float = 0.17
    cluster_radius: float = 0.12
    model_range: float = 0.25
    danger_distance: float = 0.06
    max_critical: int = 3
    known: object | None = None
    forget_after: float | None = None
    saturation_tolerance: float | None = None
    release: str = "past"
    model: SensedModel = field(init=False)
    memory: CriticalPointMemory = field(init=False)

    def __post_init__(self) -> None:
        if not self.spacings:
            raise InvalidSetting("SensingPipeline needs the spacing of at least one triplet frame")
        for f, d in self.spacings.items():
            if not (math.isfinite(d) and d > 0):
                raise InvalidSetting(f"the spacing of triplet {f!r} must be a positive length in m, got {d!r}")
        if not (math.isfinite(self.danger_distance) and self.danger_distance >= 0):
            raise InvalidSetting(f"danger_distance must be a length >= 0 in m, got {self.danger_distance!r}")
        if int(self.max_critical) != self.max_critical or self.max_critical < 0:
            raise InvalidSetting(f"max_critical must be an integer >= 0, got {self.max_critical!r}")
        if self.saturation_tolerance is not None:
            self.saturation_tolerance = check_resolution(self.saturation_tolerance, "saturation_tolerance")
        self.model = SensedModel(self.sensor, model_range=self.model_range, known=self.known,
                                 forget_after=self.forget_after)
        u = location_uncertainty(self.sensor, self.create_below, min(self.spacings.values()))
        self.memory = CriticalPointMemory(self.create_below, self.release_above, uncertainty=u,
                                          cluster_radius=self.cluster_radius, forget_after=self.forget_after,
                                          release=self.release)

    @classmethod
    def for_arm(cls, arm, settings, sensor: SensorModel, known=None, *, forget_after: float | None = None,
                **kw) -> SensingPipeline:
        """The pipeline of ``arm``'s triplets with a :class:`planner.planning.settings.PlannerSettings`."""
        if not arm.sensor_frames:
            raise InvalidSetting(f"{arm.name} has no triplet frames to sense with")
        return cls(sensor, {f: arm.sensor_frames[f].spacing for f in arm.sensor_frames},
                   create_below=settings.create_below, release_above=settings.release_above,
                   cluster_radius=settings.cluster_radius, model_range=settings.model_range,
                   danger_distance=settings.danger_distance, max_critical=settings.max_critical, known=known,
                   forget_after=forget_after, **kw)

    def observe(self, reading: TripletReading, placement: pin.SE3) -> TripletObservation:
        """Interpret one reading at the placement its triplet had when it fired."""
        if reading.frame not in self.spacings:
            raise UnknownName(f"no triplet frame {reading.frame!r} in this pipeline (has {sorted(self.spacings)})")
        return interpret(reading, placement, self.spacings[reading.frame], self.sensor,
                         tolerance=self.saturation_tolerance)

    def step(self, observations: Iterable[TripletObservation], *, chain_points: np.ndarray | None = None,
             q0: float = 0.0, link_radius: float = 0.0, approach_sign: float = 1.0,
             may_create: Callable[[str], bool] | None = None, t: float | None = None) -> Perception:
        """One sensing step: feed the model and the memory; report the critical points in use.

        Args:
            observations: the step's observations (:meth:`observe`).
            chain_points: (N+1, 3) chain points of the arm at the step, m (None: no arm, a bench triplet).
            q0: the arm's azimuth, rad; approach_sign: +1 when it increases along the path.
            link_radius: m.
            may_create: ``f(frame)``: may this triplet create a critical point (looks along the motion)?
                Default: every triplet.
            t: time of the step, s.
        """
        obs = tuple(observations)
        before = {c.id for c in self.memory.clusters if c.active is not None}
        upd = self.model.update(obs, chain_points, None if chain_points is None else q0, approach_sign, t=t)
        active = self.memory.update(obs, may_create or (lambda f: True), chain_points, q0, link_radius,
                                    approach_sign, t=t)
        after = {a.obstacle for a in active}
        if len(active) > self.max_critical:
            active = sorted(active, key=lambda a: a.distance)[: self.max_critical]
            active.sort(key=lambda a: a.obstacle)
        sat = [o for o in obs if o.status is TripletStatus.SATURATED]
        why = next((w for w in (danger_reason(o, self.danger_distance, self.known, self.sensor) for o in sat) if w), "")
        return Perception(obs, tuple(active), tuple(sorted(after - before)), tuple(sorted(before - after)),
                          len(sat), sum(o.status is TripletStatus.PARTIAL for o in obs), why, upd)

    def sense_arm(self, arm, q: np.ndarray, readings: Iterable[TripletReading], *, approach_sign: float = 1.0,
                  may_create: Callable[[str], bool] | None = None, t: float | None = None,
                  placements: Mapping[str, pin.SE3] | None = None,
                  chain_points: np.ndarray | None = None) -> Perception:
        """One step on an arm at ``q``: each reading interpreted at its frame's placement at ``q`` (or at
        ``placements[frame]``, the placement when it fired), then :meth:`step` (``chain_points``: the arm's at
        ``q``, (N+1, 3) m, when the caller has them already)."""
        readings = list(readings)
        given = dict(placements or {})
        missing = [r.frame for r in readings if r.frame not in given]
        given.update(arm.frame_placements(q, missing) if missing else {})
        obs = [self.observe(r, given[r.frame]) for r in readings]
        if chain_points is None:
            chain_points = arm.chain_points(q)
        return self.step(obs, chain_points=chain_points, q0=float(q[0]), link_radius=arm.link_radius,
                         approach_sign=approach_sign, may_create=may_create, t=t)

    def reset(self) -> None:
        """Forget everything sensed."""
        self.__post_init__()
