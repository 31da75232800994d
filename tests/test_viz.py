"""The 3D replay (planner.viz.replay): a self-contained replay.html, and what headless chromium renders of it."""

from __future__ import annotations

import os

import numpy as np
import pinocchio as pin
import pytest

from PIL import Image

import robots
from planner.model.obstacles import Box, Column, Sphere, Wall
from planner.runs.closed_loop import ClosedLoopRun
from planner.viz import meshcat_writer
from planner.viz import replay as viz
from planner.world.moving import CrossingSphere, Present
from planner.world.truth import World
from tests.replay_checks import assert_self_contained, commands, hud, tracks


#: a replay scene without sensor cones
NO_CONES = viz.ReplayScene(triplets=())


def _in_ci() -> bool:
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


@pytest.fixture(scope="module")
def meshcat():
    try:
        return pytest.importorskip("meshcat", reason="the replay needs the viewer extra (pip install '.[viewer]')")
    except pytest.skip.Exception:
        if _in_ci():
            pytest.fail("meshcat is not installed (CI=true: the replay tests must run; pip install '.[viewer]')")
        raise


@pytest.fixture(scope="module")
def chromium():
    exe = viz.find_chromium()
    if exe is None:
        msg = "chromium not installed: run `make browser` (Debian's chromium package)"
        if _in_ci():
            pytest.fail(msg + " (CI=true: the browser test must run)")
        pytest.skip(msg)
    return exe


@pytest.fixture(scope="module")
def arm():
    return robots.nlink_arm(4)


def _frames(arm, n=3):
    q = np.zeros((n, arm.nq))
    q[:, 0] = np.linspace(-1.0, 1.0, n)  # base angle, rad
    q[:, 1] = 0.4
    q[:, 2] = -0.2
    q[:, 3] = -0.2
    return q


def test_held_configurations_fill_failed_rows():
    q = np.array([[np.nan, 0.0], [1.0, 2.0], [np.nan, np.nan], [3.0, 4.0]])
    h = viz.held_configurations(q)
    np.testing.assert_array_equal(h, [[1.0, 2.0], [1.0, 2.0], [1.0, 2.0], [3.0, 4.0]])
    with pytest.raises(ValueError, match="no finite"):
        viz.held_configurations(np.full((2, 3), np.nan))


def test_projection_centre_and_orientation():
    uv = viz.project(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.5]]), 800, 600)
    np.testing.assert_allclose(uv[0], [400, 300], atol=1e-9)  # the camera looks at the origin
    assert uv[1][1] < uv[0][1]  # up is up in the image


def test_replay_is_self_contained(meshcat, arm, tmp_path):
    q = _frames(arm, 4)
    q[2] = np.nan  # a failed waypoint: held, drawn red
    obstacles = [Column(0.4, 0.0, 0.04, 0.48, 1.2), Sphere((0.3, 0.4, 0.5), 0.05),
                 Box((0.5, -0.4, 0.2), (0.05, 0.05, 0.1)), Wall((-0.8, 0.0, 0.0), (1.0, 0.0, 0.0))]
    crit = [np.zeros((0, 3)), np.array([[0.3, 0.0, 0.5]]), np.zeros((0, 3)), np.zeros((0, 3))]
    frames = viz.ReplayFrames(q, 0.25, critical_points=crit, status=["ok", "frozen", "ok", "ok"],
                              coefficients=[np.array([0.0, 0.1, -0.2])] * 4)
    scene = viz.ReplayScene(obstacles=tuple(obstacles), targets=np.array([[0.7, -0.7, 0.15], [0.7, 0.7, 0.15]]))
    path = viz.write_replay(tmp_path / "out", viz.Replay(arm, frames, scene, title="unit"))
    assert path == tmp_path / "out" / "replay.html"
    html = path.read_text()
    assert 200_000 < len(html) < 20_000_000
    assert_self_contained(html)  # no network references; the drawing commands inline
    data = hud(html)
    assert data["status"] == ["ok", "frozen", "failed", "ok"]  # the NaN row is a failed frame
    assert data["n_critical"] == [0, 1, 0, 0]
    assert data["dt"] == 0.25


def _canonical_uuids(cmds):
    """``cmds`` with each object uuid (random per object) replaced by its rank of first appearance."""
    import re

    seen: dict[str, str] = {}

    def walk(x):
        if isinstance(x, dict):
            return {k: walk(v) for k, v in x.items()}
        if isinstance(x, list):
            return [walk(v) for v in x]
        if isinstance(x, str) and re.fullmatch(r"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}", x):
            return seen.setdefault(x, f"uuid-{len(seen)}")
        if type(x).__name__ == "Ext":
            return ("ext", x.type, x.data)
        return x

    return walk(cmds)


