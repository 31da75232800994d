"""3D replay of a planned or smoothed motion: one self-contained ``replay.html`` (meshcat).

:func:`write_replay` records a :class:`meshcat.animation.Animation` of

* the arm, drawn from its Pinocchio collision model by
  :class:`pinocchio.visualize.MeshcatVisualizer` (capsules for the N-link arm)
  and placed at every frame by Pinocchio's forward kinematics; it is drawn
  in the colour of the waypoint's status: :data:`STATUS_COLORS` (``ok`` green,
  ``frozen`` orange, ``failed`` red, held at the last reached configuration);
* the obstacles, from their ``coal_geometry()`` (sphere, cylinder = column,
  box, capsule; a half-space = wall as a 3 m x 3 m x 2 cm slab), and the floor;
* the sensor cones of the triplets (apex at the triplet origin, along the
  frame's +X, half-angle of the sensor model, ``cone_length`` long);
* the active critical points (per frame: position and visibility), the
  configuration polynomial in the arm plane (one line strip per frame), the
  target path, and the sensed model at the end of the run (``PlannedPath``
  keeps only the final model: it is shown on the last frame);
* a HUD line (time, base angle, status and reason, critical points, sensed
  spheres, true clearance when given) and a legend.

:func:`replay_closed_loop` replays a run of the reactive controller
(:class:`planner.runs.closed_loop.ClosedLoopRun`, e.g. ``planner run`` and
``experiments/moving_obstacles.py``): the arm in the colour of the
controller's status (:data:`CLOSED_LOOP_COLORS`: moving, avoiding, freezing,
frozen, resuming, done), the world's moving obstacles where they are at every
frame's time (their ``at(t)``), the sensed model as it was at that moment
(spheres with the inflated radii the controller keeps clear of) and the
critical points in use.

Both write the page with :meth:`meshcat.Visualizer.static_html`: it carries
the meshcat viewer and every drawing command inline (1-5 MB, no network
references) and plays offline; it seeks only once every command is handled. ``replay.html#t=2.5`` opens the animation
paused at 2.5 s (``&hud=0`` hides the HUD); :func:`screenshot` takes a still
of it with headless chromium (that is how the browser test and
``planner view --screenshot`` work).

meshcat is an optional dependency (``pip install 'polyshape-planner[viewer]'``);
without it :func:`write_replay` raises :class:`ViewerUnavailable` and
:func:`replay_or_skip` logs why and returns ``None``. Units: m, rad, s.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin

from robots.arm import Arm
from planner.core.errors import InvalidSetting, MissingFile, PlannerError, SolverError

log = logging.getLogger(__name__)

#: RGB in [0, 1] of the arm for each waypoint status
STATUS_COLORS = {"ok": (0.10, 0.65, 0.20), "frozen": (1.00, 0.55, 0.00), "failed": (0.85, 0.10, 0.10)}
#: RGB in [0, 1] of the arm for each status of the reactive controller (:data:`planner.planning.status.CONTROL_STATUSES`)
CLOSED_LOOP_COLORS = {"moving": (0.10, 0.65, 0.20), "avoiding": (0.15, 0.35, 0.90), "freezing": (0.80, 0.10, 0.35),
                      "frozen": (1.00, 0.55, 0.00), "resuming": (0.00, 0.65, 0.65), "done": (0.05, 0.40, 0.15)}
OBSTACLE_COLOR = 0x5A4A6A
FLOOR_COLOR = 0xB8B8B8
CONE_COLOR = 0x30A0D0
CRITICAL_COLOR = 0xD000D0
SENSED_COLOR = 0xE0C000
PATH_COLOR = 0x101010
SHAPE_COLOR = 0x2040FF
BACKGROUND = ((1.0, 1.0, 1.0), (0.88, 0.88, 0.88))

#: default camera position (world frame, m); the camera looks at the world origin
CAMERA_POSITION = (1.0, -0.85, 0.8)
#: meshcat's default camera: vertical field of view, deg
CAMERA_FOV_DEG = 75.0

#: half-size (m) of the slab that stands for a half-space (a wall), and its thickness (m)
WALL_HALF_SIZE, WALL_THICKNESS = 1.5, 0.02


class ViewerUnavailable(PlannerError, ImportError):
    """meshcat (the optional ``viewer`` extra) is not installed."""


def _import_meshcat():
    try:
        import meshcat
        import meshcat.animation
        import meshcat.geometry
        from pinocchio.visualize import MeshcatVisualizer
        from pinocchio.visualize.meshcat_visualizer import createCapsule
    except ImportError as exc:
        raise ViewerUnavailable(
            f"the 3D replay needs meshcat ({exc}); install it with: pip install 'polyshape-planner[viewer]'"
        ) from exc
    return meshcat, MeshcatVisualizer, createCapsule


def _hex(rgb: Sequence[float]) -> int:
    r, g, b = (int(round(255 * float(c))) for c in rgb[:3])
    return (r << 16) | (g << 8) | b


def _rot_x90() -> np.ndarray:
    """Homogeneous rotation taking meshcat's cylinder axis (+Y) to coal's (+Z)."""
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]
    return T


def _rotation_z_to(n: np.ndarray) -> np.ndarray:
    """A rotation matrix whose third column is the unit vector ``n``."""
    n = n / np.linalg.norm(n)
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(a, n)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(n, x), n])


def held_configurations(q_frames: np.ndarray) -> np.ndarray:
    """``q_frames`` (F, nq) with every non-finite row replaced by the last finite one before it (rad).

    Raises:
        ValueError: no finite row at all (nothing to draw).
    """
    q = np.array(q_frames, dtype=float)
    ok = np.all(np.isfinite(q), axis=1)
    if not np.any(ok):
        raise InvalidSetting("no finite configuration to draw")
    last = q[int(np.argmax(ok))]
    for i in range(len(q)):
        if ok[i]:
            last = q[i]
        else:
            q[i] = last
    return q


def project(points: np.ndarray, width: int, height: int, camera: Sequence[float] = CAMERA_POSITION,
            fov_deg: float = CAMERA_FOV_DEG) -> np.ndarray:
    """Pixel coordinates ``(u, v)`` (u right, v down, px) of world points (K, 3) in m, as the replay's camera sees them.

    The replay's camera sits at ``camera`` (world, m), looks at the world origin with +Z up and has
    meshcat's perspective (``fov_deg`` vertical, aspect ``width / height``).
    """
    c = np.asarray(camera, float)
    f = -c / np.linalg.norm(c)  # forward
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    d = np.asarray(points, float).reshape(-1, 3) - c
    x, y, z = d @ r, d @ u, d @ f
    t = math.tan(math.radians(fov_deg) / 2)
    ndc_x = x / (z * t * width / height)
    ndc_y = y / (z * t)
    return np.column_stack([(ndc_x + 1) / 2 * width, (1 - ndc_y) / 2 * height])


def _per_frame(planned, name: str, n: int):
    """``planned.<name>`` when ``planned`` is given and has one entry per frame, else None."""
    if planned is None:
        return None
    v = getattr(planned, name, None)
    return v if v is not None and len(v) == n else None


def write_replay(
    out_dir: Path | str,
    arm: Arm,
    q_frames: np.ndarray | None,
    dt: float,
    *,
    obstacles: Sequence = (),
    moving: Sequence = (),
    t0: float = 0.0,
    planned=None,
    status: Sequence[str] | None = None,
    status_colors: dict | None = None,
    reasons: Sequence[str] | None = None,
    critical_points: Sequence[np.ndarray] | None = None,
    coefficients: Sequence[np.ndarray] | None = None,
    targets: np.ndarray | None = None,
    sensed_spheres: np.ndarray | None = None,
    sensed_per_frame: Sequence[np.ndarray] | None = None,
    model_size: Sequence[int] | None = None,
    clearance: Sequence[float] | None = None,
    times: Sequence[float] | None = None,
    triplets: Sequence[str] | None = None,
    cone_length: float = 0.25,
    cone_half_angle: float = math.radians(7.5),
    floor: bool = True,
    camera: Sequence[float] = CAMERA_POSITION,
    title: str = "",
    filename: str = "replay.html",
) -> Path:
    """Write a self-contained 3D replay (see the module docstring); returns its path.

    Args:
        out_dir: folder of the file (created).
        arm: the robot (its Pinocchio model and collision model are drawn).
        q_frames: configurations, (F, nq), rad, one per frame (NaN rows: held at the last finite
            one and drawn as ``failed``); ``None`` takes ``planned.q``.
        dt: time between frames, s (> 0).
        obstacles: objects with ``coal_geometry()`` (the planner's obstacle classes).
        moving: moving obstacles (:class:`planner.world.moving.CrossingSphere`, :class:`~planner.world.moving.SwingingColumn`,
            :class:`~planner.world.moving.SlidingBox`, :class:`~planner.world.moving.Present`: objects with ``at(t)`` giving an
            obstacle, or None while absent), drawn where they are at every frame's time; each is a rigid
            body (the shape of its first appearance, moved by the placement at each frame).
        t0: time of frame 0, s (frame ``i`` is at ``t0 + i dt``, or ``times[i]``).
        planned: a :class:`planner.planning.path_planner.PlannedPath`: its status, reasons, critical points,
            polynomial coefficients, targets and final sensed model are drawn whenever it has one entry
            per frame (and the explicit arguments below are not given).
        status, reasons: per frame ``ok`` / ``frozen`` / ``failed`` and why; default all ``ok``.
        status_colors: the arm's colour (RGB in [0, 1]) for each status (default :data:`STATUS_COLORS`;
            :data:`CLOSED_LOOP_COLORS` for the reactive controller); with a palette of its own, only the
            statuses that occur get an arm copy in the file.
        critical_points: per frame, the (k, 3) active critical points, m.
        coefficients: per frame, the configuration polynomial ``a0..am`` (planar N-link arms only).
        targets: (K, 3) task path drawn as a line, m.
        sensed_spheres: (S, 4) rows ``(cx, cy, cz, rho)`` in m, shown on the last frame.
        sensed_per_frame: per frame, the (S_i, 4) sensed spheres ``(cx, cy, cz, rho)`` (m) of that moment
            (the closed loop's sensed model as it grows, inflates and forgets).
        model_size: per frame, spheres in the sensed model (HUD; default ``planned.model_size``).
        clearance: per frame, the true clearance (m; HUD only).
        times: per frame, its time (s; HUD only, default ``t0 + i dt``).
        triplets: names of the sensor-triplet frames whose cones are drawn (default: all of
            ``arm.sensor_frames``; ``()`` draws none).
        cone_length: drawn length of a sensor cone, m; cone_half_angle: its half-angle, rad.
        floor: draw the floor (z = 0).
        camera: camera position, world frame, m (it looks at the origin), see :func:`project`.
        title: shown in the HUD and as the page title.
        filename: name of the file in ``out_dir``.

    Raises:
        ViewerUnavailable: meshcat is not installed.
        ValueError: ``dt`` not positive, shapes that do not match the arm or the frames, no finite frame.
    """
    meshcat, MeshcatVisualizer, createCapsule = _import_meshcat()
    import meshcat.geometry as mg
    from meshcat.animation import Animation

    if not (np.isfinite(dt) and dt > 0):
        raise InvalidSetting(f"dt must be a positive time step in s, got {dt}")
    if q_frames is None:
        if planned is None:
            raise InvalidSetting("give q_frames or planned")
        q_frames = planned.q
    q_raw = np.asarray(q_frames, dtype=float)
    if q_raw.ndim != 2 or q_raw.shape[1] != arm.nq or len(q_raw) == 0:
        raise InvalidSetting(f"q_frames must have shape (F >= 1, {arm.nq}), got {q_raw.shape}")
    n = len(q_raw)
    q = held_configurations(q_raw)
    palette = dict(STATUS_COLORS if status_colors is None else status_colors)
    finite = np.all(np.isfinite(q_raw), axis=1)
    if not finite.all():
        palette.setdefault("failed", STATUS_COLORS["failed"])
    default_status = next(iter(palette))
    status = list(status if status is not None else (_per_frame(planned, "status", n) or [default_status] * n))
    status = [("failed" if not finite[i] else st) for i, st in enumerate(status)]
    if len(status) != n or any(st not in palette for st in status):
        raise InvalidSetting(f"status must be {n} entries of {sorted(palette)}")
    if status_colors is not None:  # a palette of its own: an arm copy for the statuses that occur only
        palette = {st: rgb for st, rgb in palette.items() if st in set(status)}
    reasons = list(reasons if reasons is not None else (_per_frame(planned, "reasons", n) or [""] * n))
    if critical_points is None:
        critical_points = _per_frame(planned, "critical_points", n)
    if coefficients is None:
        res = _per_frame(planned, "results", n)
        coefficients = [r.coefficients for r in res] if res is not None else None
    if targets is None and planned is not None:
        targets = planned.targets
    if sensed_spheres is None and planned is not None:
        sensed_spheres = getattr(planned, "sensed_spheres", None)
    if model_size is None:
        model_size = _per_frame(planned, "model_size", n)
    for name, v in (("sensed_per_frame", sensed_per_frame), ("model_size", model_size), ("clearance", clearance),
                    ("times", times)):
        if v is not None and len(v) != n:
            raise InvalidSetting(f"{name} must have one entry per frame ({n}), got {len(v)}")
    frame_t = (np.asarray(times, float) if times is not None else t0 + dt * np.arange(n))
    if triplets is None:
        triplets = list(arm.sensor_frames)

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints its server's URL
        vis = meshcat.Visualizer()
    try:
        vis["/Background"].set_property("top_color", list(BACKGROUND[0]))
        vis["/Background"].set_property("bottom_color", list(BACKGROUND[1]))
        vis["/Grid"].set_property("visible", False)  # the floor replaces the grid
        vis["/Axes"].set_property("visible", False)  # its colours are the status colours
        cx, cy, cz = (float(v) for v in camera)
        vis["/Cameras/default/rotated/<object>"].set_property("position", [cx, cz, -cy])  # meshcat's camera is Y-up
        root = vis["replay"]
        anim = Animation(default_framerate=1.0 / dt)

        # the arm: one copy per status colour, only the copy of the frame's status visible
        arm_nodes: dict[str, list[str]] = {}
        for st, rgb in palette.items():
            mv = MeshcatVisualizer(arm.model, arm.collision_model, arm.collision_model)
            mv.initViewer(viewer=root)
            mv.loadViewerModel(rootNodeName=f"arm_{st}", collision_color=[*rgb, 1.0])
            mv.displayCollisions(True)
            mv.displayVisuals(False)
            arm_nodes[st] = [mv.getViewerNodeName(go, pin.GeometryType.COLLISION)
                             for go in arm.collision_model.geometryObjects]
        # the scene
        if floor:
            root["floor"].set_object(mg.Box([3.0, 3.0, 0.01]), mg.MeshLambertMaterial(color=FLOOR_COLOR))
            root["floor"].set_transform(_translation([0.0, 0.0, -0.0051]))
        if arm.is_planar_chain and arm.shoulder_height:  # the base column up to the shoulder (not in the model)
            root["base"].set_object(mg.Cylinder(float(arm.shoulder_height), 0.03),
                                    mg.MeshLambertMaterial(color=0x303030))
            root["base"].set_transform(_translation([0.0, 0.0, arm.shoulder_height / 2]) @ _rot_x90())
        for k, ob in enumerate(obstacles):
            _draw_obstacle(root[f"obstacles/{k}_{getattr(ob, 'name', 'obstacle')}"], ob, mg, createCapsule)
        # moving obstacles: drawn once (the shape of their first appearance), placed at every frame
        moving_nodes = []  # (node name, the moving obstacle)
        for k, mob in enumerate(moving):
            first = next((o for o in (mob.at(float(t)) for t in frame_t) if o is not None), None)
            label = getattr(mob, "name", None) or getattr(first, "name", None) or "moving"
            name = f"moving/{k}_{_safe_name(label)}"
            if first is not None and _draw_obstacle(root[name], first, mg, createCapsule):
                moving_nodes.append((name, mob))
        if targets is not None and len(targets) > 1:
            root["target_path"].set_object(mg.Line(mg.PointsGeometry(np.asarray(targets, float).T),
                                                   mg.LineBasicMaterial(color=PATH_COLOR, linewidth=2)))
        # sensor cones (apex at the triplet origin, opening along the frame's +X)
        r_cone = cone_length * math.tan(cone_half_angle)
        shape_T = _translation([cone_length / 2, 0.0, 0.0])
        shape_T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # +Y (the apex side) to -X
        for name in triplets:
            arm.frame_id(name)  # KeyError with the arm's name for an unknown triplet
            node = root[f"cones/{name}/shape"]
            node.set_object(mg.Cylinder(cone_length, radiusTop=0.0, radiusBottom=r_cone),
                            mg.MeshLambertMaterial(color=CONE_COLOR, opacity=0.25, transparent=True))
            node.set_transform(shape_T)
        # critical-point slots
        n_slots = max((len(c) for c in critical_points), default=0) if critical_points is not None else 0
        for k in range(n_slots):
            root[f"critical/{k}"].set_object(mg.Sphere(0.015), mg.MeshLambertMaterial(color=CRITICAL_COLOR))
        # sensed-sphere slots (a unit sphere, scaled to the radius of the frame)
        sensed = ([np.asarray(x, float).reshape(-1, 4) for x in sensed_per_frame]
                  if sensed_per_frame is not None else None)
        n_sensed = max((len(x) for x in sensed), default=0) if sensed is not None else 0
        for k in range(n_sensed):
            root[f"sensed/{k}"].set_object(mg.Sphere(1.0), mg.MeshLambertMaterial(
                color=SENSED_COLOR, opacity=0.35, transparent=True))
        # the configuration polynomial in the arm plane, one line per frame
        shape_frames = []
        if coefficients is not None and arm.is_planar_chain:
            from planner.model.shape import ConfigurationPolynomial, from_plane, to_plane

            for i in range(n):
                a = np.asarray(coefficients[i], float)
                if not finite[i] or a.size == 0 or not np.all(np.isfinite(a)):
                    continue
                X_tip = float(to_plane(arm.chain_points(q[i])[-1], q[i, 0], arm.shoulder_height)[0])
                X = np.linspace(0.0, X_tip, 120)
                pts = from_plane(np.column_stack([X, ConfigurationPolynomial(a)(X)]), q[i, 0], arm.shoulder_height)
                root[f"shape/{i}"].set_object(mg.Line(mg.PointsGeometry(pts.T),
                                                      mg.LineBasicMaterial(color=SHAPE_COLOR, linewidth=2)))
                shape_frames.append(i)
        # the sensed model at the end of the run
        spheres = np.asarray(sensed_spheres, float).reshape(-1, 4) if sensed_spheres is not None else np.zeros((0, 4))
        for k, (sx, sy, sz, rho) in enumerate(spheres):
            root[f"sensed_end/{k}"].set_object(mg.Sphere(float(rho)),
                                               mg.MeshLambertMaterial(color=SENSED_COLOR, opacity=0.35, transparent=True))
            root[f"sensed_end/{k}"].set_transform(_translation([sx, sy, sz]))

        # the animation
        frame_ids = {name: arm.frame_id(name) for name in triplets}
        for i in range(n):
            f = anim.at_frame(root, i)
            arm.update_collision(q[i])  # forward kinematics and geometry placements (Pinocchio)
            pin.updateFramePlacements(arm.model, arm.data)  # the triplet frames of the cones
            for st, nodes in arm_nodes.items():
                f[f"arm_{st}"].set_property("visible", "boolean", status[i] == st)
                for j, node in enumerate(nodes):
                    _animate_pose(f[node], arm.collision_data.oMg[j].homogeneous)
            for name, fid in frame_ids.items():
                _animate_pose(f[f"cones/{name}"], arm.data.oMf[fid].homogeneous)
            cps = np.asarray(critical_points[i], float).reshape(-1, 3) if critical_points is not None else ()
            for k in range(n_slots):
                visible = k < len(cps)
                f[f"critical/{k}"].set_property("visible", "boolean", visible)
                if visible:
                    _animate_pose(f[f"critical/{k}"], _translation(cps[k]))
            f["sensed_end"].set_property("visible", "boolean", i == n - 1)
            for name, mob in moving_nodes:
                ob = mob.at(float(frame_t[i]))
                f[name].set_property("visible", "boolean", ob is not None)
                if ob is not None:
                    _animate_pose(f[name], _obstacle_shape(ob, mg, createCapsule)[1])
            for k in range(n_sensed):
                visible = k < len(sensed[i])
                f[f"sensed/{k}"].set_property("visible", "boolean", visible)
                if visible:
                    sx, sy, sz, rho = (float(v) for v in sensed[i][k])
                    _animate_pose(f[f"sensed/{k}"], _translation([sx, sy, sz]))
                    f[f"sensed/{k}"].set_property("scale", "vector3", [max(rho, 1e-4)] * 3)
        for i in shape_frames:
            track = [(0, False), (i, True), (i + 1, False)] if i > 0 else [(0, True), (1, False)]
            for frame, visible in track:
                if frame < n:
                    anim.at_frame(root, frame)[f"shape/{i}"].set_property("visible", "boolean", visible)
        _fix_constant_tracks(anim, vis)
        vis.set_animation(anim, play=True, repetitions=1)
        html = vis.static_html()
    finally:
        _close(vis)

    hud = {"title": title, "dt": dt, "status": status, "reasons": reasons,
           "base_deg": np.rad2deg(q[:, 0]).round(2).tolist(),
           "n_critical": [len(c) for c in critical_points] if critical_points is not None else [0] * n,
           "model_size": [int(m) for m in model_size] if model_size is not None else None,
           "clearance_mm": ([None if not np.isfinite(c) else round(1e3 * float(c), 1) for c in clearance]
                            if clearance is not None else None),
           "t": [round(float(t), 3) for t in frame_t],
           "colors": {k: "#%06x" % _hex(v) for k, v in palette.items()}}
    html = _add_hud(html, hud)
    path = out / filename
    path.write_text(html, encoding="utf-8")
    log.info("replay written to %s (%d frames, %.1f s)", path, n, (n - 1) * dt)
    return path


def replay_or_skip(*args, **kwargs) -> Path | None:
    """:func:`write_replay`, or ``None`` with a printed and logged reason when meshcat is not installed."""
    try:
        path = write_replay(*args, **kwargs)
    except ViewerUnavailable as exc:
        msg = f"3D replay skipped: {exc}"
        log.warning(msg)
        print(msg)
        return None
    print(f"3D replay: {path} (open it in a browser, or: planner view {path.parent})")
    return path


def scenario_kwargs(scenario) -> dict:
    """The :func:`write_replay` arguments a :class:`planner.world.scenario.Scenario` gives: its (true) obstacles,
    its triplets' cones (half-angle of its sensor model, length of its planner's sensed-model range), its path."""
    path = scenario.path
    return {"obstacles": tuple(scenario.obstacles), "triplets": tuple(scenario.triplets),
            "cone_half_angle": float(scenario.sensor.half_angle), "cone_length": float(scenario.settings.model_range),
            "targets": path.point(np.linspace(path.start, path.stop, 181))}


def replay_trajectory(out_dir: Path | str, arm: Arm, trajectory, *, fps: float = 20.0, **kwargs) -> Path | None:
    """:func:`replay_or_skip` of a :class:`planner.model.trajectory.Trajectory`, sampled at ``fps`` frames per second (1/s)."""
    if not (np.isfinite(fps) and fps > 0):
        raise InvalidSetting(f"fps must be positive, got {fps}")
    t0, t1 = float(trajectory.t[0]), float(trajectory.t[-1])
    times = t0 + np.arange(int(np.floor((t1 - t0) * fps + 1e-9)) + 1) / fps
    q = trajectory.sample(times)[0]
    return replay_or_skip(out_dir, arm, q, 1.0 / fps, **kwargs)


def replay_closed_loop(out_dir: Path | str, arm: Arm, run, *, world=None, fps: float = 10.0,
                       max_spheres: int = 60, **kwargs) -> Path | None:
    """:func:`replay_or_skip` of a :class:`planner.runs.closed_loop.ClosedLoopRun`, ``fps`` frames per second (1/s).

    The run's periods are sampled every ``round(1 / (fps dt))`` periods (the last period always drawn).
    Every frame shows the arm where it was at that period in the colour of the controller's status
    (:data:`CLOSED_LOOP_COLORS`), the critical points in use, the sensed model as it was (at most the
    ``max_spheres`` spheres nearest the arm, with the inflated radii the controller keeps clear of), and,
    from ``world`` (a :class:`planner.world.truth.World`), its static obstacles and its moving ones where they are
    at that time; the HUD adds the reason of a freeze and the true clearance. ``kwargs`` go to
    :func:`write_replay` (``triplets``, ``targets``, ``cone_length``, ``title``, ``filename``...).
    """
    if not (np.isfinite(fps) and fps > 0):
        raise InvalidSetting(f"fps must be positive, got {fps}")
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
    if world is not None:
        kwargs.setdefault("obstacles", tuple(world.static))
        kwargs.setdefault("moving", tuple(world.moving))
    kwargs.setdefault("targets", np.asarray(run.targets, float))
    return replay_or_skip(out_dir, arm, run.q[idx], step * period, t0=float(run.t[0]), times=run.t[idx],
                          status=[run.status[i] for i in idx], reasons=[run.reasons[i] for i in idx],
                          status_colors=CLOSED_LOOP_COLORS, critical_points=crit, sensed_per_frame=sensed,
                          model_size=[int(run.model_size[i]) for i in idx],
                          clearance=[float(run.true_clearance[i]) for i in idx], **kwargs)


def _nearest_spheres(arm: Arm, q: np.ndarray, spheres: np.ndarray, k: int) -> np.ndarray:
    """The ``k`` rows of ``spheres`` (S, 4) nearest the arm's chain at ``q`` (all of them when S <= k)."""
    s = np.asarray(spheres, float).reshape(-1, 4)
    if len(s) <= k:
        return s
    from planner.model.geometry import segment_distances

    pts = arm.chain_points(q)
    d = segment_distances(pts[:-1], pts[1:], s[:, :3]).min(axis=0) - s[:, 3]
    return s[np.sort(np.argsort(d)[:k])]


