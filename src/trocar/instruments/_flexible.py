"""Flexible (flexed) instrument shaft through a port, Beasley & Howe sections II-C to II-E.

The shaft is a pinned-pinned Euler-Bernoulli beam of length ``L`` loaded at the port (fulcrum) by
a point force ``F_p`` at distance ``a`` from the wrist (eq. (5)-(7)), fitted from the measured
tangents at the wrist and the tip (eq. (8)-(9), eq. (8) sign corrected), with a large-deflection
correction of the wrist-to-tip distance (eq. (11)-(20)), and its flexion Jacobian (eq. (21)-(27),
the 2-D block derived here because the printed eq. (32) is dimensionally inconsistent).

Conventions
-----------
Model frame (eq. (10), (27)): origin at the wrist, ``x`` along the wrist-to-tip chord, ``y`` in the
bending plane toward the side the shaft bows to (so ``F_p >= 0`` for a fitted state), ``z = x cross y``.
``R_world_model = [v_x, v_y, v_z]`` maps model into world coordinates.

Slopes: the "measured slope" ``y'_m`` of eq. (8)-(9) is taken as the tangent *angle* (rad) from the
chord, not its tangent. The two agree to first order; the exact elastica obeys
``EI dtheta/ds = M(s)``, the same linear law the small-angle beam gives ``y'(x)``, and against the
reference elastica the angle reading is more accurate (at 20 mm deflection, port at 0.8 L: tip error
0.0001 mm vs 0.046 mm in p_tip mode, 0.08 mm vs 0.36 mm in p_port mode; ``docs/flexion-model.md``).

Hot path: :meth:`FlexibleShaft.fit` and :meth:`FlexibleShaft.jacobian` run once per servo tick; the
arithmetic is in two numba kernels on scalars (``_flexible_kernels``, ``cache=True``), with cheap checks in the
wrappers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from trocar._validation import check_in_range, check_positive, check_vector
from trocar.errors import ValidationError
from trocar.instruments._cantilever import PHI0_MAX_RAD, cantilever_table
from trocar.instruments._flexible_kernels import (
    _A,
    _BETA,
    _C,
    _DELTA,
    _F,
    _OBS,
    _STRAIGHT,
    _TH0,
    _THL,
    _WPRIOR,
    _X,
    _Y,
    _shape_at_force,
    fit_kernel,
    jacobian_kernel,
)

STAINLESS_STEEL_YOUNGS_MODULUS_PA = 193e9
"""Young's modulus of austenitic stainless steel (AISI 304/316, annealed), Pa.

