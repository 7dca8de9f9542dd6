"""Corrected eq. (15) cantilever table (paper's length-correction option)."""

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp
from scipy.optimize import brentq

from trocar.errors import ValidationError
from trocar.instruments import cantilever_load_parameter, cantilever_reach_ratio, cantilever_table


def alpha_quad(phi0):
    # (1/4) (int_0^phi0 dphi / sqrt(sin phi0 - sin phi))^2 with the endpoint singularity as a weight
    f = lambda p: (
        np.sqrt((phi0 - p) / (2 * np.cos((phi0 + p) / 2) * np.sin((phi0 - p) / 2)))
        if p < phi0
        else 1 / np.sqrt(np.cos(phi0))
    )  # noqa: E731
    val = quad(f, 0, phi0, weight="alg", wvar=(0, -0.5), epsabs=1e-15, epsrel=1e-13)[0]
    return 0.25 * val**2


@pytest.mark.parametrize("phi0", [1e-4, 0.05, 0.2, 0.35, 0.5])
def test_load_parameter_matches_adaptive_quadrature(phi0):
    assert float(cantilever_load_parameter(phi0)) == pytest.approx(alpha_quad(phi0), rel=1e-11)


def test_linear_limit_and_vectorised():
    phi = np.array([0.0, 1e-6, 1e-3])
    np.testing.assert_allclose(cantilever_load_parameter(phi), phi, rtol=1e-6, atol=0)
    assert cantilever_load_parameter(np.ones((2, 3)) * 0.1).shape == (2, 3)


def test_printed_eq_15_without_square_root_diverges():
    """The extracted eq. (15) integrand 1 / (4 (sin phi0 - sin phi)) is not integrable at phi0."""
    phi0 = 0.3
    cut = [quad(lambda p: 1 / (4 * (np.sin(phi0) - np.sin(p))), 0, phi0 * (1 - e))[0] for e in (1e-2, 1e-4, 1e-6)]
    growth = np.diff(cut)
    # grows by ln(100) / (4 cos phi0) per two decades: no finite limit
    np.testing.assert_allclose(growth, np.log(100) / (4 * np.cos(phi0)), rtol=1e-3)


def cantilever_reach_by_shooting(alpha):
    """Cantilever l = 1, EI = 1, end load F = 2 alpha perpendicular to the clamp: reach x(l)."""
    F = 2 * alpha

    def run(k0):
        # theta' = kappa, kappa' = -F cos(theta) (moment of the fixed-direction end load)
        rhs = lambda s, Y: [Y[1], -F * np.cos(Y[0]), np.cos(Y[0])]  # noqa: E731
        return solve_ivp(rhs, (0, 1), [0.0, k0, 0.0], rtol=1e-12, atol=1e-14)

    k0 = brentq(lambda k: run(k).y[1, -1], 0.5 * F, 1.5 * F, xtol=1e-15)
    o = run(k0)
    return o.y[2, -1], o.y[0, -1]


@pytest.mark.parametrize("alpha", [0.05, 0.25, 0.5])
def test_reach_ratio_matches_cantilever_elastica(alpha):
    reach, phi0 = cantilever_reach_by_shooting(alpha)
    assert float(cantilever_load_parameter(phi0)) == pytest.approx(alpha, rel=1e-9)
    assert float(cantilever_reach_ratio(alpha)) == pytest.approx(reach, rel=1e-9)
    # eq. (17): reach = sqrt(sin phi0) sqrt(2 EI / F) with EI = l = 1, F = 2 alpha
    assert reach == pytest.approx(np.sqrt(np.sin(phi0) / alpha), rel=1e-9)


def test_table_interpolation_and_range():
    t = cantilever_table()
    assert t.alpha_max == pytest.approx(float(cantilever_load_parameter(0.5)), rel=1e-12)
    phi = np.linspace(1e-3, 0.5, 97)
    al = cantilever_load_parameter(phi)
    np.testing.assert_allclose(cantilever_reach_ratio(al), np.sqrt(np.sin(phi) / al), rtol=1e-12)
    assert float(cantilever_reach_ratio(0.0)) == 1.0
    with pytest.raises(ValidationError, match=r"alpha in \[0, 0.54"):
        cantilever_reach_ratio(0.6)
    with pytest.raises(ValidationError, match=r"phi0 in \[0, pi/2\)"):
        cantilever_load_parameter(-0.1)
