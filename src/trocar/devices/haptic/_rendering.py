"""Force rendering: a desired tip force and tool moment to actuator torques through ``J^T``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trocar._validation import check_array
from trocar.devices.haptic._kinematics import HapticInterface
from trocar.errors import ValidationError


@dataclass(frozen=True)
class RenderedWrench:
    """Result of :func:`render_wrench`.

    Attributes
    ----------
    tau_joint_nm : ndarray, shape (4,) or (N, 4)
        Joint torques (q1, q2, q3, q4) the actuators apply, after saturation.
    tau_desired_nm : ndarray
        Joint torques before saturation.
    scale : ndarray, shape () or (N,)
        Factor applied to the whole torque vector (1 when nothing saturated), ``mode="scale"``.
    saturated : ndarray of bool, shape (4,) or (N, 4)
        Joints whose desired torque exceeded their limit.
    """

    tau_joint_nm: np.ndarray
    tau_desired_nm: np.ndarray
    scale: np.ndarray
    saturated: np.ndarray

    @property
    def any_saturated(self) -> bool:
        return bool(np.any(self.saturated))


def joint_torques_from_wrench(device: HapticInterface, q, force_base, moment_base=None) -> np.ndarray:
    """Static map ``tau = Jp^T F + Jw^T M`` (eq. (19) generalised to the tip force).

    Parameters
    ----------
    q : array-like, shape (4,) or (N, 4), rad
    force_base : array-like, shape (3,) or (N, 3), N: force the device applies at the tip, base frame
    moment_base : array-like, shape (3,) or (N, 3), N*m, optional: moment on the tool, base frame

    Returns
    -------
    ndarray, shape (4,) or (N, 4): joint torques (N*m for q1..q4; q4 torque = r * axial force).
    """
    q = device.check_q(q)
    F = check_array(force_base, "force_base")
    if F.shape != q.shape[:-1] + (3,):
        raise ValidationError(f"Expected force_base with shape {q.shape[:-1] + (3,)}, got {F.shape}")
    G = device.geometric_jacobian(q)
    tau = np.einsum("...ki,...k->...i", G[..., :3, :], F)
    if moment_base is not None:
        M = check_array(moment_base, "moment_base")
        if M.shape != F.shape:
            raise ValidationError(f"Expected moment_base with shape {F.shape}, got {M.shape}")
        tau = tau + np.einsum("...ki,...k->...i", G[..., 3:, :], M)
    return tau


def render_wrench(
    device: HapticInterface,
    q,
    force_base,
    moment_base=None,
    *,
    torque_limits_nm=(9.0, 9.0, 1.3, 0.34),
    mode: str = "scale",
) -> RenderedWrench:
    """Joint torques for a desired wrench, saturated at the actuators' limits.

    ``mode="scale"`` shrinks the whole torque vector by one factor (keeps the force direction);
    ``mode="clip"`` clips each joint independently. The default limits are the joint-side
    continuous torques of :data:`trocar.devices.haptic.DEFAULT_ACTUATORS` (rounded).
    """
    lim = check_array(torque_limits_nm, "torque_limits_nm", (4,))
    if np.any(lim <= 0):
        raise ValidationError(f"Expected torque_limits_nm > 0, got {lim}")
    if mode not in ("scale", "clip"):
        raise ValidationError(f"Expected mode in {{'scale', 'clip'}}, got {mode!r}")
    tau = joint_torques_from_wrench(device, q, force_base, moment_base)
    ratio = np.abs(tau) / lim
    saturated = ratio > 1.0
    if mode == "scale":
        worst = ratio.max(axis=-1)
        scale = np.where(worst > 1.0, 1.0 / np.where(worst > 1.0, worst, 1.0), 1.0)
        out = tau * scale[..., None]
    else:
        scale = np.ones(tau.shape[:-1])
        out = np.clip(tau, -lim, lim)
    return RenderedWrench(out, tau, scale, saturated)