Source: ASM Handbook vol. 1 / AK Steel 304/304L and 316 product data sheets (193 GPa,
28.0e6 psi). An assumption for the paper's rods: Beasley & Howe give no modulus. With it the ZEUS
shaft (355 mm, 3.4/1.5 mm) deflects 12.2 mm under 1 N as a cantilever; the paper's "11.8 mm"
corresponds to E = 200 GPa (see docs/flexion-model.md).
"""

LENGTH_CORRECTIONS = ("arclength", "cantilever", "none")
"""Large-deflection corrections of the wrist-to-tip distance (chord) accepted by FlexibleShaft."""

_CORR_CODE = {"arclength": 0, "cantilever": 1, "none": 2}


def flexural_rigidity(youngs_modulus_pa: float, outer_diameter_m: float, inner_diameter_m: float = 0.0) -> float:
    """Flexural rigidity ``EI`` (N m^2) of a round rod or tube.

    ``I = pi (D^4 - d^4) / 64``.

    Parameters
    ----------
    youngs_modulus_pa : float, Pa
    outer_diameter_m : float, m
    inner_diameter_m : float, m, optional
        0 for a solid rod; must be smaller than the outer diameter.

    Examples
    --------
    The paper's rod (600 mm, 2.38 mm solid stainless): ``flexural_rigidity(193e9, 2.38e-3)`` = 0.304 N m^2.
    The ZEUS endograsper shaft (355 mm, 3.4 mm / 1.5 mm): ``flexural_rigidity(193e9, 3.4e-3, 1.5e-3)`` = 1.22 N m^2.
    """
    E = check_positive(youngs_modulus_pa, "youngs_modulus_pa")
    D = check_positive(outer_diameter_m, "outer_diameter_m")
    d = check_in_range(inner_diameter_m, "inner_diameter_m", 0.0, D, high_open=True)
    return E * math.pi * (D**4 - d**4) / 64.0


def beam_deflection(x, port_distance: float, port_force: float, length: float, EI: float) -> np.ndarray:
    """Deflection ``y_m(x_m)`` of the pinned-pinned beam with a port load, eq. (5), vectorised.

    ``y = F_p / (6 EI) (L b x (1 - b^2/L^2 - x^2/L^2) + <x - a>^3)``, ``b = L - a``; positive
    (toward +y) for ``F_p > 0``.
    """
    L, a, F = float(length), float(port_distance), float(port_force)
    b = L - a
    x = np.asarray(x, dtype=np.float64)
    step = np.clip(x - a, 0.0, None)
    return F / (6.0 * EI) * (L * b * x * (1.0 - b * b / (L * L) - x * x / (L * L)) + step**3)


def beam_slope(x, port_distance: float, port_force: float, length: float, EI: float) -> np.ndarray:
    """Slope ``y'_m(x_m)`` of the beam, eq. (6), vectorised."""
    L, a, F = float(length), float(port_distance), float(port_force)
    b = L - a
    x = np.asarray(x, dtype=np.float64)
    step = np.clip(x - a, 0.0, None)
    return F / (6.0 * EI) * (L * b * (1.0 - b * b / (L * L) - 3.0 * x * x / (L * L)) + 3.0 * step**2)


def port_from_end_slopes(slope_wrist: float, slope_tip: float, length: float, EI: float) -> tuple[float, float]:
    """Port distance ``a`` (eq. (9)) and port force ``F_p`` (eq. (8), sign corrected) from the end slopes.

    From eq. (6): ``y'(0) = F_p a b (L + b) / (6 EI L)`` and ``y'(L) = -F_p a b (L + a) / (6 EI L)``, so
    ``y'(0) - y'(L) = F_p a b / (2 EI)`` and::

        a   = L (2 y'(L) + y'(0)) / (y'(L) - y'(0))                      (9)
        F_p = 2 EI (y'(0) - y'(L)) / (a (L - a))                        (8, corrected)

    The printed eq. (8) has ``a (a - L)`` in the denominator, the opposite sign (DESIGN.md erratum).

    Parameters
    ----------
    slope_wrist, slope_tip : float
        ``y'_m(0)`` and ``y'_m(L)`` in model coordinates.
    length : float, m
    EI : float, N m^2

    Returns
    -------
    (a, F_p) : (float m, float N)

    Raises
    ------
    ValidationError
        If the slopes are equal (a straight shaft: ``a`` is undetermined) or ``a`` falls outside ``(0, L)``.
    """
    L = check_positive(length, "length")
    EI = check_positive(EI, "EI")
    s0, sL = float(slope_wrist), float(slope_tip)
    if not (math.isfinite(s0) and math.isfinite(sL)):
        raise ValidationError(f"Expected finite slopes, got slope_wrist={slope_wrist!r}, slope_tip={slope_tip!r}")
    if sL == s0:
        raise ValidationError(
            f"Expected slope_wrist != slope_tip (a straight shaft leaves a undetermined), got both {s0!r}"
        )
    a = L * (2.0 * sL + s0) / (sL - s0)
    if not (0.0 < a < L):
        raise ValidationError(
            f"Expected the fitted port distance a in (0, {L:g}) m, got a = {a:.6g} m from slope_wrist={s0:.6g}, "
            f"slope_tip={sL:.6g}"
        )
    return a, 2.0 * EI * (s0 - sL) / (a * (L - a))


@dataclass(frozen=True)
class FlexState:
    """A fitted flexion model (one servo tick). All positions in m, world frame; angles in rad.

    Attributes
    ----------
    tip_position : ndarray, shape (3,)
        Model tip ``p_t,flexion`` (eq. (10), (19)-(20)) with the large-deflection chord.
    port_position : ndarray, shape (3,)
        Fitted port (fulcrum) ``p_p`` (eq. (24)-(25)): model ``(x_p, y_m(a))`` in world coordinates.
        NaN when unobservable (straight shaft fitted with ``p_tip``).
    port_distance : float
        ``a``, the port's arclength from the wrist (eq. (9)); NaN when unobservable.
    port_force : float, N
        ``F_p`` (eq. (8), sign corrected), >= 0 (the model's y-axis points where the shaft bows).
    R_world_model : ndarray, shape (3, 3)
        ``[v_x, v_y, v_z]`` of eq. (27): chord, bending direction, plane normal.
    chord_length : float
        Wrist-to-tip distance ``L_cantilever`` (eq. (16)) or the correction chosen.
    p_wrist : ndarray, shape (3,)
    wrist_slope, tip_slope : float, rad
        ``y'_m(0)``, ``y'_m(L)``: tangent angles from the chord in the bending plane.
    port_height : float
        ``y_m(a)`` (eq. (25)).
    port_angle : float, rad
        Angle of the wrist-to-port line from the chord, ``atan(y_m(a) / x_p)`` of eq. (22).
    straight : bool
        True if the turning angle ``wrist_slope - tip_slope`` was within the shaft's
        ``straight_tolerance_rad``: the rigid-shaft answer was returned (``F_p = 0``).
    port_observable : bool
        False only for a straight shaft fitted with ``p_tip`` (the slopes cannot place the port).
    mode : {"p_tip", "p_port", "p_tip+port_prior"}
        Which measurement fixed the chord direction (and, for ``"p_tip+port_prior"``, that the known port
        entered as a prior on ``a``).
    port_prior_weight : float, in [0, 1]
        Share of the information on ``a`` that came from the known port: 1 for ``p_port`` fits and for a
        straight shaft fitted with the prior, 0 for eq. (9) alone (``p_tip``), in between for the MAP fit
        (``2 lam / Phi''(a)``, docs/flexion-model.md, "Port prior").
    """

    tip_position: np.ndarray
    port_position: np.ndarray
    port_distance: float
    port_force: float
    R_world_model: np.ndarray
    chord_length: float
    p_wrist: np.ndarray
    wrist_slope: float
    tip_slope: float
    port_height: float
    port_angle: float
    straight: bool
    port_observable: bool
    mode: str
    port_prior_weight: float
    _raw: np.ndarray = field(repr=False, compare=False)
    _shaft_key: tuple = field(repr=False, compare=False)


_F64 = np.dtype(np.float64)


def _vec3(v, name: str) -> np.ndarray:
    # Always a writable C-contiguous float64 (3,): numba compiles one specialisation per array type
    # and treats a read-only array (a frozen record's field) as another type, so passing both kinds
    # would compile a second signature at the first call with the other kind (seconds, mid-loop).
    if type(v) is np.ndarray and v.dtype == _F64 and v.shape == (3,) and v.flags.c_contiguous and v.flags.writeable:
        return v
    return np.array(check_vector(v, name), dtype=_F64, order="C", copy=True)


