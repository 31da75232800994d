"""The meshcat animation writer: one self-contained ``replay.html`` of a :class:`~planner.viz.replay_scene.Replay`.

:func:`write_replay` records a :class:`meshcat.animation.Animation` of

* the arm, drawn from its Pinocchio collision model by
  :class:`pinocchio.visualize.MeshcatVisualizer` (capsules for the N-link arm)
  and placed at every frame by Pinocchio's forward kinematics, in the colour
  of the frame's status (one arm copy per status colour, only the copy of
  the frame's status visible; a failed frame is held at the last reached
  configuration);
* the obstacles and the floor, the moving obstacles where they are at every
  frame's time, the task path;
* the sensor cones of the triplets (apex at the triplet origin, along the
  frame's +X, the given half-angle and length);
* the active critical points (per frame: position and visibility), the
  configuration polynomial in the arm plane (one line strip per frame), the
  sensed model per frame (spheres scaled to their radii) and at the end;

then adds the HUD (:mod:`planner.viz.hud`). The page is written with
:meth:`meshcat.Visualizer.static_html` of a visualizer whose window is a
:class:`~planner.viz.scene_recorder.SceneRecorder` (the scene is recorded in
this process, no meshcat server is started): it carries the meshcat viewer
and every drawing command inline (1-5 MB, no network references) and plays
offline. meshcat is an optional dependency (``pip install
'polyshape-planner[viewer]'``): without it :func:`write_replay` raises
:class:`ViewerUnavailable`. Units: m, rad, s.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import numpy as np
import pinocchio as pin

from planner.core.errors import PlannerError
from planner.model.shape import ConfigurationPolynomial, from_plane, to_plane
from planner.viz.hud import add_hud, hud_data
from planner.viz.meshcat_geometry import (animate_pose, draw_obstacle, obstacle_shape, rot_x90, safe_name,
                                          translation)
from planner.viz import scene_recorder
from planner.viz.replay_scene import PreparedReplay, Replay, prepare
from planner.viz.scene_recorder import SceneRecorder

log = logging.getLogger(__name__)

FLOOR_COLOR = 0xB8B8B8
CONE_COLOR = 0x30A0D0
CRITICAL_COLOR = 0xD000D0
SENSED_COLOR = 0xE0C000
PATH_COLOR = 0x101010
SHAPE_COLOR = 0x2040FF
BACKGROUND = ((1.0, 1.0, 1.0), (0.88, 0.88, 0.88))


class ViewerUnavailable(PlannerError, ImportError):
    """meshcat (the optional ``viewer`` extra) is not installed."""


@dataclass(frozen=True)
class Meshcat:
    """The meshcat modules and the Pinocchio meshcat helpers the writer uses (imported on first use)."""

    meshcat: ModuleType
    geometry: ModuleType
    transformations: ModuleType
    Animation: type
    MeshcatVisualizer: type
    createCapsule: object


def import_meshcat() -> Meshcat:
    """The optional meshcat modules, or :class:`ViewerUnavailable` saying how to install them."""
    try:
        import meshcat
        import meshcat.geometry
        import meshcat.transformations
        from meshcat.animation import Animation
        from pinocchio.visualize import MeshcatVisualizer
        from pinocchio.visualize.meshcat_visualizer import createCapsule
    except ImportError as exc:
        raise ViewerUnavailable(
            f"the 3D replay needs meshcat ({exc}); install it with: pip install 'polyshape-planner[viewer]'"
        ) from exc
    if scene_recorder.msgpack is None:
        raise ViewerUnavailable("the 3D replay needs msgpack; install it with: pip install 'polyshape-planner[viewer]'")
    return Meshcat(meshcat, meshcat.geometry, meshcat.transformations, Animation, MeshcatVisualizer, createCapsule)


def write_replay(out_dir: Path | str, replay: Replay, *, filename: str = "replay.html") -> Path:
    """Write the self-contained 3D replay of ``replay`` (see the module docstring) to ``out_dir / filename``.

    ``out_dir`` is created. Returns the file's path.

    Raises:
        ViewerUnavailable: meshcat is not installed.
        ValueError: ``dt`` not positive, shapes that do not match the arm or the frames, no finite frame
            (:func:`planner.viz.replay_scene.prepare`).
        KeyError: a triplet the arm does not have.
    """
    mc = import_meshcat()
    prep = prepare(replay)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    vis = mc.meshcat.Visualizer(window=SceneRecorder())  # recorded here: no meshcat server
    _set_view(vis, replay.camera)
    root = vis["replay"]
    anim = mc.Animation(default_framerate=1.0 / replay.frames.dt)
    arm_nodes = _draw_arm_copies(mc, root, prep)
    _draw_scene(mc, root, prep)
    moving_nodes = _draw_moving(mc, root, prep)
    _draw_cones(mc, root, prep)
    n_slots, n_sensed = _draw_slots(mc, root, prep)
    shape_frames = _draw_shapes(mc, root, prep)
    _draw_final_model(mc, root, prep)
    for i in range(prep.n):
        _animate_frame(mc, anim.at_frame(root, i), prep, i, arm_nodes, moving_nodes, n_slots, n_sensed)
    for i in shape_frames:  # each frame's polynomial visible on that frame only
        track = [(0, False), (i, True), (i + 1, False)] if i > 0 else [(0, True), (1, False)]
        for frame, visible in track:
            if frame < prep.n:
                anim.at_frame(root, frame)[f"shape/{i}"].set_property("visible", "boolean", visible)
    _fix_constant_tracks(mc, anim, vis)
    vis.set_animation(anim, play=True, repetitions=1)
    html = vis.static_html()
    path = out / filename
    path.write_text(add_hud(html, hud_data(prep)), encoding="utf-8")
    log.info("replay written to %s (%d frames, %.1f s)", path, prep.n, (prep.n - 1) * replay.frames.dt)
    return path


def _set_view(vis, camera) -> None:
    """Background, no grid or axes (the floor replaces the grid; the axes' colours are the status colours),
    the camera at ``camera`` (world, m; meshcat's camera is Y-up)."""
    vis["/Background"].set_property("top_color", list(BACKGROUND[0]))
    vis["/Background"].set_property("bottom_color", list(BACKGROUND[1]))
    vis["/Grid"].set_property("visible", False)
    vis["/Axes"].set_property("visible", False)
    cx, cy, cz = (float(v) for v in camera)
    vis["/Cameras/default/rotated/<object>"].set_property("position", [cx, cz, -cy])


def _draw_arm_copies(mc: Meshcat, root, prep: PreparedReplay) -> dict[str, list[str]]:
    """One copy of the arm's collision model per status colour; returns each copy's geometry node names."""
    arm = prep.replay.arm
    arm_nodes: dict[str, list[str]] = {}
    for st, rgb in prep.palette.items():
        mv = mc.MeshcatVisualizer(arm.model, arm.collision_model, arm.collision_model)
        mv.initViewer(viewer=root)
        mv.loadViewerModel(rootNodeName=f"arm_{st}", collision_color=[*rgb, 1.0])
        mv.displayCollisions(True)
        mv.displayVisuals(False)
        arm_nodes[st] = [mv.getViewerNodeName(go, pin.GeometryType.COLLISION)
                         for go in arm.collision_model.geometryObjects]
    return arm_nodes


def _draw_scene(mc: Meshcat, root, prep: PreparedReplay) -> None:
    """The floor, the base column up to the shoulder (not in the model), the static obstacles."""
    mg, arm, scene = mc.geometry, prep.replay.arm, prep.replay.scene
    if scene.floor:
        root["floor"].set_object(mg.Box([3.0, 3.0, 0.01]), mg.MeshLambertMaterial(color=FLOOR_COLOR))
        root["floor"].set_transform(translation([0.0, 0.0, -0.0051]))
    if arm.is_planar_chain and arm.shoulder_height:
        root["base"].set_object(mg.Cylinder(float(arm.shoulder_height), 0.03), mg.MeshLambertMaterial(color=0x303030))
        root["base"].set_transform(translation([0.0, 0.0, arm.shoulder_height / 2]) @ rot_x90())
    for k, ob in enumerate(scene.obstacles):
        draw_obstacle(root[f"obstacles/{k}_{getattr(ob, 'name', 'obstacle')}"], ob, mg, mc.createCapsule)


def _draw_moving(mc: Meshcat, root, prep: PreparedReplay) -> list[tuple[str, object]]:
    """The moving obstacles, drawn once in the shape of their first appearance; then the task path.

    Returns ``(node name, moving obstacle)`` of those drawn."""
    mg, scene = mc.geometry, prep.replay.scene
    moving_nodes = []
    for k, mob in enumerate(scene.moving):
        first = next((o for o in (mob.at(float(t)) for t in prep.times) if o is not None), None)
        label = getattr(mob, "name", None) or getattr(first, "name", None) or "moving"
        name = f"moving/{k}_{safe_name(label)}"
        if first is not None and draw_obstacle(root[name], first, mg, mc.createCapsule):
            moving_nodes.append((name, mob))
    if scene.targets is not None and len(scene.targets) > 1:
        root["target_path"].set_object(mg.Line(mg.PointsGeometry(np.asarray(scene.targets, float).T),
                                               mg.LineBasicMaterial(color=PATH_COLOR, linewidth=2)))
    return moving_nodes


def _draw_cones(mc: Meshcat, root, prep: PreparedReplay) -> None:
    """The sensor cones: apex at the triplet origin, opening along the frame's +X, ``cone_half_angle`` (rad)."""
    mg, scene = mc.geometry, prep.replay.scene
    r_cone = scene.cone_length * math.tan(scene.cone_half_angle)
    shape_T = translation([scene.cone_length / 2, 0.0, 0.0])
    shape_T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # +Y (the apex side) to -X
    for name in prep.triplets:
        node = root[f"cones/{name}/shape"]
        node.set_object(mg.Cylinder(scene.cone_length, radiusTop=0.0, radiusBottom=r_cone),
                        mg.MeshLambertMaterial(color=CONE_COLOR, opacity=0.25, transparent=True))
        node.set_transform(shape_T)


def _draw_slots(mc: Meshcat, root, prep: PreparedReplay) -> tuple[int, int]:
    """Critical-point slots and sensed-sphere slots (a unit sphere, scaled per frame); returns their counts."""
    mg = mc.geometry
    crit = prep.critical_points
    n_slots = max((len(c) for c in crit), default=0) if crit is not None else 0
    for k in range(n_slots):
        root[f"critical/{k}"].set_object(mg.Sphere(0.015), mg.MeshLambertMaterial(color=CRITICAL_COLOR))
    n_sensed = max((len(x) for x in prep.sensed), default=0) if prep.sensed is not None else 0
    for k in range(n_sensed):
        root[f"sensed/{k}"].set_object(mg.Sphere(1.0), mg.MeshLambertMaterial(
            color=SENSED_COLOR, opacity=0.35, transparent=True))
    return n_slots, n_sensed


def _draw_shapes(mc: Meshcat, root, prep: PreparedReplay) -> list[int]:
    """The configuration polynomial in the arm plane, one line per frame (planar chains); returns the frames."""
    mg, arm = mc.geometry, prep.replay.arm
    shape_frames = []
    if prep.coefficients is None or not arm.is_planar_chain:
        return shape_frames
    q = prep.q
    for i in range(prep.n):
        a = np.asarray(prep.coefficients[i], float)
        if not prep.finite[i] or a.size == 0 or not np.all(np.isfinite(a)):
            continue
        X_tip = float(to_plane(arm.chain_points(q[i])[-1], q[i, 0], arm.shoulder_height)[0])
        X = np.linspace(0.0, X_tip, 120)
        pts = from_plane(np.column_stack([X, ConfigurationPolynomial(a)(X)]), q[i, 0], arm.shoulder_height)
        root[f"shape/{i}"].set_object(mg.Line(mg.PointsGeometry(pts.T),
                                              mg.LineBasicMaterial(color=SHAPE_COLOR, linewidth=2)))
        shape_frames.append(i)
    return shape_frames


def _draw_final_model(mc: Meshcat, root, prep: PreparedReplay) -> None:
    """The sensed model at the end of the run (shown on the last frame)."""
    mg = mc.geometry
    for k, (sx, sy, sz, rho) in enumerate(prep.sensed_final):
        root[f"sensed_end/{k}"].set_object(mg.Sphere(float(rho)),
                                           mg.MeshLambertMaterial(color=SENSED_COLOR, opacity=0.35, transparent=True))
        root[f"sensed_end/{k}"].set_transform(translation([sx, sy, sz]))


def _animate_frame(mc: Meshcat, f, prep: PreparedReplay, i: int, arm_nodes: dict, moving_nodes: list,
                   n_slots: int, n_sensed: int) -> None:
    """The keys of frame ``i``: the arm copy of its status placed by forward kinematics, the cones, the critical
    points, the final model's visibility, the moving obstacles, the sensed spheres."""
    arm = prep.replay.arm
    arm.update_collision(prep.q[i])  # forward kinematics and geometry placements (Pinocchio)
    pin.updateFramePlacements(arm.model, arm.data)  # the triplet frames of the cones
    for st, nodes in arm_nodes.items():
        f[f"arm_{st}"].set_property("visible", "boolean", prep.status[i] == st)
        for j, node in enumerate(nodes):
            animate_pose(f[node], arm.collision_data.oMg[j].homogeneous)
    for name in prep.triplets:
        animate_pose(f[f"cones/{name}"], arm.data.oMf[arm.frame_id(name)].homogeneous)
    crit = prep.critical_points
    cps = np.asarray(crit[i], float).reshape(-1, 3) if crit is not None else ()
    for k in range(n_slots):
        visible = k < len(cps)
        f[f"critical/{k}"].set_property("visible", "boolean", visible)
        if visible:
            animate_pose(f[f"critical/{k}"], translation(cps[k]))
    f["sensed_end"].set_property("visible", "boolean", i == prep.n - 1)
    for name, mob in moving_nodes:
        ob = mob.at(float(prep.times[i]))
        f[name].set_property("visible", "boolean", ob is not None)
        if ob is not None:
            animate_pose(f[name], obstacle_shape(ob, mc.geometry, mc.createCapsule)[1])
    for k in range(n_sensed):
        visible = k < len(prep.sensed[i])
        f[f"sensed/{k}"].set_property("visible", "boolean", visible)
        if visible:
            sx, sy, sz, rho = (float(v) for v in prep.sensed[i][k])
            animate_pose(f[f"sensed/{k}"], translation([sx, sy, sz]))
            f[f"sensed/{k}"].set_property("scale", "vector3", [max(rho, 1e-4)] * 3)


def _fix_constant_tracks(mc: Meshcat, anim, vis) -> None:
    """Take every track whose keys all hold one value out of ``anim`` and set that value on its node instead.

    meshcat's viewer (meshcat 0.3.2, in headless chromium) draws a node whose placement tracks hold a single
    value (an arm at rest, a sensed sphere seen on one frame) at its un-animated placement instead; a static
    value is drawn the same at every time. Position, orientation and scale go into one static transform
    (meshcat replays a node's properties before its transform, and a transform sets all three); a track
    that varies keeps animating its part of it.
    """
    for path in list(anim.clips):
        clip = anim.clips[path]
        node = mc.meshcat.Visualizer.view_into(vis.window, path)
        const = {name: t.values[0] for name, t in clip.tracks.items()
                 if t.values and all(v == t.values[0] for v in t.values[1:])}
        if not const:
            continue
        if const.keys() & {"position", "quaternion", "scale"}:
            first = {name: t.values[0] for name, t in clip.tracks.items()}
            x, y, z, w = first.get("quaternion", [0.0, 0.0, 0.0, 1.0])
            T = mc.transformations.quaternion_matrix([w, x, y, z])
            T[:3, :3] = T[:3, :3] * np.asarray(first.get("scale", [1.0, 1.0, 1.0]), float)[None, :]
            T[:3, 3] = first.get("position", [0.0, 0.0, 0.0])
            node.set_transform(T)
        for name, value in const.items():
            if name not in ("position", "quaternion", "scale"):
                node.set_property(name, value)
            del clip.tracks[name]
        if not clip.tracks:
            del anim.clips[path]
