"""Jacobian-based outer-loop tip controller, eq. (1)-(2) of Beasley & Howe: one controller over
an instrument model.

The controller turns a desired tip position into a desired wrist position:
``p_w,desired = p_w + J_i^-1 (p_t,desired - p_t)`` (eq. (1), (2)), where ``p_t`` is either
calculated from the instrument model ("Calculate") or measured by a tip tracker ("Track"), and
``J_i`` comes from the instrument model (:class:`~trocar.instruments.InstrumentModel`: the straight
rod :class:`~trocar.instruments.RigidShaft`, eq. (3)-(4), or the flexed rod
:class:`~trocar.instruments.FlexedShaftModel`, eq. (5)-(27)).

- :func:`tip_update` -- the pure update: model fit, eq. (2), eq. (1) (damped near singularity) and
  the step bound. Every tip controller runs it.
- :class:`TipController` -- the time-stepped controller (a :class:`~trocar.system.LeafSystem`) with
  the documented fallbacks and holds (see :mod:`trocar.control.flexion` for the four variants of
  Fig. 3 built on it).
- :class:`JacobianTipController` -- the strict front-end of the rigid-shaft loop of Fig. 2: it
  refuses bad input with a ``ValidationError`` instead of holding, and keeps no state, so it is a pure
  function of its inputs (:meth:`~JacobianTipController.update`, no time argument) that a block calls
  (the demo's ``TipControllerSystem``, :mod:`trocar.sim.demo`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np

from trocar._contract import Record
from trocar._validation import check_choice, check_positive, check_vector
from trocar.control._damped import damped_least_squares3
from trocar.errors import ValidationError
from trocar.instruments import InstrumentModel, ShaftMeasurement

__all__ = [
    "TipControlInputs",
    "TipControlOutputs",
    "JacobianTipController",
    "TipStepParameters",
    "TipUpdate",
    "tip_update",
    "check_step_parameters",
    "jacobian_wrist_step",
    "limit_step",
]


@dataclass(frozen=True)
class TipControlInputs(Record):
    """Inputs of one controller update (all m, world frame).

    Attributes
    ----------
    p_tip_desired_world : ndarray, shape (3,)
    p_wrist_world : ndarray, shape (3,)
        Measured wrist position ``p_w``.
    p_port_world : ndarray, shape (3,)
        Port (fulcrum) position ``p_p``, known and constant during the update.
    p_tip_measured_world : ndarray, shape (3,), optional
        Tracked tip position; required when the controller's ``tip_source`` is ``"tracked"``.
    """

    p_tip_desired_world: np.ndarray
    p_wrist_world: np.ndarray
    p_port_world: np.ndarray
    p_tip_measured_world: np.ndarray | None = None


@dataclass(frozen=True)
class TipControlOutputs(Record):
    """Outputs of one controller update.

    Attributes
    ----------
    p_wrist_desired_world : ndarray, shape (3,), m
        The new wrist setpoint ``p_w + Delta p_w``.
    p_tip_world : ndarray, shape (3,), m
        The current tip position ``p_t`` that entered eq. (2).
    tip_error_m : float
        ``|p_t,desired - p_t|``.
    sigma_min : float
        Smallest singular value of the Jacobian used.
    damped : bool
        True if the inverse was damped (near singularity).
    step_limited : bool
        True if the wrist step was shortened to ``max_wrist_step_m``.
    """

    p_wrist_desired_world: np.ndarray
    p_tip_world: np.ndarray
    tip_error_m: float
    sigma_min: float
    damped: bool
    step_limited: bool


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
    dp_t = p_tip_desired_world - p_tip_world  # eq. (2)
    dp_w, sigma_min, damped = jacobian_wrist_step(
        J, dp_t, params.method, params.gain, params.sigma_threshold, params.max_damping
    )
    x, y, z = dp_w.tolist()
    finite = math.isfinite(x) and math.isfinite(y) and math.isfinite(z)
    dp_w, limited = limit_step(dp_w, params.max_wrist_step_m)
    return TipUpdate(p_wrist_world + dp_w, dp_t, sigma_min, damped, limited, finite)


class JacobianTipController:
    """Outer-loop Jacobian tip controller of Beasley & Howe, eq. (1)-(2), Fig. 2: the strict,
    stateless front-end of :func:`tip_update`.

    Bad input raises a ``ValidationError`` naming it (the rigid-shaft demo's contract); there are
    no holds or fallbacks (those are :class:`~trocar.control.TipController`'s).

    Not a component: it keeps no state and reads no clock, so its update is a pure function of the inputs,
    :meth:`update` (no ``t``); a block that puts it on a diagram calls it (``trocar.sim.demo``'s
    ``TipControllerSystem``, which adds the initial output and the rate). For the same
    instrument model and parameters its setpoint is bitwise the one of ``TipController`` on the
    same finite inputs (``tests/control/test_tip_controller_equality.py``).

    Parameters
    ----------
    shaft : InstrumentModel
        Instrument model giving ``p_t`` and ``J_i`` from the wrist and the port (eq. (3)-(4)
        for :class:`~trocar.instruments.RigidShaft`).
    tip_source : {"calculated", "tracked"}
        Where ``p_t`` of eq. (2) comes from: the model ("Straight-Calculate") or
        ``inputs.p_tip_measured_world`` ("Straight-Track").
    method : {"inverse", "transpose"}
        ``Delta p_w = J^-1 Delta p_t`` (eq. (1), damped near singularity) or the dual
        transpose-Jacobian update ``Delta p_w = gain J^T Delta p_t``.
    gain : float
        Fraction of the tip error corrected per update (0 < gain <= 1 for the inverse).
    max_wrist_step_m : float
        Upper bound on ``|Delta p_w|`` per update, m.
    sigma_threshold, max_damping : float
        Damped least-squares parameters (see :func:`trocar.control.damped_least_squares`).
    """

    def __init__(
        self,
        shaft: InstrumentModel,
        *,
        tip_source: Literal["calculated", "tracked"] = "calculated",
        method: Literal["inverse", "transpose"] = "inverse",
        gain: float = 1.0,
        max_wrist_step_m: float = 1e-3,
        sigma_threshold: float = 0.05,
        max_damping: float = 0.05,
    ):
        if not isinstance(shaft, InstrumentModel):
            raise ValidationError(
                f"Expected shaft an instrument model (RigidShaft, FlexedShaftModel), got {type(shaft).__name__}"
            )
        self.shaft = shaft
        self.tip_source = check_choice(tip_source, "tip_source", ("calculated", "tracked"))
        self._tracked = self.tip_source == "tracked"
        self.params = TipStepParameters(method, gain, max_wrist_step_m, sigma_threshold, max_damping)
        self.method, self.gain, self.max_wrist_step_m = (
            self.params.method,
            self.params.gain,
            self.params.max_wrist_step_m,
        )
        self.sigma_threshold, self.max_damping = self.params.sigma_threshold, self.params.max_damping

    def update(self, inputs: TipControlInputs) -> TipControlOutputs:
        """One outer-loop update, eq. (1)-(2): the new wrist setpoint for ``inputs`` (pure).

        Raises
        ------
        ValidationError
            A non-finite or malformed input (naming it), or a missing ``p_tip_measured_world`` with
            ``tip_source="tracked"``.
        """
        p_d = check_vector(inputs.p_tip_desired_world, "p_tip_desired_world")
        p_w = check_vector(inputs.p_wrist_world, "p_wrist_world")
        p_p = check_vector(inputs.p_port_world, "p_port_world")
        p_t, J = self.shaft.tip_and_jacobian_from(ShaftMeasurement(p_w, p_p))[:2]
        if self._tracked:
            if inputs.p_tip_measured_world is None:
                raise ValidationError(
                    "Expected p_tip_measured_world for a controller with tip_source='tracked', got None"
                )
            p_t = check_vector(inputs.p_tip_measured_world, "p_tip_measured_world")
        u = tip_update(J, p_d, p_t, p_w, self.params)
        dp_t = u.dp_tip_world
        return TipControlOutputs(
            p_wrist_desired_world=u.p_wrist_desired_world,
            p_tip_world=p_t,
            tip_error_m=float(np.sqrt(dp_t @ dp_t)),
            sigma_min=u.sigma_min,
            damped=u.damped,
            step_limited=u.step_limited,
        )