def quaternion_xyzw(M: np.ndarray) -> list[float]:
    """The unit quaternion ``[x, y, z, w]`` (``w >= 0``) of the rotation block of the 4x4 ``M``.

    Shepperd's method: from the largest of ``1 + trace`` and ``1 + 2 R_ii - trace`` (the squares of
    ``2w`` and ``2x, 2y, 2z``), then the others from the off-diagonal sums and differences. The same
    quaternion as meshcat's ``quaternion_from_matrix`` (an eigen-decomposition per call, which made it
    the replay's largest cost).
    """
    r00, r01, r02 = float(M[0, 0]), float(M[0, 1]), float(M[0, 2])
    r10, r11, r12 = float(M[1, 0]), float(M[1, 1]), float(M[1, 2])
    r20, r21, r22 = float(M[2, 0]), float(M[2, 1]), float(M[2, 2])
    tr = r00 + r11 + r22
    if tr >= max(r00, r11, r22):
        w = 0.5 * math.sqrt(max(1.0 + tr, 0.0))
        x, y, z = (r21 - r12) / (4 * w), (r02 - r20) / (4 * w), (r10 - r01) / (4 * w)
    elif r00 >= r11 and r00 >= r22:
        x = 0.5 * math.sqrt(max(1.0 + 2 * r00 - tr, 0.0))
        w, y, z = (r21 - r12) / (4 * x), (r01 + r10) / (4 * x), (r02 + r20) / (4 * x)
    elif r11 >= r22:
        y = 0.5 * math.sqrt(max(1.0 + 2 * r11 - tr, 0.0))
        w, x, z = (r02 - r20) / (4 * y), (r01 + r10) / (4 * y), (r12 + r21) / (4 * y)
    else:
        z = 0.5 * math.sqrt(max(1.0 + 2 * r22 - tr, 0.0))
        w, x, y = (r10 - r01) / (4 * z), (r02 + r20) / (4 * z), (r12 + r21) / (4 * z)
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return [x / n, y / n, z / n, w / n]


