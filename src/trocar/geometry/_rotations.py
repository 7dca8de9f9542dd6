"""Rotation matrices, axis-angle and intrinsic Euler XYZ angles.

Conventions: a rotation matrix ``R_a_b`` maps coordinates in frame ``b`` into frame ``a``
(``p_a = R_a_b @ p_b``). Angles are in radians.
"""

from __future__ import annotations

import numpy as np

from trocar._validation import check_array, check_rotation_matrix, check_unit_vector, check_vector


def skew(v) -> np.ndarray:
    """Skew-symmetric cross-product matrix ``[v]x`` with ``skew(v) @ w == np.cross(v, w)``.

    Parameters
    ----------
    v : array-like, shape (3,)
    """
    x, y, z = check_vector(v, "v")
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def unskew(S) -> np.ndarray:
    """Vector of a skew-symmetric matrix (the antisymmetric part of ``S`` is used)."""
    S = check_array(S, "S", (3, 3))
    return 0.5 * np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])


def matrix_from_axis_angle(axis, angle: float) -> np.ndarray:
    """Rotation matrix of ``angle`` rad about the unit ``axis`` (Rodrigues' formula).

    ``R = I + sin(angle) [k]x + (1 - cos(angle)) [k]x^2``.
    """
    k = check_unit_vector(axis, "axis")
    angle = float(check_array(angle, "angle", ()))
    K = skew(k)
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def axis_angle_from_matrix(R) -> tuple[np.ndarray, float]:
    """Axis (unit, shape (3,)) and angle in [0, pi] of a rotation matrix.

    For the identity the axis is arbitrary and ``[1, 0, 0]`` is returned. Near ``angle = pi``
    the axis is taken from the symmetric part, where the antisymmetric part vanishes.
    """
    R = check_rotation_matrix(R, "R")
    cos_angle = np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0)
    angle = float(np.arccos(cos_angle))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    sin_angle = np.sin(angle)
    if angle < 1e-12:
        return np.array([1.0, 0.0, 0.0]), 0.0
    if sin_angle > 1e-6:
        axis = w / (2.0 * sin_angle)
        return axis / np.linalg.norm(axis), angle
    # angle close to pi: R = 2 k k^T - I (+ O(sin)), take the largest column of (R + I)/2.
    B = 0.5 * (R + np.eye(3))
    i = int(np.argmax(np.diag(B)))
    axis = B[:, i] / np.sqrt(B[i, i])
    if axis @ w < 0:  # keep the sign consistent with the small antisymmetric part
        axis = -axis
    return axis / np.linalg.norm(axis), angle


def matrix_from_rotation_vector(rotvec) -> np.ndarray:
    """Rotation matrix of a rotation vector ``angle * axis`` (zero vector -> identity)."""
    v = check_vector(rotvec, "rotvec")
    angle = float(np.linalg.norm(v))
    if angle < 1e-15:
        return np.eye(3) + skew(v)
    return matrix_from_axis_angle(v / angle, angle)


def rotation_vector_from_matrix(R) -> np.ndarray:
    """Rotation vector ``angle * axis`` of a rotation matrix, angle in [0, pi]."""
    axis, angle = axis_angle_from_matrix(R)
    return axis * angle


def active_matrix_from_angle(basis: int, angle) -> np.ndarray:
    """Elementary rotation about the x (0), y (1) or z (2) axis; ``angle`` may be an array.

    Returns shape (3, 3) for a scalar angle or (N, 3, 3) for an array of N angles.
    """
    if basis not in (0, 1, 2):
        raise ValueError(f"Expected basis in {{0, 1, 2}}, got {basis!r}")
    a = check_array(angle, "angle")
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(a), np.zeros_like(a)
    if basis == 0:
        rows = [[one, zero, zero], [zero, c, -s], [zero, s, c]]
    elif basis == 1:
        rows = [[c, zero, s], [zero, one, zero], [-s, zero, c]]
    else:
        rows = [[c, -s, zero], [s, c, zero], [zero, zero, one]]
    M = np.array(rows, dtype=np.float64)  # shape (3, 3, ...)
    return np.moveaxis(M, (0, 1), (-2, -1))


def matrix_from_euler_xyz(angles) -> np.ndarray:
    """Rotation of intrinsic Euler angles about x, then the new y, then the new z.

    ``R = Rx(a0) @ Ry(a1) @ Rz(a2)``: the order ``x1 y3 z5`` of eq. (1) of the haptic
    interface paper (pitch ``theta_1``, yaw ``alpha``, roll ``gamma``).

    Parameters
    ----------
    angles : array-like, shape (3,) or (N, 3), rad
    """
    a = check_array(angles, "angles")
    if a.shape[-1] != 3 or a.ndim not in (1, 2):
        raise ValueError(f"Expected angles with shape (3,) or (N, 3), got {a.shape}")
    return (
        active_matrix_from_angle(0, a[..., 0])
        @ active_matrix_from_angle(1, a[..., 1])
        @ active_matrix_from_angle(2, a[..., 2])
    )


def euler_xyz_from_matrix(R) -> np.ndarray:
    """Intrinsic Euler XYZ angles of a rotation matrix, inverse of :func:`matrix_from_euler_xyz`.

    The middle angle is in [-pi/2, pi/2]. At gimbal lock (``|a1| = pi/2``) only the sum or
    difference of a0 and a2 is defined; a2 is set to 0 there.
    """
    R = check_rotation_matrix(R, "R")
    # R = Rx Ry Rz: R[0, 2] = sin(a1), R[1, 2] = -sin(a0) cos(a1), R[2, 2] = cos(a0) cos(a1),
    # R[0, 1] = -cos(a1) sin(a2), R[0, 0] = cos(a1) cos(a2).
    s1 = np.clip(R[0, 2], -1.0, 1.0)
    a1 = float(np.arcsin(s1))
    if abs(abs(s1) - 1.0) > 1e-12:
        a0 = float(np.arctan2(-R[1, 2], R[2, 2]))
        a2 = float(np.arctan2(-R[0, 1], R[0, 0]))
    else:  # gimbal lock: R[1, 0] = sin(a0 +- a2) etc.; put everything into a0
        a2 = 0.0
        a0 = float(np.arctan2(R[2, 1], R[1, 1]))
    return np.array([a0, a1, a2])


def orthonormalize(R) -> np.ndarray:
    """Closest proper rotation matrix to a nearly orthonormal 3x3 matrix (polar decomposition by SVD)."""
    M = check_array(R, "R", (3, 3))
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt
