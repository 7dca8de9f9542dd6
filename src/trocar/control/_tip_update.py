"""The pure update of the Jacobian tip controller, eq. (1)-(2) of Beasley & Howe: every tip controller runs it.

The controller turns a desired tip position into a desired wrist position:
``p_w,desired = p_w + J_i^-1 (p_t,desired - p_t)`` (eq. (1), (2)), where ``p_t`` is either
calculated from the instrument model ("Calculate") or measured by a tip tracker ("Track"), and
``J_i`` comes from the instrument model (:class:`~trocar.instruments.InstrumentModel`: the straight
rod :class:`~trocar.instruments.RigidShaft`, eq. (3)-(4), or the flexed rod
:class:`~trocar.instruments.FlexedShaftModel`, eq. (5)-(27)).

- :func:`tip_update` -- the update: eq. (2), eq. (1) (damped near singularity) and the step bound, with its
  validated parameters :class:`TipStepParameters` and its result :class:`TipUpdate`;
- :func:`limit_step`, :func:`jacobian_wrist_step` -- its two parts.

Its users: :class:`~trocar.control.TipController` (the time-stepped controller with the documented fallbacks
and holds) and :class:`~trocar.control.JacobianTipController` (the strict, stateless front-end of Fig. 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from trocar._validation import check_choice, check_positive
from trocar.control._damped import damped_least_squares, damped_least_squares3, damped_step3
from trocar.errors import ValidationError


def check_step_parameters(
    method: str, gain: float, max_wrist_step_m: float, sigma_threshold: float, max_damping: float
) -> tuple:
    """Validated ``(method, gain, max_wrist_step_m, sigma_threshold, max_damping)`` of a Jacobian
    wrist-step update (shared by every tip controller)."""
    check_choice(method, "method", ("inverse", "transpose"))
    gain = check_positive(gain, "gain")
    if method == "inverse" and gain > 1.0:
        raise ValidationError(f"Expected gain in (0, 1] for the inverse method, got {gain!r}")
    return (
        method,
        gain,
        check_positive(max_wrist_step_m, "max_wrist_step_m"),
        check_positive(sigma_threshold, "sigma_threshold"),
        check_positive(max_damping, "max_damping", allow_zero=True),
    )


def limit_step(step: np.ndarray, max_norm: float) -> tuple[np.ndarray, bool]:
    """Scale ``step`` down to Euclidean norm ``max_norm`` if longer; return it and whether it was.

    The norm is taken without overflow (huge finite entries), and the scaled step is never longer
    than ``max_norm`` after rounding.
    """
    n = math.hypot(*step.tolist())
    if n > max_norm:
        step = step * (max_norm / n)
        if math.hypot(*step.tolist()) > max_norm:  # rounding guard
            step = step * (1.0 - 1e-15)
        return step, True
    return step, False


def jacobian_wrist_step(
    J: np.ndarray, dp_tip: np.ndarray, method: str, gain: float, sigma_threshold: float, max_damping: float
) -> tuple[np.ndarray, float, bool]:
    """Wrist motion for a tip error, eq. (1): ``(dp_wrist, sigma_min, damped)``.

    ``method="inverse"``: ``J^-1 (gain dp_tip)``, damped near singularity
    (:func:`damped_least_squares3`); ``"transpose"``: the dual update ``gain J^T dp_tip``.
    """
    if method == "inverse":
        sol = damped_least_squares3(J, gain * dp_tip, sigma_threshold, max_damping)
        return sol.x, sol.sigma_min, sol.damped
    return gain * (J.T @ dp_tip), float(np.linalg.svd(J, compute_uv=False)[-1]), False


@dataclass(frozen=True)
class TipStepParameters:
    """Validated parameters of the wrist-step update (eq. (1)) shared by every tip controller.

    Attributes
    ----------
    method : {"inverse", "transpose"}
        ``Delta p_w = J^-1 (gain Delta p_t)`` (eq. (1), damped least squares near singularity) or
        the dual transpose update ``Delta p_w = gain J^T Delta p_t``.
    gain : float
        Fraction of the tip error corrected per update ((0, 1] for the inverse).
    max_wrist_step_m : float
        Bound on ``|Delta p_w|`` per update, m.
    sigma_threshold, max_damping : float
        Damped least-squares parameters (:func:`trocar.control.damped_least_squares`).
    """

    method: str = "inverse"
    gain: float = 1.0
    max_wrist_step_m: float = 1e-3
    sigma_threshold: float = 0.05
    max_damping: float = 0.05

    def __post_init__(self):
        values = check_step_parameters(
            self.method, self.gain, self.max_wrist_step_m, self.sigma_threshold, self.max_damping
        )
        for name, v in zip(("method", "gain", "max_wrist_step_m", "sigma_threshold", "max_damping"), values):
            object.__setattr__(self, name, v)


class TipUpdate(NamedTuple):
    """One update of eq. (1)-(2): the new wrist setpoint ``p_w + Delta p_w`` (m, world), the tip error
    ``p_t,desired - p_t`` (m), the Jacobian's smallest singular value, whether the inverse was damped and
    the step shortened, and whether the unbounded step was finite (a solve that was not is unusable)."""

    p_wrist_desired_world: np.ndarray
    dp_tip_world: np.ndarray
    sigma_min: float
    damped: bool
    step_limited: bool
    finite: bool


def inverse_update(
    J: np.ndarray,
    p_tip_desired_world: np.ndarray,
    p_tip_world: np.ndarray,
    p_wrist_world: np.ndarray,
    params: TipStepParameters,
) -> tuple[tuple[float, float, float], tuple[float, float, float], float, bool, bool, bool]:
    """:func:`tip_update` with ``method="inverse"`` in scalar arithmetic, the once-per-tick form:
    ``(setpoint, tip error, sigma_min, damped, step_limited, finite)`` with the setpoint ``p_w + Delta p_w`` and the
    tip error ``Delta p_t`` as float triples (m, world).

    The same operations in the same order as :func:`jacobian_wrist_step` and :func:`limit_step` over arrays
    (elementwise array arithmetic is the scalar arithmetic), so the numbers are bitwise :func:`tip_update`'s; no
    array is made on the way.
    """
    pdx, pdy, pdz = p_tip_desired_world.tolist()
    ptx, pty, ptz = p_tip_world.tolist()
    dx, dy, dz = pdx - ptx, pdy - pty, pdz - ptz  # eq. (2)
    g = params.gain
    bx, by, bz = g * dx, g * dy, g * dz
    x, sigma_min, damping = damped_step3(J.tolist(), bx, by, bz, params.sigma_threshold, params.max_damping)
    if x is None:  # singular and no damping allowed: the SVD's least-norm solution (and its sigma_min)
        sol = damped_least_squares(J, np.array([bx, by, bz]), params.sigma_threshold, params.max_damping)
        x, sigma_min, damping = sol.x.tolist(), sol.sigma_min, sol.damping
    x0, x1, x2 = x
    finite = math.isfinite(x0) and math.isfinite(x1) and math.isfinite(x2)
    max_norm = params.max_wrist_step_m
    n = math.hypot(x0, x1, x2)  # no overflow for huge finite entries
    limited = n > max_norm
    if limited:
        f = max_norm / n
        x0, x1, x2 = x0 * f, x1 * f, x2 * f
        if math.hypot(x0, x1, x2) > max_norm:  # rounding guard
            f = 1.0 - 1e-15
            x0, x1, x2 = x0 * f, x1 * f, x2 * f
    wx, wy, wz = p_wrist_world.tolist()
    return (wx + x0, wy + x1, wz + x2), (dx, dy, dz), sigma_min, damping > 0.0, limited, finite


def tip_update(
    J: np.ndarray,
    p_tip_desired_world: np.ndarray,
    p_tip_world: np.ndarray,
    p_wrist_world: np.ndarray,
    params: TipStepParameters,
) -> TipUpdate:
    """The pure tip-controller update, eq. (1)-(2) of Beasley & Howe.

    ``Delta p_t = p_t,desired - p_t`` (eq. (2)); ``Delta p_w`` from ``J_i`` by ``params.method``
    (eq. (1)), bounded to ``params.max_wrist_step_m``; the setpoint is ``p_w + Delta p_w``.

    Parameters
    ----------
    J : ndarray, shape (3, 3)
        Instrument Jacobian ``J_i`` (from an :class:`~trocar.instruments.InstrumentModel`).
    p_tip_desired_world, p_tip_world, p_wrist_world : ndarray, shape (3,), m, world frame
        Finite (the callers validate them).
    params : TipStepParameters
    """
    if params.method == "inverse":
        sp, dp_t, sigma_min, damped, limited, finite = inverse_update(
            J, p_tip_desired_world, p_tip_world, p_wrist_world, params
        )
        return TipUpdate(np.array(sp), np.array(dp_t), sigma_min, damped, limited, finite)
    dp_t = p_tip_desired_world - p_tip_world  # eq. (2)
    dp_w, sigma_min, damped = jacobian_wrist_step(
        J, dp_t, params.method, params.gain, params.sigma_threshold, params.max_damping
    )
    x, y, z = dp_w.tolist()
    finite = math.isfinite(x) and math.isfinite(y) and math.isfinite(z)
    dp_w, limited = limit_step(dp_w, params.max_wrist_step_m)
    return TipUpdate(p_wrist_world + dp_w, dp_t, sigma_min, damped, limited, finite)
