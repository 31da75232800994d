"""An HC-SR04-class ultrasonic echo sensor and the paper's sensor triplet.

**Sensor.** A sensor at apex ``s`` looking along the unit axis ``u`` hears
the first echo from the nearest obstacle surface inside its *effectual cone*
``K = {x : angle(x - s, u) <= alpha}``, ``alpha = 7.5 deg`` (a 15 degree
effectual angle). Its range is

    r* = min { |x - s| : x in K, x in obstacle }          [m]

The echo pulse is ``t = 2 r* / c`` with the speed of sound
``c = 331.3 + 0.606 T`` (m/s, ``T`` in deg C; the one conversion is
:mod:`planner.sensing.sound`). The model adds Gaussian noise
of standard deviation ``noise_std`` (m, converted to time) and quantises
``t`` as the Uno measures it: the difference of two ``micros()`` readings,
each a multiple of 4 us, with the pulse starting at a random phase of the
4 us tick (so the quantisation error is in (-4, 4) us and has zero mean).
Beyond the 4 m span, with nothing in the cone, or past the firmware's
30 ms echo timeout, the sensor *times out*.

**Exact nearest surface inside the cone** (for convex obstacles: spheres,
vertical columns, boxes, walls). Let ``x0`` be the point of the obstacle
nearest to ``s``. If ``x0`` lies in ``K``, then ``r* = |x0 - s|``. Otherwise
the minimiser of the convex function ``|x - s|`` over the convex set
``K n O`` cannot lie in the interior of ``K`` (there it would be a local,
hence global, minimiser over ``O``, i.e. ``x0``), so it lies on the cone's
boundary: ``r*`` is the smallest ray-entry distance over the boundary rays
``v(phi) = cos(alpha) u + sin(alpha) (cos(phi) e1 + sin(phi) e2)``. The
model samples ``phi`` on a fan of rays, then refines every sampled local
minimum with a bounded Brent search (to 1e-12 rad). Ray entry distances
and nearest points are analytic per coal primitive (``Sphere``, ``Cylinder``,
``Box``, ``Halfspace``, ``Capsule``) in the primitive's own frame, and the whole
computation is one compiled call (:mod:`planner.sensing.cone_kernel`). A nearest
point beyond the span is reported as none; coal does the broad phase
(``coal.collide`` of the obstacle with a ``coal.Cone`` as long as the span, which
contains the sensor's whole spherical sector). The test suite checks this against
brute-force sampling of the obstacle surfaces.

**Obstacles.** Anything with ``coal_geometry() -> (coal.CollisionGeometry,
pin.SE3)`` (:class:`HasCoalGeometry`: the planner's obstacle classes,
:class:`planner.model.obstacles.Obstacle`) whose geometry is one of
:data:`SUPPORTED_GEOMETRIES`, or such a pair directly.

**Sensor models.** The simulators and the sensing pipeline use a sensor
through :class:`SensorModel`; :class:`EchoSensorModel` is the HC-SR04 one.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import coal
import numpy as np
import pinocchio as pin

from planner.sensing import cone_kernel
from planner.sensing.protocol import ECHO_TIMEOUT_US, MICROS_TICK_US, EchoReading
from planner.sensing.trilateration import sensor_positions
from planner.core.validation import integer, non_negative_real, positive_real, real
from planner.model.obstacles import HasCoalGeometry
from planner.sensing.sound import check_temperature, echo_from_range, range_from_echo, speed_of_sound
from planner.core.errors import InvalidSetting, InvalidType

Obstacle = HasCoalGeometry | tuple  # (coal geometry, pin.SE3)


def _geometry(obstacle: Any) -> tuple[Any, pin.SE3]:
    if hasattr(obstacle, "coal_geometry"):
        geom, placement = obstacle.coal_geometry()
    else:
        geom, placement = obstacle
    if not isinstance(placement, pin.SE3):
        placement = pin.SE3(np.asarray(placement.getRotation()), np.asarray(placement.getTranslation()))
    return geom, placement


# ---------------------------------------------------------------------------
# the exact nearest surface inside the cone (planner.sensing.cone_kernel)
# ---------------------------------------------------------------------------


def primitive(geom: Any) -> tuple[int, np.ndarray]:
    """``(kind, prm)`` of a supported coal primitive for :mod:`planner.sensing.cone_kernel` (m)."""
    prm = np.zeros(4)
    if isinstance(geom, coal.Sphere):
        prm[0] = geom.radius
        return cone_kernel.SPHERE, prm
    if isinstance(geom, coal.Halfspace):
        prm[:3], prm[3] = np.asarray(geom.n, dtype=float), geom.d
        return cone_kernel.HALFSPACE, prm
    if isinstance(geom, coal.Box):
        prm[:3] = np.asarray(geom.halfSide, dtype=float)
        return cone_kernel.BOX, prm
    if isinstance(geom, coal.Cylinder):
        prm[0], prm[1] = geom.radius, geom.halfLength
        return cone_kernel.CYLINDER, prm
    if isinstance(geom, coal.Capsule):
        prm[0], prm[1] = geom.radius, geom.halfLength
        return cone_kernel.CAPSULE, prm
    raise InvalidType(f"echo model: unsupported coal geometry {type(geom).__name__} "
                      "(supported: Sphere, Cylinder, Box, Halfspace, Capsule)")


_COLLISION_REQUEST = coal.CollisionRequest()


def _cone_broad_phase(geom: Any, placement: pin.SE3, apex: np.ndarray, axis: np.ndarray, half_angle: float, length: float) -> bool:
    """coal: does the obstacle touch the cone of axial length ``length``? (It contains the spherical sector.)"""
    cone = _cone(length * math.tan(half_angle), length)  # apex at local +z, base at -z
    rot = _rotation_taking_minus_z(axis)
    m_cone = pin.SE3(rot, apex + 0.5 * length * axis)
    return coal.collide(cone, m_cone, geom, placement, _COLLISION_REQUEST, coal.CollisionResult()) > 0


@functools.lru_cache(maxsize=64)
def _cone(radius: float, length: float) -> "coal.Cone":
    """The broad phase's cone (coal shapes are immutable here: one per sensor model)."""
    return coal.Cone(radius, length)


