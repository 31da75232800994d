"""Figure helpers: the peak-keeping decimation of long trajectories."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.viz.plotting import envelope


@settings(max_examples=60, deadline=None)
@given(k=st.integers(1, 5000), m=st.integers(1, 4), buckets=st.integers(1, 300), seed=st.integers(0, 2**31))
def test_envelope_keeps_every_extreme_and_the_time_order(k, m, buckets, seed):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.001, 0.01, k))
    y = rng.standard_normal((k, m))
    y[rng.integers(k)] += 50.0 * rng.standard_normal(m)  # a one-sample spike
    tt, yy = envelope(t, y, buckets)
    assert len(tt) == len(yy) <= max(2 * buckets, k)
    assert np.all(np.diff(tt) >= 0)
    np.testing.assert_array_equal(yy.max(axis=0), y.max(axis=0))
    np.testing.assert_array_equal(yy.min(axis=0), y.min(axis=0))
    assert tt[0] == t[0] and tt[-1] == t[-1]
    if k >= 2 * buckets:  # every kept value is a sample of its column
        for j in range(m):
            assert np.isin(yy[:, j], y[:, j]).all()
