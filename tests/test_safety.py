"""Safety from the sensors alone on scenes the planner was never tuned for."""

import functools

import numpy as np
import pinocchio as pin
import pytest

import robots
from planner.model.geometry import point_segment_distances, segment_segment_distance
from planner.core.errors import InvalidSetting
from planner.planning.settings import PlannerSettings
from planner.planning.status import FreezeReason
from planner.planning.path_planner import PathPlanner
from planner.world.scenario import make_scenario
from planner.runs.offline import plan
from planner.evaluation.scoring import score, true_clearance
from planner.model.known import KnownGeometry
from planner.model.obstacles import Column, Wall
from planner.sensing.echo import EchoSensorModel
from planner.sensing.memory import CriticalPointMemory
from planner.sensing.model import SensedModel, cap_sphere
from planner.sensing.readings import TripletReading, TripletStatus, interpret
from planner.world.echoes import EchoSimulator


def _reading(ranges, sensor):
    return TripletReading("f", tuple(0 if r is None else int(round(2 * r / sensor.speed_of_sound * 1e6 / 4)) * 4
                                     for r in ranges))


def test_partial_reading_creates_proximity_knowledge():
    sensor = EchoSensorModel()
    obs = interpret(_reading((0.2, None, None), sensor), pin.SE3.Identity(), 0.02, sensor)
    assert obs.status is TripletStatus.PARTIAL and obs.p_local is None
    model = SensedModel(sensor, known=KnownGeometry(floor_z=None))
    model.update([obs])
    assert len(model) == 1
    # every point of the cap of sensor A at that range lies inside the stored sphere
    apex, u = obs.apexes[0], obs.axis
    r = obs.ranges[0]
    e1, e2 = np.array([0, 1.0, 0]), np.array([0, 0, 1.0])
    for th in np.linspace(0, sensor.half_angle, 5):
        for ph in np.linspace(0, 2 * np.pi, 12):
            p = apex + r * (np.cos(th) * u + np.sin(th) * (np.cos(ph) * e1 + np.sin(ph) * e2))
            assert np.linalg.norm(p - model.centres[0]) <= model.radii[0] + 1e-12


def test_cap_sphere_radius_formula():
    sensor = EchoSensorModel(noise_std=0.0)
    c, rho = cap_sphere(np.zeros(3), np.array([1.0, 0, 0]), 1.0, sensor)
    a = sensor.half_angle
    assert rho == pytest.approx(np.hypot(np.sin(a), 0.5 * (1 - np.cos(a))) + sensor.resolution)
    assert c[0] == pytest.approx(0.5 * (1 + np.cos(a)))


def test_seen_free_forgets_and_floor_echo_is_explained():
    sensor = EchoSensorModel()
    model = SensedModel(sensor, known=KnownGeometry(floor_z=0.0))
    near = interpret(_reading((0.1, 0.1, 0.1), sensor), pin.SE3.Identity(), 0.02, sensor)
    model.update([near])
    assert len(model) >= 1
    free = interpret(TripletReading("f", (0, 0, 0)), pin.SE3.Identity(), 0.02, sensor)
    model.update([free])  # the cones now see nothing up to their span: the point is gone
    assert len(model) == 0
    # a downward-looking triplet 5 cm above the floor sees the floor: explained, not stored
    down = pin.SE3(pin.utils.rotate("y", np.pi / 2), np.array([0.5, 0.0, 0.05]))
    floor_obs = interpret(_reading((0.05, 0.05, 0.05), sensor), down, 0.02, sensor)
    model.update([floor_obs])
    assert len(model) == 0