def _animate_pose(node, M: np.ndarray) -> None:
    """``node.set_transform(M)`` on a meshcat animation frame, with :func:`quaternion_xyzw`."""
    node.set_property("position", "vector3", [float(M[0, 3]), float(M[1, 3]), float(M[2, 3])])
    node.set_property("quaternion", "quaternion", quaternion_xyzw(M))


def _translation(p) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = np.asarray(p, float)[:3]
    return T


def _safe_name(name: str) -> str:
    """``name`` as one meshcat path element (no ``/``)."""
    return str(name).replace("/", "_").replace(" ", "_")


def _obstacle_shape(ob, mg, createCapsule):
    """``(meshcat geometry, 4x4 transform)`` of one obstacle from its coal geometry and placement;
    ``(None, None)`` for a shape the replay cannot draw."""
    import coal

    geom, M = ob.coal_geometry()
    T = M.homogeneous
    if isinstance(geom, coal.Sphere):
        shape = mg.Sphere(float(geom.radius))
    elif isinstance(geom, coal.Cylinder):
        shape = mg.Cylinder(2.0 * float(geom.halfLength), float(geom.radius))
        T = T @ _rot_x90()
    elif isinstance(geom, coal.Capsule):
        shape = createCapsule(2.0 * float(geom.halfLength), float(geom.radius))
    elif isinstance(geom, coal.Box):
        shape = mg.Box((2.0 * np.asarray(geom.halfSide, float)).tolist())
    elif isinstance(geom, coal.Halfspace):
        nrm = np.asarray(geom.n, float)
        nrm /= np.linalg.norm(nrm)
        p = np.asarray(getattr(ob, "point", nrm * float(geom.d)), float)
        p = p - (nrm @ p - float(geom.d)) * nrm  # onto the plane
        shape = mg.Box([2 * WALL_HALF_SIZE, 2 * WALL_HALF_SIZE, WALL_THICKNESS])
        T = T @ _translation(p - nrm * WALL_THICKNESS / 2)
        T[:3, :3] = T[:3, :3] @ _rotation_z_to(nrm)
    else:
        return None, None
    return shape, T


