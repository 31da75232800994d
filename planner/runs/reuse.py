"""Reusing identical plans within one process: what ``planner experiment demo`` shares between experiments.

The demo's experiments plan the same scenario in the same mode more than once
(the paper experiment plans the column scenario in every mode, the smoothing
comparison plans it again in ``clearance`` and ``paper`` mode for its
waypoints). A plan is a pure function of the scenario's content, the mode,
the number of waypoints and the noise seed: the IK solvers' warm starts are
reset along the path, and the same plan from a fresh solver cache and from
one that planned other modes first is equal to the bit (``tests/test_reuse.py``).

Inside :func:`reusing_plans`, :func:`planner.runs.offline.plan` looks the plan up
by :func:`fingerprint` of those inputs and returns a deep copy of an earlier
identical one instead of planning again. Outside it (the default, and in the
test suite) nothing is kept. A scenario holding anything
:func:`fingerprint` does not know how to describe exactly is never reused.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import enum
import hashlib
from collections.abc import Iterator
from contextvars import ContextVar

import numpy as np

from robots.arm import Arm

_MEMO: ContextVar[dict | None] = ContextVar("planner_reuse_memo", default=None)


class _NotDescribable(Exception):
    pass


def _describe(obj, out: list) -> None:
    """Append an exact, canonical description of ``obj`` (raises :class:`_NotDescribable` when there is none)."""
    if obj is None or isinstance(obj, (bool, int, str)):
        out.append(f"{type(obj).__name__}:{obj!r}")
    elif isinstance(obj, float):
        out.append(f"float:{obj!r}")  # repr of a float round-trips exactly
    elif isinstance(obj, enum.Enum):
        out.append(f"enum:{type(obj).__qualname__}.{obj.name}")
    elif isinstance(obj, np.generic):
        _describe(obj.item(), out)
    elif isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        out.append(f"array:{a.dtype.str}:{a.shape}:{hashlib.sha256(a.tobytes()).hexdigest()}")
    elif isinstance(obj, (tuple, list)):
        out.append(f"{type(obj).__name__}[{len(obj)}]")
        for v in obj:
            _describe(v, out)
    elif isinstance(obj, dict):
        out.append(f"dict[{len(obj)}]")
        for k in sorted(obj, key=repr):
            _describe(k, out)
            _describe(obj[k], out)
    elif isinstance(obj, Arm):  # its URDF defines the model and the geometry; the rest are its fields
        out.append(f"arm:{hashlib.sha256(obj.urdf.encode()).hexdigest()}")
        for f in ("name", "limits", "tip_frame", "sensor_frames", "link_lengths", "shoulder_height", "link_radius"):
            _describe(getattr(obj, f), out)
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out.append(f"dataclass:{type(obj).__module__}.{type(obj).__qualname__}")
        for f in dataclasses.fields(obj):
            out.append(f.name)
            _describe(getattr(obj, f.name), out)
    else:
        raise _NotDescribable(type(obj).__qualname__)


def fingerprint(*parts) -> str | None:
    """A digest of ``parts`` that equal inputs share and different ones do not; None when some part is
    not made of numbers, strings, arrays, containers, enums, dataclasses and arms."""
    out: list[str] = []
    try:
        for p in parts:
            _describe(p, out)
    except _NotDescribable:
        return None
    return hashlib.sha256("\n".join(out).encode()).hexdigest()


@contextlib.contextmanager
def reusing_plans() -> Iterator[dict]:
    """Within the block, identical plans are computed once (module docstring); yields the memo."""
    memo: dict = {}
    token = _MEMO.set(memo)
    try:
        yield memo
    finally:
        _MEMO.reset(token)


def lookup(key: str | None):
    """A deep copy of the plan stored under ``key``, or None (also when no :func:`reusing_plans` is active)."""
    memo = _MEMO.get()
    if memo is None or key is None or key not in memo:
        return None
    return copy.deepcopy(memo[key])


def store(key: str | None, plan) -> None:
    """Keep a deep copy of ``plan`` under ``key`` while a :func:`reusing_plans` block is active."""
    memo = _MEMO.get()
    if memo is not None and key is not None:
        memo[key] = copy.deepcopy(plan)
