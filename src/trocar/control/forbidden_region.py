"""Forbidden-region virtual fixture of Beasley & Howe, section II-F.

A plane a fixed depth beneath the tissue surface bounds the commanded tip positions: "Any
desired tip positions deeper than this plane were projected onto the plane." The fixture
acts on the *desired* tip position, before the Jacobian controller; the real tip can still
enter the region when the controller's kinematics are wrong (that is what the study measures).

The allowed side is the side the plane's normal points to (``trocar.geometry.Plane``
convention); a surface with outward normal ``n`` through point ``s`` and a wall ``depth``
beneath it is ``Plane.from_point_normal(s - depth * n, n)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trocar._validation import check_positive, check_unit_vector, check_vector
from trocar.geometry import Plane, clamp_to_half_space

__all__ = ["ForbiddenRegionFixture", "FixtureOutput"]


@dataclass(frozen=True)
class FixtureOutput:
    """Result of :meth:`ForbiddenRegionFixture.apply`.

    Attributes
    ----------
    p_tip_adjusted_world : ndarray, shape (3,), m
        The desired tip position after the fixture (on or above the wall).
    projected : bool
        True if the command was beyond the wall and was projected onto it.
    excess_depth_m : float
        How far beyond the wall the command was (0 when allowed).
    """

    p_tip_adjusted_world: np.ndarray
    projected: bool
    excess_depth_m: float


class ForbiddenRegionFixture:
    """Project desired tip positions beyond a plane onto the plane (II-F).

    Not a component: a fixed wall keeps no state and needs no time, so the fixture is the pure map
    :meth:`apply` (``p_tip_desired_world -> FixtureOutput``), which the block that puts it on a diagram,
    :class:`~trocar.control.ForbiddenRegionSystem`, calls at each step.

    Parameters
    ----------
    plane : trocar.geometry.Plane
        The virtual wall; its normal points to the allowed side (out of the tissue).
    """

    def __init__(self, plane: Plane):
        if not isinstance(plane, Plane):
            raise TypeError(f"Expected plane to be a trocar.geometry.Plane, got {type(plane).__name__}")
        self.plane = plane
        self._n = tuple(float(v) for v in plane.normal)
        self._offset = float(plane.offset)

    @classmethod
    def below_surface(cls, surface_point, surface_normal, depth_m: float) -> ForbiddenRegionFixture:
        """The wall ``depth_m`` beneath a surface through ``surface_point`` with outward unit ``surface_normal``.

        The paper's wall is 6 mm beneath the silicone surface (``depth_m = 0.006``).
        """
        s = check_vector(surface_point, "surface_point")
        n = check_unit_vector(surface_normal, "surface_normal")
        d = check_positive(depth_m, "depth_m", allow_zero=True)
        return cls(Plane.from_point_normal(s - d * n, n))

    def depth_beyond(self, p_world) -> float:
        """Distance (m) of a point beyond the wall (positive inside the forbidden region)."""
        p = check_vector(p_world, "p_world")
        return float(self._offset - (p @ self.plane.normal))

    def apply(self, p_tip_desired_world) -> FixtureOutput:
        """Adjust one desired tip position (shape (3,), m, world frame); once per servo tick.

        The scalar projection ``q = p - min(d, 0) n`` of :func:`trocar.geometry.clamp_to_half_space`
        (equal to it to rounding, tested); a projected point is then nudged onto the allowed side if
        rounding left it a few ulp beyond the plane, so the adjusted point's signed distance is never
        negative.
        """
        p = check_vector(p_tip_desired_world, "p_tip_desired_world")
        nx, ny, nz = self._n
        x, y, z = p.tolist()
        d = nx * x + ny * y + nz * z - self._offset
        if d >= 0.0:
            return FixtureOutput(p, False, 0.0)
        # projected onto the plane, plus a margin of a few ulp so that no evaluation order of the
        # dot product (scalar, BLAS, fused multiply-add) finds it beyond the plane
        scale = max(abs(self._offset), abs(x), abs(y), abs(z), 1.0)
        e = -d + 8.0 * math.ulp(scale)
        q = np.array([x + e * nx, y + e * ny, z + e * nz])
        n = self.plane.normal
        for _ in range(8):
            qx, qy, qz = q.tolist()  # Python floats: the same products and sums as on numpy's scalars
            r = min(float(q @ n), nx * qx + ny * qy + nz * qz) - self._offset
            if r >= 0.0:
                break
            q = q + (-r + 8.0 * math.ulp(scale)) * n
        return FixtureOutput(q, True, -d)

    def apply_many(self, points) -> np.ndarray:
        """Vectorised form for (N, 3) arrays: :func:`trocar.geometry.clamp_to_half_space` (no nudge)."""
        return clamp_to_half_space(self.plane, points)
