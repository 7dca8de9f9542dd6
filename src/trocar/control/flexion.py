"""The four Jacobian tip controllers of Beasley & Howe (Fig. 3, sections II-A and II-B).

``p_w,desired = p_w + J_i^-1 (p_t,desired - p_t)`` (eq. (1)-(2)), with

=================  ==================================  ==========================================
variant            instrument model (``J_i``)          current tip ``p_t`` in eq. (2)
=================  ==================================  ==========================================
Straight-Calculate straight rod, eq. (3)-(4)           straight rod through the port, eq. (4)
Straight-Track     straight rod, eq. (3)-(4)           tracked tip
Flex-Calculate     flexed rod, eq. (26), p_port fit    flexed-rod model tip, eq. (10), (19)-(20)
Flex-Track         flexed rod, eq. (26), p_tip fit     tracked tip
=================  ==================================  ==========================================

All four are one controller, :class:`~trocar.control.TipController`, holding a different
instrument model (:class:`~trocar.instruments.RigidShaft` or
:class:`~trocar.instruments.FlexedShaftModel`) and tip source; :class:`FlexionTipController`
only builds it from a shaft length and ``EI``, and :func:`controller_for_variant` from a study key.
The fallbacks and holds are documented on :class:`~trocar.control.TipController`.

Fits. Flex-Calculate has no tip position, so the flexion model is fitted with the known port
(``FlexibleShaft.fit(..., p_port=...)``: the wrist-to-port distance fixes ``a``); its tip comes from
the model. Flex-Track fits with the tracked tip (``p_tip=...``: the chord orients the model, eq.
(10), and ``a`` comes from the end slopes, eq. (9)), as the paper does ("the port position is
determined" from the two sensors), with the known port as a prior on ``a`` (``port_prior_sigma_m``,
:data:`PORT_PRIOR_SIGMA_M` by default): eq. (9) alone divides the slopes' noise by the turning angle and
puts ``a`` outside ``(0, L)`` on a nearly straight rod; eq. (2) then uses the tracked tip.

``FlexionControlInputs`` / ``FlexionControlOutputs`` are the names the flexion and image-guided
benches use for :class:`~trocar.control.TipControllerInputs` / ``TipControllerOutputs``.
"""

from __future__ import annotations

from typing import Literal

from trocar._contract import EVENT
from trocar._validation import check_choice, check_positive
from trocar.control._tip_controller import TipController, TipControllerInputs, TipControllerOutputs
from trocar.errors import ValidationError
from trocar.instruments import FlexedShaftModel, FlexibleShaft, RigidShaft

__all__ = [
    "FlexionControlInputs",
    "FlexionControlOutputs",
    "FlexionTipController",
    "VARIANTS",
    "controller_for_variant",
    "PORT_PRIOR_SIGMA_M",
]

VARIANTS = {
    "straight_calculate": ("rigid", "calculated"),
    "straight_track": ("rigid", "tracked"),
    "flex_calculate": ("flexible", "calculated"),
    "flex_track": ("flexible", "tracked"),
}
"""Study keys of the four controllers of Fig. 3 -> ``(shaft_model, tip_source)``."""

PORT_PRIOR_SIGMA_M = 26e-3 / 12**0.5
"""Default uncertainty (m, rms) of the port's arclength in Flex-Track's port prior: the paper's port is a
2.49 mm x 26 mm hole in Teflon (section II-F), and a fulcrum anywhere along its 26 mm has ``26 / sqrt(12)`` =
7.5 mm rms."""

#: The tip controller's input record under the benches' name.
FlexionControlInputs = TipControllerInputs
#: The tip controller's output record under the benches' name.
FlexionControlOutputs = TipControllerOutputs