def test_thick_column_not_released_early():
    """The release looks at every located point of the obstacle: the arm still beside it keeps it."""
    mem = CriticalPointMemory(0.09, 0.17, uncertainty=0.02)
    chain = np.array([[0, 0, 0.3], [0.3, 0.0, 0.4], [0.6, 0.0, 0.3]])

    class O:  # a located observation from a forward triplet
        status = TripletStatus.LOCATED

        def __init__(self, p, d):
            self.p_world, self.distance, self.frame = np.asarray(p, float), d, "f"
            self.critical_world = 0.5 * self.p_world

    act = mem.update([O([0.35, 0.05, 0.45], 0.06)], lambda f: True, chain, 0.0, 0.02)
    assert len(act) == 1
    # the near point is now behind the plane, but the column's far side (seen earlier) is not: held
    mem.update([O([0.35, -0.05, 0.45], 0.2)], lambda f: True, chain, 0.0, 0.02)
    act = mem.update([], lambda f: True, chain, np.deg2rad(3), 0.02)
    assert len(act) == 1 and not act[0].seen
    # far past it: released
    away = np.array([[0, 0, 0.3], [0.0, 0.3, 0.4], [0.0, 0.6, 0.3]])
    assert mem.update([], lambda f: True, away, np.deg2rad(90), 0.02) == []


@pytest.mark.parametrize("radius,bottom", [(0.015, 0.45), (0.04, 0.56)], ids=["thin", "high"])
def test_thin_and_high_columns_are_detected_and_avoided(radius, bottom):
    scen = make_scenario((Column(0.42, 0.0, radius, bottom, 1.5),), n_links=4, link_length=0.25)
    free = plan(scen, "free", n_waypoints=61)
    assert np.nanmin(true_clearance(scen, free.q)) < 0  # the column is in the way
    p = plan(scen, "clearance", n_waypoints=61)
    assert p.model_size.max() > 0  # detected
    s = score(scen, p)
    assert s["colliding_waypoints"] == 0 and s["silent_collisions"] == 0


def _wall() -> tuple:
    """A wall 15 cm beside the base, across the path at azimuth 10 deg: it freezes the arm."""
    az = np.deg2rad(10.0)
    n = np.array([np.sin(az), -np.cos(az), 0.0])
    return (Wall(tuple(-0.15 * n), tuple(n)),)


def _wall_plan(mode: str, search_solves: int | None = None):
    """The wall scene planned in ``mode`` (61 waypoints) with ``search_solves`` (default: the settings' own), once
    per module (two tests read the default clearance plan)."""
    return _wall_plan_once(mode, PlannerSettings().search_solves if search_solves is None else search_solves)


@functools.lru_cache(maxsize=None)
def _wall_plan_once(mode: str, search_solves: int):
    # the key is always (mode, solves): lru_cache keys _wall_plan("clearance") and _wall_plan("clearance", 30) apart
    scen = make_scenario(_wall(), n_links=4, link_length=0.25, settings=PlannerSettings(search_solves=search_solves))
    return scen, plan(scen, mode, n_waypoints=61)


@pytest.mark.parametrize("mode", ["paper", "clearance", "relaxed"])
def test_wall_stops_the_arm_before_contact(mode):
    scen, p = _wall_plan(mode)
    c = true_clearance(scen, p.q)
    assert np.nanmin(c) > 0
    assert p.frozen[-1] and p.freezes >= 1
    assert np.all(np.isfinite(p.q[p.frozen]))
    # every frozen waypoint says why, as a message and as its kind
    codes = {c for c, f in zip(p.reason_codes, p.frozen) if f}
    assert codes and FreezeReason.NONE not in codes
    assert all(p.reasons[i] for i in np.flatnonzero(p.frozen))