def test_the_recorded_page_replays_what_meshcats_server_would(meshcat, arm, tmp_path, monkeypatch):
    """The scene recorder (no server) gives the page the same commands, in the same order, as meshcat's own
    window and server: the same replay written both ways, a closed-loop one with moving obstacles."""
    from meshcat.visualizer import ViewerWindow

    run = _closed_loop_run(arm)
    world, _ = _moving_world()
    ours = viz.replay_closed_loop(tmp_path / "ours", arm, run, world=world, fps=10, title="moving").read_text()
    windows = []

    def server_window():
        windows.append(ViewerWindow(zmq_url=None, start_server=True, server_args=[]))
        return windows[-1]

    monkeypatch.setattr(meshcat_writer, "SceneRecorder", server_window)
    try:
        theirs = viz.replay_closed_loop(tmp_path / "theirs", arm, run, world=world, fps=10,
                                        title="moving").read_text()
    finally:
        for w in windows:
            w.zmq_socket.close(linger=0)
            w.server_proc.kill()
            w.server_proc.wait()
    assert len(windows) == 1
    mine, server = _canonical_uuids(commands(ours)), _canonical_uuids(commands(theirs))
    assert len(mine) > 50
    assert mine == server
    assert hud(ours) == hud(theirs)


def test_replay_refuses_bad_input(meshcat, arm, tmp_path):
    with pytest.raises(ValueError, match="dt"):
        viz.write_replay(tmp_path, viz.Replay(arm, viz.ReplayFrames(_frames(arm), 0.0)))
    with pytest.raises(ValueError, match="shape"):
        viz.write_replay(tmp_path, viz.Replay(arm, viz.ReplayFrames(np.zeros((3, arm.nq + 1)), 0.1)))
    with pytest.raises(ValueError, match="status"):
        viz.write_replay(tmp_path, viz.Replay(arm, viz.ReplayFrames(_frames(arm), 0.1, status=["ok", "moving", "ok"])))
    with pytest.raises(KeyError, match="no_such_triplet"):
        viz.write_replay(tmp_path, viz.Replay(arm, viz.ReplayFrames(_frames(arm), 0.1),
                                              viz.ReplayScene(triplets=("no_such_triplet",))))


def _mask(img: np.ndarray, rgb) -> np.ndarray:
    """Pixels whose hue is that of the status colour ``rgb`` (shading changes brightness, not the dominant channel)."""
    c = np.asarray(rgb)
    x = img[..., :3].astype(float)
    bright = x.max(axis=2)
    dominant = int(np.argmax(c))
    chan = x[..., dominant]
    others = [k for k in range(3) if k != dominant]
    if c[others].max() > 0.4:  # orange: red dominant, green half, blue none
        return (bright > 60) & (x[..., 0] > x[..., 2] + 80) & (x[..., 1] > 0.3 * x[..., 0]) & (x[..., 1] < 0.8 * x[..., 0])
    return (bright > 40) & np.all([chan > x[..., k] + 35 for k in others], axis=0)


def _arm_samples(arm, q, n_per_link=20) -> np.ndarray:
    pts = arm.chain_points(q)
    f = np.linspace(0, 1, n_per_link)[:, None]
    return np.concatenate([(1 - f) * a + f * b for a, b in zip(pts[:-1], pts[1:])])


