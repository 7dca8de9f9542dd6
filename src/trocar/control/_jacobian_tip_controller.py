"""The strict, stateless front-end of the Jacobian tip controller (Beasley & Howe eq. (1)-(2), Fig. 2).

:class:`JacobianTipController` runs the pure update :func:`~trocar.control.tip_update` over an instrument model
and refuses bad input with a ``ValidationError`` instead of holding (the rigid-shaft demo's contract); it keeps no
state, so its :meth:`~JacobianTipController.update` is a pure function of its inputs (:class:`TipControlInputs`
-> :class:`TipControlOutputs`). The time-stepped controller with holds and fallbacks is
:class:`~trocar.control.TipController`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from trocar._contract import Record
from trocar._validation import check_choice, check_vector
from trocar.control._tip_update import TipStepParameters, tip_update
from trocar.errors import ValidationError
from trocar.instruments import InstrumentModel, ShaftMeasurement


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