def _draw_obstacle(node, ob, mg, createCapsule) -> bool:
    """One obstacle at ``node``; an unsupported shape is logged and skipped (returns False)."""
    shape, T = _obstacle_shape(ob, mg, createCapsule)
    if shape is None:
        log.warning("replay: obstacle %r has a %s, which the replay cannot draw; skipped", ob,
                    type(ob.coal_geometry()[0]).__name__)
        return False
    node.set_object(shape, mg.MeshLambertMaterial(color=OBSTACLE_COLOR, opacity=0.9, transparent=True))
    node.set_transform(T)
    return True


def _fix_constant_tracks(anim, vis) -> None:
    """Take every track whose keys all hold one value out of ``anim`` and set that value on its node instead.

    meshcat's viewer (meshcat 0.3.2, in headless chromium) draws a node whose placement tracks hold a single
    value (an arm at rest, a sensed sphere seen on one frame) at its un-animated placement instead; a static
    value is drawn the same at every time. Position, orientation and scale go into one static transform
    (meshcat replays a node's properties before its transform, and a transform sets all three); a track
    that varies keeps animating its part of it.
    """
    import meshcat
    import meshcat.transformations as tf

    for path in list(anim.clips):
        clip = anim.clips[path]
        node = meshcat.Visualizer.view_into(vis.window, path)
        const = {name: t.values[0] for name, t in clip.tracks.items()
                 if t.values and all(v == t.values[0] for v in t.values[1:])}
        if not const:
            continue
        if const.keys() & {"position", "quaternion", "scale"}:
            first = {name: t.values[0] for name, t in clip.tracks.items()}
            x, y, z, w = first.get("quaternion", [0.0, 0.0, 0.0, 1.0])
            T = tf.quaternion_matrix([w, x, y, z])
            T[:3, :3] = T[:3, :3] * np.asarray(first.get("scale", [1.0, 1.0, 1.0]), float)[None, :]
            T[:3, 3] = first.get("position", [0.0, 0.0, 0.0])
            node.set_transform(T)
        for name, value in const.items():
            if name not in ("position", "quaternion", "scale"):
                node.set_property(name, value)
            del clip.tracks[name]
        if not clip.tracks:
            del anim.clips[path]


