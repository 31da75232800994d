"""The arm a closed loop drives: perfect tracking, or a MuJoCo arm with inertia, gravity and torque limits.

A **plant** takes a reference trajectory ``r(t) = (q_ref, dq_ref, ddq_ref)`` (rad, rad/s, rad/s^2; what the
controller last commanded, :class:`planner.planning.controller.FollowedTrajectory`) and says where the arm is:
:meth:`Plant.advance` runs it from its current time to ``t`` (s) and returns a :class:`PlantState`.

* :class:`PerfectPlant`: the arm is exactly on the reference (every simulation of the project until now).
* :class:`MujocoPlant`: the arm of the *same* URDF the Pinocchio model was built from
  (:attr:`robots.arm.Arm.urdf`; its link cylinders taken as the planner's capsules, same radius and axis
  segment) in MuJoCo, under gravity, with one torque motor per joint limited to the URDF's effort. The drives
  are an inverse-dynamics (computed-torque) servo at the physics rate (``timestep``, default 1 ms), as an
  industrial arm's controller runs it, on the measured state ``(q, dq)``::

      a   = ddq_ref + w^2 (q_ref - q) + 2 zeta w (dq_ref - dq)                                  (rad/s^2)
      tau = clip(RNEA(q, dq, a), -tau_max, tau_max)                                             (N m)

  With the model exact and no torque limit every joint's error decays as a critically damped
  (``zeta = 1``) second-order system of bandwidth ``w`` (rad/s, default 2 pi 8); the arm lags the
  reference where the torque runs out (the torque limits, gravity and inertia are MuJoCo's) or where
  a contact pushes it. The world's floor (a plane at ``floor_z``) and its
  obstacles (from each obstacle's coal geometry: spheres, cylinders, boxes, capsules, half-spaces; moving
  ones as mocap bodies placed where the world says at every physics step) are MuJoCo geoms, so MuJoCo's
  contacts are a collision check independent of coal: :attr:`PlantState.contacts` counts the arm-to-world
  contacts of the last step and :attr:`PlantState.penetration` is the deepest (m, 0 without contact).
  Contacts push: an arm that hits something is deflected, as a real one would be.

The plant belongs to the world (the simulator's side): the controller only ever sees its measured ``q``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import coal
import numpy as np
import pinocchio as pin

from planner.core.errors import InvalidSetting, MissingFile
from robots.arm import Arm

try:  # an optional extra: `pip install .[plant]`
    import mujoco
except ImportError:  # pragma: no cover - exercised where mujoco is missing
    mujoco = None

#: where an absent moving obstacle's mocap body waits, m (far below any floor)
PARKED = (0.0, 0.0, -1.0e3)

Reference = Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class PlantState:
    """Where the arm is at time ``t`` (s).

    Attributes:
        t: time, s; q, dq: measured position (rad) and velocity (rad/s); tau: joint torques applied, N m.
        q_ref: the reference at ``t``, rad (``q - q_ref`` is the tracking error).
        contacts: arm-to-world contacts in the last physics step (0 for a perfect plant).
        penetration: the deepest of them, m (0 without contact).
        saturated: joints whose torque was at its limit in the last physics step.
        ddq: measured acceleration, rad/s^2 (the reference's for a perfect plant).
    """

    t: float
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    q_ref: np.ndarray
    contacts: int = 0
    penetration: float = 0.0
    saturated: int = 0
    ddq: np.ndarray | None = None

    def __post_init__(self):
        if self.ddq is None:
            object.__setattr__(self, "ddq", np.zeros_like(self.dq))

    @property
    def tracking_error(self) -> float:
        """``max_j |q_j - q_ref_j|``, rad."""
        return float(np.max(np.abs(self.q - self.q_ref)))


class Plant(Protocol):
    """What a closed loop needs of an arm (module docstring)."""

    def reset(self, q0: np.ndarray, t0: float = 0.0) -> PlantState: ...

    def advance(self, t: float, reference: Reference) -> PlantState: ...


class PerfectPlant:
    """The arm exactly on its reference: ``q(t) = q_ref(t)``, ``dq(t) = dq_ref(t)``; the torque is the
    reference's inverse dynamics (RNEA, N m)."""

    name = "perfect"

    def __init__(self, arm: Arm):
        self.arm = arm
        self.state: PlantState | None = None

    def reset(self, q0: np.ndarray, t0: float = 0.0) -> PlantState:
        q0 = np.asarray(q0, float).copy()
        z = np.zeros(self.arm.nv)
        self.state = PlantState(float(t0), q0, z, _rnea(self.arm, q0, z, z), q0.copy())
        return self.state

    def advance(self, t: float, reference: Reference) -> PlantState:
        q, dq, ddq = (np.asarray(x, float) for x in reference(float(t)))
        self.state = PlantState(float(t), q.copy(), dq.copy(), _rnea(self.arm, q, dq, ddq), q.copy(), ddq=ddq.copy())
        return self.state


def _rnea(arm: Arm, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
    return np.array(pin.rnea(arm.model, arm.data, q, dq, ddq), float)


class MujocoPlant:
    """The MuJoCo arm of the module docstring.

    Args:
        arm: the arm (its URDF, efforts and inertias).
        world: the truth (:class:`planner.world.truth.World`): its floor and obstacles become geoms.
        timestep: physics step, s.
        bandwidth: servo bandwidth ``w``, rad/s; damping: ``zeta``.
        torque_limit: per-joint torque limits, N m (default: the URDF's efforts).
    """

    name = "mujoco"

    def __init__(self, arm: Arm, world, *, timestep: float = 1e-3, bandwidth: float = 2 * math.pi * 8.0,
                 damping: float = 1.0, torque_limit: np.ndarray | None = None):
        if mujoco is None:
            raise MissingFile("the MuJoCo plant needs the mujoco package: pip install 'polyshape-planner[plant]'")
        for name, v in (("timestep", timestep), ("bandwidth", bandwidth), ("damping", damping)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InvalidSetting(f"MujocoPlant.{name} must be a positive finite number, got {v!r}")
        if not arm.urdf:
            raise InvalidSetting(f"{arm.name} has no URDF to build the MuJoCo arm from")
        self.arm, self.world = arm, world
        self.tau_max = np.asarray(torque_limit if torque_limit is not None else arm.model.effortLimit, float)
        if self.tau_max.shape != (arm.nv,) or not np.all(self.tau_max > 0):
            raise InvalidSetting(f"torque limits must be {arm.nv} positive values in N m, got {self.tau_max!r}")
        spec = mujoco.MjSpec.from_string(arm.urdf)
        spec.option.timestep = float(timestep)
        spec.option.gravity = list(arm.model.gravity.linear)
        # the arm's links collide with the world (type 1 meets affinity 2), never with each other
        for body in spec.bodies:
            for g in body.geoms:
                if g.type == mujoco.mjtGeom.mjGEOM_CYLINDER:
                    g.type = mujoco.mjtGeom.mjGEOM_CAPSULE  # same radius and half-length: the planner's capsule
                g.contype, g.conaffinity = 1, 0
        wb = spec.worldbody
        if world.floor_z is not None:
            wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 1],
                        pos=[0, 0, float(world.floor_z)], contype=2, conaffinity=1)
        for i, ob in enumerate(world.static):
            _add_obstacle(wb, f"static_{i}", ob)
        self._mocap = []
        for i, mv in enumerate(world.moving):
            ob = mv.at(0.0)
            body = wb.add_body(name=f"moving_{i}", mocap=True, pos=list(PARKED))
            if ob is None:
                ob = next((o for o in (mv.at(t) for t in np.linspace(0, 60, 121)) if o is not None), None)
            if ob is None:
                continue  # never present
            _add_obstacle(body, f"moving_{i}", ob, local=True)
            self._mocap.append(mv)
        joints = [j for b in spec.bodies for j in b.joints]
        if len(joints) != arm.nv:
            raise InvalidSetting(f"the URDF has {len(joints)} joints, the arm {arm.nv}")
        for j, lim in zip(joints, self.tau_max):
            a = spec.add_actuator(name=f"motor_{j.name}", target=j.name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
            a.ctrllimited = True
            a.ctrlrange = [-float(lim), float(lim)]
            a.gear[0] = 1.0
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.dt = float(self.model.opt.timestep)
        self.kp = float(bandwidth) ** 2
        self.kd = 2.0 * float(damping) * float(bandwidth)
        self._is_arm = np.asarray(self.model.geom_contype) == 1  # per geom: a link of the arm
        self.state: PlantState | None = None
        self._t = 0.0

    def reset(self, q0: np.ndarray, t0: float = 0.0) -> PlantState:
        """The arm at rest at ``q0`` (rad) at time ``t0`` (s)."""
        q0 = np.asarray(q0, float)
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = q0
        self._t = float(t0)
        self._place_moving(self._t)
        mujoco.mj_forward(self.model, self.data)
        z = np.zeros(self.arm.nv)
        self.state = PlantState(self._t, q0.copy(), z, _rnea(self.arm, q0, z, z), q0.copy())
        return self.state

    def advance(self, t: float, reference: Reference) -> PlantState:
        """Physics steps from the plant's time to ``t`` (s), the drives servoing on ``reference``."""
        if self.state is None:
            raise InvalidSetting("MujocoPlant.advance before reset")
        d, arm = self.data, self.arm
        tau = self.state.tau
        q_ref = self.state.q_ref
        contacts, depth, sat = 0, 0.0, 0
        n = max(0, int(round((float(t) - self._t) / self.dt)))
        for _ in range(n):
            q_ref, dq_ref, ddq_ref = (np.asarray(x, float) for x in reference(self._t))
            q, dq = d.qpos.copy(), d.qvel.copy()
            raw = _rnea(arm, q, dq, ddq_ref + self.kp * (q_ref - q) + self.kd * (dq_ref - dq))
            tau = np.clip(raw, -self.tau_max, self.tau_max)
            sat = int(np.sum(np.abs(raw) >= self.tau_max))
            d.ctrl[:] = tau
            self._place_moving(self._t)
            mujoco.mj_step(self.model, d)
            self._t += self.dt
            contacts, depth = self._contacts()
        q_ref = np.asarray(reference(self._t)[0], float)
        self.state = PlantState(self._t, d.qpos.copy(), d.qvel.copy(), np.asarray(tau, float).copy(), q_ref.copy(),
                                contacts, depth, sat, d.qacc.copy())
        return self.state

    def _place_moving(self, t: float) -> None:
        for k, mv in enumerate(self._mocap):
            ob = mv.at(t)
            if ob is None:
                self.data.mocap_pos[k] = PARKED
                continue
            _, placement = ob.coal_geometry()
            self.data.mocap_pos[k] = np.asarray(placement.translation, float)
            self.data.mocap_quat[k] = _quat(placement.rotation)

    def _contacts(self) -> tuple[int, float]:
        """Arm-to-world contacts of the last physics step that penetrate, and the deepest (m)."""
        d = self.data
        n = int(d.ncon)
        if n == 0:
            return 0, 0.0
        geom = np.asarray(d.contact.geom)[:n]
        dist = np.asarray(d.contact.dist)[:n]
        arm = self._is_arm[geom]
        hit = (arm[:, 0] != arm[:, 1]) & (dist < 0)
        return int(np.sum(hit)), float(-np.min(dist[hit])) if np.any(hit) else 0.0


def _quat(R: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of a rotation matrix (MuJoCo's order)."""
    q = pin.Quaternion(np.asarray(R, float))
    return np.array([q.w, q.x, q.y, q.z])


def _add_obstacle(parent, name: str, ob, local: bool = False) -> None:
    """A MuJoCo geom of ``ob``'s coal geometry in ``parent`` (a mocap body: at its origin, ``local``)."""
    shape, placement = ob.coal_geometry()
    pos = [0.0, 0.0, 0.0] if local else list(np.asarray(placement.translation, float))
    quat = [1.0, 0.0, 0.0, 0.0] if local else list(_quat(placement.rotation))
    kw = dict(name=name, pos=pos, quat=quat, contype=2, conaffinity=1, rgba=[0.8, 0.3, 0.3, 1])
    G = mujoco.mjtGeom
    if isinstance(shape, coal.Sphere):
        parent.add_geom(type=G.mjGEOM_SPHERE, size=[shape.radius, 0, 0], **kw)
    elif isinstance(shape, coal.Capsule):
        parent.add_geom(type=G.mjGEOM_CAPSULE, size=[shape.radius, shape.halfLength, 0], **kw)
    elif isinstance(shape, coal.Cylinder):
        parent.add_geom(type=G.mjGEOM_CYLINDER, size=[shape.radius, shape.halfLength, 0], **kw)
    elif isinstance(shape, coal.Box):
        parent.add_geom(type=G.mjGEOM_BOX, size=list(np.asarray(shape.halfSide, float)), **kw)
    elif isinstance(shape, coal.Halfspace):
        n = np.asarray(shape.n, float)
        n = n / np.linalg.norm(n)
        # MuJoCo's plane is solid below its local z = 0; the half-space's solid is {x : n . x <= d}
        z = np.array([0.0, 0.0, 1.0])
        R = pin.Quaternion.FromTwoVectors(z, n).matrix()
        kw.update(pos=list(n * float(shape.d)), quat=list(_quat(R)))
        parent.add_geom(type=G.mjGEOM_PLANE, size=[0, 0, 1], **kw)
    else:
        raise InvalidSetting(f"the MuJoCo plant cannot represent {type(ob).__name__} ({type(shape).__name__})")


__all__ = ["MujocoPlant", "PerfectPlant", "Plant", "PlantState"]
