"""The global recovery (planner.planning.recovery): OMPL's joint-space search with the continuous motion
check, and the offline planner completing the path with it where the polynomial family freezes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from planner.core.errors import InvalidSetting
from planner.evaluation.scoring import score
from planner.model.known import KnownGeometry
from planner.model.obstacles import Capsule
from planner.model.sweep import sweep
from planner.planning.recovery import resample, search_motion
from planner.planning.settings import PlannerSettings
from planner.planning.status import FreezeReason, WaypointStatus
from planner.runs.offline import plan
from planner.runs.reproduction import waypoints_of
from planner.world.scenario import make_scenario

pytest.importorskip("ompl")

LEVER = np.ones(2)  # a point that moves as the joints do: the excess below is 1-Lipschitz in it


def _wall_with_a_gap(q):
    """Clearance (m) of the point q in the plane from a wall x = 0 with a gap at |y - 0.6| < 0.1."""
    x, y = q
    d_wall = abs(x) - 0.02
    d_gap = np.hypot(x, max(0.0, 0.08 - abs(y - 0.6)))  # distance to the gap's edges, beyond the wall's faces
    return float(max(d_wall, d_gap - 0.02) if abs(y - 0.6) < 0.1 else d_wall)


def test_the_search_goes_through_the_gap_and_every_edge_is_clear():
    lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    found = search_motion(_wall_with_a_gap, LEVER, lo, hi, np.array([-0.5, -0.5]), [np.array([0.5, -0.5])],
                          resolution=1e-3, time_limit=5.0)
    assert found.found, found.reason
    assert np.allclose(found.path[0], [-0.5, -0.5]) and np.allclose(found.path[-1], [0.5, -0.5])
    assert found.goal == 0 and found.checks > 0 and found.time_s > 0
    for a, b in zip(found.path[:-1], found.path[1:]):
        assert sweep(_wall_with_a_gap, a, b, LEVER, resolution=1e-3).holds
        # and by dense sampling: no pose of the answer is deeper than the resolution below 0
        assert min(_wall_with_a_gap(a + f * (b - a)) for f in np.linspace(0, 1, 400)) >= -1e-3
    # it crossed the wall where the gap is
    crossing = [p for p in found.path if abs(p[0]) < 0.05]
    assert not crossing or all(abs(p[1] - 0.6) < 0.1 for p in crossing)


def test_no_motion_is_said_so_with_the_time_it_was_given():
    def closed(q):  # the wall without a gap: the goal cannot be reached
        return float(abs(q[0]) - 0.02)

    found = search_motion(closed, LEVER, -np.ones(2), np.ones(2), np.array([-0.5, 0.0]), [np.array([0.5, 0.0])],
                          resolution=1e-3, time_limit=0.3)
    assert not found.found and found.path is None and found.goal == -1
    assert "no motion found within 0.3 s" in found.reason
    with pytest.raises(InvalidSetting, match="unknown recovery planner"):
        search_motion(closed, LEVER, -np.ones(2), np.ones(2), np.zeros(2), [np.ones(2)], resolution=1e-3,
                      planner="prm")
    assert not search_motion(closed, LEVER, -np.ones(2), np.ones(2), np.zeros(2), [], resolution=1e-3).found
    inside = search_motion(closed, LEVER, -np.ones(2), np.ones(2), np.zeros(2), [np.array([0.5, 0.0])],
                           resolution=1e-3, time_limit=0.3)  # the start itself is inside the wall
    assert not inside.found and "OMPL says" in inside.reason


def test_resample_keeps_every_vertex_and_pieces_of_the_edges():
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]])
    rows = resample(path, 6)
    assert len(rows) == 6 and np.allclose(rows[-1], path[-1])
    assert any(np.allclose(r, path[1]) for r in rows)
    prev = path[0]
    for r in rows:  # each consecutive pair lies on one edge
        on_first = np.isclose(prev[1], 0) and np.isclose(r[1], 0)
        on_second = np.isclose(prev[0], 1) and np.isclose(r[0], 1)
        assert on_first or on_second
        prev = r
    with pytest.raises(InvalidSetting, match="cannot hold"):
        resample(path, 1)


#: a rod at 45 degrees across the path, given to the planner as known geometry: the polynomial family freezes
#: in front of it, a joint-space motion exists
ROD = [Capsule((0.3, -0.25, 0.0), (0.9, 0.35, 0.6), 0.02, "rod at 45 deg")]


def _rod(recovery_seconds):
    return make_scenario(ROD, n_links=8, name="rod45", known=KnownGeometry(mapped=tuple(ROD)), n_waypoints=61,
                         settings=PlannerSettings(recovery_seconds=recovery_seconds))


@pytest.fixture(scope="module")
def rod_plans():
    return {rec: (_rod(rec), plan(_rod(rec), "clearance")) for rec in (None, 3.0)}


def test_the_planner_recovers_where_the_family_freezes_and_every_motion_is_clear(rod_plans):
    s0, p0 = rod_plans[None]
    s1, p1 = rod_plans[3.0]
    sc0, sc1 = score(s0, p0), score(s1, p1)
    assert sc0["freezes"] >= 1 and sc0["completed_fraction"] < 0.6  # the method alone: frozen before the rod
    # recovered to the end of the path; how many waypoints the tip leaves the path for depends on the motion
    # OMPL finds (0.61-0.95 of the path seen, depending on the searches run before in the process)
    assert sc1["freezes"] == 0 and sc1["completed_fraction"] > sc0["completed_fraction"]
    assert p1.status[-1] == WaypointStatus.OK
    # honest about it: the rows of the motion are 'recovering', not 'ok', and say where they go
    rows = [i for i, st in enumerate(p1.status) if st == WaypointStatus.RECOVERING]
    assert rows and all(p1.reasons[i].code == FreezeReason.RECOVERING for i in rows)
    assert "joint-space motion to waypoint" in p1.reasons[rows[0]]
    # every motion, the recovery's too, clear of the true rod and floor (between the waypoints, at 1 mm)
    assert sc1["colliding_waypoints"] == 0 and sc1["colliding_segments"] == 0
    assert sc1["min_segment_clearance_m"] >= s1.settings.transit_margin - 2e-3
    # the smoothers get the recovery's poses, not a straight line from where it froze to where it resumed
    wp = waypoints_of(s1, p1)
    assert all(np.any(np.all(np.isclose(wp.q, p1.q[i]), axis=1)) for i in rows)


def test_a_recovery_that_finds_nothing_says_so():
    s = _rod(1e-3)
    p = plan(s, "clearance")
    codes = {getattr(r, "code", None) for r in p.reasons}
    assert FreezeReason.NO_RECOVERY in codes
    msg = next(r for r in p.reasons if getattr(r, "code", None) == FreezeReason.NO_RECOVERY)
    assert "global recovery" in msg and "no motion found within" in msg


def test_a_recovery_piece_senses_on_the_way_and_stops_where_it_is_blocked():
    """A piece of a recovery is followed as the arm would: sensing every max_sweep of link travel, checking the
    rest of the piece from each pose against the model as sensed so far; an obstacle that appears in the model
    on the way stops it short of it."""
    from planner.planning.path_planner import PathPlanner
    from planner.planning.rules import PoseClearance
    from planner.sensing.model import SensedModel

    scen = make_scenario(n_links=4)
    planner = PathPlanner(scen.arm, scen.path, "clearance", settings=PlannerSettings(recovery_seconds=1.0),
                          known=scen.known, sensor=scen.sensor)
    qa, qb = np.zeros(scen.arm.nq), np.zeros(scen.arm.nq)
    qb[0] = 1.0  # the level arm swings 1 rad: the tip travels 1 m
    need = PoseClearance(scen.settings.transit_margin, scen.settings.transit_margin)
    seen = []
    q, stopped = planner._advance(qa, qb, SensedModel(scen.sensor), need, lambda q: seen.append(q.copy()) or "")
    assert not stopped and np.allclose(q, qb)
    steps = np.diff(np.array([qa, *seen, qb])[:, 0])
    assert len(seen) >= 13 and np.all(steps * scen.arm.reach <= scen.settings.max_sweep + 1e-9)
    model = SensedModel(scen.sensor)
    block = scen.arm.chain_points(np.r_[0.8, qa[1:]])[-1]  # the tip's place at 0.8 rad

    def sense_at(q):
        if q[0] > 0.3 and not len(model):
            model.add_sphere(block, 0.03)  # sensed on the way, not before
        return ""

    q, stopped = planner._advance(qa, qb, model, need, sense_at)
    assert "no longer clear" in stopped and 0.3 < q[0] < 0.8
    assert planner.rules.safe_motion(qa, q, model, need)[0].holds  # where it stopped, it got safely


def test_the_controller_recovers_in_its_planner_worker_where_the_family_freezes():
    """The closed loop on the lock-step clock past the rod at 45 degrees (known): without the recovery the arm holds
    before the rod for the rest of the run; with it, the planner worker searches the motion (never the step),
    the fast loop follows its moves (each checked like every trajectory), and the path resumes at the
    recovery's goal and is done. No collision, no limit violation either way."""
    import math

    from planner.evaluation.scoring import score_closed_loop
    from planner.model.paths import SemicirclePath
    from planner.planning.controller import Controller
    from planner.runs.closed_loop import simulate
    from planner.world.echoes import TimedEchoSimulator

    out = {}
    for rec in (None, 3.0):
        scen = make_scenario(ROD, n_links=8, name="rod45", known=KnownGeometry(mapped=tuple(ROD)),
                             path=SemicirclePath(0.7, 0.15, math.radians(-30), math.radians(40)),
                             settings=PlannerSettings(recovery_seconds=rec))
        ctl = Controller.for_scenario(scen, mode="clearance")
        try:
            sim = TimedEchoSimulator(scen.world, scen.arm, scen.triplets, scen.sensor, np.random.default_rng(0))
            q0 = ctl.planner.start(scen.path.point(scen.path.start)).q
            run = simulate(ctl, scen.world, sim, q0, duration=30.0 if rec else 6.0, clock="lockstep")
        finally:
            ctl.close()
        out[rec] = (score_closed_loop(run, scen.arm, scen.arm.limits), ctl.stats.recoveries, run)
    (held, n0, r0), (done, n1, r1) = out[None], out[3.0]
    assert not held["done"] and n0 == 0 and max(r0.s) < 0.1  # held before the rod (azimuth ~ 0)
    # done with the recovery on: through a completed recovery, or (OMPL's motions vary) past the rod after one
    # was started and given up
    assert done["done"]
    assert n1 >= 1 or any(str(x).startswith("recovering: a joint-space motion") for x in r1.reasons)
    for sc in (held, done):
        assert not sc["collided"] and sc["limit_violations"] == 0


