"""The watchdog per triplet: silent after a few of the firmware's worst cycles, heard again at once."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.core.errors import InvalidSetting, UnknownName
from planner.sensing.timing import FirmwareTiming
from planner.sensing.watchdog import TripletWatchdog

FRAMES = ("a", "b", "c")


def test_silent_after_missed_cycles_and_heard_again():
    w = TripletWatchdog(FRAMES, FirmwareTiming(), missed_cycles=3)
    assert w.timeout_s == pytest.approx(3 * FirmwareTiming().worst_cycle_s)
    w.start(10.0)
    assert w.silent(10.0 + 0.99 * w.timeout_s) == ()
    w.heard(["a", "b"], 10.2)
    # c never spoke: silent after the same grace as one that stopped
    assert w.silent(10.0 + 1.01 * w.timeout_s) == ("c",)
    assert w.silent(10.2 + 1.01 * w.timeout_s) == ("a", "b", "c")
    w.heard(["b"], 11.0)
    assert w.silent(11.0 + 0.5 * w.timeout_s) == ("a", "c")
    assert w.last_heard("b") == 11.0 and w.last_heard("c") is None
    # an older reading arriving late does not make a triplet younger
    w.heard(["b"], 10.5)
    assert w.last_heard("b") == 11.0


def test_bad_settings_and_unknown_frames():
    for bad in (0, -1, float("nan"), "3"):
        with pytest.raises(InvalidSetting):
            TripletWatchdog(FRAMES, missed_cycles=bad)
    with pytest.raises(UnknownName):
        TripletWatchdog(FRAMES).heard(["z"], 0.0)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.sampled_from(FRAMES), st.floats(0, 5)), max_size=30), st.floats(0, 6))
def test_silent_is_exactly_the_frames_not_heard_within_the_timeout(events, now):
    w = TripletWatchdog(FRAMES)
    w.start(0.0)
    for f, t in events:
        w.heard([f], t)
    last = {f: max([t for g, t in events if g == f], default=0.0) for f in FRAMES}
    assert w.silent(now) == tuple(f for f in FRAMES if last[f] < now - w.timeout_s)