def test_browser_renders_the_arm_where_it_is(meshcat, chromium, arm, tmp_path):
    W, H = 640, 480
    q = _frames(arm, 3)
    status = ["ok", "ok", "frozen"]
    html = viz.write_replay(tmp_path, viz.Replay(arm, viz.ReplayFrames(q, 0.5, status=status), NO_CONES,
                                                 title="browser test"))
    shots = {}
    for i, t in ((0, 0.0), (2, 1.0)):
        png = viz.screenshot(html, tmp_path / f"t{i}.png", t=t, hud=False, width=W, height=H, chromium=chromium)
        shots[i] = np.asarray(Image.open(png).convert("RGB"))
        assert shots[i].shape == (H, W, 3)
    for i in (0, 2):
        img = shots[i]
        color = viz.STATUS_COLORS[status[i]]
        other = viz.STATUS_COLORS["frozen" if status[i] == "ok" else "ok"]
        mask = _mask(img, color)
        uv = viz.project(_arm_samples(arm, q[i]), W, H)
        lo, hi = uv.min(axis=0) - 12, uv.max(axis=0) + 12
        vs, us = np.nonzero(mask)
        inside = (us >= lo[0]) & (us <= hi[0]) & (vs >= lo[1]) & (vs <= hi[1])
        assert mask.sum() >= 300, f"frame {i}: only {mask.sum()} arm-coloured pixels"
        assert inside.mean() > 0.97, f"frame {i}: arm pixels outside the projected arm: {1 - inside.mean():.3f}"
        # the projected centre line of every link lies on arm-coloured pixels
        hits = [mask[max(0, int(v) - 3):int(v) + 4, max(0, int(u) - 3):int(u) + 4].any() for u, v in uv]
        assert np.mean(hits) > 0.9, f"frame {i}: {np.mean(hits):.2f} of the arm's projected centre line is arm-coloured"
        assert _mask(img, other).sum() < 30, f"frame {i}: the other status colour is visible"
    # the two stills differ where the arm moved
    diff = np.abs(shots[0].astype(int) - shots[2].astype(int)).max(axis=2) > 40
    assert diff.sum() > 500


def test_animation_places_links_and_cones_by_forward_kinematics(meshcat, arm, tmp_path):
    q = _frames(arm, 3)
    html = viz.write_replay(tmp_path, viz.Replay(arm, viz.ReplayFrames(q, 0.5))).read_text()
    anim = tracks(html)
    for name in arm.sensor_frames:
        keys = anim[f"/meshcat/replay/cones/{name}"][".position"]["keys"]
        for i in range(len(q)):
            expected = arm.frame_placement(q[i], name).translation
            np.testing.assert_allclose(keys[i]["value"], expected, atol=1e-6, err_msg=f"cone {name} frame {i}")
    go = arm.collision_model.geometryObjects[2]
    keys = anim[f"/meshcat/replay/arm_ok/collisions/{go.name}"][".position"]["keys"]
    for i in range(len(q)):
        arm.update_collision(q[i])
        np.testing.assert_allclose(keys[i]["value"], arm.collision_data.oMg[2].translation, atol=1e-6)
    # the frozen arm is never shown: a constant track, set on its node instead of animated
    assert "/meshcat/replay/arm_frozen" not in anim
    hidden = [c for c in commands(html) if c["type"] == "set_property" and c["path"] == "/meshcat/replay/arm_frozen"]
    assert [(c["property"], c["value"]) for c in hidden] == [("visible", False)]


def test_replay_is_skipped_with_a_reason_without_meshcat(arm, tmp_path, monkeypatch, capsys):
    def missing():
        raise viz.ViewerUnavailable("the 3D replay needs meshcat (No module named 'meshcat'); install it with: ...")

    monkeypatch.setattr(meshcat_writer, "import_meshcat", missing)
    assert viz.replay_or_skip(tmp_path, viz.Replay(arm, viz.ReplayFrames(_frames(arm), 0.1))) is None
    assert "3D replay skipped: the 3D replay needs meshcat" in capsys.readouterr().out
    assert not (tmp_path / "replay.html").exists()


