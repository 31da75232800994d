import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.model.shape import ConfigurationPolynomial, PolynomialFamily, degree_for, from_plane, out_of_plane, to_plane


def test_degree_follows_critical_points():
    assert [degree_for(k) for k in range(3)] == [2, 3, 4]
    with pytest.raises(ValueError):
        degree_for(-1)


@given(st.floats(-3, 3), st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1))
def test_plane_round_trip(q0, x, y, z):
    p = np.array([x, y, z])
    xz = to_plane(p, q0, 0.3)
    back = from_plane(xz, q0, 0.3) + out_of_plane(p, q0) * np.array([-np.sin(q0), np.cos(q0), 0.0])
    np.testing.assert_allclose(back, p, atol=1e-12)


@settings(max_examples=200)
@given(
    st.floats(0.2, 1.0), st.floats(-0.5, 0.5),
    st.lists(st.tuples(st.floats(0.05, 0.95), st.floats(-0.3, 0.3)), min_size=0, max_size=3),
    st.floats(-5, 5),
)
def test_family_members_pass_through_every_node(Xt, Zt, crit_frac, s):
    xs = [f * Xt for f, _ in crit_frac]
    if len(set(np.round(xs, 3))) < len(xs):
        return
    crit = np.array([(f * Xt, z) for f, z in crit_frac]).reshape(-1, 2)
    fam = PolynomialFamily.through((Xt, Zt), crit)
    poly = fam.member(s)
    assert poly.degree == 2 + len(crit)
    assert poly.coefficients[0] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(poly.residuals(fam.nodes), 0.0, atol=1e-8)
    assert fam.free_coefficient(poly) == pytest.approx(s, abs=1e-9)


def test_polynomial_evaluation_and_derivative():
    p = ConfigurationPolynomial([0.0, 1.0, -2.0, 0.5])
    x = np.linspace(-1, 1, 7)
    np.testing.assert_allclose(p(x), x - 2 * x**2 + 0.5 * x**3)
    np.testing.assert_allclose(p.derivative()(x), 1 - 4 * x + 1.5 * x**2)
    with pytest.raises(ValueError):
        ConfigurationPolynomial([np.nan])
    with pytest.raises(ValueError):
        ConfigurationPolynomial.interpolate([[0, 0], [0, 1]])
