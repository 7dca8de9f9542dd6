"""Straight (rigid) instrument shaft through a port, Beasley & Howe section II-B."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from trocar._validation import check_positive, check_vector
from trocar.errors import ValidationError

if TYPE_CHECKING:
    from trocar.instruments._model import ShaftFit, ShaftMeasurement


@dataclass(frozen=True)
class RigidShaft:
    """A straight shaft of length ``L`` held at the wrist and pivoting about a port (fulcrum).

    Parameters
    ----------
    length : float, m
        Shaft length ``L`` from the wrist to the tip.

    Notes
    -----
    Eq. (4) of Beasley & Howe: ``p_t = L (p_p - p_w) / |p_p - p_w| + p_w``. The port position
    is held constant while differentiating (it is a constant in the Jacobian), as the paper
    states below eq. (4).
    """

    length: float

    #: Instrument-model protocol (:mod:`trocar.instruments._model`): the label a controller reports.
    shaft_model: ClassVar[str] = "rigid"
    #: The straight rod needs no tip tangent.
    needs_tip_direction: ClassVar[bool] = False

    def __post_init__(self):
        object.__setattr__(self, "length", check_positive(self.length, "length"))

    def _wrist_to_port(self, p_wrist, p_port) -> tuple[np.ndarray, np.ndarray, float]:
        p_w = check_vector(p_wrist, "p_wrist")
        p_p = check_vector(p_port, "p_port")
        d = p_p - p_w
        n = math.sqrt(d.dot(d))
        if n < 1e-9 * self.length:
            raise ValidationError(
                f"Expected p_wrist and p_port to differ, got the same point {p_w.tolist()} (distance {n:.3g} m)"
            )
        return p_w, d, n

    def tip_position(self, p_wrist, p_port) -> np.ndarray:
        """Tip position ``p_t,lever`` in world coordinates, eq. (4).

        Parameters
        ----------
        p_wrist : array-like, shape (3,), m, world frame
        p_port : array-like, shape (3,), m, world frame

        Returns
        -------
        ndarray, shape (3,), m, world frame
        """
        p_w, d, n = self._wrist_to_port(p_wrist, p_port)
        return p_w + (self.length / n) * d

    def jacobian(self, p_wrist, p_port) -> np.ndarray:
        """Instrument Jacobian ``J_i = d p_t / d p_w`` of eq. (4) substituted into eq. (3).

        With ``d = p_p - p_w``, ``n = |d|`` and ``u = d / n``,
        ``J_i = I - (L / n) (I - u u^T) = (1 - L/n) I + (L/n) u u^T``:
        identity along the shaft and ``-(L - n) / n`` (the lever ratio through the port)
        across it. Singular when the port is at the tip (``n = L``).

        Returns
        -------
        ndarray, shape (3, 3)
        """
        return self.tip_and_jacobian(p_wrist, p_port)[1]

    def tip_and_jacobian(self, p_wrist, p_port) -> tuple[np.ndarray, np.ndarray]:
        """``(tip_position, jacobian)`` sharing one computation (the controller's per-tick call)."""
        p_t, J, _ = self._tip_jacobian_distance(p_wrist, p_port)
        return p_t, J

    def _tip_jacobian_distance(self, p_wrist, p_port) -> tuple[np.ndarray, np.ndarray, float]:
        p_w, d, n = self._wrist_to_port(p_wrist, p_port)
        k = self.length / n
        c, o = k / (n * n), 1.0 - k
        dx, dy, dz = d.tolist()
        J = np.array(
            [
                [c * dx * dx + o, c * dx * dy, c * dx * dz],
                [c * dy * dx, c * dy * dy + o, c * dy * dz],
                [c * dz * dx, c * dz * dy, c * dz * dz + o],
            ]
        )
        x, y, z = p_w.tolist()
        return np.array([x + k * dx, y + k * dy, z + k * dz]), J, n

    def tip_and_jacobian_from(self, measurement: ShaftMeasurement) -> ShaftFit:
        """Instrument-model protocol: eq. (4) tip and eq. (3) Jacobian from the measured wrist and
        the known port (other measurements unused); ``port_distance_m`` is the wrist-to-port distance
        ``a = |p_p - p_w|`` (the straight rod's port arclength)."""
        from trocar.instruments._model import ShaftFit

        return ShaftFit(*self._tip_jacobian_distance(measurement.p_wrist_world, measurement.p_port_world))

    def port_distance(self, p_wrist, p_port) -> float:
        """Distance ``a`` (m) from the wrist to the port."""
        return self._wrist_to_port(p_wrist, p_port)[2]
