"""Geometry core (pure numpy): validators, rotations, rigid transforms, projection operators, planes.

Conventions (see ``docs/conventions.md``): SI units; ``R_a_b`` maps frame-``b`` coordinates
into frame ``a``; ``T_a_b`` the same for homogeneous 4x4 transforms.
"""

from trocar._validation import (
    check_array,
    check_choice,
    check_in_range,
    check_points,
    check_positive,
    check_rotation_matrix,
    check_transform,
    check_unit_vector,
    check_vector,
)
from trocar.geometry._planes import Plane, clamp_to_half_space, project_onto_plane, signed_distance
from trocar.geometry._projections import RANK_RTOL, kernel_projection, projection_rank, span_projection
from trocar.geometry._rotations import (
    active_matrix_from_angle,
    axis_angle_from_matrix,
    euler_xyz_from_matrix,
    matrix_from_axis_angle,
    matrix_from_euler_xyz,
    matrix_from_rotation_vector,
    orthonormalize,
    rotation_vector_from_matrix,
    skew,
    unskew,
)
from trocar.geometry._transforms import (
    concat,
    invert_transform,
    rotation_of,
    transform_from,
    transform_points,
    translation_of,
)

__all__ = [
    "check_array",
    "check_choice",
    "check_in_range",
    "check_points",
    "check_positive",
    "check_rotation_matrix",
    "check_transform",
    "check_unit_vector",
    "check_vector",
    "Plane",
    "clamp_to_half_space",
    "project_onto_plane",
    "signed_distance",
    "RANK_RTOL",
    "kernel_projection",
    "projection_rank",
    "span_projection",
    "active_matrix_from_angle",
    "axis_angle_from_matrix",
    "euler_xyz_from_matrix",
    "matrix_from_axis_angle",
    "matrix_from_euler_xyz",
    "matrix_from_rotation_vector",
    "orthonormalize",
    "rotation_vector_from_matrix",
    "skew",
    "unskew",
    "concat",
    "invert_transform",
    "rotation_of",
    "transform_from",
    "transform_points",
    "translation_of",
]