def _close(vis) -> None:
    """Stop the meshcat server this module started and close its socket."""
    window = vis.window
    with contextlib.suppress(Exception):
        window.zmq_socket.close(linger=0)
    proc = getattr(window, "server_proc", None)
    if proc is not None and proc.poll() is None:
        proc.kill()
        proc.wait()
    for stream in (getattr(proc, "stdout", None), getattr(proc, "stderr", None)):
        if stream is not None:
            stream.close()


#: colour of the curtain that hides the page until the replay is loaded (and seeked, with ``#t=``)
CURTAIN_RGB = (1, 2, 3)

_HUD = """
<div id="replay-curtain" style="position:fixed;left:0;top:0;right:0;bottom:0;z-index:10;background:rgb(1,2,3);
 color:#888;font:14px monospace;padding:12px">loading the replay&hellip;</div>
<div id="replay-hud" style="position:absolute;left:8px;top:8px;font:13px/1.35 monospace;background:rgba(255,255,255,.85);
 padding:6px 8px;border-radius:4px;pointer-events:none;max-width:60vw"></div>
<script>
(function () {
  var R = __REPLAY__;
  var hud = document.getElementById("replay-hud");
  document.title = R.title || "replay";
  function legend() {
    return Object.keys(R.colors).map(function (k) {
      return '<span style="color:' + R.colors[k] + '">&#9632; ' + k + '</span>';
    }).join(" ");
  }
  function time() {
    var a = viewer.animator.actions;
    return a.reduce(function (m, x) { return Math.max(m, x.time); }, 0);
  }
  function draw() {
    // the frame whose (discrete) visibility keys are in force: the last one at or before the time
    var n = R.status.length, i = Math.min(n - 1, Math.max(0, Math.floor(time() / R.dt + 1e-3)));
    var st = R.status[i], why = R.reasons[i] ? " (" + R.reasons[i] + ")" : "";
    var c = R.clearance_mm ? R.clearance_mm[i] : null;
    hud.innerHTML = "<b>" + (R.title || "") + "</b><br>t = " + (R.t ? R.t[i] : i * R.dt).toFixed(2) + " s, frame " + i + "/" + (n - 1) +
      ", base " + R.base_deg[i].toFixed(1) + "&deg;<br>status: <span style='color:" + R.colors[st] + "'>" + st + "</span>" + why +
      "<br>critical points: " + R.n_critical[i] + (R.model_size ? ", sensed spheres: " + R.model_size[i] : "") +
      (c !== null && c !== undefined ? "<br>true clearance: " + c.toFixed(1) + " mm" : "") +
      "<br>" + legend();
    requestAnimationFrame(draw);
  }
  var seek = /(?:^|[#&?])t=([0-9.]+)/.exec(location.hash.slice(1) + "&" + location.search.slice(1));
  var wait = setInterval(function () {
    // every drawing command handled (they arrive in any order; a node's placement coming after the seek would
    // stand until the next update of the animation), then seek
    if (!window.viewer || !viewer.animator || viewer.animator.actions.length === 0 ||
        (window.__replayHandled || 0) < R.n_commands) return;
    clearInterval(wait);
    if (/(?:^|[#&?])hud=0/.test(location.hash.slice(1) + "&" + location.search.slice(1))) hud.style.display = "none";
    // 0.1 ms past the time asked for: key times are float32, a frame's own time must not fall just before its key
    if (seek) { viewer.animator.pause(); viewer.animator.seek(parseFloat(seek[1]) + 1e-4); }
    draw();
    // lift the curtain only after two frames have been drawn at the seeked time
    requestAnimationFrame(function () { requestAnimationFrame(function () {
      document.getElementById("replay-curtain").style.display = "none";
    }); });
  }, 10);
})();
</script>
"""


