"""The 3D replay (planner.viz): a self-contained replay.html, and what headless chromium renders of it."""

from __future__ import annotations

import json
import os
import re

import numpy as np
import pytest

import robots
from planner import viz
from planner.obstacles import Box, Column, Sphere, Wall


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
    path = viz.write_replay(tmp_path / "out", arm, q, 0.25, obstacles=obstacles, critical_points=crit,
                            status=["ok", "frozen", "ok", "ok"], coefficients=[np.array([0.0, 0.1, -0.2])] * 4,
                            targets=np.array([[0.7, -0.7, 0.15], [0.7, 0.7, 0.15]]), title="unit")
    assert path == tmp_path / "out" / "replay.html"
    html = path.read_text()
    assert 200_000 < len(html) < 20_000_000
    # no network references: no external scripts, styles, images or fetches
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", html, re.I)
    assert not re.search(r"""<script[^>]*\bsrc\s*=""", html, re.I)
    assert not re.search(r"""fetch\(\s*["']https?://""", html, re.I)
    assert html.count('fetch("data:application/octet-binary;base64,') > 10  # the drawing commands, inline
    data = json.loads(re.search(r"var R = (\{.*?\});\n", html).group(1))
    assert data["status"] == ["ok", "frozen", "failed", "ok"]  # the NaN row is a failed frame
    assert data["n_critical"] == [0, 1, 0, 0]
    assert data["dt"] == 0.25


def test_replay_refuses_bad_input(meshcat, arm, tmp_path):
    with pytest.raises(ValueError, match="dt"):
        viz.write_replay(tmp_path, arm, _frames(arm), 0.0)
    with pytest.raises(ValueError, match="shape"):
        viz.write_replay(tmp_path, arm, np.zeros((3, arm.nq + 1)), 0.1)
    with pytest.raises(ValueError, match="status"):
        viz.write_replay(tmp_path, arm, _frames(arm), 0.1, status=["ok", "moving", "ok"])
    with pytest.raises(KeyError, match="no_such_triplet"):
        viz.write_replay(tmp_path, arm, _frames(arm), 0.1, triplets=["no_such_triplet"])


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
    from PIL import Image

    W, H = 640, 480
    q = _frames(arm, 3)
    status = ["ok", "ok", "frozen"]
    html = viz.write_replay(tmp_path, arm, q, 0.5, status=status, triplets=(), title="browser test")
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


def _commands(html: str) -> list[dict]:
    import base64

    import umsgpack

    return [umsgpack.unpackb(base64.b64decode(b))
            for b in re.findall(r'fetch\("data:application/octet-binary;base64,([^"]+)"\)', html)]


def test_animation_places_links_and_cones_by_forward_kinematics(meshcat, arm, tmp_path):
    q = _frames(arm, 3)
    html = viz.write_replay(tmp_path, arm, q, 0.5).read_text()
    anim = next(c for c in _commands(html) if c["type"] == "set_animation")
    tracks = {a["path"]: {t["name"]: t for t in a["clip"]["tracks"]} for a in anim["animations"]}
    for name in arm.sensor_frames:
        keys = tracks[f"/meshcat/replay/cones/{name}"][".position"]["keys"]
        for i in range(len(q)):
            expected = arm.frame_placement(q[i], name).translation
            np.testing.assert_allclose(keys[i]["value"], expected, atol=1e-6, err_msg=f"cone {name} frame {i}")
    go = arm.collision_model.geometryObjects[2]
    keys = tracks[f"/meshcat/replay/arm_ok/collisions/{go.name}"][".position"]["keys"]
    for i in range(len(q)):
        arm.update_collision(q[i])
        np.testing.assert_allclose(keys[i]["value"], arm.collision_data.oMg[2].translation, atol=1e-6)
    visible = [k["value"] for k in tracks["/meshcat/replay/arm_frozen"][".visible"]["keys"]]
    assert visible == [False, False, False]


def test_replay_is_skipped_with_a_reason_without_meshcat(arm, tmp_path, monkeypatch, capsys):
    def missing():
        raise viz.ViewerUnavailable("the 3D replay needs meshcat (No module named 'meshcat'); install it with: ...")

    monkeypatch.setattr(viz, "_import_meshcat", missing)
    assert viz.replay_or_skip(tmp_path, arm, _frames(arm), 0.1) is None
    assert "3D replay skipped: the 3D replay needs meshcat" in capsys.readouterr().out
    assert not (tmp_path / "replay.html").exists()
