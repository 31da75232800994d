"""The reading gate: every malformed, impossible or untimely reading is turned away by reason, never raised."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.core.errors import InvalidSetting
from planner.sensing.admission import ReadingGate, RejectReason
from planner.sensing.echo import EchoSensorModel
from planner.sensing.readings import TripletReading
from planner.sensing.sound import echo_from_range

FRAMES = ("tri_1_125_left", "tri_2_250_up")
SENSOR = EchoSensorModel()


def gate(**kw) -> ReadingGate:
    return ReadingGate(FRAMES, SENSOR, horizon_s=kw.pop("horizon_s", 2.0), **kw)


@pytest.mark.parametrize("reading, reason", [
    (TripletReading("nosuch", (1000, 1000, 1000), 5.0), RejectReason.UNKNOWN_TRIPLET),
    (TripletReading(3, (1000, 1000, 1000), 5.0), RejectReason.UNKNOWN_TRIPLET),
    (TripletReading(FRAMES[0], (1000, 1000), 5.0), RejectReason.MALFORMED),
    (TripletReading(FRAMES[0], ("1000", 1000, 1000), 5.0), RejectReason.MALFORMED),
    (TripletReading(FRAMES[0], (True, 1000, 1000), 5.0), RejectReason.MALFORMED),
    (TripletReading(FRAMES[0], 1000, 5.0), RejectReason.MALFORMED),
    (TripletReading(FRAMES[0], (math.nan, 1000, 1000), 5.0), RejectReason.NON_FINITE_ECHO),
    (TripletReading(FRAMES[0], (1000, math.inf, 1000), 5.0), RejectReason.NON_FINITE_ECHO),
    (TripletReading(FRAMES[0], (1000, 1000, -3), 5.0), RejectReason.NEGATIVE_ECHO),
    (TripletReading(FRAMES[0], (1000, 1000, 30_001), 5.0), RejectReason.ECHO_OUT_OF_SPAN),
    (TripletReading(FRAMES[0], (1000, 1000, 1000), math.nan), RejectReason.NON_FINITE_TIME),
    (TripletReading(FRAMES[0], (1000, 1000, 1000), "5"), RejectReason.NON_FINITE_TIME),
    (TripletReading(FRAMES[0], (1000, 1000, 1000), 5.01), RejectReason.FROM_THE_FUTURE),
    (TripletReading(FRAMES[0], (1000, 1000, 1000), -1e9), RejectReason.TOO_OLD),
    (TripletReading(FRAMES[0], (1000, 1000, 1000), 2.99), RejectReason.TOO_OLD),
    (None, RejectReason.UNKNOWN_TRIPLET),
    ("tri_1_125_left 1000 1000 1000", RejectReason.UNKNOWN_TRIPLET),
])
def test_each_fault_is_rejected_with_its_reason(reading, reason):
    g = gate()
    a = g.check(reading, now=5.0)
    assert a.reading is None and a.reason is reason and a.detail and not a.admitted
    assert g.rejected == {reason: 1}


def test_good_readings_pass_unchanged_and_edges_are_normalised_to_the_safe_side():
    g = gate()
    c = SENSOR.speed_of_sound
    good = TripletReading(FRAMES[1], (1180, 0, 1164), 4.5)
    assert g.check(good, now=5.0).reading == good
    assert g.check(TripletReading(FRAMES[1], (np.int64(1180), 1180.4, 1163.6), 5.0005), now=5.0).reading == \
        TripletReading(FRAMES[1], (1180, 1180, 1164), 5.0005)
    # nearer than the span: taken at the nearest distance the sensor tells (never farther than it was)
    near = g.check(TripletReading(FRAMES[0], (30, 1180, 0), 5.0), now=5.0).reading
    assert near.echo_us[0] == math.ceil(echo_from_range(SENSOR.min_range, c)) and near.echo_us[1:] == (1180, 0)
    # beyond the span but within the time-out: a time-out
    far = int(echo_from_range(SENSOR.max_range, c)) + 50
    assert g.check(TripletReading(FRAMES[0], (far, 1180, 0), 5.0), now=5.0).reading.echo_us == (0, 1180, 0)
    # an echo that rounds to 0 us is an echo, not a time-out
    assert g.check(TripletReading(FRAMES[0], (0.3, 1180, 0), 5.0), now=5.0).reading.echo_us[0] == \
        math.ceil(echo_from_range(SENSOR.min_range, c))
    assert not g.rejected


def test_a_gate_that_keeps_short_echoes_keeps_them_as_measured():
    g = gate(raise_short=False)
    assert g.check(TripletReading(FRAMES[0], (30, 1180, 0), 5.0), now=5.0).reading.echo_us == (30, 1180, 0)
    assert g.check(TripletReading(FRAMES[0], (0.3, 1180, 0), 5.0), now=5.0).reading.echo_us == (1, 1180, 0)
    far = int(echo_from_range(SENSOR.max_range, SENSOR.speed_of_sound)) + 50
    assert g.check(TripletReading(FRAMES[0], (far, 1180, 0), 5.0), now=5.0).reading.echo_us == (0, 1180, 0)


def test_admit_keeps_the_order_and_counts_per_call():
    g = gate()
    rs = [TripletReading(FRAMES[0], (1000, 1000, 1000), 4.9), TripletReading(FRAMES[0], (math.nan, 0, 0), 4.9),
          TripletReading(FRAMES[1], (0, 0, 0), 4.95), TripletReading("x", (0, 0, 0), 4.9)]
    ok, bad = g.admit(rs, now=5.0)
    assert ok == [rs[0], rs[2]]
    assert bad == {RejectReason.NON_FINITE_ECHO: 1, RejectReason.UNKNOWN_TRIPLET: 1}
    ok2, bad2 = g.admit(object(), now=5.0)  # not even a collection
    assert ok2 == [] and bad2 == {RejectReason.UNKNOWN_TRIPLET: 1}
    assert sum(g.rejected.values()) == 3
    g.reset()
    assert not g.rejected


@pytest.mark.parametrize("kw", [{"horizon_s": 0.0}, {"horizon_s": math.nan}, {"horizon_s": "1"},
                                {"horizon_s": 1.0, "future_tolerance_s": -1.0}])
def test_bad_gate_settings_are_refused(kw):
    with pytest.raises(InvalidSetting):
        ReadingGate(FRAMES, SENSOR, **kw)


_junk = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=True, allow_infinity=True),
                  st.text(max_size=5), st.binary(max_size=5))


@settings(max_examples=400, deadline=None, derandomize=True)
@given(frame=st.one_of(st.sampled_from(FRAMES), _junk),
       echo=st.one_of(st.lists(st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True),
                                         _junk), max_size=4).map(tuple), _junk),
       t=st.one_of(st.floats(allow_nan=True, allow_infinity=True), _junk),
       now=st.floats(-1e6, 1e6))
def test_any_reading_is_admitted_in_range_or_rejected_with_a_reason(frame, echo, t, now):
    g = gate()
    a = g.check(TripletReading(frame, echo, t), now)
    if a.admitted:
        r = a.reading
        assert r.frame in FRAMES and len(r.echo_us) == 3
        assert all(isinstance(v, int) and (v == 0 or g.min_echo_us <= v <= g.max_echo_us) for v in r.echo_us)
        assert now - g.horizon_s <= r.t <= now + g.future_tolerance_s
    else:
        assert isinstance(a.reason, RejectReason) and a.detail and a.reading is None


@settings(max_examples=300, deadline=None)
@given(st.sampled_from([*FRAMES, "nope"]), st.tuples(*[st.integers(-5, 30_000)] * 3),
       st.floats(-2.0, 2.0, allow_nan=False), st.booleans())
def test_the_fast_path_admits_as_the_full_checks_do(frame, echo, dt, raise_short):
    """A well-typed TripletReading takes a fast path through the gate; any other object with the same fields the
    full checks: the same admission, the same reason, the same normalised reading."""
    import types

    g = gate(raise_short=raise_short)
    now = 10.0
    fast = g._check(TripletReading(frame, echo, now + dt), now)
    full = g._check(types.SimpleNamespace(frame=frame, echo_us=echo, t=now + dt), now)
    assert (fast.reason, fast.reading) == (full.reason, full.reading)