#: where meshcat's static page creates its viewer, before it fetches the inline drawing commands
_VIEWER_LINE = 'var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));'
#: counts the drawing commands the viewer has handled (``window.__replayHandled``), installed before the first
_COUNTER = ("window.__replayHandled = 0; (function (handle) { viewer.handle_command_bytearray = function (b) {"
            " var r = handle.call(viewer, b); window.__replayHandled++; return r; }; })"
            "(viewer.handle_command_bytearray);")


def _add_hud(html: str, data: dict) -> str:
    """Insert the HUD and the ``#t=`` seek handler before ``</body>``, and the command counter it waits for."""
    data = {**data, "n_commands": html.count('fetch("data:application/octet-binary;base64,')}
    snippet = _HUD.replace("__REPLAY__", json.dumps(data).replace("</", "<\\/"))
    i = html.rfind("</body>")
    j = html.find(_VIEWER_LINE)
    if i < 0 or j < 0 or html.count(_VIEWER_LINE) != 1:
        raise SolverError("meshcat's static HTML has no </body> or not one viewer: unexpected meshcat version")
    j += len(_VIEWER_LINE)
    return html[:j] + " " + _COUNTER + html[j:i] + snippet + html[i:]


#: flags of a headless, offline, software-WebGL chromium (Debian's ``chromium`` package)
CHROMIUM_FLAGS = ("--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                  "--no-first-run", "--disable-background-networking", "--disable-component-update",
                  "--disable-sync", "--hide-scrollbars", "--mute-audio")


