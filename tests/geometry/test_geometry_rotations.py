"""Rotations, transforms and validators."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from trocar.geometry import (
    axis_angle_from_matrix,
    check_rotation_matrix,
    check_unit_vector,
    concat,
    euler_xyz_from_matrix,
    invert_transform,
    matrix_from_axis_angle,
    matrix_from_euler_xyz,
    matrix_from_rotation_vector,
    orthonormalize,
    rotation_vector_from_matrix,
    skew,
    transform_from,
    transform_points,
    unskew,
)

unit3 = (
    arrays(np.float64, 3, elements=st.floats(-1, 1))
    .filter(lambda v: np.linalg.norm(v) > 1e-3)
    .map(lambda v: v / np.linalg.norm(v))
)
angle = st.floats(-np.pi, np.pi)


@settings(max_examples=200, deadline=None)
@given(unit3, st.floats(0.0, np.pi - 1e-9))
def test_axis_angle_round_trip_and_orthonormality(axis, a):
    R = matrix_from_axis_angle(axis, a)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    assert np.allclose(R @ axis, axis, atol=1e-12)  # the axis is fixed
    R2 = matrix_from_rotation_vector(rotation_vector_from_matrix(R))
    assert np.allclose(R2, R, atol=1e-7)


def test_axis_angle_near_pi_and_identity():
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    k, a = axis_angle_from_matrix(matrix_from_axis_angle(axis, np.pi))
    assert a == pytest.approx(np.pi)
    assert abs(k @ axis) == pytest.approx(1.0, abs=1e-9)
    k, a = axis_angle_from_matrix(np.eye(3))
    assert a == 0.0 and np.allclose(k, [1, 0, 0])


@settings(max_examples=200, deadline=None)
@given(angle, st.floats(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3), angle)
def test_euler_xyz_is_intrinsic_and_round_trips(a0, a1, a2):
    R = matrix_from_euler_xyz([a0, a1, a2])
    Rx = matrix_from_axis_angle([1, 0, 0], a0)
    Ry = matrix_from_axis_angle([0, 1, 0], a1)
    Rz = matrix_from_axis_angle([0, 0, 1], a2)
    assert np.allclose(R, Rx @ Ry @ Rz, atol=1e-12)
    assert np.allclose(euler_xyz_from_matrix(R), [a0, a1, a2], atol=1e-8)


def test_euler_gimbal_lock_reconstructs_matrix_and_batch_shape():
    R = matrix_from_euler_xyz([0.3, np.pi / 2, -0.2])
    assert np.allclose(matrix_from_euler_xyz(euler_xyz_from_matrix(R)), R, atol=1e-9)
    batch = matrix_from_euler_xyz(np.zeros((5, 3)))
    assert batch.shape == (5, 3, 3) and np.allclose(batch, np.eye(3))


@settings(max_examples=100, deadline=None)
@given(arrays(np.float64, 3, elements=st.floats(-5, 5)), arrays(np.float64, 3, elements=st.floats(-5, 5)))
def test_skew_is_cross_product(v, w):
    assert np.allclose(skew(v) @ w, np.cross(v, w), atol=1e-9)
    assert np.allclose(unskew(skew(v)), v)


@settings(max_examples=100, deadline=None)
@given(
    unit3,
    angle,
    arrays(np.float64, 3, elements=st.floats(-2, 2)),
    unit3,
    angle,
    arrays(np.float64, 3, elements=st.floats(-2, 2)),
)
def test_transform_composition_and_inverse(k1, a1, p1, k2, a2, p2):
    T1 = transform_from(matrix_from_axis_angle(k1, a1), p1)
    T2 = transform_from(matrix_from_axis_angle(k2, a2), p2)
    assert np.allclose(concat(T1, invert_transform(T1)), np.eye(4), atol=1e-12)
    pts = np.array([[0.1, 0.2, 0.3], [1.0, -1.0, 0.5]])
    assert np.allclose(
        transform_points(concat(T1, T2), pts), transform_points(T1, transform_points(T2, pts)), atol=1e-12
    )
    assert np.allclose(invert_transform(concat(T1, T2)), concat(invert_transform(T2), invert_transform(T1)), atol=1e-12)


def test_validators_name_the_argument():
    with pytest.raises(ValueError, match=r"Expected R with shape \(3, 3\), got \(3, 4\)"):
        check_rotation_matrix(np.zeros((3, 4)), "R")
    with pytest.raises(ValueError, match="orthonormal"):
        check_rotation_matrix(np.diag([1.0, 1.0, 2.0]), "R")
    with pytest.raises(ValueError, match="reflection"):
        check_rotation_matrix(np.diag([1.0, 1.0, -1.0]), "R")
    with pytest.raises(ValueError, match="R_world_model to be finite"):
        check_rotation_matrix(np.full((3, 3), np.nan), "R_world_model")
    with pytest.raises(ValueError, match="direction to be a unit vector"):
        check_unit_vector([0.0, 0.0, 0.0], "direction")
    with pytest.raises(ValueError, match="T\\[:3, :3\\]"):
        invert_transform(np.diag([2.0, 1, 1, 1]))


def test_orthonormalize_returns_the_nearest_rotation():
    R = matrix_from_axis_angle([0, 0, 1], 0.4)
    noisy = R + 1e-3 * np.random.default_rng(0).standard_normal((3, 3))
    Q = orthonormalize(noisy)
    check_rotation_matrix(Q, atol=1e-12)
    assert np.linalg.norm(Q - R) < np.linalg.norm(noisy - R) + 1e-12