def _rotation_taking_minus_z(b: np.ndarray) -> np.ndarray:
    """A rotation matrix taking ``a = (0, 0, -1)`` to the unit ``b``, in scalar arithmetic.

    With ``v = a x b = (b_y, -b_x, 0)`` and ``c = a . b = -b_z``, Rodrigues' formula
    ``R = I + [v]x + [v]x^2 / (1 + c)`` is ``c I + [v]x + v v^T / (1 + c)``.
    """
    bx, by, bz = float(b[0]), float(b[1]), float(b[2])
    n = math.sqrt(bx * bx + by * by + bz * bz)
    bx, by, bz = bx / n, by / n, bz / n
    c = -bz
    if c < -1.0 + 1e-12:  # b = +z: a half turn about x
        return np.diag([1.0, -1.0, -1.0])
    vx, vy = by, -bx
    k = 1.0 / (1.0 + c)
    return np.array([[c + vx * vx * k, vx * vy * k, vy],
                     [vx * vy * k, c + vy * vy * k, -vx],
                     [-vy, vx, c]])


def nearest_in_cone(
    obstacle: Any,
    apex: np.ndarray,
    axis: np.ndarray,
    half_angle: float,
    *,
    max_range: float = math.inf,
    n_fan: int = 180,
) -> float:
    """Distance from ``apex`` to the nearest point of ``obstacle`` inside the cone, m (inf if none).

    The cone has apex ``apex``, unit axis ``axis`` and half-angle
    ``half_angle`` (rad); see the module docstring for the method (computed by
    :func:`planner.sensing.cone_kernel.cone_range` on a fan of ``n_fan`` boundary rays). A nearest point
    farther than ``max_range`` is reported as inf: the sensor times out.
    """
    geom, placement = _geometry(obstacle)
    kind, prm = primitive(geom)
    apex = np.asarray(apex, dtype=float).reshape(3)
    axis = np.asarray(axis, dtype=float).reshape(3)
    axis = axis / np.linalg.norm(axis)
    if math.isfinite(max_range) and not _cone_broad_phase(geom, placement, apex, axis, half_angle, max_range):
        return math.inf  # nothing of the obstacle within the span inside the cone (it also spares the fan)
    rot_t = placement.rotation.T
    p = rot_t @ (apex - placement.translation)
    u = rot_t @ axis
    r = cone_kernel.cone_range(kind, prm, p, u, float(half_angle), int(n_fan))
    return r if r <= max_range else math.inf


