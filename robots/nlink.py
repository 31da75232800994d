"""The paper's highly redundant arm: a base yaw joint and an N-link pitch chain.

Kinematic structure (all lengths in m, angles in rad):

* joint 0, ``base_yaw``: revolute about the world vertical +Z at the origin;
* joints 1..N, ``pitch_1`` .. ``pitch_N``: revolute about their local +Y axis.
  ``pitch_1`` (the shoulder) sits on the base axis at height
  ``shoulder_height``; ``pitch_{j+1}`` sits at ``(L_j, 0, 0)`` in the frame of
  ``pitch_j``; the ``tip`` frame sits at ``(L_N, 0, 0)`` in ``pitch_N``.

With every angle zero the chain is stretched horizontally along the base's
+X. All pitch axes are parallel, so the chain stays in the vertical plane of
azimuth ``q0``. A positive pitch angle turns the link *down* (Pinocchio's
right-handed rotation about +Y takes +X towards -Z), so the elevation of link
``j`` is ``phi_j = -(q_1 + ... + q_j)``.

Each link is a uniform rod of mass ``m_j`` (inertia ``m L^2 / 12`` about its
centre across the rod) with a capsule collision shape of radius
``link_radius`` around its segment.
"""

from __future__ import annotations

from collections.abc import Sequence

import coal
import numpy as np
import pinocchio as pin

from planner.core.validation import positive_int, real
from robots.arm import TRIPLET_DIRECTIONS, Arm, JointLimits, SensorTripletFrame
from planner.core.errors import InvalidSetting

GRAVITY = 9.81  # m/s^2

#: Largest N :func:`nlink_arm` builds. Pinocchio's ``model.createData()``
#: allocates tensors of size ``nv^3`` (second-order derivative buffers), so
#: memory grows with N^3: measured with ``/usr/bin/time -v`` on the
#: development machine (2 cores, pin 4.1), N = 256 builds in 1.5 s with a
#: peak resident set of 1.2 GB (N = 128: 0.2 s, 0.25 GB); N = 1000 would
#: need tens of GB and N = 5000 crashes Pinocchio.
MAX_LINKS = 256

#: Shortest link :func:`nlink_arm` builds, m. The planner's tolerances are
#: absolute (``ee_tolerance`` 1e-6 m, IPOPT's 1e-12): a millimetre link keeps
#: them at most 1e-3 of a link, and the rod inertias ``m L^2 / 12`` and the
#: holding torques far from underflow (a length of 1e-300 m made the efforts 0).
MIN_LINK_LENGTH = 1e-3

#: Longest reach (sum of the link lengths) :func:`nlink_arm` builds, m: a
#: 100 m boom is beyond any arm the planner is meant for, and keeps the
#: inertias (at most 1e8 kg m^2) and efforts finite (a length of 1e200 m
#: overflowed ``m L^2`` to inf, which the URDF parser refused).
MAX_REACH = 100.0

#: Inclusive ``(minimum, maximum, unit)`` of every other number of
#: :func:`nlink_arm`. Every range is finite and keeps clear of denormals and
#: of overflow in the products the builder forms (inertias ``m L^2 / 12`` and
#: ``m r^2 / 2``, masses ``rho L``, efforts ``margin g m L``); the rates cover
#: hobby servos to industrial drives.
RANGES: dict[str, tuple[float, float, str]] = {
    "shoulder_height": (0.0, MAX_REACH, "m"),
    "link_radius": (1e-4, 1.0, "m"),
    "link_mass_per_m": (1e-3, 1e3, "kg/m"),
    "pitch_limit": (1e-3, float(np.pi), "rad"),
    "base_limit": (1e-3, float(2.0 * np.pi), "rad"),
    "velocity_limit": (1e-3, 1e3, "rad/s"),
    "acceleration_limit": (1e-3, 1e5, "rad/s^2"),
    "jerk_limit": (1e-3, 1e7, "rad/s^3"),
    "effort_margin": (1e-3, 1e3, ""),
    "triplet_spacing": (1e-3, 1.0, "m"),
}


