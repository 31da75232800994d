"""The HC-SR04 model: exact nearest surface inside the cone (vs brute force), timing, triplet."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
import pytest

import robots
from planner.core.errors import InvalidType
from planner.core.jit import COMPILED
from planner.sensing import cone_kernel as ck
from planner.sensing import echo
from planner.sensing.echo import EchoSensorModel, SensorTriplet, nearest_in_cone
from planner.sensing.protocol import EchoReading
from planner.sensing.sound import echo_from_range, range_from_echo, speed_of_sound
from planner.sensing.trilateration import sensor_positions

REPO = Path(__file__).resolve().parents[2]
ALPHA = math.radians(7.5)


def _in_cone(x, apex, axis, alpha=ALPHA):
    w = x - apex
    n = np.linalg.norm(w, axis=1)
    return (w @ axis) >= n * math.cos(alpha) - 1e-12


def _surface_samples(geom, M: pin.SE3, n: int, rng) -> np.ndarray:
    """Points on the surface of a coal primitive, world frame (independent of the model's code)."""
    if isinstance(geom, coal.Sphere):
        v = rng.normal(size=(n, 3))
        local = geom.radius * v / np.linalg.norm(v, axis=1, keepdims=True)
    elif isinstance(geom, coal.Box):
        h = np.asarray(geom.halfSide)
        local = rng.uniform(-h, h, size=(n, 3))
        face = rng.integers(0, 3, n)
        sign = rng.choice([-1.0, 1.0], n)
        local[np.arange(n), face] = sign * h[face]
    elif isinstance(geom, coal.Cylinder):
        r, hl = geom.radius, geom.halfLength
        phi = rng.uniform(0, 2 * np.pi, n)
        z = rng.uniform(-hl, hl, n)
        side = np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
        m = n // 3
        rr = r * np.sqrt(rng.uniform(0, 1, m))
        ph = rng.uniform(0, 2 * np.pi, m)
        caps = np.column_stack([rr * np.cos(ph), rr * np.sin(ph), rng.choice([-hl, hl], m)])
        local = np.vstack([side, caps])
    else:
        raise TypeError(geom)
    return local @ M.rotation.T + M.translation


def _look_at(apex, target, rng):
    """A unit axis from apex towards target, tilted by up to 12 degrees (so the nearest point is often outside the cone)."""
    u = target - apex
    u /= np.linalg.norm(u)
    tilt = rng.normal(size=3) * math.radians(6)
    axis = u + np.cross(tilt, u)
    return axis / np.linalg.norm(axis)


SHAPES = [
    ("sphere", coal.Sphere(0.08), pin.SE3(np.eye(3), np.array([0.6, 0.1, 0.2]))),
    ("box", coal.Box(0.3, 0.15, 0.2), pin.SE3(pin.rpy.rpyToMatrix(0.3, -0.2, 0.5), np.array([0.7, -0.1, 0.1]))),
    # a column hanging from a ceiling at z = 1.2 m down to z = 0.5 m
    ("column", coal.Cylinder(0.05, 0.7), pin.SE3(np.eye(3), np.array([0.6, 0.0, 0.85]))),
]


@pytest.mark.parametrize("name, geom, M", SHAPES, ids=[s[0] for s in SHAPES])
def test_nearest_in_cone_matches_brute_force(name, geom, M):
    rng = np.random.default_rng(7)
    pts = _surface_samples(geom, M, 400_000, rng)
    n_hit = 0
    for _ in range(12):
        apex = rng.uniform([-0.1, -0.3, 0.0], [0.2, 0.3, 0.8])
        axis = _look_at(apex, M.translation + rng.uniform(-0.1, 0.1, 3), rng)
        exact = nearest_in_cone((geom, M), apex, axis, ALPHA, max_range=4.0)
        inside = _in_cone(pts, apex, axis)
        if not inside.any():
            assert exact == math.inf or exact > 0
            continue
        brute = float(np.min(np.linalg.norm(pts[inside] - apex, axis=1)))
        n_hit += 1
        # the sampled minimum can only be farther than the exact one, by about the sample spacing
        assert exact <= brute + 1e-9, (name, exact, brute)
        assert brute - exact < 3e-3, (name, exact, brute)
    assert n_hit >= 6


def test_nearest_point_outside_the_cone_is_not_the_answer():
    """A sphere beside the axis: its nearest point overall is outside the cone; the echo comes from farther."""
    geom, M = coal.Sphere(0.1), pin.SE3(np.eye(3), np.array([1.0, 0.2, 0.0]))
    apex, axis = np.zeros(3), np.array([1.0, 0.0, 0.0])
    overall = np.linalg.norm(M.translation) - 0.1
    exact = nearest_in_cone((geom, M), apex, axis, ALPHA, max_range=4.0)
    assert math.isfinite(exact) and exact > overall + 0.005
    # brute force over cone directions with the sphere's own ray formula
    rng = np.random.default_rng(0)
    best = math.inf
    c = M.translation
    for v in _cone_directions(axis, 200_000, rng):
        b = v @ c
        disc = b * b - (c @ c - 0.01)
        if disc >= 0:
            best = min(best, b - math.sqrt(disc))
    assert exact <= best + 1e-9 and best - exact < 1e-3


def _cone_directions(axis, n, rng, alpha=ALPHA):
    """Directions filling the cone, with a quarter of them exactly on its boundary."""
    e1 = np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    th = alpha * np.sqrt(rng.uniform(0, 1, n))
    th[: n // 4] = alpha
    ph = rng.uniform(0, 2 * np.pi, n)
    return (np.cos(th)[:, None] * axis + np.sin(th)[:, None] * (np.cos(ph)[:, None] * e1 + np.sin(ph)[:, None] * e2))


@pytest.mark.parametrize("tilt_deg", [0.0, 5.0, 20.0, 60.0])
def test_wall_matches_brute_force(tilt_deg):
    """Halfspace (wall): exact range vs the minimum over sampled cone directions of the ray-plane distance."""
    t = math.radians(tilt_deg)
    normal = np.array([-math.cos(t), math.sin(t), 0.0])  # the wall faces the sensor
    wall = coal.Halfspace(normal, -1.5)  # {x : n.x <= -1.5}: the plane 1.5 m away along -n
    apex, axis = np.array([0.0, 0.1, 0.0]), np.array([1.0, 0.0, 0.0])
    exact = nearest_in_cone((wall, pin.SE3.Identity()), apex, axis, ALPHA, max_range=4.0)
    n = wall.n
    dist_plane = float(n @ apex - wall.d)
    brute = math.inf
    for v in _cone_directions(axis, 100_000, np.random.default_rng(1)):
        nv = n @ v
        if nv < 0:
            brute = min(brute, dist_plane / -nv)
    assert exact <= brute + 1e-9 and brute - exact < 1e-4
    if tilt_deg <= 7.5:
        assert exact == pytest.approx(dist_plane, abs=1e-12)  # the foot of the perpendicular is in the cone


def test_inside_and_nothing():
    sphere = (coal.Sphere(0.5), pin.SE3.Identity())
    assert nearest_in_cone(sphere, np.zeros(3), np.array([1.0, 0, 0]), ALPHA, max_range=4.0) == 0.0
    behind = (coal.Sphere(0.1), pin.SE3(np.eye(3), np.array([-1.0, 0, 0])))
    assert nearest_in_cone(behind, np.zeros(3), np.array([1.0, 0, 0]), ALPHA, max_range=4.0) == math.inf
    far = (coal.Sphere(0.1), pin.SE3(np.eye(3), np.array([6.0, 0, 0])))
    assert nearest_in_cone(far, np.zeros(3), np.array([1.0, 0, 0]), ALPHA, max_range=4.0) == math.inf


class _Obstacle:
    """The planner's obstacle protocol: coal_geometry() -> (geometry, placement)."""

    def __init__(self, geom, M):
        self._g = (geom, M)

    def coal_geometry(self):
        return self._g


def test_speed_and_timing():
    assert speed_of_sound(20.0) == pytest.approx(343.42)
    s = EchoSensorModel(noise_std=0.0)
    assert s.resolution == pytest.approx(0.5 * 343.42 * 4e-6)
    t = s.echo_time_us(1.0)
    assert t % 4 == 0 and abs(t - 2 / 343.42 * 1e6) <= 2
    assert s.echo_time_us(4.01) == 0 and s.echo_time_us(math.inf) == 0
    rng = np.random.default_rng(3)
    samples = np.array([s.echo_time_us(0.5, rng) for _ in range(4000)])
    assert np.all(samples % 4 == 0)
    assert abs(samples.mean() - 1e6 / 343.42) < 0.2  # random-phase quantisation is unbiased
    assert np.all(np.abs(samples - 1e6 / 343.42) < 4)
    noisy = EchoSensorModel(noise_std=0.003)
    r = np.array([noisy.range_from_time(noisy.echo_time_us(0.5, rng)) for _ in range(4000)])
    assert r.std() == pytest.approx(math.sqrt(0.003**2 + noisy.resolution**2 / 6), rel=0.1)


def test_triplet_on_an_arm_frame():
    arm = robots.nlink_arm(n_links=4)
    frame = "tri_2_125_up"
    q = np.array([0.3, -0.4, 0.2, 0.1, -0.3])
    M = arm.frame_placement(q, frame)
    trip = SensorTriplet.from_arm(arm, frame, EchoSensorModel(noise_std=0.0))
    assert trip.spacing == arm.sensor_frames[frame].spacing
    np.testing.assert_allclose(trip.positions_world(M), [M.act(p) for p in sensor_positions(trip.spacing)], atol=1e-12)
    # a small ball 0.4 m along the frame's +X: every sensor sees it
    ball = _Obstacle(coal.Sphere(0.01), pin.SE3(np.eye(3), M.act(np.array([0.4, 0.0, 0.0]))))
    meas = trip.measure_on_arm(arm, q, [ball])  # the frame a board would send
    assert meas.status == 0
    truth = [np.linalg.norm(M.act(np.array([0.4, 0, 0])) - s) - 0.01 for s in trip.positions_world(M)]
    np.testing.assert_allclose(trip.true_ranges(M, [ball]), truth, atol=1e-9)
    assert all(abs(r - t) <= trip.sensor.resolution for r, t in zip(meas.ranges(trip.sensor.temperature_c), truth))
    reading = EchoReading.of_echo_times(meas.echo_us, seq=5, millis=100)
    assert reading.echo_us == meas.echo_us and reading.status == 0 and (reading.seq, reading.millis) == (5, 100)
    nothing = trip.measure_on_arm(arm, q, [])
    assert nothing.status == 7 and nothing.ranges(trip.sensor.temperature_c) == (None, None, None)


def test_echo_time_and_range_are_one_conversion():
    """r = c t / 2 both ways, and the protocol's ranges are the sensor model's."""
    c = speed_of_sound(25.0)
    assert range_from_echo(echo_from_range(0.731, c), c) == pytest.approx(0.731, abs=1e-15)
    assert range_from_echo(1000.0, c) == pytest.approx(0.5 * c * 1e-3)
    s = EchoSensorModel(temperature_c=25.0)
    reading = EchoReading.of_echo_times((1744, 0, 2900))
    assert reading.timed_out == (False, True, False)
    assert reading.ranges(25.0) == (s.range_from_time(1744), None, s.range_from_time(2900))
    assert s.resolution == range_from_echo(s.tick_us, c)


#: (kind, prm) of every primitive the cone kernel knows: sphere, box, cylinder, capsule, half-space
KERNEL_PRIMITIVES = [echo.primitive(g) for g in (coal.Sphere(0.3), coal.Box(0.2, 0.5, 0.3), coal.Cylinder(0.2, 0.8),
                                                 coal.Capsule(0.1, 0.6), coal.Halfspace(np.array([0.0, 0.0, 1.0]), 0.1))]


def _kernel_cones(n: int = 20) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` seeded (apex, unit axis) pairs in a primitive's frame: apexes 0.5-2 m from its origin looking roughly
    at it (most cones see it, from inside or outside the cone's reach of its nearest point), some axes along a
    slab or the cylinder's axis."""
    rng = np.random.default_rng(0)
    out = []
    for trial in range(n):
        p = rng.normal(0, 1, 3)
        p *= rng.uniform(0.5, 2.0) / np.linalg.norm(p)
        u = -p / np.linalg.norm(p) + rng.normal(0, 0.2, 3)
        u /= np.linalg.norm(u)
        if trial % 5 == 0:
            u = np.array([0.0, 0.0, 1.0]) if trial % 10 else np.array([1.0, 0.0, 0.0])
        out.append((p, u))
    return out


def _kernel_ranges() -> list[float]:
    return [float(ck.cone_range(kind, prm, p, u, ALPHA, 180)) for kind, prm in KERNEL_PRIMITIVES for p, u in _kernel_cones()]


@pytest.mark.parametrize("index", range(len(KERNEL_PRIMITIVES)), ids=["sphere", "box", "cylinder", "capsule", "halfspace"])
def test_cone_kernel_agrees_with_the_nearest_point(index):
    """No point of the primitive is nearer than its nearest point, and the entry of the ray towards that point is
    its distance."""
    kind, prm = KERNEL_PRIMITIVES[index]
    for p, u in _kernel_cones():
        r = ck.cone_range(kind, prm, p, u, ALPHA, 180)
        x0 = np.array(ck.nearest_point(kind, prm, *p))
        d = float(np.linalg.norm(x0 - p))
        if d > 0:
            v = (x0 - p) / d
            assert ck.ray_entry(kind, prm, *p, *v) == pytest.approx(d, abs=1e-9)
            assert r >= d - 1e-12


def test_interpreted_cone_kernel_gives_the_compiled_ranges(tmp_path):
    """POLYSHAPE_NO_NUMBA=1 runs planner.sensing.cone_kernel as plain Python: the same ranges on every cone of
    every primitive."""
    code = ("import tests.sensing.test_echo as t\n"
            "from planner.core import jit\n"
            "print(jit.COMPILED, repr(t._kernel_ranges()))\n")
    env = {**os.environ, "POLYSHAPE_NO_NUMBA": "1", "PYTHONPATH": str(REPO)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True,
                         cwd=tmp_path).stdout.split(maxsplit=1)
    assert out[0] == "False"
    interpreted = np.array(eval(out[1], {"inf": math.inf}))
    compiled = np.array(_kernel_ranges())
    assert COMPILED and np.sum(np.isfinite(compiled) & (compiled > 0)) >= 40  # cones that see a surface
    np.testing.assert_array_equal(np.isinf(interpreted), np.isinf(compiled))
    np.testing.assert_allclose(interpreted[np.isfinite(compiled)], compiled[np.isfinite(compiled)], rtol=0,
                               atol=1e-12)


def test_unsupported_geometry_is_a_clear_error():
    with pytest.raises(InvalidType, match="unsupported coal geometry Ellipsoid"):
        nearest_in_cone((coal.Ellipsoid(0.1, 0.2, 0.3), pin.SE3.Identity()), np.zeros(3), np.array([1.0, 0, 0]),
                        ALPHA, max_range=4.0)