def first_echo_range(
    obstacles: Iterable[Any],
    apex: np.ndarray,
    axis: np.ndarray,
    half_angle: float,
    *,
    max_range: float = math.inf,
) -> float:
    """Nearest obstacle surface inside the cone over all ``obstacles``, m (inf if none)."""
    best = math.inf
    for ob in obstacles:
        best = min(best, nearest_in_cone(ob, apex, axis, half_angle, max_range=max_range))
    return best


# ---------------------------------------------------------------------------
# the sensor and the triplet
# ---------------------------------------------------------------------------


@runtime_checkable
class SensorModel(Protocol):
    """What the simulators (:class:`planner.world.echoes.EchoSimulator`, :class:`planner.world.echoes.TimedEchoSimulator`)
    and the sensing pipeline (:class:`planner.sensing.pipeline.SensingPipeline`: interpretation,
    trilateration, the sensed model) use of a sensor. Lengths in m, angles in rad, times in us.

    * ``half_angle``: half of the cone's opening: the simulator hears the nearest surface inside the cone,
      the sensed model places its spheres on the cone's cap, the default layout spaces its triplets by it;
    * ``min_range``, ``max_range``: the span (trilateration refuses ranges outside it; the simulator skips
      obstacles beyond ``max_range``, and the sensed model treats a sensor with no echo as free up to it);
    * ``noise_std``, ``resolution``: the range noise (standard deviation) and one timer tick in m: the
      sensed model inflates every echo by ``3 noise_std + resolution``;
    * ``echo_time_us(true_range, rng)``: the echo time the board reports for the nearest surface at
      ``true_range`` (inf: none), 0 for no echo; noise-free when ``rng`` is None;
    * ``range_from_time(echo_us)``: the range of a reported echo time.
    """

    half_angle: float
    min_range: float
    max_range: float
    noise_std: float

    @property
    def resolution(self) -> float: ...

    def echo_time_us(self, true_range: float, rng: np.random.Generator | None = None) -> int: ...

    def range_from_time(self, echo_us: float) -> float: ...