def find_chromium() -> str | None:
    """Path of a chromium executable (``chromium``, ``chromium-browser``, ``google-chrome``) or None."""
    import shutil

    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


def screenshot(html: Path | str, png: Path | str, *, t: float | None = None, hud: bool = True,
               width: int = 800, height: int = 600, budget_ms: int = 4000, chromium: str | None = None,
               timeout_s: float = 120.0, retries: int = 3) -> Path:
    """A PNG still of a replay at animation time ``t`` (s; ``None``: as it plays), by headless chromium.

    ``budget_ms`` is chromium's ``--virtual-time-budget`` (virtual ms the page runs before the
    still: loading the inline commands takes a few hundred). A fresh ``--user-data-dir`` in a
    temporary folder is used and removed. The page hides itself behind a curtain until the replay
    is loaded and seeked; a still of the curtain is retaken with twice the budget, up to
    ``retries`` times, so a loaded machine never yields a still of the wrong time.

    Raises:
        FileNotFoundError: no chromium (install Debian's ``chromium``: ``make browser``).
        RuntimeError: chromium failed or wrote no PNG (its stderr is in the message), or the replay
            was still loading after every retry.
    """
    import subprocess
    import tempfile

    from PIL import Image

    exe = chromium or find_chromium()
    if exe is None:
        raise MissingFile("no chromium found: install it (Debian: apt-get install chromium, or make browser)")
    html, png = Path(html).resolve(), Path(png).resolve()
    if not html.is_file():
        raise MissingFile(f"no replay at {html}")
    png.parent.mkdir(parents=True, exist_ok=True)
    frag = "&".join(([f"t={float(t):g}"] if t is not None else []) + ([] if hud else ["hud=0"]))
    url = html.as_uri() + (f"#{frag}" if frag else "")
    budget = int(budget_ms)
    for attempt in range(retries + 1):
        with tempfile.TemporaryDirectory(prefix="replay-chromium-") as profile:
            cmd = [exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--window-size={int(width)},{int(height)}",
                   f"--virtual-time-budget={budget}", f"--screenshot={png}", url]
            if png.exists():
                png.unlink()
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
        if proc.returncode != 0 or not png.exists():
            raise SolverError(f"chromium failed (exit {proc.returncode}) on {url}: {proc.stderr.strip()[-2000:]}")
        with Image.open(png) as im:
            px = np.asarray(im.convert("RGB"))
        curtain = np.all(px == np.asarray(CURTAIN_RGB, dtype=px.dtype), axis=2).mean()
        if curtain < 0.5:
            return png
        log.info("replay still loading after %d virtual ms (attempt %d); retrying with twice the budget",
                 budget, attempt + 1)
        budget *= 2
    raise SolverError(f"the replay {html.name} was still loading after {budget // 2} virtual ms "
                       f"({retries + 1} attempts); the still would not show the requested time")


