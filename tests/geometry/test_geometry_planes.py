"""Planes, signed distance and half-space projection (used by the forbidden-region fixture)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from trocar.geometry import Plane, clamp_to_half_space, project_onto_plane, signed_distance

unit3 = (
    arrays(np.float64, 3, elements=st.floats(-1, 1))
    .filter(lambda v: np.linalg.norm(v) > 1e-2)
    .map(lambda v: v / np.linalg.norm(v))
)
points = arrays(np.float64, (7, 3), elements=st.floats(-1.0, 1.0))


@settings(max_examples=300, deadline=None)
@given(unit3, st.floats(-1, 1), points)
def test_clamp_never_leaves_a_point_beyond_the_plane(n, offset, P):
    plane = Plane(n, offset)
    Q = clamp_to_half_space(plane, P)
    assert np.all(signed_distance(plane, Q) >= -1e-12)
    d = signed_distance(plane, P)
    inside = d >= 0
    assert np.array_equal(Q[inside], P[inside])  # allowed points untouched
    assert np.allclose(np.linalg.norm(Q - P, axis=1), np.maximum(-d, 0.0), atol=1e-12)  # shortest move


@settings(max_examples=200, deadline=None)
@given(unit3, st.floats(-1, 1), points)
def test_projection_lands_on_the_plane_and_is_orthogonal(n, offset, P):
    plane = Plane(n, offset)
    Q = project_onto_plane(plane, P)
    assert np.allclose(signed_distance(plane, Q), 0.0, atol=1e-12)
    assert np.allclose(np.cross(P - Q, n), 0.0, atol=1e-12)


def test_from_point_normal_and_sign_convention():
    plane = Plane.from_point_normal([0.0, 0.0, -0.006], [0.0, 0.0, 1.0])
    assert plane.offset == pytest.approx(-0.006)
    assert signed_distance(plane, [0.0, 0.0, 0.0]) == pytest.approx(0.006)
    assert signed_distance(plane, [0.0, 0.0, -0.01]) == pytest.approx(-0.004)
    assert np.allclose(plane.shifted(0.001).point, [0, 0, -0.005])


def test_bad_planes_are_rejected():
    with pytest.raises(ValueError, match="normal to be a unit vector"):
        Plane([0.0, 0.0, 2.0], 0.0)
    with pytest.raises(ValueError, match="offset to be finite"):
        Plane([0.0, 0.0, 1.0], float("nan"))
    with pytest.raises(ValueError, match=r"points with shape \(3,\) or \(N, 3\)"):
        signed_distance(Plane([0, 0, 1.0], 0), np.zeros((2, 2)))