def test_floor_never_crossed_in_clearance_mode():
    # a low column pushes the arm down: the floor (known geometry) stops it
    scen = make_scenario((Column(0.45, 0.0, 0.06, 0.32, 1.5),), n_links=4, link_length=0.25)
    p = plan(scen, "clearance", n_waypoints=61)
    for q in p.q[p.success]:
        z = scen.arm.chain_points(q)[1:, 2]
        assert z.min() - scen.arm.link_radius >= scen.margin - 1e-3
        assert scen.known.chain_clearance(scen.arm.chain_points(q), scen.arm.link_radius,
                                          scen.arm.shoulder_height)["base"] >= scen.margin - 3e-3
    assert score(scen, p)["colliding_waypoints"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("n_links", [8, 16, 32])
def test_long_arms_complete_or_freeze_without_collision(n_links):
    scen = make_scenario((Column(0.40, 0.0, 0.04, 0.48, 1.2),), n_links=n_links, reach=1.0)
    p = plan(scen, "clearance", n_waypoints=46)
    s = score(scen, p)
    assert s["colliding_waypoints"] == 0 and s["silent_collisions"] == 0 and s["failed_waypoints"] == 0
    assert set(p.status) <= {"ok", "frozen"}


def test_a_path_too_coarse_for_the_sensors_is_refused():
    scen = make_scenario((Column(0.40, 0.0, 0.04, 0.48, 1.2),), n_links=4, link_length=0.25)
    with pytest.raises(ValueError, match="at least 46 waypoints"):
        plan(scen, "clearance", n_waypoints=31)
    plan(scen, "free", n_waypoints=31)  # no sensing, nothing to cover


def test_planner_loop_never_sees_the_scene():
    """The loop is built from the arm, the path and the known geometry; the scene lives in the simulator."""
    world = make_scenario((Column(0.40, 0.0, 0.04, 0.48, 1.2),), n_links=4, link_length=0.25)
    blind = make_scenario((), n_links=4, link_length=0.25)  # the planner's scenario has no obstacles
    sim = EchoSimulator(world.scene, blind.arm, blind.triplets, blind.sensor, np.random.default_rng(3))
    planner = PathPlanner(blind.arm, blind.path, "clearance", settings=blind.settings, known=blind.known,
                             sensor=blind.sensor)
    assert not any(hasattr(planner, a) for a in ("scene", "obstacles", "scenario"))
    p = planner.run(sim.fire, 61)
    assert sim.n_fired > 0 and p.model_size.max() > 0
    assert np.nanmin(true_clearance(world, p.q)) >= world.margin - 1e-3


def test_known_geometry_links_at_once_equal_link_by_link():
    """The vectorised base and mapped-obstacle clearances equal the per-link segment-segment distances."""
    k = KnownGeometry(mapped=((np.array([0.3, 0.0, 0.0]), np.array([0.3, 0.0, 1.0]), 0.05),))
    rng = np.random.default_rng(1)
    for n in (2, 5, 17):
        arm = robots.nlink_arm(n, total_length=1.0, triplets=[])
        for _ in range(20):
            P = arm.chain_points(rng.uniform(-1.5, 1.5, arm.nq))
            got = k.chain_clearance(P, arm.link_radius, arm.shoulder_height)
            seg = k.base_segment(arm.shoulder_height)
            base = min([float(point_segment_distances(P[1:2], *seg)[0])] +
                       [segment_segment_distance(P[j], P[j + 1], *seg) for j in range(1, len(P) - 1)])
            cap = k.mapped_capsules()[:, 0]
            mapped = min(segment_segment_distance(P[j], P[j + 1], cap[0:3], cap[3:6]) for j in range(len(P) - 1))
            assert got["base"] == pytest.approx(base - k.base_radius - arm.link_radius, abs=1e-12)
            assert got["mapped"] == pytest.approx(mapped - cap[6] - arm.link_radius, abs=1e-12)


def test_the_reconfiguration_search_keeps_its_budget_and_says_so():
    """The wall freezes the arm, so it searches for a reconfiguration: its default budget (the search's own bound)
    never runs out, so the plan is the unbudgeted one (the budget acts only once spent); with one solve it stops
    at once, holds, and the reason says why."""
    plans = {solves: _wall_plan("clearance", solves)[1] for solves in (PlannerSettings().search_solves, 1)}
    assert plans.keys() == {30, 1}
    assert FreezeReason.SEARCH_BUDGET not in set(plans[30].reason_codes)
    assert FreezeReason.NO_CLEAR_RECONFIGURATION in set(plans[30].reason_codes) or \
        FreezeReason.NO_SAFE_IK in set(plans[30].reason_codes)  # it searched, to the end
    tight = plans[1]
    assert FreezeReason.SEARCH_BUDGET in set(tight.reason_codes)
    assert any("ran out of its budget (1 solves" in r for r in tight.reasons)
    assert np.nanmin(true_clearance(_wall_plan("clearance", 1)[0], tight.q)) > 0
    with pytest.raises(InvalidSetting):
        PlannerSettings(search_solves=0)
    with pytest.raises(InvalidSetting):
        PlannerSettings(search_seconds=-1.0)