def find_replay(path: Path | str, name: str | None = None) -> Path:
    """The replay file ``path`` names: the file itself, or ``name`` (default ``replay.html``) in that folder.

    Raises:
        FileNotFoundError: no such file (the message lists the replays the folder has).
    """
    p = Path(path)
    if p.is_file():
        return p
    if not p.is_dir():
        raise MissingFile(f"no result folder or replay file {p}")
    f = p / (name or "replay.html")
    if not f.is_file():
        have = sorted(x.name for x in p.glob("replay*.html"))
        raise MissingFile(f"no {f.name} in {p}" + (f" (it has {', '.join(have)})" if have else
                                                         " (run the experiment with meshcat installed)"))
    return f


def serve(html: Path | str, *, host: str = "127.0.0.1", port: int = 0, open_browser: bool = True) -> int:
    """Serve the folder of ``html`` over HTTP on ``host:port`` (0: a free port) until interrupted.

    Prints the URL of the replay (one line, flushed) before serving; opens it in the default browser
    when ``open_browser``. Returns 0 after Ctrl-C.
    """
    import functools
    import http.server
    import webbrowser

    html = Path(html).resolve()

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, format, *args):  # noqa: A002 - the base class's name
            log.debug("view: " + format, *args)

    handler = functools.partial(Quiet, directory=str(html.parent))
    with http.server.ThreadingHTTPServer((host, int(port)), handler) as httpd:
        url = f"http://{host}:{httpd.server_address[1]}/{html.name}"
        print(url, flush=True)
        if open_browser:
            webbrowser.open(url, new=2)
        try:
            httpd.serve_forever()
        except KeyboardInterrupt:
            pass
    return 0
