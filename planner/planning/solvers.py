"""The IK solvers of the planning loop, built once per problem structure and reused.

Building a :class:`planner.ik.PolynomialIK` (CasADi expressions, an IPOPT
instance) costs seconds; calling one costs milliseconds. A solver depends on
its *structure* only, never on the scene:

* the arm's kinematic chain: every joint's type, parent and placement (m), the
  tip frame's placement (m), the link lengths and capsule radius (m), the
  shoulder height (m) and the position limits (rad);
* the clearance the NLP keeps, ``margin`` (m), and the number of sensed-sphere
  slots;
* the known geometry (floor height, base capsule, mapped capsules, m).

:class:`SolverCache` holds the solvers of one structure, one per problem and
number of critical points. :meth:`SolverCache.shared` hands out *the* cache of
a structure, one per thread (the solvers are not thread-safe), keeping the
:data:`SHARED_STRUCTURES` structures last used; the warm starts are reset when
a cache is handed out, so what a caller gets does not depend on what ran
before it in that thread. :meth:`SolverCache.for_scenario` does the same for
anything with ``arm``, ``settings`` and ``known``.
"""

from __future__ import annotations

import dataclasses
import threading
from collections import OrderedDict

import numpy as np

from planner.ik import PolynomialIK
from planner.model.known import KnownGeometry
from planner.planning.settings import Mode, check_mode
from robots.arm import Arm

#: IPOPT options of the clearance problems: a waypoint that needs more iterations is a freeze, not a wait
CLEARANCE_IPOPT = {"ipopt.max_iter": 60}
#: IPOPT after the clearance problem's SQP fails (off: the relaxed problem follows it in every planner search;
#: on random scenes IPOPT answered almost none of those failures, at 40-160 ms each)
CLEARANCE_IPOPT_FALLBACK = False
#: structures whose solvers one thread keeps (the least recently used is dropped first)
SHARED_STRUCTURES = 6

_local = threading.local()


def _frozen(value) -> object:
    """``value`` as a hashable key that compares equal exactly when the values are equal (floats bit for bit).

    Dataclasses by type and fields, arrays by shape, dtype and bytes, containers element-wise; any other
    hashable object is its own key (held by the key, so its identity cannot be reused), anything else its repr.
    """
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return (type(value).__qualname__,
                tuple((f.name, _frozen(getattr(value, f.name))) for f in dataclasses.fields(value)))
    if isinstance(value, np.ndarray):
        return (value.shape, value.dtype.str, value.tobytes())
    if isinstance(value, (list, tuple)):
        return tuple(_frozen(v) for v in value)
    if isinstance(value, dict):
        return tuple(sorted((str(k), _frozen(v)) for k, v in value.items()))
    try:
        hash(value)
    except TypeError:
        return (type(value).__qualname__, repr(value))
    return value


def structure_key(arm: Arm) -> tuple:
    """What the solvers read of ``arm``: joints (type, parent, placement), tip frame, link lengths and radius
    (m), shoulder height (m), position limits (rad). Sensor frames are not part of it (the solvers never
    read them): two arms that differ only in their sensor layout share their solvers."""
    m = arm.model
    joints = []
    for j in range(1, m.njoints):
        jm = m.joints[j]
        axis = getattr(jm.extract(), "axis", None)
        joints.append((jm.shortname(), jm.nq, jm.nv, int(m.parents[j]), _frozen(m.jointPlacements[j].homogeneous),
                       None if axis is None else _frozen(np.asarray(axis, float))))
    tip = m.frames[arm.frame_id(arm.tip_frame)]
    return (tuple(joints), int(tip.parentJoint), _frozen(tip.placement.homogeneous),
            _frozen(None if arm.link_lengths is None else np.asarray(arm.link_lengths, float)),
            arm.link_radius, arm.shoulder_height,
            _frozen(np.asarray(arm.limits.lower, float)), _frozen(np.asarray(arm.limits.upper, float)))