def _in_range(name: str, value: object, key: str | None = None) -> float:
    """``value`` checked against ``RANGES[key or name]``; the message names ``name``."""
    lo, hi, unit = RANGES[key or name]
    return real(name, value, unit=unit, minimum=lo, maximum=hi, why="robots.nlink.RANGES")


def _link_lengths(n: int, link_lengths: float | Sequence[float] | None, total_length: float | None) -> np.ndarray:
    """The N link lengths, each in ``[MIN_LINK_LENGTH, MAX_REACH]`` m, their sum at most ``MAX_REACH``."""
    if link_lengths is None:
        if total_length is None:
            return np.full(n, 0.25)
        total = real("total_length", total_length, unit="m", minimum=n * MIN_LINK_LENGTH,
                     why=f"robots.nlink.MIN_LINK_LENGTH = {MIN_LINK_LENGTH:g} m for each of {n} links")
        total = real("total_length", total, unit="m", maximum=MAX_REACH, why="robots.nlink.MAX_REACH")
        return np.full(n, total / n)
    if np.isscalar(link_lengths):
        one = real("link_lengths", link_lengths, unit="m", minimum=MIN_LINK_LENGTH, why="robots.nlink.MIN_LINK_LENGTH")
        one = real("link_lengths", one, unit="m", maximum=MAX_REACH / n,
                   why=f"robots.nlink.MAX_REACH = {MAX_REACH:g} m over {n} links")
        return np.full(n, one)
    lengths = np.asarray(link_lengths, dtype=float)
    if lengths.shape != (n,):
        raise InvalidSetting(f"link_lengths must have {n} entries, got {lengths.shape}")
    if not np.all(np.isfinite(lengths)) or np.any(lengths <= 0):
        raise InvalidSetting(f"link lengths must be finite and positive, got {lengths.tolist()}")
    for i, L in enumerate(lengths):
        real(f"link_lengths[{i}]", float(L), unit="m", minimum=MIN_LINK_LENGTH, why="robots.nlink.MIN_LINK_LENGTH")
        real(f"link_lengths[{i}]", float(L), unit="m", maximum=MAX_REACH, why="robots.nlink.MAX_REACH")
    reach = float(np.sum(lengths))  # at most MAX_LINKS * MAX_REACH: no overflow
    if reach > MAX_REACH:
        raise InvalidSetting(f"the reach (sum of link_lengths) must be <= {MAX_REACH:g} m (robots.nlink.MAX_REACH), "
                             f"got {reach:g} m")
    return lengths


def _fmt(x: float) -> str:
    return repr(float(x))


def _rotation_x_to(direction: np.ndarray) -> np.ndarray:
    """A rotation matrix whose first column is ``direction`` (unit vector)."""
    x = np.asarray(direction, dtype=float)
    x = x / np.linalg.norm(x)
    helper = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    y = np.cross(helper, x)
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    return np.column_stack([x, y, z])


def _rpy(rotation: np.ndarray) -> tuple[float, float, float]:
    r, p, y = pin.rpy.matrixToRpy(rotation)
    return float(r), float(p), float(y)


def default_triplets(link_lengths: Sequence[float], spacing: float = 0.02) -> list[SensorTripletFrame]:
    """One upward-looking triplet at the middle of every link (``tri_<j>_<L_j / 2 in mm>_up``)."""
    return [SensorTripletFrame.on_link(j, 0.5 * float(L), "up", spacing) for j, L in enumerate(link_lengths, start=1)]


