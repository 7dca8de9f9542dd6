"""RigidShaft: eq. (4) and its Jacobian (eq. (3)) against central finite differences."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from trocar.instruments import RigidShaft

vec = arrays(np.float64, 3, elements=st.floats(-0.3, 0.3))


def central_difference(f, x, h=1e-6):
    J = np.empty((3, 3))
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        J[:, j] = (f(x + e) - f(x - e)) / (2 * h)
    return J


@settings(max_examples=300, deadline=None)
@given(vec, vec, st.floats(0.2, 0.8))
def test_jacobian_matches_finite_differences(p_w, offset, L):
    p_p = p_w + offset
    n = np.linalg.norm(offset)
    assume(n >= 0.05)  # a wrist closer than 50 mm to the port is not physical
    shaft = RigidShaft(L)
    J = shaft.jacobian(p_w, p_p)
    J_fd = central_difference(lambda w: shaft.tip_position(w, p_p), p_w)
    assert np.allclose(J, J_fd, atol=1e-6 * max(1.0, L / n) ** 2)


def test_tip_is_on_the_line_at_length_L_and_lever_ratio():
    shaft = RigidShaft(0.6)
    p_w, p_p = np.array([0.0, 0.0, 0.2]), np.array([0.2, 0.0, 0.0])
    tip = shaft.tip_position(p_w, p_p)
    assert np.linalg.norm(tip - p_w) == pytest.approx(0.6)
    assert np.allclose(np.cross(tip - p_w, p_p - p_w), 0.0, atol=1e-15)
    J = shaft.jacobian(p_w, p_p)
    u = (p_p - p_w) / np.linalg.norm(p_p - p_w)
    a = np.linalg.norm(p_p - p_w)
    assert np.allclose(J @ u, u)  # axial motion passes 1:1
    perp = np.array([0.0, 1.0, 0.0])
    assert np.allclose(J @ perp, -(0.6 - a) / a * perp)  # lateral motion reverses through the port


def test_bad_inputs():
    with pytest.raises(ValueError, match="length > 0"):
        RigidShaft(0.0)
    with pytest.raises(ValueError, match="p_wrist and p_port to differ"):
        RigidShaft(0.6).jacobian([0, 0, 0], [0, 0, 0])
    with pytest.raises(ValueError, match="p_port to be finite"):
        RigidShaft(0.6).tip_position([0, 0, 0], [np.inf, 0, 0])
    with pytest.raises(ValueError, match=r"p_wrist with shape \(3,\)"):
        RigidShaft(0.6).tip_position([0, 0], [1, 0, 0])