class SolverCache:
    """One :class:`PolynomialIK` per ``(problem, k)``, built on first use and reused.

    Problems: ``free`` (the parabola), ``paper`` (through ``k`` critical points), ``clearance`` (through
    ``k`` points plus one coefficient, sensed-sphere slots and known geometry), ``relaxed`` (``max(k, 1)``
    free coefficients, the same constraints). ``margin`` (m) is the clearance the clearance problems keep.
    A cache built with the constructor is the caller's own; :meth:`shared` and :meth:`for_scenario` hand out
    the one cache of a structure (module docstring).
    """

    def __init__(self, arm: Arm, margin: float, *, n_slots: int = 8, known: KnownGeometry | None = None):
        self.arm = arm
        self.margin = float(margin)
        self.n_slots = int(n_slots)
        self.known = known if known is not None else KnownGeometry()
        self._solvers: dict[tuple[str, int], PolynomialIK] = {}

    @staticmethod
    def key(arm: Arm, margin: float, n_slots: int = 8, known: KnownGeometry | None = None) -> tuple:
        """The structure the solvers are built from (module docstring): equal keys, interchangeable solvers."""
        return (structure_key(arm), float(margin), int(n_slots),
                _frozen(known if known is not None else KnownGeometry()))

    @classmethod
    def shared(cls, arm: Arm, margin: float, *, n_slots: int = 8, known: KnownGeometry | None = None) -> SolverCache:
        """This thread's cache for the structure of ``(arm, margin, n_slots, known)``, built once, warm starts reset.

        A thread keeps the caches of its :data:`SHARED_STRUCTURES` structures last handed out.
        """
        caches: OrderedDict | None = getattr(_local, "caches", None)
        if caches is None:
            caches = _local.caches = OrderedDict()
        key = cls.key(arm, margin, n_slots, known)
        cache = caches.get(key)
        if cache is None:
            cache = caches[key] = cls(arm, margin, n_slots=n_slots, known=known)
            while len(caches) > SHARED_STRUCTURES:
                caches.popitem(last=False)
        caches.move_to_end(key)
        cache.reset()
        return cache

    @classmethod
    def for_scenario(cls, scenario, *, private: bool = False) -> SolverCache:
        """The cache matching a scenario's arm, settings (``margin + nlp_buffer`` m, ``n_slots``) and known geometry.

        Duck-typed: anything with ``arm``, ``settings`` and ``known``. The shared cache of that structure
        (:meth:`shared`), or with ``private`` a new one of the caller's own (for two planners of one structure
        running side by side, whose warm starts must not mix).
        """
        st = scenario.settings
        make = cls if private else cls.shared
        return make(scenario.arm, st.margin + st.nlp_buffer, n_slots=st.n_slots, known=scenario.known)

    def reset(self) -> None:
        """Forget every solver's warm start (the solvers stay built)."""
        for solver in self._solvers.values():
            solver.reset()

    @property
    def problems(self) -> tuple[tuple[str, int], ...]:
        """The ``(problem, k)`` built so far, in the order they were built."""
        return tuple(self._solvers)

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
            # the planner has starts of its own (the held pose, the arcs, the reconfiguration starts): no retry
            if kind == "free":
                s = PolynomialIK(self.arm, neutral_retry=False)
            elif kind == "paper":
                s = PolynomialIK(self.arm, n_critical=kk, neutral_retry=False)
            elif kind == "relaxed":
                s = PolynomialIK(self.arm, n_critical=0, n_spheres=self.n_slots, known=self.known,
                                 clearance=self.margin, extra_degree=kk + 2, solver_options=CLEARANCE_IPOPT,
                                 neutral_retry=False)
            else:
                # the planner answers a failed clearance problem with the relaxed one (wider: more free
                # coefficients), so IPOPT is the last resort of that one only
                s = PolynomialIK(self.arm, n_critical=kk, n_spheres=self.n_slots, known=self.known,
                                 clearance=self.margin, solver_options=CLEARANCE_IPOPT, neutral_retry=False,
                                 ipopt_fallback=CLEARANCE_IPOPT_FALLBACK)
            self._solvers[key] = s
        return self._solvers[key]

    def __len__(self) -> int:
        return len(self._solvers)
