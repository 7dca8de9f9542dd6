"""Planes, signed distance, and projection onto a plane or a half-space.

A plane is ``{x : n . x = offset}`` with unit normal ``n``. The signed distance of a point is
``n . x - offset``: positive on the side the normal points to. The half-space of a plane is
the side with signed distance >= 0; the forbidden-region fixture of Beasley & Howe II-F keeps
commanded tip positions in it by projecting those beyond the plane onto the plane.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trocar._validation import check_array, check_points, check_unit_vector, check_vector


@dataclass(frozen=True)
class Plane:
    """An oriented plane ``n . x = offset``.

    Attributes
    ----------
    normal : ndarray, shape (3,)
        Unit normal, pointing to the allowed (positive) side.
    offset : float, m
        Signed distance of the plane from the origin along ``normal``.
    """

    normal: np.ndarray
    offset: float

    def __post_init__(self):
        n = check_unit_vector(self.normal, "normal")
        n.setflags(write=False)
        object.__setattr__(self, "normal", n)
        object.__setattr__(self, "offset", float(check_array(self.offset, "offset", ())))

    @classmethod
    def from_point_normal(cls, point, normal) -> Plane:
        """Plane through ``point`` (shape (3,), m) with unit ``normal``."""
        p = check_vector(point, "point")
        n = check_unit_vector(normal, "normal")
        return cls(n, float(n @ p))

    @property
    def point(self) -> np.ndarray:
        """The point of the plane closest to the origin."""
        return self.normal * self.offset

    def shifted(self, distance_m: float) -> Plane:
        """The parallel plane moved by ``distance_m`` along the normal."""
        return Plane(self.normal, self.offset + float(distance_m))


def signed_distance(plane: Plane, points) -> np.ndarray | float:
    """Signed distance (m) of points (3,) or (N, 3) from ``plane``; positive on the normal's side."""
    P = check_points(points, "points")
    d = P @ plane.normal - plane.offset
    return float(d) if P.ndim == 1 else d


def project_onto_plane(plane: Plane, points) -> np.ndarray:
    """Orthogonal projection of points (3,) or (N, 3) onto ``plane``."""
    P = check_points(points, "points")
    d = P @ plane.normal - plane.offset
    return P - np.multiply.outer(d, plane.normal)


def clamp_to_half_space(plane: Plane, points) -> np.ndarray:
    """Points beyond the plane (signed distance < 0) projected onto it; others unchanged.

    The result never has a negative signed distance beyond rounding: points that were
    projected land on the plane to within a few ulp of ``offset``.
    """
    P = check_points(points, "points")
    d = P @ plane.normal - plane.offset
    return P - np.multiply.outer(np.minimum(d, 0.0), plane.normal)