class FlexionTipController(TipController):
    """:class:`~trocar.control.TipController` built from a shaft length and ``EI``: the four variants of Fig. 3.

    Only a constructor: ``shaft_model`` picks the instrument model
    (``"rigid"``: :class:`~trocar.instruments.RigidShaft`; ``"flexible"``:
    :class:`~trocar.instruments.FlexedShaftModel` over :class:`~trocar.instruments.FlexibleShaft`,
    falling back to the straight rod), and everything else is passed on.

    Parameters
    ----------
    length : float, m
        Shaft length ``L``.
    EI : float, N m^2
        Flexural rigidity (used by the flexed model; ignored by the straight one).
    shaft_model : {"rigid", "flexible"}
        Straight rod (eq. (3)-(4), :class:`~trocar.instruments.RigidShaft`) or flexed rod
        (eq. (5)-(27), :class:`~trocar.instruments.FlexibleShaft`).
    tip_source : {"calculated", "tracked"}
        ``p_t`` of eq. (2) from the model or from the tip tracker.
    method : {"inverse", "transpose"}
        ``Delta p_w = J^-1 (gain Delta p_t)`` (eq. (1); damped least squares near singularity) or
        the dual transpose update ``Delta p_w = gain J^T Delta p_t`` [45].
    gain : float
        Fraction of the tip error corrected per update ((0, 1] for the inverse).
    max_wrist_step_m : float
        Bound on ``|Delta p_w|`` per update.
    sigma_threshold, max_damping : float
        Damped least-squares parameters (:func:`trocar.control.damped_least_squares`).
    max_sample_age_s : float
        Samples older than this (relative to ``t`` of :meth:`step`) are stale (30 ms by default).
    max_wrist_jump_m : float
        A measured wrist farther than this from the previous setpoint is a sensor spike: hold.
    frozen_updates : int
        A tip sample bit-identical over this many consecutive updates is frozen.
    straight_tolerance_rad : float
        Turning angle under which the flexed model returns the straight answer
        (:class:`~trocar.instruments.FlexibleShaft`); about 3x the tangent noise for tracker data.
    length_correction : {"arclength", "cantilever", "none"}
        Large-deflection chord correction of the flexed model.
    track_fit : {"p_tip", "p_port"}
        Which measurement Flex-Track fits the flexion model with: the tracked tip (default, the paper's
        choice: the port is *determined* from the slopes, eq. (9)) or the known port (as Flex-Calculate).
    max_port_mismatch_m : float or None
        With ``track_fit="p_tip"``: a fit whose port lies farther than this from ``p_port_world`` counts as
        ``"fit_failed"`` (Flex -> Straight). ``None`` (default, the paper's controller) disables the check.
    port_prior_sigma_m : float or None
        With ``track_fit="p_tip"``: the known port as a Gaussian prior on ``a`` with this standard deviation
        (m), fused with eq. (9)'s end slopes (MAP; :class:`~trocar.instruments.FlexedShaftModel`,
        docs/flexion-model.md "Port prior"), so a valid sample never fails the fit. Default 7.5 mm: the
        paper's port is a 26 mm long hole, and a fulcrum anywhere along it has ``26 / sqrt(12)`` mm rms.
        ``None``: eq. (9) alone (the paper's fit; ``"fit_failed"`` when ``a`` falls outside ``(0, L)``).
    tangent_noise_rad : float
        Tangent noise (rad, per component) the prior is weighed against; the paper's 0.00056 by default.
    rate_hz : float or None
        Declared rate (default event-driven).
    """

    def __init__(
        self,
        length: float,
        EI: float = 1.0,
        *,
        shaft_model: Literal["rigid", "flexible"] = "rigid",
        tip_source: Literal["calculated", "tracked"] = "calculated",
        method: Literal["inverse", "transpose"] = "inverse",
        gain: float = 1.0,
        max_wrist_step_m: float = 1e-3,
        sigma_threshold: float = 0.05,
        max_damping: float = 0.05,
        max_sample_age_s: float = 0.030,
        max_wrist_jump_m: float = 0.010,
        frozen_updates: int = 3,
        straight_tolerance_rad: float = 1e-9,
        length_correction: Literal["arclength", "cantilever", "none"] = "arclength",
        track_fit: Literal["p_tip", "p_port"] = "p_tip",
        max_port_mismatch_m: float | None = None,
        port_prior_sigma_m: float | None = PORT_PRIOR_SIGMA_M,
        tangent_noise_rad: float = 0.00056,
        rate_hz: float | None = EVENT,
    ):
        check_choice(shaft_model, "shaft_model", ("rigid", "flexible"))
        check_choice(track_fit, "track_fit", ("p_tip", "p_port"))
        if max_port_mismatch_m is not None:
            max_port_mismatch_m = check_positive(max_port_mismatch_m, "max_port_mismatch_m")
        if port_prior_sigma_m is not None:
            port_prior_sigma_m = check_positive(port_prior_sigma_m, "port_prior_sigma_m")
        tangent_noise_rad = check_positive(tangent_noise_rad, "tangent_noise_rad")
        rigid = RigidShaft(length)
        self.track_fit = track_fit
        self.max_port_mismatch_m = max_port_mismatch_m
        self.port_prior_sigma_m = port_prior_sigma_m
        self.length = rigid.length
        model = rigid
        if shaft_model == "flexible":
            shaft = FlexibleShaft(
                rigid.length, EI, length_correction=length_correction, straight_tolerance_rad=straight_tolerance_rad
            )
            model = FlexedShaftModel(
                shaft,
                fit_with=track_fit,
                max_port_mismatch_m=max_port_mismatch_m,
                port_prior_sigma_m=port_prior_sigma_m,
                tangent_noise_rad=tangent_noise_rad,
            )
        super().__init__(
            model,
            fallback=rigid,
            tip_source=tip_source,
            method=method,
            gain=gain,
            max_wrist_step_m=max_wrist_step_m,
            sigma_threshold=sigma_threshold,
            max_damping=max_damping,
            max_sample_age_s=max_sample_age_s,
            max_wrist_jump_m=max_wrist_jump_m,
            frozen_updates=frozen_updates,
            rate_hz=rate_hz,
        )


def controller_for_variant(variant: str, length: float, EI: float, **kwargs) -> FlexionTipController:
    """The controller of a study key (``"straight_calculate"``, ``"straight_track"``, ``"flex_calculate"``,
    ``"flex_track"``)."""
    if variant not in VARIANTS:
        raise ValidationError(f"Expected variant in {tuple(VARIANTS)}, got {variant!r}")
    shaft_model, tip_source = VARIANTS[variant]
    return FlexionTipController(length, EI, shaft_model=shaft_model, tip_source=tip_source, **kwargs)