def nlink_urdf(
    link_lengths: Sequence[float],
    link_masses: Sequence[float],
    *,
    shoulder_height: float,
    link_radius: float,
    pitch_limit: float,
    base_limit: float,
    velocity_limit: float,
    effort_limits: Sequence[float],
    triplets: Sequence[SensorTripletFrame],
    name: str = "nlink_arm",
) -> str:
    """URDF text of the N-link arm; see the module docstring for the geometry."""
    n = len(link_lengths)
    out = ['<?xml version="1.0"?>', f'<robot name="{name}">', '  <link name="world_base"/>']
    # base turret: a light link so the base joint has a child with inertia
    out += [
        '  <joint name="base_yaw" type="revolute">',
        '    <parent link="world_base"/><child link="turret"/>',
        '    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>',
        f'    <limit lower="{_fmt(-base_limit)}" upper="{_fmt(base_limit)}" '
        f'effort="{_fmt(effort_limits[0])}" velocity="{_fmt(velocity_limit)}"/>',
        "  </joint>",
        '  <link name="turret">',
        '    <inertial><origin xyz="0 0 0"/><mass value="0.5"/>'
        '<inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>',
        "  </link>",
    ]
    parent = "turret"
    for j in range(1, n + 1):
        L = float(link_lengths[j - 1])
        m = float(link_masses[j - 1])
        origin = f"0 0 {_fmt(shoulder_height)}" if j == 1 else f"{_fmt(link_lengths[j - 2])} 0 0"
        i_across = m * L * L / 12.0
        i_along = 0.5 * m * link_radius**2
        out += [
            f'  <joint name="pitch_{j}" type="revolute">',
            f'    <parent link="{parent}"/><child link="link_{j}"/>',
            f'    <origin xyz="{origin}" rpy="0 0 0"/><axis xyz="0 1 0"/>',
            f'    <limit lower="{_fmt(-pitch_limit)}" upper="{_fmt(pitch_limit)}" '
            f'effort="{_fmt(effort_limits[j])}" velocity="{_fmt(velocity_limit)}"/>',
            "  </joint>",
            f'  <link name="link_{j}">',
            f'    <inertial><origin xyz="{_fmt(L / 2)} 0 0"/><mass value="{_fmt(m)}"/>'
            f'<inertia ixx="{_fmt(i_along)}" iyy="{_fmt(i_across)}" izz="{_fmt(i_across)}" '
            'ixy="0" ixz="0" iyz="0"/></inertial>',
            # cylinder along the link; turned into a capsule of the same radius
            # and segment when the collision model is built (URDF has no capsule)
            f'    <collision><origin xyz="{_fmt(L / 2)} 0 0" rpy="0 {_fmt(np.pi / 2)} 0"/>'
            f'<geometry><cylinder radius="{_fmt(link_radius)}" length="{_fmt(L)}"/></geometry></collision>',
            "  </link>",
        ]
        parent = f"link_{j}"
    out += [
        '  <joint name="tip_joint" type="fixed">',
        f'    <parent link="link_{n}"/><child link="tip"/>',
        f'    <origin xyz="{_fmt(link_lengths[-1])} 0 0" rpy="0 0 0"/>',
        "  </joint>",
        '  <link name="tip"/>',
    ]
    for t in triplets:
        rot = _rotation_x_to(np.array(TRIPLET_DIRECTIONS[t.direction]))
        # the triplet sits on the link's surface, on the side it looks towards (a direction with a forward
        # component, on the link's end face: its sideways part only, so forward sits on the axis)
        look = np.array(TRIPLET_DIRECTIONS[t.direction])
        surface = np.array([0.0, look[1], look[2]]) * link_radius
        pos = np.array([t.offset, 0.0, 0.0]) + surface
        r, p, y = _rpy(rot)
        out += [
            f'  <joint name="{t.name}_joint" type="fixed">',
            f'    <parent link="link_{t.link}"/><child link="{t.name}"/>',
            f'    <origin xyz="{_fmt(pos[0])} {_fmt(pos[1])} {_fmt(pos[2])}" '
            f'rpy="{_fmt(r)} {_fmt(p)} {_fmt(y)}"/>',
            "  </joint>",
            f'  <link name="{t.name}"/>',
        ]
    out.append("</robot>")
    return "\n".join(out) + "\n"