def test_a_danger_freeze_is_answered_by_a_retreat_back_through_the_poses_held():
    """Random scene 72 of the recovery study (N = 8: a column, a box, a sphere): a saturated surface nearer than
    danger_distance freezes the arm at the third waypoint, and without the recovery it holds there for the rest of
    the path. With it, the arm retreats back through the poses it held (sensing on the way) and plans again from
    there, the surface now in its model: more of the path, every motion clear of the truth."""
    from planner.runs.study.spec import load_spec
    from planner.runs.study.tasks import build_scenario
    from planner.world.echoes import EchoSimulator

    spec = load_spec(Path(__file__).resolve().parents[1] / "experiments" / "studies" / "recovery.toml")
    out = {}
    for rec in (0.0, 2.0):
        task = next(t for t in spec.tasks(4 * 73) if t.seed == 72 and t.params["mode"] == "clearance"
                    and t.params["recovery_s"] == rec)
        scen, _ = build_scenario(task.seed, task.params)
        sim = EchoSimulator(scen.scene, scen.arm, scen.triplets, scen.sensor, np.random.default_rng(72))
        p = plan(scen, "clearance", seed=72, simulator=sim)
        out[rec] = (p, score(scen, p))
    (p0, s0), (p1, s1) = out[0.0], out[2.0]
    assert any(getattr(r, "code", None) == FreezeReason.DANGER for r in p0.reasons) and s0["completed_fraction"] < 0.1
    back = [i for i, r in enumerate(p1.reasons) if "retreating from a saturated surface" in r]
    assert back and all(p1.status[i] == WaypointStatus.RECOVERING for i in back)
    # each retreat row is a pose held before it
    assert all(any(np.allclose(p1.q[i], p1.q[j]) for j in range(i)) or "stopped" in p1.reasons[i] for i in back)
    # further along the path (how much further depends on the OMPL searches after the retreat: OMPL's random
    # numbers are seeded once per process, so on what ran before in it: 0.10 against 0.03 in one CI run)
    assert s1["completed_fraction"] > s0["completed_fraction"]
    assert s1["colliding_waypoints"] == 0 and s1["colliding_segments"] == 0