@dataclass(frozen=True)
class EchoSensorModel:
    """Parameters of an HC-SR04-class sensor.

    Attributes:
        half_angle: half of the effectual angle, rad (7.5 deg).
        min_range, max_range: span, m (2 cm to 4 m).
        temperature_c: air temperature, deg C (sets the speed of sound).
        tick_us: resolution of the board's timer, us (``micros()``: 4 us).
        noise_std: standard deviation of the range noise, m.
        timeout_us: the firmware's echo timeout, us.
    """

    half_angle: float = math.radians(7.5)
    min_range: float = 0.02
    max_range: float = 4.0
    temperature_c: float = 20.0
    tick_us: float = float(MICROS_TICK_US)
    noise_std: float = 0.002
    timeout_us: int = ECHO_TIMEOUT_US

    def __post_init__(self) -> None:
        """Refuse impossible physics (:class:`~planner.core.validation.InvalidSetting`)."""
        real("half_angle", self.half_angle, unit="rad", above=0.0, maximum=math.pi / 2)
        non_negative_real("min_range", self.min_range, unit="m")
        max_range = positive_real("max_range", self.max_range, unit="m")
        if not max_range > self.min_range:
            raise InvalidSetting(f"max_range ({max_range:g} m) must be > min_range ({self.min_range:g} m)")
        check_temperature(self.temperature_c)
        positive_real("tick_us", self.tick_us, unit="us")
        non_negative_real("noise_std", self.noise_std, unit="m")
        integer("timeout_us", self.timeout_us, minimum=1)

    @property
    def speed_of_sound(self) -> float:
        return speed_of_sound(self.temperature_c)

    @property
    def resolution(self) -> float:
        """Range resolution of one timer tick, m: ``c tick / 2`` (0.69 mm at 20 C)."""
        return range_from_echo(self.tick_us, self.speed_of_sound)

    def echo_time_us(self, true_range: float, rng: np.random.Generator | None = None) -> int:
        """Echo time the board reports for a surface at ``true_range`` m, us; 0 means timeout.

        Noise-free when ``rng`` is None (and then rounded to the nearest tick).
        """
        if not math.isfinite(true_range) or true_range > self.max_range:
            return 0
        c = self.speed_of_sound
        t = echo_from_range(true_range, c)
        if rng is not None:
            t += rng.normal(0.0, echo_from_range(self.noise_std, c)) if self.noise_std > 0 else 0.0
            phase = rng.uniform(0.0, self.tick_us)
            ticks = math.floor((phase + max(t, 0.0)) / self.tick_us) - math.floor(phase / self.tick_us)
        else:
            ticks = round(t / self.tick_us)
        t_us = int(ticks * self.tick_us)
        if t_us <= 0 or t_us > self.timeout_us:
            return 0
        return t_us

    def range_from_time(self, echo_us: float) -> float:
        """``r = c t / 2``, m (:func:`~planner.sensing.sound.range_from_echo`)."""
        return range_from_echo(echo_us, self.speed_of_sound)


@dataclass(frozen=True)
class SensorTriplet:
    """Three sensors at A(0, d, -d), B(0, -d, -d), C(0, d, d) of a frame, looking along its +X.

    Attributes:
        spacing: the paper's ``d``, m.
        sensor: the sensor model shared by the three sensors.
        frame: name of the arm frame carrying the triplet (optional).
    """

    spacing: float = 0.02
    sensor: EchoSensorModel = field(default_factory=EchoSensorModel)
    frame: str | None = None

    @classmethod
    def from_arm(cls, arm: Any, frame: str, sensor: EchoSensorModel | None = None) -> SensorTriplet:
        """The triplet of ``arm.sensor_frames[frame]`` (its spacing)."""
        spec = arm.sensor_frames[frame]
        return cls(spacing=float(spec.spacing), sensor=sensor or EchoSensorModel(), frame=frame)

    @property
    def positions_local(self) -> np.ndarray:
        """Rows A, B, C in the triplet frame, m."""
        return sensor_positions(self.spacing)

    def positions_world(self, placement: pin.SE3) -> np.ndarray:
        return (placement.rotation @ self.positions_local.T).T + placement.translation

    def true_ranges(self, placement: pin.SE3, obstacles: Sequence[Any]) -> tuple[float, float, float]:
        """Exact first-echo distances of A, B, C, m (inf when nothing is in a cone)."""
        axis = placement.rotation[:, 0]
        return tuple(  # type: ignore[return-value]
            first_echo_range(obstacles, s, axis, self.sensor.half_angle, max_range=self.sensor.max_range)
            for s in self.positions_world(placement)
        )

    def measure(
        self, placement: pin.SE3, obstacles: Sequence[Any], rng: np.random.Generator | None = None
    ) -> EchoReading:
        """Fire A, B, C one after another (no cross-talk: each hears only its own echo): the frame a board
        would send (``seq = millis = 0``; its ranges at the sensor's temperature are
        ``reading.ranges(sensor.temperature_c)``)."""
        truth = self.true_ranges(placement, obstacles)
        return EchoReading.of_echo_times(tuple(self.sensor.echo_time_us(r, rng) for r in truth))  # type: ignore[arg-type]

    def measure_on_arm(
        self, arm: Any, q: np.ndarray, obstacles: Sequence[Any], rng: np.random.Generator | None = None
    ) -> EchoReading:
        if self.frame is None:
            raise InvalidSetting("this SensorTriplet has no frame; build it with SensorTriplet.from_arm")
        return self.measure(arm.frame_placement(q, self.frame), obstacles, rng)