# --------------------------------------------------------------------------- the closed loop's replay
def _closed_loop_run(arm, n=201, period=0.01):
    """A synthetic :class:`ClosedLoopRun` (``n`` periods): the arm at rest, the controller's statuses in turn
    (0.5 s each),
    a sensed model that grows by one sphere every 0.5 s, a critical point while avoiding."""
    t = period * np.arange(n)
    q = np.tile(_frames(arm, 1)[0], (n, 1))
    status = tuple(("moving", "avoiding", "freezing", "frozen")[min(3, i // 50)] for i in range(n))  # 0.5 s each
    # sphere k from 0.5 k s on, its radius growing at 1 cm/s from 2 cm (the inflation of a moving world)
    spheres = tuple(np.array([[0.5, 0.1 * k, 0.3, 0.02 + 0.01 * (ti - 0.5 * k)] for k in range(1, int(ti / 0.5) + 1)])
                    .reshape(-1, 4) for ti in t)
    crit = tuple(np.array([[0.4, 0.0, 0.4]]) if st == "avoiding" else np.zeros((0, 3)) for st in status)
    z = np.zeros(n)
    return ClosedLoopRun(t, q, np.zeros_like(q), np.zeros_like(q), status, z, np.full(n, 0.05), z,
                         np.array([len(c) for c in crit]), np.array([len(s) for s in spheres]), z,
                         tuple("stop: test" if st == "freezing" else "" for st in status), np.zeros((n, 3)),
                         critical_points=crit, sensed_spheres=spheres)


def test_closed_loop_replay_hud_shows_the_clock_step_time_and_deadline_misses(meshcat, arm, tmp_path):
    import dataclasses

    run = _closed_loop_run(arm)
    n = len(run.t)
    step = np.full(n, 0.002)
    step[13], step[14:16] = 0.031, np.nan  # a late step at period 13; 14 and 15 skipped while it computed
    late = np.zeros(n, bool)
    late[13] = late[150] = True
    stepped = np.isfinite(step)
    run = dataclasses.replace(run, step_s=step, late=late, stepped=stepped, clock="wall")
    data = hud(viz.replay_closed_loop(tmp_path, arm, run, fps=10, scene=NO_CONES).read_text())
    assert data["clock"] == "wall"
    assert data["deadline_misses"] == [0, 0] + [1] * 13 + [2] * 6  # frames every 10 periods: 0, 10, 20, ...
    assert data["step_ms"][1] == 2.0 and data["step_ms"][2] == 31.0  # the longest step since the frame before
    assert set(data["step_ms"][3:]) == {2.0}


def _moving_world():
    crossing = CrossingSphere((0.3, -0.6, 0.3), (0.0, 0.5, 0.0), 0.06, t_start=0.5)  # moves from 0.5 s on
    late = Present(Sphere((-0.3, 0.4, 0.2), 0.05, "late sphere"), t_from=1.0)  # there from 1 s on
    return World([Column(0.6, 0.5, 0.04, 0.5, 1.2)], [crossing, late]), crossing


def test_closed_loop_replay_draws_moving_obstacles_and_status(meshcat, arm, tmp_path):
    run = _closed_loop_run(arm)
    world, crossing = _moving_world()
    path = viz.replay_closed_loop(tmp_path / "out", arm, run, world=world, fps=10, scene=NO_CONES, title="moving")
    assert path == tmp_path / "out" / "replay.html"
    html = path.read_text()
    assert_self_contained(html)
    data = hud(html)
    frames_t = np.arange(21) * 0.1  # every tenth period, the last included
    np.testing.assert_allclose(data["t"], frames_t, atol=1e-9)
    assert data["status"] == [run.status[10 * i] for i in range(21)]
    assert list(data["colors"]) == ["moving", "avoiding", "freezing", "frozen"]  # the statuses that occur
    assert data["reasons"][10] == "stop: test" and data["model_size"][-1] == 4
    assert data["clearance_mm"] == [50.0] * 21
    anim = tracks(html)
    assert "/meshcat/replay/arm_done" not in anim and "/meshcat/replay/arm_frozen" in anim
    # the crossing sphere where it is at every frame's time: at rest until 0.5 s, then 5 cm per frame
    keys = anim["/meshcat/replay/moving/0_crossing_sphere"][".position"]["keys"]
    assert [k["time"] for k in keys] == list(range(21))
    for k, ti in zip(keys, frames_t):
        np.testing.assert_allclose(k["value"], crossing.at(ti).center, atol=1e-9)
    assert keys[0]["value"] == keys[5]["value"] and keys[-1]["value"][1] == pytest.approx(-0.6 + 0.5 * 1.5)
    # the late sphere is drawn from 1 s on only
    seen = [k["value"] for k in anim["/meshcat/replay/moving/1_late_sphere"][".visible"]["keys"]]
    assert seen == [ti >= 1.0 - 1e-9 for ti in frames_t]
    # the sensed model as it grows: one sphere slot per sphere, scaled to its radius, visible once it exists
    assert [k["value"] for k in anim["/meshcat/replay/sensed/0"][".visible"]["keys"]] == [ti >= 0.5 - 1e-9
                                                                                         for ti in frames_t]
    scale = anim["/meshcat/replay/sensed/1"][".scale"]["keys"]  # the second sphere, from 1 s on
    assert [k["time"] for k in scale] == list(range(10, 21))
    for k in scale:
        assert k["value"] == pytest.approx([0.02 + 0.01 * (0.1 * k["time"] - 1.0)] * 3)
    # a track that would hold one value is set on its node instead (three.js misplaces it at the end otherwise)
    assert set(anim["/meshcat/replay/sensed/3"]) == {".visible"}  # on the last frame only: one place, one size
    static = [c for c in commands(html) if c["type"] == "set_transform" and c["path"] == "/meshcat/replay/sensed/3"]
    np.testing.assert_allclose(np.reshape(static[-1]["matrix"], (4, 4)).T,
                               [[0.02, 0, 0, 0.5], [0, 0.02, 0, 0.4], [0, 0, 0.02, 0.3], [0, 0, 0, 1]], atol=1e-6)
    crit = [k["value"] for k in anim["/meshcat/replay/critical/0"][".visible"]["keys"]]
    assert crit == [st == "avoiding" for st in data["status"]]


def test_closed_loop_replay_keeps_the_spheres_nearest_the_arm(meshcat, arm, tmp_path):
    run = _closed_loop_run(arm)
    html = viz.replay_closed_loop(tmp_path, arm, run, fps=10, scene=NO_CONES, max_spheres=2).read_text()
    anim = tracks(html)
    assert "/meshcat/replay/sensed/1" in anim and "/meshcat/replay/sensed/2" not in anim
    assert hud(html)["model_size"][-1] == 4  # the HUD counts the whole model


def test_browser_shows_the_obstacle_moving(meshcat, chromium, arm, tmp_path):
    W, H = 640, 480
    run = _closed_loop_run(arm, n=101)
    run.sensed_spheres, run.critical_points = (), ()  # the arm at rest, in one colour, and the moving sphere only
    run.status = ("moving",) * len(run.t)
    crossing = CrossingSphere((0.45, -0.5, 0.15), (0.0, 1.0, 0.0), 0.08)  # 1 m/s along +Y, in front of the camera
    html = viz.replay_closed_loop(tmp_path, arm, run, world=World([], [crossing]), fps=10,
                                  scene=viz.ReplayScene(triplets=(), targets=np.zeros((0, 3))))
    shots = [np.asarray(Image.open(viz.screenshot(html, tmp_path / f"t{t}.png", t=t, hud=False, width=W, height=H,
                                                  chromium=chromium)).convert("RGB")).astype(int) for t in (0.0, 1.0)]
    diff = np.abs(shots[0] - shots[1]).max(axis=2) > 40
    assert diff.sum() > 400, f"only {diff.sum()} pixels changed"
    # what changed is where the sphere was and where it is (the arm is at rest)
    boxes = []
    for ti in (0.0, 1.0):
        c = np.asarray(crossing.at(ti).center)
        ring = c + 0.08 * np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])
        uv = viz.project(ring, W, H)
        boxes.append((uv.min(axis=0) - 8, uv.max(axis=0) + 8))
    vs, us = np.nonzero(diff)
    inside = np.zeros(len(us), bool)
    for lo, hi in boxes:
        inside |= (us >= lo[0]) & (us <= hi[0]) & (vs >= lo[1]) & (vs <= hi[1])
    assert inside.mean() > 0.97, f"{1 - inside.mean():.3f} of the changed pixels are away from the sphere"
    for lo, hi in boxes:  # both positions changed
        box = diff[int(lo[1]):int(hi[1]), int(lo[0]):int(hi[0])]
        assert box.sum() > 100


def test_replay_quaternions_match_meshcat():
    """The replay's own rotation-to-quaternion conversion gives meshcat's quaternion (its eigen-decomposition)."""
    pytest.importorskip("meshcat")
    from meshcat import transformations as tf

    rng = np.random.default_rng(7)
    mats = [pin.SE3.Random().homogeneous for _ in range(2000)]
    mats += [np.diag([1.0, -1.0, -1.0, 1.0]), np.diag([-1.0, 1.0, -1.0, 1.0]), np.diag([-1.0, -1.0, 1.0, 1.0]),
             np.eye(4)]
    for k in range(200):  # rotations near the half turns, where the largest-component branches switch
        axis = rng.standard_normal(3)
        mats.append(pin.SE3(pin.exp3(np.pi * (1 - 1e-9 * k) * axis / np.linalg.norm(axis)), np.zeros(3)).homogeneous)
    for M in mats:
        w, x, y, z = tf.quaternion_from_matrix(M)
        mine = np.array(viz.quaternion_xyzw(M))
        ref = np.array([x, y, z, w])
        assert np.allclose(mine, ref, atol=1e-9) or (abs(w) < 1e-6 and np.allclose(mine, -ref, atol=1e-9)), M