def _capsule_collision_model(model: pin.Model, urdf: str) -> pin.GeometryModel:
    """The URDF's link cylinders, replaced by capsules of the same axis segment."""
    geom = pin.buildGeomFromUrdfString(model, urdf, pin.COLLISION)
    capsules = pin.GeometryModel()
    for go in geom.geometryObjects:
        cyl = go.geometry
        # coal's Capsule(radius, lz) takes the full length of its segment, like Cylinder
        cap = coal.Capsule(float(cyl.radius), 2.0 * float(cyl.halfLength))
        obj = pin.GeometryObject(go.name, go.parentJoint, go.parentFrame, go.placement, cap)
        capsules.addGeometryObject(obj)
    return capsules


def nlink_arm(
    n_links: int = 4,
    link_lengths: float | Sequence[float] | None = None,
    *,
    total_length: float | None = None,
    shoulder_height: float = 0.3,
    link_radius: float = 0.02,
    link_mass_per_m: float = 1.6,
    pitch_limit: float = np.deg2rad(150.0),
    base_limit: float = np.pi,
    velocity_limit: float = 2.0,
    acceleration_limit: float = 10.0,
    jerk_limit: float = 200.0,
    effort_margin: float = 3.0,
    triplets: Sequence[SensorTripletFrame] | None = None,
    triplet_spacing: float = 0.02,
    name: str | None = None,
) -> Arm:
    """Build the paper's highly redundant arm as a Pinocchio model.

    Args:
        n_links: number of pitch links N, an integer in ``1..MAX_LINKS``
            (256; at N = 256 the build takes about 1.5 s and 1.2 GB peak
            memory, dominated by Pinocchio's ``createData``, which grows
            as N^3).
        link_lengths: one length for every link, or a list of N lengths, m.
            Default: 0.25 m each (the paper's arm: 4 x 0.25 m), or
            ``total_length / N`` when ``total_length`` is given.
        total_length: alternative to ``link_lengths``: the chain's reach, m.
        shoulder_height: height of the shoulder joint above the base, m.
        link_radius: capsule radius of every link, m.
        link_mass_per_m: linear density of the links, kg/m (1.6 kg/m is an
            aluminium tube with cabling and a small servo share per link).
        pitch_limit: symmetric position limit of every pitch joint, rad.
        base_limit: symmetric position limit of the base joint, rad.
        velocity_limit, acceleration_limit, jerk_limit: per-joint limits in
            rad/s, rad/s^2, rad/s^3.
        effort_margin: effort limit of each joint as a multiple of the
            static torque it needs to hold the stretched, horizontal arm.
        triplets: sensor-triplet frames (unique names); default one upward-looking
            triplet at the middle of every link (:func:`default_triplets`).
        triplet_spacing: the paper's ``d`` for the default triplets, m.

    Limits (inclusive; every number must also be finite):

    ======================  =======================  ==================
    argument                range                    constant
    ======================  =======================  ==================
    each link length        1 mm .. 100 m            ``MIN_LINK_LENGTH``
    reach, total_length     N x 1 mm .. 100 m        ``MAX_REACH``
    shoulder_height         0 .. 100 m               ``RANGES``
    link_radius             0.1 mm .. 1 m            ``RANGES``
    link_mass_per_m         1e-3 .. 1e3 kg/m         ``RANGES``
    pitch_limit             1e-3 .. pi rad           ``RANGES``
    base_limit              1e-3 .. 2 pi rad         ``RANGES``
    velocity_limit          1e-3 .. 1e3 rad/s        ``RANGES``
    acceleration_limit      1e-3 .. 1e5 rad/s^2      ``RANGES``
    jerk_limit              1e-3 .. 1e7 rad/s^3      ``RANGES``
    effort_margin           1e-3 .. 1e3              ``RANGES``
    spacing of a triplet    1 mm .. 1 m              ``RANGES``
    offset of a triplet     0 .. its link's length
    ======================  =======================  ==================

    Inside them every intermediate (masses, inertias, holding torques, URDF
    numbers) is a normal, finite double; outside them the builder refuses
    instead of letting Pinocchio or the URDF parser fail on an overflowed or
    underflowed number (``total_length=1e308`` overflowed ``m L^2``,
    ``1e-300`` made the efforts 0).

    Returns:
        The :class:`~robots.arm.Arm`.

    Raises:
        planner.core.validation.InvalidSetting: (a ``ValueError``) ``n_links``
            not an integer in ``1..MAX_LINKS``, or a number that is not
            finite or outside its limit above; its message names the
            argument, the bound and the value given.
    """
    n = positive_int("n_links", n_links, maximum=MAX_LINKS, why="robots.nlink.MAX_LINKS, bounded by Pinocchio's N^3 data")
    lengths = _link_lengths(n, link_lengths, total_length)
    shoulder_height = _in_range("shoulder_height", shoulder_height)
    link_radius = _in_range("link_radius", link_radius)
    link_mass_per_m = _in_range("link_mass_per_m", link_mass_per_m)
    pitch_limit = _in_range("pitch_limit", pitch_limit)
    base_limit = _in_range("base_limit", base_limit)
    velocity_limit = _in_range("velocity_limit", velocity_limit)
    acceleration_limit = _in_range("acceleration_limit", acceleration_limit)
    jerk_limit = _in_range("jerk_limit", jerk_limit)
    effort_margin = _in_range("effort_margin", effort_margin)
    triplet_spacing = _in_range("triplet_spacing", triplet_spacing)
    masses = link_mass_per_m * lengths
    # static torque to hold the stretched arm horizontally, about each pitch joint
    starts = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
    centres = starts + lengths / 2
    hold = np.array([GRAVITY * np.sum(masses[j:] * (centres[j:] - starts[j])) for j in range(n)])
    efforts = np.concatenate([[max(hold[0], 1.0)], hold]) * effort_margin
    if triplets is None:
        triplets = default_triplets(lengths, triplet_spacing)
    names = [t.name for t in triplets]
    if len(set(names)) != len(names):
        raise InvalidSetting(f"triplet frame names must be unique, got {sorted(n for n in names if names.count(n) > 1)}")
    for t in triplets:
        if not 1 <= t.link <= n:
            raise InvalidSetting(f"triplet {t.name}: link {t.link} outside 1..{n}")
        if t.direction not in TRIPLET_DIRECTIONS:
            raise InvalidSetting(f"triplet {t.name}: direction must be one of {sorted(TRIPLET_DIRECTIONS)}")
        _in_range(f"triplet {t.name}: spacing", t.spacing, "triplet_spacing")
        real(f"triplet {t.name}: offset", t.offset, unit="m", minimum=0.0, maximum=float(lengths[t.link - 1]),
             why=f"along link {t.link}")
    name = name or f"nlink_{n}"
    urdf = nlink_urdf(
        lengths,
        masses,
        shoulder_height=shoulder_height,
        link_radius=link_radius,
        pitch_limit=pitch_limit,
        base_limit=base_limit,
        velocity_limit=velocity_limit,
        effort_limits=efforts,
        triplets=triplets,
        name=name,
    )
    model = pin.buildModelFromXML(urdf)
    collision = _capsule_collision_model(model, urdf)
    nv = model.nv
    limits = JointLimits(
        lower=model.lowerPositionLimit.copy(),
        upper=model.upperPositionLimit.copy(),
        velocity=model.velocityLimit.copy(),
        acceleration=np.full(nv, float(acceleration_limit)),
        jerk=np.full(nv, float(jerk_limit)),
        effort=model.effortLimit.copy(),
    )
    return Arm(
        name=name,
        model=model,
        data=model.createData(),
        collision_model=collision,
        collision_data=pin.GeometryData(collision),
        urdf=urdf,
        limits=limits,
        tip_frame="tip",
        sensor_frames={t.name: t for t in triplets},
        link_lengths=lengths,
        shoulder_height=float(shoulder_height),
        link_radius=float(link_radius),
    )
