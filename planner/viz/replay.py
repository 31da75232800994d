"""3D replay of a planned, smoothed or closed-loop motion: one self-contained ``replay.html`` (meshcat).

The entry points: :func:`replay_or_skip` writes a
:class:`~planner.viz.replay_scene.Replay` (or says why it cannot: meshcat is an
optional extra), :func:`replay_trajectory` replays a
:class:`planner.model.trajectory.Trajectory` and :func:`replay_closed_loop` a run
of the reactive controller (:class:`planner.runs.closed_loop.ClosedLoopRun`,
e.g. ``planner run`` and ``experiments/moving_obstacles.py``): the arm in the
colour of the controller's status (:data:`CLOSED_LOOP_COLORS`: moving,
avoiding, freezing, frozen, resuming, done), the world's moving obstacles
where they are at every frame's time, the sensed model as it was at that
moment (spheres with the inflated radii the controller keeps clear of) and
the critical points in use.

The parts, one concept each: what a replay shows
(:mod:`planner.viz.replay_scene`), the meshcat animation writer
(:mod:`planner.viz.meshcat_writer`, :mod:`planner.viz.meshcat_geometry`), the
HUD (:mod:`planner.viz.hud`), stills by headless chromium
(:mod:`planner.viz.browser`) and the local server (:mod:`planner.viz.server`);
their public names are importable from here. ``replay.html#t=2.5`` opens the
animation paused at 2.5 s (``&hud=0`` hides the HUD). Units: m, rad, s.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import numpy as np

from planner.core.errors import InvalidSetting
from planner.model.geometry import segment_distances
from planner.viz.browser import CHROMIUM_FLAGS, find_chromium, project, screenshot
from planner.viz.meshcat_geometry import quaternion_xyzw
from planner.viz.meshcat_writer import ViewerUnavailable, write_replay
from planner.viz.replay_scene import (CAMERA_POSITION, CLOSED_LOOP_COLORS, STATUS_COLORS, Replay, ReplayFrames,
                                      ReplayScene, held_configurations)
from planner.viz.server import find_replay, serve
from robots.arm import Arm

log = logging.getLogger(__name__)

__all__ = ["CAMERA_POSITION", "CHROMIUM_FLAGS", "CLOSED_LOOP_COLORS", "STATUS_COLORS", "Replay", "ReplayFrames",
           "ReplayScene", "ViewerUnavailable", "find_chromium", "find_replay", "held_configurations", "project",
           "quaternion_xyzw", "replay_closed_loop", "replay_or_skip", "replay_trajectory", "screenshot", "serve",
           "write_replay"]


def replay_or_skip(out_dir: Path | str, replay: Replay, *, filename: str = "replay.html") -> Path | None:
    """:func:`~planner.viz.meshcat_writer.write_replay`, or ``None`` with a printed and logged reason when
    meshcat is not installed."""
    try:
        path = write_replay(out_dir, replay, filename=filename)
    except ViewerUnavailable as exc:
        msg = f"3D replay skipped: {exc}"
        log.warning(msg)
        print(msg)
        return None
    print(f"3D replay: {path} (open it in a browser, or: planner view {path.parent})")
    return path


def _positive_fps(fps: float) -> None:
    if not (np.isfinite(fps) and fps > 0):
        raise InvalidSetting(f"fps must be positive, got {fps}")


def replay_trajectory(out_dir: Path | str, arm: Arm, trajectory, *, scene: ReplayScene | None = None,
                      fps: float = 20.0, title: str = "", filename: str = "replay.html") -> Path | None:
    """:func:`replay_or_skip` of a :class:`planner.model.trajectory.Trajectory` in ``scene``, sampled at ``fps``
    frames per second (1/s) from its first to its last time."""
    _positive_fps(fps)
    t0, t1 = float(trajectory.t[0]), float(trajectory.t[-1])
    times = t0 + np.arange(int(np.floor((t1 - t0) * fps + 1e-9)) + 1) / fps
    q = trajectory.sample(times)[0]
    return replay_or_skip(out_dir, Replay(arm, ReplayFrames(q, 1.0 / fps), scene or ReplayScene(), title=title),
                          filename=filename)


def replay_closed_loop(out_dir: Path | str, arm: Arm, run, *, world=None, scene: ReplayScene | None = None,
                       fps: float = 10.0, max_spheres: int = 60, title: str = "",
                       filename: str = "replay.html") -> Path | None:
    """:func:`replay_or_skip` of a :class:`planner.runs.closed_loop.ClosedLoopRun`, ``fps`` frames per second (1/s).

    The run's periods are sampled every ``round(1 / (fps dt))`` periods (the last period always drawn).
    Every frame shows the arm where it was at that period in the colour of the controller's status
    (:data:`CLOSED_LOOP_COLORS`), the critical points in use, the sensed model as it was (at most the
    ``max_spheres`` spheres nearest the arm, with the inflated radii the controller keeps clear of), and,
    from ``world`` (a :class:`planner.world.truth.World`), its static obstacles and its moving ones where they
    are at that time (they take the place of ``scene``'s obstacles); the HUD adds the reason of a freeze,
    the true clearance, the run's clock, the longest control step (ms) since the previous frame and the deadline
    misses so far (:attr:`~planner.runs.closed_loop.ClosedLoopRun.late`). ``scene`` gives the cones and the task
    path (default: the run's targets).
    """
    _positive_fps(fps)
    n = len(run.t)
    if n == 0:
        raise InvalidSetting("the run has no period to draw")
    period = run.dt if n > 1 else 1.0 / fps
    step = max(1, int(round(1.0 / (fps * period))))
    idx = list(range(0, n, step))
    if idx[-1] != n - 1:
        idx.append(n - 1)
    sensed = None
    if len(run.sensed_spheres) == n:
        sensed = [_nearest_spheres(arm, run.q[i], run.sensed_spheres[i], max_spheres) for i in idx]
    crit = [run.critical_points[i] for i in idx] if len(run.critical_points) == n else None
    scene = scene or ReplayScene()
    if world is not None:
        scene = dataclasses.replace(scene, obstacles=tuple(world.static), moving=tuple(world.moving))
    if scene.targets is None:
        scene = dataclasses.replace(scene, targets=np.asarray(run.targets, float))
    frames = ReplayFrames(run.q[idx], step * period, t0=float(run.t[0]), times=run.t[idx],
                          status=[run.status[i] for i in idx], reasons=[run.reasons[i] for i in idx],
                          critical_points=crit, sensed=sensed, model_size=[int(run.model_size[i]) for i in idx],
                          clearance=[float(run.true_clearance[i]) for i in idx], **_timing(run, idx))
    return replay_or_skip(out_dir, Replay(arm, frames, scene, status_colors=CLOSED_LOOP_COLORS, title=title),
                          filename=filename)


def _timing(run, idx: list[int]) -> dict:
    """The HUD's timing of the frames ``idx`` of a run: per frame the longest step (ms) over the periods since the
    previous frame (None when no step ran there) and the deadline misses so far; the run's clock."""
    step = np.asarray(getattr(run, "step_s", np.zeros(0)), float) * 1e3
    late = getattr(run, "late", None)
    if len(step) != len(run.t) or late is None or len(late) != len(run.t):
        return {}
    misses = np.cumsum(np.asarray(late, bool))
    longest, prev = [], -1
    for i in idx:
        seg = step[prev + 1 : i + 1]
        seg = seg[np.isfinite(seg)]
        longest.append(float(seg.max()) if seg.size else None)
        prev = i
    return {"step_ms": longest, "deadline_misses": [int(misses[i]) for i in idx], "clock": str(getattr(run, "clock", ""))}


def _nearest_spheres(arm: Arm, q: np.ndarray, spheres: np.ndarray, k: int) -> np.ndarray:
    """The ``k`` rows of ``spheres`` (S, 4) nearest the arm's chain at ``q`` (all of them when S <= k)."""
    s = np.asarray(spheres, float).reshape(-1, 4)
    if len(s) <= k:
        return s
    pts = arm.chain_points(q)
    d = segment_distances(pts[:-1], pts[1:], s[:, :3]).min(axis=0) - s[:, 3]
    return s[np.sort(np.argsort(d)[:k])]
