import numpy as np
import pytest

from planner.model import regions as reg


def test_regions_transitions_and_on_off():
    s = np.deg2rad(np.arange(-90, 91, 10.0))
    k = np.zeros(len(s), int)
    k[(s > np.deg2rad(-25)) & (s < np.deg2rad(25))] = 1
    k[s == 0] = 2
    rs = reg.find_regions(s, k)
    assert [r.n_critical for r in rs] == [0, 1, 2, 1, 0]
    assert [r.name for r in rs] == ["R1", "R2", "R3", "R4", "R5"]
    assert rs[0].first == 0 and rs[-1].last == len(s) - 1
    q = np.cumsum(np.ones((len(s), 3)), axis=0)
    q[rs[1].first:, 1] += 0.5
    tr = reg.transitions(s, k, q)
    assert [t.index for t in tr] == [r.first for r in rs[1:]]
    assert np.allclose(tr[0].jump, [1.0, 1.5, 1.0])
    (on, off), = reg.on_off(s, k)
    assert np.isclose(np.rad2deg(on), -20) and np.isclose(np.rad2deg(off), 30)
    labels = reg.region_labels(k)
    assert set(labels[k > 0]) == {1} and np.all(labels[k == 0] == 0)


def test_on_off_open_end_and_labels_count_runs():
    s = np.arange(6.0)
    k = np.array([1, 0, 0, 1, 1, 1])
    assert reg.on_off(s, k) == [(0.0, 1.0), (3.0, None)]
    assert list(reg.region_labels(k)) == [1, 0, 0, 2, 2, 2]


def test_constant_within():
    s = np.arange(5.0)
    q = np.zeros((5, 2))
    q[:, 0] = s
    r = reg.find_regions(s, np.zeros(5, int))[0]
    assert reg.constant_within(q, r, [1], 1e-12)
    assert not reg.constant_within(q, r, [0, 1], 1e-12)


@pytest.mark.parametrize("bad", [dict(k=[0, -1, 0]), dict(k=[0, 0.5, 0]), dict(s=[0, 2, 1])])
def test_invalid_inputs(bad):
    s = np.array(bad.get("s", [0.0, 1.0, 2.0]))
    with pytest.raises(ValueError):
        reg.find_regions(s, np.array(bad.get("k", [0, 0, 0])))
