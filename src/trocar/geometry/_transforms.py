"""Homogeneous rigid transforms (4x4).

``T_a_b`` maps homogeneous coordinates in frame ``b`` into frame ``a``:
``p_a = T_a_b[:3, :3] @ p_b + T_a_b[:3, 3]``, and ``T_a_c = T_a_b @ T_b_c``.
"""

from __future__ import annotations

import numpy as np

from trocar._validation import check_points, check_rotation_matrix, check_transform, check_vector


def transform_from(R, p) -> np.ndarray:
    """Homogeneous transform from a rotation matrix ``R`` (3, 3) and a translation ``p`` (3,)."""
    T = np.eye(4)
    T[:3, :3] = check_rotation_matrix(R, "R")
    T[:3, 3] = check_vector(p, "p")
    return T


def rotation_of(T) -> np.ndarray:
    """Rotation block of a transform (a copy)."""
    return check_transform(T, "T")[:3, :3].copy()


def translation_of(T) -> np.ndarray:
    """Translation of a transform (a copy)."""
    return check_transform(T, "T")[:3, 3].copy()


def invert_transform(T) -> np.ndarray:
    """Inverse of a rigid transform, ``[R^T, -R^T p; 0, 1]`` (exact, no general matrix inverse)."""
    T = check_transform(T, "T")
    R, p = T[:3, :3], T[:3, 3]
    Ti = np.eye(4)
    Ti[:3, :3] = R.T
    Ti[:3, 3] = -R.T @ p
    return Ti


def concat(*transforms) -> np.ndarray:
    """Compose transforms left to right: ``concat(T_a_b, T_b_c) == T_a_c``."""
    if not transforms:
        raise ValueError("Expected at least one transform to concat, got none")
    out = np.eye(4)
    for i, T in enumerate(transforms):
        out = out @ check_transform(T, f"transforms[{i}]")
    return out


def transform_points(T, points) -> np.ndarray:
    """Apply a transform to points of shape (3,) or (N, 3)."""
    T = check_transform(T, "T")
    P = check_points(points, "points")
    return P @ T[:3, :3].T + T[:3, 3]
