"""What crosses to the planner worker: packed arrays, the sensed model, requests and answers, bit for bit.

:mod:`planner.core.packing` writes a request's arrays as one byte string; :class:`SensedModel`,
:class:`PlanRequest` and :class:`PlanAnswer` pickle through it. Every value must come back unchanged (the
fast loop rebuilds the planner's trajectory from an answer with one Ruckig ``calculate``: a changed bit is a
different trajectory) and every array as a fresh writable one.
"""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from planner.core.errors import InvalidSetting
from planner.core.packing import pack, unpack
from planner.model.known import KnownGeometry
from planner.planning.status import ControlStatus, FreezeReason, Reason
from planner.planning.worker import PlanAnswer, PlanRequest, snapshot
from planner.sensing.echo import EchoSensorModel
from planner.sensing.model import SensedModel

floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
arrays = hnp.arrays(np.float64, hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4), elements=floats)


def same(a, b) -> bool:
    """Equal shapes and bit-identical values (NaN payloads included)."""
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(st.none(), arrays), max_size=6), st.booleans())
def test_pack_round_trip(items, transpose):
    if transpose:  # non-contiguous inputs are packed in C order
        items = [None if a is None else a.T for a in items]
    shapes, data = pack(*items)
    out = unpack(shapes, data)
    assert len(out) == len(items)
    for a, b in zip(items, out):
        if a is None:
            assert b is None
            continue
        assert same(a, b)
        assert b.dtype == np.float64 and b.flags.writeable
        assert not np.shares_memory(a, b)


def test_pack_converts_and_unpack_checks():
    shapes, data = pack([1, 2, 3], np.arange(4, dtype=np.int32).reshape(2, 2))
    a, b = unpack(shapes, data)
    assert a.dtype == b.dtype == np.float64
    assert same(a, [1.0, 2.0, 3.0]) and same(b, [[0.0, 1.0], [2.0, 3.0]])
    with pytest.raises(InvalidSetting, match="packed data holds"):
        unpack(((2,),), data)


def _model() -> SensedModel:
    m = SensedModel(EchoSensorModel(), known=KnownGeometry(), forget_after=2.0)
    rng = np.random.default_rng(3)
    for c, r in zip(rng.uniform(-0.5, 0.5, (5, 3)), rng.uniform(0.01, 0.05, 5)):
        m.add_sphere(c, float(r))
    m.passed = rng.uniform(size=(3, 4))
    m.inflation_rate, m.inflation_offset, m.inflation_cap = 0.1, 0.02, math.inf
    m.advance(1.5)
    return m


def test_sensed_model_pickles_whole():
    m = _model()
    back = pickle.loads(pickle.dumps(m))
    assert type(back) is SensedModel
    assert vars(back).keys() == vars(m).keys()
    for k, v in vars(m).items():
        if isinstance(v, np.ndarray):
            assert same(v, getattr(back, k)), k
            assert not np.shares_memory(v, getattr(back, k))
        elif k != "known" and k != "sensor":
            assert getattr(back, k) == v or (v != v and getattr(back, k) != getattr(back, k)), k
    assert back.sensor == m.sensor
    pts = np.array([[0.0, 0.0, 0.0], [0.3, 0.1, 0.4], [0.6, 0.0, 0.9]])
    assert back.clearance(pts, 0.02) == m.clearance(pts, 0.02)
    assert same(back.effective_radii(), m.effective_radii())


def test_snapshot_is_an_independent_query_copy():
    m = _model()
    s = snapshot(m, 2.0)
    assert s.known is None and s.passed.shape == (0, 4)
    assert s._now == 2.0 and m._now == 1.5
    assert same(s.centres, m.centres) and same(s.radii, m.radii) and same(s.stamps, m.stamps)
    s.radii[0] = 9.0
    assert m.radii[0] != 9.0
    m.add_sphere([2.0, 2.0, 2.0], 0.1)
    assert len(s) == len(m) - 1
    assert snapshot(None, 1.0) is None


def _request(goal, model, critical, budget_s=0.03) -> PlanRequest:
    rng = np.random.default_rng(5)
    q, dq, ddq = rng.normal(size=(3, 6))
    return PlanRequest(7, "evade", 1.25, 1.3, q, dq, ddq, 11, -0.4, True, ControlStatus.FROZEN, goal, 2, critical,
                       model, budget_s)


@pytest.mark.parametrize("with_goal", [True, False])
def test_request_round_trip(with_goal):
    goal = np.linspace(-1, 1, 6) if with_goal else None
    req = _request(goal, snapshot(_model(), 1.3), np.array([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]]))
    back = pickle.loads(pickle.dumps(req))
    for f in ("id", "kind", "t_request", "t_due", "version", "s", "at_end", "status", "k_prev", "budget_s"):
        assert getattr(back, f) == getattr(req, f), f
    assert type(back.status) is ControlStatus
    for f in ("q", "dq", "ddq", "critical"):
        assert same(getattr(back, f), getattr(req, f)), f
    assert (back.goal is None) if goal is None else same(back.goal, goal)
    assert same(back.model.centres, req.model.centres) and back.model.known is None
    empty = pickle.loads(pickle.dumps(_request(None, None, np.zeros((0, 3)), None)))
    assert empty.model is None and empty.critical.shape == (0, 3) and empty.budget_s is None


def test_answer_round_trip():
    hazard = Reason(FreezeReason.TRACKING_LOST, "tracking lost: 3 re-initialisations")
    answers = [PlanAnswer(3, 4, 0.5, hazard=hazard),
               PlanAnswer(3, 4, 0.5, goal=np.array([0.1, -0.2, 0.3]), v_goal=np.array([0.0, 1e-17, -2.5]),
                          scale=0.625, horizon=0.4, evasion=True, reason="evading", status=ControlStatus.AVOIDING,
                          k=2, planner_s=0.0123, resume_s=0.75),
               PlanAnswer(9, 1, 2.0, skipped=True)]
    for a in answers:
        b = pickle.loads(pickle.dumps(a))
        for f in ("id", "version", "t_due", "hazard", "scale", "horizon", "evasion", "reason", "status", "k",
                  "planner_s", "skipped", "resume_s", "has_trajectory"):
            assert getattr(b, f) == getattr(a, f), f
        assert type(b.hazard) is type(a.hazard)
        for f in ("goal", "v_goal"):
            assert (getattr(b, f) is None) if getattr(a, f) is None else same(getattr(b, f), getattr(a, f))
    assert pickle.loads(pickle.dumps(answers[0])).hazard.code is FreezeReason.TRACKING_LOST
