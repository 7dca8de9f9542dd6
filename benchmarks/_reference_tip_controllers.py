"""The speed reference of ``benchmarks/bench_tip_controller.py``: the tip controllers as they were before the
instrument-model refactor, ``JacobianTipController`` and ``FlexionTipController`` exactly as committed in
6808b32 (src/trocar/control/_tip_controller.py and flexion.py). Not part of the package and no longer a test
oracle (``tests/control/test_tip_controller_equality.py`` replays a recorded trace,
``tests/data/reference_traces/``, checked equal to these classes when recorded)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from trocar.control._damped import damped_least_squares3
from trocar.errors import ValidationError
from trocar.geometry import check_choice, check_positive, check_vector
from trocar.instruments import FlexibleShaft, RigidShaft


@dataclass(frozen=True)
class TipControlInputs:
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
class TipControlOutputs:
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


class JacobianTipController:
    """Outer-loop Jacobian tip controller of Beasley & Howe, eq. (1)-(2), Fig. 2.

    Parameters
    ----------
    shaft : RigidShaft
        Instrument model giving ``p_t`` (eq. (4)) and ``J_i`` (eq. (3)).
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
        shaft: RigidShaft,
        *,
        tip_source: Literal["calculated", "tracked"] = "calculated",
        method: Literal["inverse", "transpose"] = "inverse",
        gain: float = 1.0,
        max_wrist_step_m: float = 1e-3,
        sigma_threshold: float = 0.05,
        max_damping: float = 0.05,
    ):
        self.shaft = shaft
        self.tip_source = check_choice(tip_source, "tip_source", ("calculated", "tracked"))
        self.method, self.gain, self.max_wrist_step_m, self.sigma_threshold, self.max_damping = check_step_parameters(
            method, gain, max_wrist_step_m, sigma_threshold, max_damping
        )

    def step(self, t: float, inputs: TipControlInputs) -> TipControlOutputs:
        """One outer-loop update at time ``t`` (s); pure given the inputs."""
        p_d = check_vector(inputs.p_tip_desired_world, "p_tip_desired_world")
        p_w = check_vector(inputs.p_wrist_world, "p_wrist_world")
        p_p = check_vector(inputs.p_port_world, "p_port_world")
        p_t, J = self.shaft.tip_and_jacobian(p_w, p_p)
        if self.tip_source == "tracked":
            if inputs.p_tip_measured_world is None:
                raise ValidationError(
                    "Expected p_tip_measured_world for a controller with tip_source='tracked', got None"
                )
            p_t = check_vector(inputs.p_tip_measured_world, "p_tip_measured_world")
        dp_t = p_d - p_t  # eq. (2)
        dp_w, sigma_min, damped = jacobian_wrist_step(
            J, dp_t, self.method, self.gain, self.sigma_threshold, self.max_damping
        )
        dp_w, limited = limit_step(dp_w, self.max_wrist_step_m)
        return TipControlOutputs(
            p_wrist_desired_world=p_w + dp_w,
            p_tip_world=p_t,
            tip_error_m=float(np.sqrt(dp_t @ dp_t)),
            sigma_min=sigma_min,
            damped=damped,
            step_limited=limited,
        )


VARIANTS = {
    "straight_calculate": ("rigid", "calculated"),
    "straight_track": ("rigid", "tracked"),
    "flex_calculate": ("flexible", "calculated"),
    "flex_track": ("flexible", "tracked"),
}
"""Study keys of the four controllers of Fig. 3 -> ``(shaft_model, tip_source)``."""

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
"""Every value of :attr:`FlexionControlOutputs.fallback` (``""`` = none)."""

_HOLDS = frozenset(FALLBACKS[3:])


@dataclass(frozen=True)
class FlexionControlInputs:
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
class FlexionControlOutputs:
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
        Fitted ``a`` of the flexed model (NaN for the straight model).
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


_NAN3 = np.full(3, np.nan)
_NAN3.flags.writeable = False


def _finite3(v) -> np.ndarray | None:
    """``v`` as a float64 (3,) array if it is one and finite, else None (never raises)."""
    if v is None:
        return None
    if not (type(v) is np.ndarray and v.dtype == np.float64):
        try:
            v = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            return None
    if v.shape != (3,):
        return None
    x, y, z = v.tolist()
    if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
        return v
    return None


