"""Standard arms from example-robot-data, wrapped as :class:`~robots.arm.Arm`.

URDF gives position, velocity and effort limits; acceleration and jerk
limits come from the manufacturers' data sheets where we know them, and are
otherwise conservative defaults (stated in ``_ARMS``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import example_robot_data
import numpy as np
import pinocchio as pin

from robots.arm import Arm, JointLimits
from planner.core.errors import UnknownName


@dataclass(frozen=True)
class _CatalogueEntry:
    erd_name: str
    tip_frame: str
    acceleration: float  # rad/s^2, every joint
    jerk: float  # rad/s^3, every joint


_ARMS: dict[str, _CatalogueEntry] = {
    # Franka datasheet: 15 rad/s^2 on the largest joints, 7500 rad/s^3
    "panda": _CatalogueEntry("panda", "panda_hand_tcp", 15.0, 7500.0),
    "ur5": _CatalogueEntry("ur5", "tool0", 10.0, 1000.0),
    "kinova": _CatalogueEntry("kinova", "j2s6s200_end_effector", 10.0, 1000.0),
}


def available() -> list[str]:
    """Names accepted by :func:`load`."""
    return sorted(_ARMS)


def load(name: str) -> Arm:
    """Load an example-robot-data arm as an :class:`Arm`.

    Raises:
        UnknownName: (a ``KeyError``) unknown name (the message lists the known ones).
    """
    try:
        entry = _ARMS[name]
    except KeyError:
        raise UnknownName(f"unknown arm {name!r}; known: {', '.join(available())}") from None
    robot = example_robot_data.load(entry.erd_name)
    model = robot.model
    urdf_path = Path(robot.urdf) if isinstance(robot.urdf, str) else None
    urdf = urdf_path.read_text() if urdf_path is not None and urdf_path.exists() else ""
    lower = np.full(model.nv, -np.inf)
    upper = np.full(model.nv, np.inf)
    for j in range(1, model.njoints):
        jm = model.joints[j]
        if jm.nq == jm.nv:  # bounded joint: limits per coordinate
            lower[jm.idx_v : jm.idx_v + jm.nv] = model.lowerPositionLimit[jm.idx_q : jm.idx_q + jm.nq]
            upper[jm.idx_v : jm.idx_v + jm.nv] = model.upperPositionLimit[jm.idx_q : jm.idx_q + jm.nq]
    velocity = np.where(model.velocityLimit > 0, model.velocityLimit, 1.0)
    effort = np.where(model.effortLimit > 0, model.effortLimit, 1.0)
    limits = JointLimits(
        lower=lower,
        upper=upper,
        velocity=velocity.copy(),
        acceleration=np.full(model.nv, entry.acceleration),
        jerk=np.full(model.nv, entry.jerk),
        effort=effort.copy(),
    )
    tip = entry.tip_frame if model.existFrame(entry.tip_frame) else model.frames[-1].name
    return Arm(
        name=name,
        model=model,
        data=model.createData(),
        collision_model=robot.collision_model,
        collision_data=pin.GeometryData(robot.collision_model),
        urdf=urdf,
        limits=limits,
        tip_frame=tip,
    )
