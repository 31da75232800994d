"""Closed loops: the controller against a simulated world, with simulated or board-in-the-loop sensing.

:func:`simulate` runs a :class:`planner.control.Controller` every control
period against a :class:`planner.sim.TimedEchoSimulator` of a
:class:`planner.sim.World`. Tracking is perfect: the arm is where it was
commanded (position, velocity and acceleration), so the executed trajectory
is the controller's. The world is read only by the simulator and the scorer
(the true clearance at every period, coal plus the floor).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner.control import Controller


@dataclass
class ClosedLoopRun:
    """A closed-loop simulation: one row per control period (perfect tracking: the arm is where commanded).

    Attributes:
        t: (T,) times, s; q, dq, ddq: (T, nq) executed trajectory; status: (T,) statuses;
        s: (T,) path parameter; true_clearance: (T,) the world's true clearance (m; scorer only);
        sensed_clearance, n_critical, model_size: per period; step_s: controller wall time per step, s;
        readings: triplet readings delivered; reasons: freeze reasons per period.
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    status: tuple[str, ...]
    s: np.ndarray
    true_clearance: np.ndarray
    sensed_clearance: np.ndarray
    n_critical: np.ndarray
    model_size: np.ndarray
    step_s: np.ndarray
    reasons: tuple[str, ...]
    targets: np.ndarray
    n_readings: int = 0
    info: dict = field(default_factory=dict)

    @property
    def done(self) -> bool:
        return bool(len(self.status)) and self.status[-1] == "done"

    @property
    def freezes(self) -> int:
        """Times the arm started freezing."""
        f = np.array([s in ("freezing", "frozen") for s in self.status])
        return int(np.sum(f[1:] & ~f[:-1]) + (1 if len(f) and f[0] else 0))

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0]) if len(self.t) > 1 else float("nan")


def simulate(controller: Controller, world, simulator, q0: np.ndarray, *, duration: float,
             progress: bool | str = False, score: bool = True) -> ClosedLoopRun:
    """Run ``controller`` against ``simulator`` (a :class:`planner.sim.TimedEchoSimulator` of ``world``) from
    ``q0`` at rest, for at most ``duration`` s (stops at ``done``). The world is read only by the simulator and,
    with ``score``, by the scorer (true clearance at every period)."""
    from tqdm.auto import tqdm

    dt = controller.control.period
    n = int(math.ceil(duration / dt))
    q = np.asarray(q0, float).copy()
    rows = {k: [] for k in ("t", "q", "dq", "ddq", "status", "s", "true", "sensed", "k", "msize", "step", "why",
                            "target")}
    n_read = 0
    it = range(n)
    if progress:
        it = tqdm(it, desc=progress if isinstance(progress, str) else "closed loop", leave=False)
    dq = np.zeros_like(q)
    ddq = np.zeros_like(q)
    for i in it:
        t = i * dt
        readings = simulator.poll(t, q) if simulator is not None else []
        n_read += len(readings)
        cmd = controller.step(t, q, readings)
        rows["t"].append(t)
        rows["q"].append(q.copy())
        rows["dq"].append(dq.copy())
        rows["ddq"].append(ddq.copy())
        rows["status"].append(cmd.status)
        rows["s"].append(cmd.s)
        rows["true"].append(world.clearance(controller.arm, q, t) if score else np.nan)
        rows["sensed"].append(cmd.sensed_clearance)
        rows["k"].append(cmd.n_critical)
        rows["msize"].append(cmd.model_size)
        rows["step"].append(cmd.compute_s)
        rows["why"].append(cmd.reason)
        rows["target"].append(np.asarray(controller.path.point(cmd.s), float))
        q, dq, ddq = cmd.q, cmd.dq, cmd.ddq  # perfect tracking
        if cmd.status == "done":
            break
    return ClosedLoopRun(np.array(rows["t"]), np.array(rows["q"]), np.array(rows["dq"]), np.array(rows["ddq"]),
                         tuple(rows["status"]), np.array(rows["s"]), np.array(rows["true"]),
                         np.array(rows["sensed"]), np.array(rows["k"]), np.array(rows["msize"]),
                         np.array(rows["step"]), tuple(rows["why"]), np.array(rows["target"]), n_read)


__all__ = ["ClosedLoopRun", "simulate"]
