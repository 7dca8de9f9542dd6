"""The tip controller as a time-stepped system: eq. (1)-(2) of Beasley & Howe over any instrument model,
with documented fallbacks and holds (the contract of :mod:`trocar.system`).

:class:`TipController` holds an :class:`~trocar.instruments.InstrumentModel` (the model it runs) and a
fallback model that needs no tip tangent (the straight rod, :class:`~trocar.instruments.RigidShaft`,
eq. (3)-(4)); it never asks which model it holds. ``p_t`` of eq. (2) comes from the model
(``tip_source="calculated"``) or from the tip tracker (``"tracked"``). The update itself is the pure
:func:`~trocar.control.tip_update`. The four controllers of Fig. 3 are
:class:`~trocar.control.flexion.FlexionTipController` (a constructor by shaft length and ``EI``) and
:func:`~trocar.control.flexion.controller_for_variant`.

Fallbacks (documented, never silent: each output names the fallback it took):

- ``"tip_invalid"``: the tip sample is missing, non-finite, older than ``max_sample_age_s``, or
  frozen (bit-identical over ``frozen_updates`` consecutive updates, which a noisy tracker never
  produces). Tracked tip position and tip tangent are both unusable: Track -> Calculate, and a
  flexed model (which needs the tip tangent) -> straight. So every variant degrades to
  Straight-Calculate.
- ``"fit_failed"``: the flexion fit raised (``a`` outside ``(0, L)``, tangent pointing backward,
  load beyond the model's range, ...), left the port unobservable (a straight shaft fitted from
  the tip), or (optional, ``max_port_mismatch_m``) put the port far from the known one.
  Flex -> Straight, keeping the tip source. With the port prior (Flex-Track's default,
  ``port_prior_sigma_m``) eq. (9) cannot fail: a valid sample (finite, unit tangents pointing along the
  shaft, port on the shaft) always fits, and ``port_prior_weight`` says how much of ``a`` came from the port.
- ``"wrist_invalid"``, ``"wrist_stale"``, ``"wrist_spike"``, ``"desired_invalid"``, ``"port_invalid"``,
  ``"jacobian_invalid"``: an essential input is non-finite, older than ``max_sample_age_s``, or the
  measured wrist jumped more than ``max_wrist_jump_m`` from the last setpoint (a sensor spike), or the
  solve produced non-finite numbers: **hold** -- the output is the previous setpoint (``hold=True``).
  With no previous setpoint, the output is NaN with ``hold=True`` (the caller keeps its own setpoint).
  A ``"wrist_spike"`` hold lasts while the measured wrist stays more than ``max_wrist_jump_m`` from the held
  setpoint: the inner loop drives the wrist back to it; if it cannot, the
  :class:`~trocar.control.safety.SafetyMonitor`'s tracking-error FAULT takes over.

Guarantee: every non-hold output satisfies ``|p_w,desired - p_w| <= max_wrist_step_m`` (measured
wrist ``p_w``); a hold repeats the previous output. ``step`` never raises on bad sample values; it
raises ``ValidationError`` only for a wrong *type* of inputs (a programming error).

The controller keeps three items of state for the fault checks (last setpoint, last tip sample, a
frozen counter); :meth:`reset` clears them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from trocar._contract import EVENT, NAN3, LeafSystem, Record, check_rate, finite3
from trocar._validation import check_choice, check_positive
from trocar.control._tip_update import TipStepParameters, inverse_update, tip_update
from trocar.errors import ValidationError
from trocar.instruments import InstrumentModel, RigidShaft, ShaftMeasurement

FALLBACKS = (
    "",
    "tip_invalid",
    "fit_failed",
    "wrist_invalid",
    "wrist_stale",
    "wrist_spike",
    "desired_invalid",
    "port_invalid",
    "jacobian_invalid",
)
"""Every value of :attr:`TipControllerOutputs.fallback` (``""`` = none)."""


@dataclass(frozen=True)
class TipControllerInputs(Record):
    """Inputs of one update (m, world frame; directions unit; times s on the controller's clock).

    Attributes
    ----------
    p_tip_desired_world : ndarray, shape (3,)
        Desired tip ``p_t,desired`` (after any virtual fixture).
    p_wrist_world : ndarray, shape (3,)
        Measured wrist position ``p_w``.
    wrist_direction_world : ndarray, shape (3,) or None
        Measured shaft tangent at the wrist, toward the tip (needed by the flexed model).
    p_port_world : ndarray, shape (3,)
        Port (fulcrum) position ``p_p``, known and constant during the update.
    p_tip_measured_world : ndarray, shape (3,) or None
        Tracked tip position (Track variants; the Flex-Track fit).
    tip_direction_world : ndarray, shape (3,) or None
        Measured shaft tangent at the tip, out of the tip (flexed model).
    t_wrist_sample_s, t_tip_sample_s : float or None
        Sample times of the wrist and tip measurements; ``None`` skips the age check.
    """

    p_tip_desired_world: np.ndarray
    p_wrist_world: np.ndarray
    wrist_direction_world: np.ndarray | None
    p_port_world: np.ndarray
    p_tip_measured_world: np.ndarray | None = None
    tip_direction_world: np.ndarray | None = None
    t_wrist_sample_s: float | None = None
    t_tip_sample_s: float | None = None


@dataclass(frozen=True)
class TipControllerOutputs(Record):
    """Outputs of one update.

    Attributes
    ----------
    p_wrist_desired_world : ndarray, shape (3,), m
        New wrist setpoint (the previous one on hold).
    p_tip_world : ndarray, shape (3,), m
        ``p_t`` used in eq. (2) (NaN on hold).
    tip_error_m : float
        ``|p_t,desired - p_t|`` (NaN on hold).
    shaft_model_used : {"rigid", "flexible"}
    tip_source_used : {"calculated", "tracked"}
    fallback : str
        One of :data:`FALLBACKS`; ``""`` when the configured variant ran as is.
    hold : bool
        True when an essential input was unusable and the setpoint was held.
    sigma_min : float
        Smallest singular value of the Jacobian used (NaN on hold).
    damped, step_limited : bool
    port_distance_m : float
        The port's arclength ``a`` from the wrist of the model used: fitted (flexed model) or
        ``|p_p - p_w|`` (straight model); NaN on hold. (Before the instrument-model protocol the
        straight model reported NaN here.)
    port_prior_weight : float, in [0, 1]
        Share of the information on ``a`` that came from the known port in the model used
        (:attr:`~trocar.instruments.ShaftFit.port_prior_weight`): 1 for the straight model (so also after
        a fallback) and for ``p_port`` fits, 0 for eq. (9) alone, between for Flex-Track's port-prior fit;
        NaN on hold. With ``fallback`` it tells a fit from a fallback and a data-driven ``a`` from a prior one.
    p_tip_model_world : ndarray, shape (3,), m
        The tip of the model used (:attr:`~trocar.instruments.ShaftFit.p_tip_world`), also when eq. (2)
        uses the tracked tip (Track variants): the model's error against the true tip shows what the
        fit did (a simulation compares it with the true tip; the controller never sees that). NaN on hold.
    """

    p_wrist_desired_world: np.ndarray
    p_tip_world: np.ndarray
    tip_error_m: float
    shaft_model_used: str
    tip_source_used: str
    fallback: str
    hold: bool
    sigma_min: float
    damped: bool
    step_limited: bool
    port_distance_m: float
    port_prior_weight: float = math.nan
    p_tip_model_world: np.ndarray = field(default_factory=lambda: NAN3)


def _measurement(p_w, p_p, wrist_direction, tip_direction, p_tip) -> ShaftMeasurement:
    """The shaft measurement for the model, its vectors copied into one fresh writeable block.

    :meth:`~trocar.instruments.FlexibleShaft.fit` hands its vectors to a numba kernel compiled for writeable
    arrays and copies (and re-checks) each read-only one it gets; the controller's inputs are read-only record
    arrays, so one copy of the block here replaces five checked copies there. The block is new at each update
    and referenced only by this measurement, so nothing the model keeps can change afterwards, and no record
    holds it (the outputs keep the controller's own arrays).
    """
    rows = [p_w, p_p]
    if wrist_direction is not None:
        rows.append(wrist_direction)
    if tip_direction is not None:
        rows.append(tip_direction)
    if p_tip is not None:
        rows.append(p_tip)
    block = np.array(rows)
    k = 2
    if wrist_direction is not None:
        wrist_direction, k = block[k], k + 1
    if tip_direction is not None:
        tip_direction, k = block[k], k + 1
    if p_tip is not None:
        p_tip = block[k]
    return ShaftMeasurement(block[0], block[1], wrist_direction, tip_direction, p_tip)


def _unit3(v) -> np.ndarray | None:
    v = finite3(v)
    if v is None:
        return None
    n = math.hypot(*v.tolist())  # no overflow for huge (rejected) inputs
    if not (0.5 < n < 2.0):
        return None
    return v / n if abs(n - 1.0) > 1e-12 else v


class TipController(LeafSystem):
    """Outer-loop Jacobian tip controller of Beasley & Howe (eq. (1)-(2), Fig. 2 and Fig. 3) over an
    instrument model, as a leaf system (see the module docstring for the fallbacks and holds).

    Parameters
    ----------
    model : InstrumentModel
        The model the controller runs (:class:`~trocar.instruments.RigidShaft`,
        :class:`~trocar.instruments.FlexedShaftModel`).
    fallback : InstrumentModel, optional
        What runs when ``model`` cannot (no usable tip sample for a model that needs the tip
        tangent: ``"tip_invalid"``; the model's fit raised: ``"fit_failed"``). Must not need the tip
        tangent. Default: ``model`` itself if it needs none, else ``RigidShaft(model.length)``.
    tip_source : {"calculated", "tracked"}
        ``p_t`` of eq. (2) from the model or from the tip tracker.
    method, gain, max_wrist_step_m, sigma_threshold, max_damping
        The update's parameters (:class:`~trocar.control.TipStepParameters`).
    max_sample_age_s : float
        Samples older than this (relative to ``t`` of :meth:`step`) are stale (30 ms by default).
    max_wrist_jump_m : float
        A measured wrist farther than this from the previous setpoint is a sensor spike: hold.
    frozen_updates : int
        A tip sample bit-identical over this many consecutive updates is frozen.
    rate_hz : float or None
        Declared rate (default event-driven: stepped once per new sensor sample).

    Notes
    -----
    Contract: NaN or stale inputs never raise; they hold (``hold=True``, the previous setpoint, NaN
    before the first good update) or fall back, and the output names which. Out-of-order samples:
    a sample older than ``max_sample_age_s`` is stale; a younger one is used (the controller keeps
    no sample history). ``reset()`` forgets the last setpoint and tip sample. Only a wrong *type* of
    inputs raises (a programming error).
    """

    Inputs = TipControllerInputs
    Outputs = TipControllerOutputs
    on_nan = {
        "*": "propagate",
        "wrist_direction_world": "fallback",
        "p_tip_measured_world": "fallback",
        "tip_direction_world": "fallback",
        "t_tip_sample_s": "fallback",
    }
    on_stale = "fallback"

    def __init__(
        self,
        model: InstrumentModel,
        *,
        fallback: InstrumentModel | None = None,
        tip_source: Literal["calculated", "tracked"] = "calculated",
        method: Literal["inverse", "transpose"] = "inverse",
        gain: float = 1.0,
        max_wrist_step_m: float = 1e-3,
        sigma_threshold: float = 0.05,
        max_damping: float = 0.05,
        max_sample_age_s: float = 0.030,
        max_wrist_jump_m: float = 0.010,
        frozen_updates: int = 3,
        rate_hz: float | None = EVENT,
    ):
        if not isinstance(model, InstrumentModel):
            raise ValidationError(
                f"Expected model an instrument model (RigidShaft, FlexedShaftModel), got {type(model).__name__}"
            )
        if fallback is None:
            fallback = model if not model.needs_tip_direction else RigidShaft(model.length)
        if not isinstance(fallback, InstrumentModel) or fallback.needs_tip_direction:
            raise ValidationError(
                "Expected fallback an instrument model that needs no tip direction (RigidShaft), got "
                f"{type(fallback).__name__}"
            )
        self.model, self.fallback = model, fallback
        self.tip_source = check_choice(tip_source, "tip_source", ("calculated", "tracked"))
        self._tracked = self.tip_source == "tracked"
        self.params = TipStepParameters(method, gain, max_wrist_step_m, sigma_threshold, max_damping)
        self.max_sample_age_s = check_positive(max_sample_age_s, "max_sample_age_s")
        self.max_wrist_jump_m = check_positive(max_wrist_jump_m, "max_wrist_jump_m")
        self._max_jump2 = self.max_wrist_jump_m**2
        if int(frozen_updates) != frozen_updates or frozen_updates < 2:
            raise ValidationError(f"Expected frozen_updates an integer >= 2, got {frozen_updates!r}")
        self.frozen_updates = int(frozen_updates)
        self.rate_hz = check_rate(rate_hz)
        self._port_eps2 = (1e-6 * model.length) ** 2
        self.reset()

    @property
    def shaft_model(self) -> str:
        """Label of the configured model (``"rigid"``, ``"flexible"``)."""
        return self.model.shaft_model

    @property
    def method(self) -> str:
        return self.params.method

    @property
    def gain(self) -> float:
        return self.params.gain

    @property
    def max_wrist_step_m(self) -> float:
        return self.params.max_wrist_step_m

    @property
    def variant(self) -> str:
        """The study key of this controller (``"flex_track"``, ...)."""
        return ("straight" if self.shaft_model == "rigid" else "flex") + ("_track" if self._tracked else "_calculate")

    def reset(self) -> None:
        """Forget the previous setpoint and tip sample."""
        self._last_setpoint: np.ndarray | None = None
        self._last_tip: tuple | None = None
        self._same_tip = 0

    def initial_output(self) -> TipControllerOutputs:
        """Before the first update: no setpoint (NaN, ``hold=True``)."""
        return TipControllerOutputs(
            p_wrist_desired_world=NAN3,
            p_tip_world=NAN3,
            tip_error_m=math.nan,
            shaft_model_used=self.shaft_model,
            tip_source_used=self.tip_source,
            fallback="",
            hold=True,
            sigma_min=math.nan,
            damped=False,
            step_limited=False,
            port_distance_m=math.nan,
            port_prior_weight=math.nan,
            p_tip_model_world=NAN3,
        )

    # ------------------------------------------------------------------------------------------ helpers
    def _hold(self, reason: str, shaft: str, source: str) -> TipControllerOutputs:
        sp = self._last_setpoint if self._last_setpoint is not None else NAN3
        return TipControllerOutputs(
            sp, NAN3, math.nan, shaft, source, reason, True, math.nan, False, False, math.nan, math.nan, NAN3
        )

    def _stale(self, t: float, t_sample) -> bool:
        if t_sample is None:
            return False
        try:
            ts = float(t_sample)
        except (TypeError, ValueError):
            return True
        return not math.isfinite(ts) or (t - ts) > self.max_sample_age_s

    def _tip_usable(
        self, t: float, inputs: TipControllerInputs, need_direction: bool
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(tip position, tip tangent) if the tip sample is usable, else (None, None); updates the frozen counter."""
        p = finite3(inputs.p_tip_measured_world)
        d = _unit3(inputs.tip_direction_world) if need_direction else None
        key = None if p is None else tuple(p.tolist())
        if key is not None and key == self._last_tip:
            self._same_tip += 1
        else:
            self._same_tip = 1 if key is not None else 0
        self._last_tip = key
        if p is None and self._tracked:
            return None, None
        if need_direction and d is None:
            return None, None
        if self._stale(t, inputs.t_tip_sample_s) or self._same_tip >= self.frozen_updates:
            return None, None
        return p, d

    # ------------------------------------------------------------------------------------------ step
    def step(self, t: float, inputs: TipControllerInputs) -> TipControllerOutputs:
        """One outer-loop update at time ``t`` (s).

        Parameters
        ----------
        t : float, s
        inputs : TipControllerInputs

        Returns
        -------
        TipControllerOutputs
        """
        if type(inputs) is not TipControllerInputs and not isinstance(inputs, TipControllerInputs):
            raise ValidationError(f"Expected inputs to be TipControllerInputs, got {type(inputs).__name__}")
        model, tracked = self.model, self._tracked
        shaft, source = model.shaft_model, self.tip_source
        p_w = finite3(inputs.p_wrist_world)
        if p_w is None:
            return self._hold("wrist_invalid", shaft, source)
        t_w = inputs.t_wrist_sample_s
        if t_w is not None and self._stale(t, t_w):
            return self._hold("wrist_stale", shaft, source)
        last = self._last_setpoint
        if last is not None:
            dj = p_w - last
            if float(dj @ dj) > self._max_jump2:
                return self._hold("wrist_spike", shaft, source)
        p_d = finite3(inputs.p_tip_desired_world)
        if p_d is None:
            return self._hold("desired_invalid", shaft, source)
        p_p = finite3(inputs.p_port_world)
        if p_p is None:
            return self._hold("port_invalid", shaft, source)
        dpw = p_p - p_w
        if float(dpw @ dpw) < self._port_eps2:
            return self._hold("port_invalid", shaft, source)

        fallback = ""
        needs_dir = model.needs_tip_direction
        p_tip_meas = t_dir = None
        if tracked or needs_dir:
            p_tip_meas, t_dir = self._tip_usable(t, inputs, need_direction=needs_dir)
            if (tracked and p_tip_meas is None) or (needs_dir and t_dir is None):
                fallback, model, tracked = "tip_invalid", self.fallback, False
                source = "calculated"

        fit = None
        if model is not self.fallback:
            try:
                fit = model.tip_and_jacobian_from(
                    _measurement(p_w, p_p, _unit3(inputs.wrist_direction_world), t_dir, p_tip_meas if tracked else None)
                )
            except (ValueError, ArithmeticError):
                fit = None
            if fit is None:
                fallback = fallback or "fit_failed"
                model = self.fallback
        if fit is None:
            fit = model.tip_and_jacobian_from(ShaftMeasurement(p_w, p_p))
        p_t = p_tip_meas if tracked else fit.p_tip_world

        params = self.params
        if params.method == "inverse":
            setpoint, (dx, dy, dz), sigma_min, damped, limited, finite = inverse_update(
                fit.jacobian, p_d, p_t, p_w, params
            )
            if not finite:
                return self._hold("jacobian_invalid", self.shaft_model, self.tip_source)
            sp = np.array(setpoint)
            tip_error_m = math.hypot(dx, dy, dz)  # no overflow for huge finite entries
        else:
            u = tip_update(fit.jacobian, p_d, p_t, p_w, params)
            if not u.finite:
                return self._hold("jacobian_invalid", self.shaft_model, self.tip_source)
            sp, sigma_min, damped, limited = u.p_wrist_desired_world, u.sigma_min, u.damped, u.step_limited
            tip_error_m = math.hypot(*u.dp_tip_world.tolist())
        sp.flags.writeable = False  # a new array no one else holds: frozen in place, not copied by the record
        self._last_setpoint = sp
        return TipControllerOutputs(
            p_wrist_desired_world=sp,
            p_tip_world=p_t,
            tip_error_m=tip_error_m,
            shaft_model_used=model.shaft_model,
            tip_source_used=source,
            fallback=fallback,
            hold=False,
            sigma_min=sigma_min,
            damped=damped,
            step_limited=limited,
            port_distance_m=fit.port_distance_m,
            port_prior_weight=fit.port_prior_weight,
            p_tip_model_world=fit.p_tip_world,
        )
