"""The instrument-model protocol: what a tip controller needs from a shaft model (Beasley & Howe II).

A tip controller (eq. (1)-(2)) needs, at each update, the current tip ``p_t`` and the instrument
Jacobian ``J_i = d p_t / d p_w`` from the measurements it has. The straight rod (eq. (3)-(4),
:class:`~trocar.instruments.RigidShaft`) needs only the wrist and the port; the flexed rod (eq.
(5)-(27), :class:`FlexedShaftModel` over :class:`~trocar.instruments.FlexibleShaft`) also needs the
shaft tangents at both ends and fits its model first. Both implement one method,
``tip_and_jacobian_from(measurement) -> ShaftFit``, so the controller holds a model and never
branches on which one it is.

The protocol:

``shaft_model`` : str
    The label reported in a controller's outputs (``"rigid"``, ``"flexible"``).
``needs_tip_direction`` : bool
    True if the model needs ``tip_direction_world`` (the flexed model); a controller with no
    usable tip sample then falls back to a model that does not.
``tip_and_jacobian_from(measurement)`` -> :class:`ShaftFit`
    Pure; raises ``ValueError`` (``ValidationError``, :class:`InstrumentFitError`) or
    ``ArithmeticError`` when the measurements do not determine the model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Literal, NamedTuple, Protocol, runtime_checkable

import numpy as np

from trocar._validation import check_choice, check_positive
from trocar.errors import ValidationError
from trocar.instruments._flexible import FlexibleShaft


class InstrumentFitError(ValidationError):
    """The measurements do not determine the instrument model (a ``ValueError``)."""


@dataclass(frozen=True, slots=True)
class ShaftMeasurement:
    """The measurements an instrument model may use (m, world frame; directions unit).

    A controller passes finite arrays (or ``None`` for a measurement it does not have or does not
    want the model to use: Flex-Calculate passes no tracked tip).

    Attributes
    ----------
    p_wrist_world : ndarray, shape (3,)
        Measured wrist ``p_w``.
    p_port_world : ndarray, shape (3,)
        Known port (fulcrum) ``p_p``.
    wrist_direction_world, tip_direction_world : ndarray, shape (3,), or None
        Shaft tangents at the wrist (toward the tip) and at the tip (out of the tip).
    p_tip_measured_world : ndarray, shape (3,), or None
        Tracked tip.
    """

    p_wrist_world: np.ndarray
    p_port_world: np.ndarray
    wrist_direction_world: np.ndarray | None = None
    tip_direction_world: np.ndarray | None = None
    p_tip_measured_world: np.ndarray | None = None


class ShaftFit(NamedTuple):
    """What a model gives the controller: model tip (m, world), ``J_i`` (3 x 3), the port's
    arclength ``a`` from the wrist (m: fitted for the flexed rod, ``|p_p - p_w|`` for the straight one),
    and the share of the information on ``a`` that came from the known port (1: the straight rod and
    ``p_port`` fits; 0: eq. (9) alone; between: the MAP fit with the port prior)."""

    p_tip_world: np.ndarray
    jacobian: np.ndarray
    port_distance_m: float
    port_prior_weight: float = 1.0


@runtime_checkable
class InstrumentModel(Protocol):
    """Structural type of an instrument model (see the module docstring)."""

    shaft_model: str
    needs_tip_direction: bool

    def tip_and_jacobian_from(self, measurement: ShaftMeasurement) -> ShaftFit: ...


@dataclass(frozen=True)
class FlexedShaftModel:
    """The flexed rod of Beasley & Howe II-C to II-E as an instrument model.

    Fits :class:`~trocar.instruments.FlexibleShaft` to the wrist and tip tangents and one
    position (eq. (8)-(10), (19)-(20), (24)-(25)), then takes the model tip and the Jacobian of
    eq. (26).

    Parameters
    ----------
    shaft : FlexibleShaft
    fit_with : {"p_tip", "p_port"}
        ``"p_tip"`` (default, the paper's Flex-Track): with a tracked tip in the measurement, the
        chord is oriented by the tip and ``a`` comes from the end slopes (eq. (9), the port is
        *determined*); without one, the known port fixes ``a``. ``"p_port"``: always the known port.
    max_port_mismatch_m : float or None
        A tip-fitted port farther than this from the known one is refused
        (:class:`InstrumentFitError`). ``None`` (default, the paper's controller): no check.
    port_prior_sigma_m : float or None
        With ``fit_with="p_tip"``: the known port as a Gaussian prior on ``a`` with this standard
        deviation (m), fused with eq. (9)'s slopes (:meth:`FlexibleShaft.fit` with ``port_sigma_m``;
        docs/flexion-model.md, "Port prior"): defined on every valid sample, eq. (9) as the flexion
        grows, the rigid rod as it vanishes. ``None`` (default here): eq. (9) alone, the paper's fit,
        which fails when the end slopes put ``a`` outside ``(0, L)``.
    tangent_noise_rad : float
        The tangent noise (rad, per component) the prior is weighed against (used only with
        ``port_prior_sigma_m``). Default 0.00056, the paper's rms figure.

    Notes
    -----
    Raises (from :meth:`tip_and_jacobian_from`) :class:`InstrumentFitError` when the wrist tangent is
    missing, the port is unobservable (a straight shaft fitted from the tip) or too far from the
    known one; the fit's own ``ValidationError`` (``a`` outside ``(0, L)``, a tangent pointing
    backward, a load beyond the model's range).
    """

    shaft: FlexibleShaft
    fit_with: Literal["p_tip", "p_port"] = "p_tip"
    max_port_mismatch_m: float | None = None
    port_prior_sigma_m: float | None = None
    tangent_noise_rad: float = 0.00056

    shaft_model: ClassVar[str] = "flexible"
    needs_tip_direction: ClassVar[bool] = True

    def __post_init__(self):
        if not isinstance(self.shaft, FlexibleShaft):
            raise ValidationError(f"Expected shaft to be a FlexibleShaft, got {type(self.shaft).__name__}")
        check_choice(self.fit_with, "fit_with", ("p_tip", "p_port"))
        if self.max_port_mismatch_m is not None:
            object.__setattr__(
                self, "max_port_mismatch_m", check_positive(self.max_port_mismatch_m, "max_port_mismatch_m")
            )
        if self.port_prior_sigma_m is not None:
            object.__setattr__(
                self, "port_prior_sigma_m", check_positive(self.port_prior_sigma_m, "port_prior_sigma_m")
            )
        object.__setattr__(self, "tangent_noise_rad", check_positive(self.tangent_noise_rad, "tangent_noise_rad"))

    @property
    def length(self) -> float:
        return self.shaft.length

    def tip_and_jacobian_from(self, measurement: ShaftMeasurement) -> ShaftFit:
        """Fit the flexion model and return its tip, ``J_i`` (eq. (26)) and ``a``."""
        m = measurement
        if m.wrist_direction_world is None:
            raise InstrumentFitError("Expected wrist_direction_world for the flexed shaft model, got None")
        p_p = m.p_port_world
        if m.p_tip_measured_world is not None and self.fit_with == "p_tip":
            if self.port_prior_sigma_m is None:
                state = self.shaft.fit(
                    m.p_wrist_world, m.wrist_direction_world, m.tip_direction_world, p_tip=m.p_tip_measured_world
                )
            else:
                state = self.shaft.fit(
                    m.p_wrist_world,
                    m.wrist_direction_world,
                    m.tip_direction_world,
                    p_tip=m.p_tip_measured_world,
                    p_port=p_p,
                    port_sigma_m=self.port_prior_sigma_m,
                    tangent_noise_rad=self.tangent_noise_rad,
                )
        else:
            state = self.shaft.fit(m.p_wrist_world, m.wrist_direction_world, m.tip_direction_world, p_port=p_p)
        if not state.port_observable:
            raise InstrumentFitError(
                "Expected an observable port (a straight shaft fitted from the tip cannot place it)"
            )
        if self.max_port_mismatch_m is not None:
            mismatch = math.hypot(*(state.port_position - p_p).tolist())
            if mismatch > self.max_port_mismatch_m:
                raise InstrumentFitError(
                    f"Expected the fitted port within max_port_mismatch_m={self.max_port_mismatch_m} m of the known "
                    f"port, got {mismatch:.6g} m"
                )
        return ShaftFit(state.tip_position, self.shaft.jacobian(state), state.port_distance, state.port_prior_weight)