def _safe_norm(v: np.ndarray) -> float:
    """Euclidean norm of a (3,) vector without overflow for huge finite entries."""
    return math.hypot(*v.tolist())


def _unit3(v) -> np.ndarray | None:
    v = _finite3(v)
    if v is None:
        return None
    n = math.hypot(*v.tolist())  # no overflow for huge (rejected) inputs
    if not (0.5 < n < 2.0):
        return None
    return v / n if abs(n - 1.0) > 1e-12 else v


class FlexionTipController:
    """Outer-loop Jacobian tip controller of Beasley & Howe, one class for the four variants of Fig. 3.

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
    ):
        self.shaft_model = check_choice(shaft_model, "shaft_model", ("rigid", "flexible"))
        self.tip_source = check_choice(tip_source, "tip_source", ("calculated", "tracked"))
        self.track_fit = check_choice(track_fit, "track_fit", ("p_tip", "p_port"))
        self.max_port_mismatch_m = (
            None if max_port_mismatch_m is None else check_positive(max_port_mismatch_m, "max_port_mismatch_m")
        )
        self.length = check_positive(length, "length")
        self.method, self.gain, self.max_wrist_step_m, self.sigma_threshold, self.max_damping = check_step_parameters(
            method, gain, max_wrist_step_m, sigma_threshold, max_damping
        )
        self.max_sample_age_s = check_positive(max_sample_age_s, "max_sample_age_s")
        self.max_wrist_jump_m = check_positive(max_wrist_jump_m, "max_wrist_jump_m")
        if int(frozen_updates) != frozen_updates or frozen_updates < 2:
            raise ValidationError(f"Expected frozen_updates an integer >= 2, got {frozen_updates!r}")
        self.frozen_updates = int(frozen_updates)
        self.rigid = RigidShaft(self.length)
        self.flexible = (
            FlexibleShaft(
                self.length,
                check_positive(EI, "EI"),
                length_correction=length_correction,
                straight_tolerance_rad=straight_tolerance_rad,
            )
            if shaft_model == "flexible"
            else None
        )
        self.reset()

    @property
    def variant(self) -> str:
        """The study key of this controller (``"flex_track"``, ...)."""
        return ("straight" if self.shaft_model == "rigid" else "flex") + (
            "_calculate" if self.tip_source == "calculated" else "_track"
        )

    def reset(self) -> None:
        """Forget the previous setpoint and tip sample."""
        self._last_setpoint: np.ndarray | None = None
        self._last_tip: tuple | None = None
        self._same_tip = 0

    # ------------------------------------------------------------------------------------------ helpers
    def _hold(self, reason: str, shaft: str, source: str) -> FlexionControlOutputs:
        sp = self._last_setpoint if self._last_setpoint is not None else _NAN3
        return FlexionControlOutputs(sp, _NAN3, math.nan, shaft, source, reason, True, math.nan, False, False, math.nan)

    def _stale(self, t: float, t_sample) -> bool:
        if t_sample is None:
            return False
        try:
            ts = float(t_sample)
        except (TypeError, ValueError):
            return True
        return not math.isfinite(ts) or (t - ts) > self.max_sample_age_s

    def _tip_usable(
        self, t: float, inputs: FlexionControlInputs, need_direction: bool
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(tip position, tip tangent) if the tip sample is usable, else (None, None); updates the frozen counter."""
        p = _finite3(inputs.p_tip_measured_world)
        d = _unit3(inputs.tip_direction_world) if need_direction else None
        key = None if p is None else tuple(p.tolist())
        if key is not None and key == self._last_tip:
            self._same_tip += 1
        else:
            self._same_tip = 1 if key is not None else 0
        self._last_tip = key
        if p is None and self.tip_source == "tracked":
            return None, None
        if need_direction and d is None:
            return None, None
        if self._stale(t, inputs.t_tip_sample_s) or self._same_tip >= self.frozen_updates:
            return None, None
        return p, d

    # ------------------------------------------------------------------------------------------ step
    def step(self, t: float, inputs: FlexionControlInputs) -> FlexionControlOutputs:
        """One outer-loop update at time ``t`` (s).

        Parameters
        ----------
        t : float, s
        inputs : FlexionControlInputs

        Returns
        -------
        FlexionControlOutputs
        """
        if not isinstance(inputs, FlexionControlInputs):
            raise ValidationError(f"Expected inputs to be FlexionControlInputs, got {type(inputs).__name__}")
        shaft, source = self.shaft_model, self.tip_source
        p_d = _finite3(inputs.p_tip_desired_world)
        p_w = _finite3(inputs.p_wrist_world)
        p_p = _finite3(inputs.p_port_world)
        if p_w is None:
            return self._hold("wrist_invalid", shaft, source)
        if self._stale(t, inputs.t_wrist_sample_s):
            return self._hold("wrist_stale", shaft, source)
        if self._last_setpoint is not None:
            dj = p_w - self._last_setpoint
            if float(dj @ dj) > self.max_wrist_jump_m**2:
                return self._hold("wrist_spike", shaft, source)
        if p_d is None:
            return self._hold("desired_invalid", shaft, source)
        if p_p is None:
            return self._hold("port_invalid", shaft, source)
        dpw = p_p - p_w
        if float(dpw @ dpw) < (1e-6 * self.length) ** 2:
            return self._hold("port_invalid", shaft, source)

        fallback = ""
        need_tip = source == "tracked" or shaft == "flexible"
        p_tip_meas = t_dir = None
        if need_tip:
            p_tip_meas, t_dir = self._tip_usable(t, inputs, need_direction=(shaft == "flexible"))
            if (source == "tracked" and p_tip_meas is None) or (shaft == "flexible" and t_dir is None):
                fallback, shaft, source = "tip_invalid", "rigid", "calculated"

        a = math.nan
        J = p_t = None
        if shaft == "flexible":
            w_dir = _unit3(inputs.wrist_direction_world)
            state = None
            if w_dir is not None:
                try:
                    if source == "tracked" and self.track_fit == "p_tip":
                        state = self.flexible.fit(p_w, w_dir, t_dir, p_tip=p_tip_meas)
                    else:
                        state = self.flexible.fit(p_w, w_dir, t_dir, p_port=p_p)
                    if not state.port_observable:
                        state = None
                    elif (
                        self.max_port_mismatch_m is not None
                        and _safe_norm(state.port_position - p_p) > self.max_port_mismatch_m
                    ):
                        state = None  # the slope-fitted port disagrees with the known one: do not trust the fit
                    else:
                        J = self.flexible.jacobian(state)
                        a = state.port_distance
                        p_t = p_tip_meas if source == "tracked" else state.tip_position
                except (ValueError, ArithmeticError):
                    state, J = None, None
            if J is None:
                fallback = fallback or "fit_failed"
                shaft = "rigid"
        if shaft == "rigid":
            p_tip_model, J = self.rigid.tip_and_jacobian(p_w, p_p)
            p_t = p_tip_meas if source == "tracked" else p_tip_model

        dp_t = p_d - p_t  # eq. (2)
        dp_w, sigma_min, damped = jacobian_wrist_step(
            J, dp_t, self.method, self.gain, self.sigma_threshold, self.max_damping
        )
        if _finite3(dp_w) is None:
            return self._hold("jacobian_invalid", self.shaft_model, self.tip_source)
        dp_w, limited = limit_step(dp_w, self.max_wrist_step_m)
        sp = p_w + dp_w
        self._last_setpoint = sp
        return FlexionControlOutputs(
            sp, p_t, _safe_norm(dp_t), shaft, source, fallback, False, sigma_min, damped, limited, a
        )


def controller_for_variant(variant: str, length: float, EI: float, **kwargs) -> FlexionTipController:
    """The controller of a study key (``"straight_calculate"``, ``"straight_track"``, ``"flex_calculate"``,
    ``"flex_track"``)."""
    if variant not in VARIANTS:
        raise ValidationError(f"Expected variant in {tuple(VARIANTS)}, got {variant!r}")
    shaft_model, tip_source = VARIANTS[variant]
    return FlexionTipController(length, EI, shaft_model=shaft_model, tip_source=tip_source, **kwargs)