class FlexibleShaft:
    """A thin shaft held at the wrist, through a port, bent by a tip load (Beasley & Howe II-C to II-E).

    Parameters
    ----------
    length : float, m
        Shaft length ``L`` from the wrist to the tip.
    EI : float, N m^2
        Flexural rigidity (see :func:`flexural_rigidity`).
    length_correction : {"arclength", "cantilever", "none"}, optional
        Large-deflection correction of the wrist-to-tip distance:

        - ``"arclength"`` (default): second-order arclength correction of the fitted shape,
          ``chord = L - 1/2 int_0^L y'(x)^2 dx`` in closed form
          (``= L - delta^2 (a Q(a) + b Q(b)) / (18 L^2)``, ``Q(a) = 4L^2 - 8La + 4.8a^2``, ``delta`` the
          turning angle); the port's x-coordinate gets the same correction over ``[0, a]``.
        - ``"cantilever"``: the paper's two cantilevers clamped at the port, eq. (11)-(18), with the
          corrected eq. (15) table. Exact only for a port near mid-shaft (DESIGN.md erratum).
        - ``"none"``: the small-angle model, chord ``= L``.
    straight_tolerance_rad : float, optional
        Turning angle (rad) at or below which the shaft is treated as straight and the rigid-shaft
        answer is returned. Default ``1e-9``; raise it to about 3x the tangent noise when fitting noisy
        tracker data near zero load (where ``a`` from eq. (9) is ill-conditioned).

    Notes
    -----
    Errors against the exact elastica of the 600 mm rod are tabulated in ``docs/flexion-model.md``.
    """

    def __init__(
        self,
        length: float,
        EI: float,
        *,
        length_correction: Literal["arclength", "cantilever", "none"] = "arclength",
        straight_tolerance_rad: float = 1e-9,
    ):
        self.length = check_positive(length, "length")
        self.EI = check_positive(EI, "EI")
        if length_correction not in _CORR_CODE:
            raise ValidationError(f"Expected length_correction in {LENGTH_CORRECTIONS}, got {length_correction!r}")
        self.length_correction = length_correction
        self.straight_tolerance_rad = check_positive(straight_tolerance_rad, "straight_tolerance_rad", allow_zero=True)
        self._corr = _CORR_CODE[length_correction]
        tab = cantilever_table()
        self._rho, self._drho, self._h, self._amax = tab.rho, tab.drho, tab.alpha_step, tab.alpha_max
        self._key = (self.length, self.EI, self._corr)

    def __repr__(self) -> str:
        return (
            f"FlexibleShaft(length={self.length!r}, EI={self.EI!r}, length_correction={self.length_correction!r}, "
            f"straight_tolerance_rad={self.straight_tolerance_rad!r})"
        )

    # ----------------------------------------------------------------------------------------- fit
    def fit(
        self,
        p_wrist,
        wrist_direction,
        tip_direction,
        *,
        p_tip=None,
        p_port=None,
        port_sigma_m=None,
        tangent_noise_rad=None,
    ) -> FlexState:
        """Fit the flexion model to one set of measurements (eq. (8)-(10), (19)-(20), (24)-(25), (27)).

        Parameters
        ----------
        p_wrist : array-like, shape (3,), m, world frame
            Measured wrist position ``p_w``.
        wrist_direction : array-like, shape (3,), unit, world frame
            Shaft tangent at the wrist, pointing along the shaft toward the tip.
        tip_direction : array-like, shape (3,), unit, world frame
            Shaft tangent at the tip, pointing out of the tip.
        p_tip : array-like, shape (3,), m, world frame, keyword-only
            Measured tip position: orients the model's x-axis (the chord) as in eq. (10).
        p_port : array-like, shape (3,), m, world frame, keyword-only
            Known port (fulcrum) position. Its distance ``D`` from the wrist fixes ``a`` through
            ``D^2 = x_p(a)^2 + y_m(a)^2`` (eq. (24)-(25) at the measured turning angle, Newton's method
            from ``a = D``); eq. (9) then gives the slopes from the chord and hence the chord direction.
            (Using the port's *direction* instead, eq. (22), leaves ``a`` ill-conditioned: an error in
            the port angle is amplified by ``3 L / (T0 - TL)``; see docs/flexion-model.md.)
        port_sigma_m, tangent_noise_rad : float, keyword-only
            Given together, with both ``p_tip`` and ``p_port``: the known port is a Gaussian prior on ``a``
            (mean ``|p_port - p_wrist|``, standard deviation ``port_sigma_m``, m) and the end slopes have
            noise ``tangent_noise_rad`` (rad, per component); ``a`` and the bending vector are the MAP
            estimate (mode ``"p_tip+port_prior"``; docs/flexion-model.md, "Port prior"). Defined for every
            valid sample: it tends to eq. (9) as the flexion grows and to the rigid rod as it vanishes.

        Notes
        -----
        Exactly one of ``p_tip`` and ``p_port`` must be given, or both with ``port_sigma_m`` and
        ``tangent_noise_rad``. The returned ``tip_position`` is the model's in every mode.

        Returns
        -------
        FlexState

        Raises
        ------
        ValidationError
            Wrong shape, non-finite input, a non-unit (or zero) direction, a tangent pointing away
            from the tip/port, a reference point at the wrist, both or neither of ``p_tip``/``p_port``,
            a fitted ``a`` outside ``(0, L)``, or (``"cantilever"``) a load beyond the eq. (15) table.
        """
        lam = 0.0
        if (port_sigma_m is None) != (tangent_noise_rad is None):
            raise ValidationError(
                f"Expected port_sigma_m and tangent_noise_rad together, got port_sigma_m={port_sigma_m!r}, "
                f"tangent_noise_rad={tangent_noise_rad!r}"
            )
        if port_sigma_m is not None:
            if p_tip is None or p_port is None:
                raise ValidationError("Expected both p_tip and p_port with port_sigma_m (the port prior), got one")
            sigma_a, sigma_t = port_sigma_m, tangent_noise_rad
            if not (
                type(sigma_a) is float
                and type(sigma_t) is float
                and 0.0 < sigma_a < math.inf
                and 0.0 < sigma_t < math.inf
            ):
                sigma_a = check_positive(port_sigma_m, "port_sigma_m")  # the slow path names a bad argument
                sigma_t = check_positive(tangent_noise_rad, "tangent_noise_rad")
            lam = (self.length * sigma_t / sigma_a) ** 2
            mode, ref, ref_name = 2, p_tip, "p_tip"
        elif (p_tip is None) == (p_port is None):
            given = "both" if p_tip is not None else "neither"
            raise ValidationError(
                f"Expected exactly one of p_tip and p_port, got {given} (both only with port_sigma_m, the port prior)"
            )
        else:
            mode, ref, ref_name = (0, p_tip, "p_tip") if p_tip is not None else (1, p_port, "p_port")
        pw = _vec3(p_wrist, "p_wrist")
        tw = _vec3(wrist_direction, "wrist_direction")
        tt = _vec3(tip_direction, "tip_direction")
        pr = _vec3(ref, ref_name)
        pp = _vec3(p_port, "p_port") if mode == 2 else pr
        status, raw = fit_kernel(
            mode,
            pw,
            tw,
            tt,
            pr,
            pp,
            lam,
            self.length,
            self.EI,
            self._corr,
            self.straight_tolerance_rad,
            self._rho,
            self._drho,
            self._h,
            self._amax,
        )
        if status:
            self._raise(status, raw, pw, tw, tt, pr if status != 15 else pp, ref_name if status != 15 else "p_port")
        raw.flags.writeable = False
        return FlexState(
            raw[0:3],
            raw[3:6],
            float(raw[_A]),
            float(raw[_F]),
            raw[6:15].reshape(3, 3),
            float(raw[_C]),
            raw[26:29],
            float(raw[_TH0]),
            float(raw[_THL]),
            float(raw[_Y]),
            float(raw[_BETA]),
            bool(raw[_STRAIGHT] != 0.0),
            bool(raw[_OBS] != 0.0),
            ("p_tip", "p_port", "p_tip+port_prior")[mode],
            float(raw[_WPRIOR]),
            raw,
            self._key,
        )

    def _raise(self, status, raw, pw, tw, tt, pr, ref_name):
        L = self.length
        if status == 15:
            raise ValidationError(f"Expected p_port to be finite, got {pr.tolist()}")
        if status == 10:
            raise ValidationError(
                f"Expected p_port on the shaft (distance from p_wrist in (0, {L:g}) m) for the port prior, got "
                f"{raw[_A]:.6g} m"
            )
        if 11 <= status <= 14:
            name, value = [("p_wrist", pw), ("wrist_direction", tw), ("tip_direction", tt), (ref_name, pr)][status - 11]
            raise ValidationError(f"Expected {name} to be finite, got {value.tolist()}")
        if status in (22, 23):
            name, value = ("wrist_direction", tw) if status == 22 else ("tip_direction", tt)
            raise ValidationError(
                f"Expected {name} to be a unit vector (norm 1 within 1e-06), got {value.tolist()} with norm "
                f"{raw[0]:.6g}"
            )
        if status == 3:
            raise ValidationError(
                f"Expected {ref_name} to differ from p_wrist, got distance {raw[0]:.3g} m ({pr.tolist()})"
            )
        if status in (7, 8):
            name = "wrist_direction" if status == 7 else "tip_direction"
            raise ValidationError(
                f"Expected {name} to point along the shaft toward the {'tip' if ref_name == 'p_tip' else 'port'} "
                f"(positive component along p_wrist -> {ref_name}), got component {raw[0]:.6g}"
            )
        if status == 4:
            raise ValidationError(
                f"Expected the fitted port distance a in (0, {L:g}) m, got a = {raw[_A]:.6g} m "
                f"(eq. (9) from wrist_direction={tw.tolist()}, tip_direction={tt.tolist()}, {ref_name}={pr.tolist()})"
            )
        if status == 5:
            raise ValidationError(
                f"Expected cantilever end slopes <= {PHI0_MAX_RAD} rad (eq. (15) table), got load parameter "
                f"alpha = {raw[_DELTA] * max(raw[_A], L - raw[_A]) / L:.6g} > {self._amax:.6g} at a = {raw[_A]:.6g} m"
            )
        if status == 9:
            raise ValidationError(
                "Expected wrist_direction and tip_direction to turn toward each other in a plane through p_wrist -> "
                f"{ref_name}, "
                f"got turning angle {raw[_DELTA]:.6g} rad (wrist_direction={tw.tolist()}, tip_direction={tt.tolist()})"
            )
        if status == 6:
            raise ValidationError(f"Expected the p_port fit to converge, got no convergence near a = {raw[_A]:.6g} m")
        raise ValidationError(f"flexion fit failed with status {status}")  # pragma: no cover

    # ----------------------------------------------------------------------------------------- jacobian
    def _check_state(self, state) -> None:
        if not isinstance(state, FlexState):
            raise ValidationError(
                f"Expected state to be a FlexState from FlexibleShaft.fit, got {type(state).__name__}"
            )
        if state._shaft_key != self._key:
            raise ValidationError(
                f"Expected a state fitted by this shaft (length, EI, correction = {self._key}), got one from "
                f"{state._shaft_key}"
            )
        if not state.port_observable:
            raise ValidationError(
                "Expected a state with an observable port, got a straight shaft fitted with p_tip "
                "(port_distance is NaN: the slopes cannot place the port); fit with p_port for the Jacobian"
            )

    def jacobian(self, state: FlexState) -> np.ndarray:
        """Flexed-instrument Jacobian ``J_i = d p_tip / d p_wrist`` (eq. (26)), world frame.

        Held fixed while the wrist moves: the port (fulcrum) position ``p_p`` in the world (as the
        paper states under eq. (22)), the port force ``F_p``, ``EI`` and ``L``. The shaft slides
        through the port, so ``a`` follows the wrist-to-port distance ``D`` through
        ``D^2 = x_p(a)^2 + y_m(a)^2`` with ``y_m(a) = F_p a^2 (L - a)^2 / (3 EI L)`` (eq. (25)), and the
        chord turns with the wrist-to-port line, eq. (22): ``phi = atan2(p_p - p_w) - atan(y_m(a) / x_p(a))``.
        The tip is ``p_w + c(a) (cos phi, sin phi)`` (eq. (21) with the corrected chord ``c``).

        In-plane block (model frame, at the fitted state where ``phi = 0``, port at ``(X, Y)``,
        ``D = |(X, Y)|``, ``u = (X, Y) / D``, ``g = dD/da = (X X' + Y Y') / D``,
        ``beta' = (X Y' - Y X') / D^2``, primes ``d/da`` at fixed ``F_p``)::

            dx_t/dw = e_x^T - c' u^T / g
            dy_t/dw = e_y^T + c ((Y, -X) / D^2 + beta' u^T / g)

        This replaces eq. (28)-(33) (eq. (32) mixes metres and a pure number). For a straight shaft
        (``F_p = 0``) it is ``diag(1, -(L - a) / a)``, the rigid Jacobian of eq. (4) (no division by
        zero: ``a > 0``). Out of the plane: ``-(L - a) / a`` (eq. (26), the ratio of the shaft lengths
        on either side of the port). ``J_world = R J_model R^T`` (eq. (26)-(27)).

        Parameters
        ----------
        state : FlexState
            From :meth:`fit` of this shaft.

        Returns
        -------
        ndarray, shape (3, 3)
        """
        if type(state) is not FlexState or state._shaft_key != self._key or not state.port_observable:
            self._check_state(state)
        ok, J = jacobian_kernel(
            state._raw, self.length, self.EI, self._corr, self._rho, self._drho, self._h, self._amax
        )
        if not ok:
            raise ValidationError(
                f"Expected cantilever end slopes <= {PHI0_MAX_RAD} rad (eq. (15) table) for the Jacobian, got port "
                "force "
                f"{state.port_force:.6g} N at a = {state.port_distance:.6g} m"
            )
        return J

    # ----------------------------------------------------------------------------------------- forward map
    def tip_from_wrist(self, state: FlexState, p_wrist) -> np.ndarray:
        """Model tip after moving the wrist to ``p_wrist``, port and ``F_p`` fixed (the map :meth:`jacobian`
        differentiates).

        In the bending plane the shaft slides through the fixed port: ``a'`` solves
        ``|p_p - p_w| = |(x_p(a'), y_m(a'))|`` at the state's ``F_p`` (eq. (24)-(25)), the chord makes the
        angle ``atan(y_m(a') / x_p(a'))`` with the wrist-to-port line (eq. (22)) and the tip lies at the
        corrected chord ``c(a')`` along it (eq. (21)). A wrist motion out of the plane turns the plane,
        with the shape, about the line through the port perpendicular to the chord, as described under
        eq. (26).

        The in-plane derivative of this map is exactly the in-plane block of :meth:`jacobian`. Out of the
        plane its derivative is ``-(c - x_p) / x_p`` (the chord-wise lever arms), which equals eq. (26)'s
        ``-(L - a) / a`` for ``length_correction="none"`` and differs from it at second order in the
        slopes otherwise (0.5 % at 20 mm deflection with the port at 0.3 L).

        Parameters
        ----------
        state : FlexState
        p_wrist : array-like, shape (3,), m, world frame

        Returns
        -------
        ndarray, shape (3,), m, world frame
        """
        self._check_state(state)
        pw = check_vector(p_wrist, "p_wrist")
        L, EI, F = self.length, self.EI, state.port_force
        R = state.R_world_model
        dx, dy, dz = R.T @ (pw - state.p_wrist)  # new wrist in the state's model frame
        raw = state._raw
        Xp, Yp = float(raw[_X]), float(raw[_Y])
        r = math.hypot(Xp - dx, dz)
        omega = math.atan2(dz, Xp - dx)  # rotation of the plane about the line (port, v_y)
        wx, wy = Xp - r, dy  # wrist in the rotated plane's coordinates
        Dn = math.hypot(Xp - wx, Yp - wy)
        if Dn < 1e-9 * L:
            raise ValidationError(f"Expected p_wrist away from the port, got distance {Dn:.3g} m")
        a = state.port_distance
        args = (self._corr, self._rho, self._drho, self._h, self._amax)
        for _ in range(60):
            X, Xa, Y, Ya, c, ca, ok = _shape_at_force(a, F, L, EI, *args)
            if not ok:
                raise ValidationError(f"Expected cantilever end slopes <= {PHI0_MAX_RAD} rad in tip_from_wrist")
            Dm = math.hypot(X, Y)
            step = (Dm - Dn) * Dm / (X * Xa + Y * Ya)
            a -= step
            if not (0.0 < a < L):
                raise ValidationError(f"Expected the port to stay on the shaft, got a = {a:.6g} m outside (0, {L:g}) m")
            if abs(step) <= 1e-15 * L:
                break
        X, _, Y, _, c, _, _ = _shape_at_force(a, F, L, EI, *args)
        phi = math.atan2(Yp - wy, Xp - wx) - math.atan2(Y, X)  # eq. (22)
        tx, ty = wx + c * math.cos(phi), wy + c * math.sin(phi)  # eq. (21)
        t_model = np.array([Xp + (tx - Xp) * math.cos(omega), ty, -(tx - Xp) * math.sin(omega)])
        return state.p_wrist + R @ t_model
