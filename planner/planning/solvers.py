"""The IK solvers of the planning loop, built once per problem structure and reused.
"""

from __future__ import annotations

from planner.ik import PolynomialIK
from planner.model.known import KnownGeometry
from planner.planning.settings import Mode, check_mode
from robots.arm import Arm

#: IPOPT options of the clearance problems: a waypoint that needs more iterations is a freeze, not a wait
CLEARANCE_IPOPT = {"ipopt.max_iter": 60}


class SolverCache:
    """One :class:`PolynomialIK` per ``(problem, k)``, built on first use and reused.

    Problems: ``free`` (the parabola), ``paper`` (through ``k`` critical points), ``clearance`` (through
    ``k`` points plus one coefficient, sensed-sphere slots and known geometry), ``relaxed`` (``max(k, 1)``
    free coefficients, the same constraints).
    """

    def __init__(self, arm: Arm, margin: float, *, n_slots: int = 8, known: KnownGeometry | None = None):
        self.arm = arm
        self.margin = float(margin)
        self.n_slots = int(n_slots)
        self.known = known if known is not None else KnownGeometry()
        self._solvers: dict[tuple[str, int], PolynomialIK] = {}

    def get(self, mode: Mode | str, k: int) -> PolynomialIK:
        mode = check_mode(mode)
        if mode == "free" or (mode == "paper" and k == 0):
            key = ("free", 0)
        elif mode == "clearance" and k == 0:
            key = ("relaxed", 0)
        else:
            key = (mode, k)
        if key not in self._solvers:
            kind, kk = key
            if kind == "free":
                s = PolynomialIK(self.arm)
            elif kind == "paper":
                s = PolynomialIK(self.arm, n_critical=kk)
            elif kind == "relaxed":
                s = PolynomialIK(self.arm, n_critical=0, n_spheres=self.n_slots, known=self.known,
                                 clearance=self.margin, extra_degree=kk + 2, solver_options=CLEARANCE_IPOPT)
            else:
                s = PolynomialIK(self.arm, n_critical=kk, n_spheres=self.n_slots, known=self.known,
                                 clearance=self.margin, solver_options=CLEARANCE_IPOPT)
            self._solvers[key] = s
        return self._solvers[key]

    def __len__(self) -> int:
        return len(self._solvers)
