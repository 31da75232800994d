"""Drawing in meshcat: obstacles from their coal geometry, placements as meshcat animation keys.

The obstacles' shapes come from ``coal_geometry()`` (sphere, cylinder =
column, box, capsule; a half-space = wall as a ``2 WALL_HALF_SIZE`` square
slab ``WALL_THICKNESS`` thick, m). A placement (4x4 homogeneous, m) becomes
a position and a unit quaternion ``[x, y, z, w]`` (:func:`quaternion_xyzw`).
The meshcat modules are passed in by the writer (meshcat is optional).
"""

from __future__ import annotations

import logging
import math

import coal
import numpy as np

log = logging.getLogger(__name__)

OBSTACLE_COLOR = 0x5A4A6A
#: half-size (m) of the slab that stands for a half-space (a wall), and its thickness (m)
WALL_HALF_SIZE, WALL_THICKNESS = 1.5, 0.02


def rot_x90() -> np.ndarray:
    """Homogeneous rotation taking meshcat's cylinder axis (+Y) to coal's (+Z)."""
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]
    return T


def rotation_z_to(n: np.ndarray) -> np.ndarray:
    """A rotation matrix whose third column is the unit vector ``n``."""
    n = n / np.linalg.norm(n)
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(a, n)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(n, x), n])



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


def animate_pose(node, M: np.ndarray) -> None:
    """``node.set_transform(M)`` on a meshcat animation frame, with :func:`quaternion_xyzw`."""
    node.set_property("position", "vector3", [float(M[0, 3]), float(M[1, 3]), float(M[2, 3])])
    node.set_property("quaternion", "quaternion", quaternion_xyzw(M))


def translation(p) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = np.asarray(p, float)[:3]
    return T


def safe_name(name: str) -> str:
    """``name`` as one meshcat path element (no ``/``)."""
    return str(name).replace("/", "_").replace(" ", "_")


def obstacle_shape(ob, mg, createCapsule):
    """``(meshcat geometry, 4x4 transform)`` of one obstacle from its coal geometry and placement;
    ``(None, None)`` for a shape the replay cannot draw. ``mg``: ``meshcat.geometry``; ``createCapsule``:
    Pinocchio's meshcat capsule."""
    geom, M = ob.coal_geometry()
    T = M.homogeneous
    if isinstance(geom, coal.Sphere):
        shape = mg.Sphere(float(geom.radius))
    elif isinstance(geom, coal.Cylinder):
        shape = mg.Cylinder(2.0 * float(geom.halfLength), float(geom.radius))
        T = T @ rot_x90()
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
        T = T @ translation(p - nrm * WALL_THICKNESS / 2)
        T[:3, :3] = T[:3, :3] @ rotation_z_to(nrm)
    else:
        return None, None
    return shape, T


def draw_obstacle(node, ob, mg, createCapsule) -> bool:
    """One obstacle at ``node``; an unsupported shape is logged and skipped (returns False)."""
    shape, T = obstacle_shape(ob, mg, createCapsule)
    if shape is None:
        log.warning("replay: obstacle %r has a %s, which the replay cannot draw; skipped", ob,
                    type(ob.coal_geometry()[0]).__name__)
        return False
    node.set_object(shape, mg.MeshLambertMaterial(color=OBSTACLE_COLOR, opacity=0.9, transparent=True))
    node.set_transform(T)
    return True

