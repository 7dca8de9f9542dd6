"""Procedure-independent analysis of a recorded homing sweep log (pure).

Yi, *Home position tuning for endoscopic surgical robots*, 3.2 and 4.2.5: the home is the
midpoint of the two wall contacts, ``theta_home = (theta_1 + theta_2) / 2``. Where
:func:`trocar.calibration.homing.replay` re-runs trocar's own state machine (so it accepts only
the logs that procedure wrote), :func:`analyse_log` reads any log of sweeps between the two walls:

1. **Decode** raw registers (two's-complement Present Position in ticks of 360/4096 deg, Present
   Current in units of 3.36 mA, both unsigned as logged) or degrees and amperes; unwrap the
   position (single-turn registers wrap at 4096 ticks); refuse timestamps that do not increase
   and position steps larger than the fastest motion allows.
2. **Segment** the log into sweeps from the motion itself: the velocity over a centred time
   window, rests where it is below ``rest_speed_deg_s``, a sweep per run of one sign (reversals),
   extended to the sample where the motor stopped advancing (so a stall against a wall is cut
   off). Where a goal position is logged, a sweep also ends at the first sample whose goal lies
   behind the motor (the reversal was commanded).
3. **Fit each sweep** with a continuous two-segment (hinge) model of the direction-signed current
   ``y`` against the direction-signed position ``u``::

       y = a + b (u - u0) + s max(0, u - c)                 (free line + contact rise)

   by least squares, profiled exactly over the break ``c`` (suffix sums: every break between
   samples, then a fine grid around the best), using the whole rise. ``a + b (u - u0)`` is the
   free-motion current (level and slope along position: the capstan friction varies along the
   sweep), ``s`` the rise slope, ``c`` the contact onset. The transient at the start of a sweep
   (the tendons unloading and reloading after a reversal, a current that climbs to the free line)
   is found by a mirrored hinge and left out. The onset's standard deviation is the analytic
   (Gauss-Newton) covariance ``sigma^2 (J^T J)^-1`` of the continuous hinge, which is
   asymptotically normal (Feder 1975, *Ann. Statist.* 3, 49-83), with ``sigma^2`` from the
   residuals, inflated by ``(1 + rho) / (1 - rho)`` for a positive lag-1 autocorrelation ``rho``.
   A sweep has reached a wall when the fitted rise exceeds ``max(min_rise_a, 3 sigma)`` and six times
   its own standard deviation.
4. **Correct the friction lag** where the data identify it: in free sliding the motor leads the
   distal pulley by ``b_l + tau_f / k`` (Yi 2.2.1; backlash ``b_l`` plus the sheath friction over
   the tendon stiffness). With ``tau_f = K_t (L - I0)`` (Yi 4.2.4) and ``k = K_t s``, the onset
   is corrected by ``(L - I0) / s`` per direction (pooled over the sweeps to that wall). It is
   applied only when the no-load current ``I0`` is given, both directions' rise slopes are
   determined to a third (3 sd) and both free levels exceed ``I0``; otherwise the result says why
   not, and a rough estimate of the uncorrected asymmetry enters the uncertainty. The
   backlash ``b_l`` is common to both directions and cancels in the midpoint, so it is not
   corrected (a log does not identify it).
5. **Combine**: per wall, the inverse-variance mean of the corrected contacts (inflated by the
   Birge ratio when they scatter more than their uncertainties say); sweeps to one wall that
   spread more than ``spread_tolerance_deg`` are refused. The home is the midpoint of the walls;
   its standard uncertainty combines the walls' with the lag-correction terms, and the expanded
   uncertainty is ``coverage_factor`` times it.
6. **Say whether the log identifies the home** to ``target_accuracy_deg``: the noise part of the
   home's variance is the Cramer-Rao bound of this log (Gaussian noise: Fisher information
   ``J^T J / sigma^2``), so a log whose expanded uncertainty exceeds the target cannot promise it
   with any estimator; ``identified`` is False then and ``identified_note`` names the dominant term
   (mostly a contact rise extrapolated back over a long friction lag, with a noisy rise).

One concept, the analysis of a log, in three modules by step: reading the log (``_log_reading``: steps 1-2),
one sweep's contact (``_sweep_fit``: step 3) and, here, the lag correction, the walls, the home and its uncertainty
(steps 4-6) with the entry point :func:`analyse_log` and its result :class:`LogAnalysis`;
:mod:`trocar.calibration.homing` exports ``analyse_log``, ``HingeFit``, ``fit_hinge``, the result types and
``UNITS``. Everything is pure: no clock, no I/O, no randomness.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from trocar._contract import freeze_array
from trocar.calibration.homing._errors import (
    InconsistentSweepsError,
    NoContactError,
    SingleWallError,
    TooFewSamplesError,
)
from trocar.calibration.homing._log_reading import MAX_SPEED_DEG_S, UNITS, SweepSegment, decode_log, find_sweeps
from trocar.calibration.homing._sweep_fit import WallContact, fit_sweep
from trocar.errors import ValidationError


def _wmean(x, sd):
    """Inverse-variance mean and its standard error, inflated by the Birge ratio when it exceeds 1."""
    x, sd = np.asarray(x, float), np.maximum(np.asarray(sd, float), 1e-12)
    w = 1.0 / sd**2
    m = float((w * x).sum() / w.sum())
    se = float(1.0 / math.sqrt(w.sum()))
    if x.size > 1:
        birge = float((w * (x - m) ** 2).sum() / (x.size - 1))
        se *= math.sqrt(max(1.0, birge))
    return m, se


def _wall_name(d: int) -> str:
    return "+" if d > 0 else "-"


def _refuse_missing_wall(d, fits, sweeps, q) -> None:
    """Raise the error that says why no sweep toward ``d`` gave a contact."""
    name = _wall_name(d)
    mine = [(k, f) for k, dd, f in fits if dd == d]
    if not mine:
        other = "-" if d > 0 else "+"
        raise SingleWallError(
            f"only one wall reached: the log has no sweep toward {name} ({len(sweeps)} sweep(s), all toward {other}, "
            f"from {q.min():.2f} to {q.max():.2f} deg)"
        )
    few = [(k, f) for k, f in mine if f.reason_kind.startswith("few")]
    if few:
        k, f = few[0]
        raise TooFewSamplesError(
            f"no usable contact toward {name}: sweep {k} has {f.status.removeprefix('rejected: ')}"
            + (f" (and {len(few) - 1} more sweep(s) like it)" if len(few) > 1 else "")
        )
    k_best, f_best = max(mine, key=lambda kf: kf[1].rise_a)
    ends = ", ".join(f"{q[sweeps[k].end]:.2f}" for k, _ in mine[:4])
    raise NoContactError(
        f"no contact toward {name}: in sweep(s) {', '.join(str(k) for k, _ in mine[:6])} (ending at {ends} deg) the "
        f"current never rose above the free-motion band (largest rise {f_best.rise_a:.3f} A in sweep {k_best}, "
        f"band {f_best.band_a:.3f} A)"
    )


def contacts_by_wall(fits, sweeps, q):
    """The contacts toward each wall (``{1: [...], -1: [...]}``) and each contact's fit covariance by sweep.

    ``fits`` are ``(sweep index, direction, SweepFit)``; ``sweeps`` the :class:`SweepSegment` s; ``q`` the
    unwrapped position (deg). Raises SingleWallError, TooFewSamplesError or NoContactError (whichever
    says why) for a wall no sweep reached.
    """
    contacts: dict[int, list[WallContact]] = {1: [], -1: []}
    cov_of = {}
    for k, d, f in fits:
        if f.contact is not None:
            contacts[d].append(f.contact)
            cov_of[k] = f.cov
    for d in (1, -1):
        if not contacts[d]:
            _refuse_missing_wall(d, fits, sweeps, q)
    return contacts, cov_of


@dataclass(frozen=True)
class LagCorrection:
    """The friction-lag correction ``(L - I0) / s``: the pooled ``(L, S, S_sd)`` per direction, whether it
    is applied, the mean lag per direction (deg; zeros when not applied), the result's ``lag_deg`` and
    ``lag_note``, and the variance of the uncorrected asymmetry (deg^2; 0 when corrected)."""

    pooled: dict
    corrected: bool
    lag: dict
    lag_deg: tuple[float, float] | None
    note: str
    uncorrected_var: float


def _lag_refusals(pooled, no_load_current_a) -> list[str]:
    """Why the data do not identify the lag correction (empty when they do)."""
    reasons = []
    if no_load_current_a is None:
        reasons.append("no no-load current given")
    else:
        for d in (1, -1):
            L, S, Ssd = pooled[d]
            nm = _wall_name(d)
            if not (S > 0 and Ssd / S < 1.0 / 3.0):
                reasons.append(f"rise slope toward {nm} not determined ({S:.4f} +- {Ssd:.4f} A/deg)")
            if L <= no_load_current_a:
                reasons.append(f"free level toward {nm} {L:.3f} A not above I0 = {no_load_current_a} A")
    return reasons


def _uncorrected_asymmetry(pooled, no_load_current_a, lag_note):
    """Without the correction the midpoint is off by ``(lag+ - lag-) / 2``; where a rough estimate exists
    it enters the uncertainty as a systematic term (its value and its own uncertainty).

    Returns the variance (deg^2) and the lag note with a clause saying so.
    """
    if no_load_current_a is not None and all(pooled[d][1] > 0 for d in (1, -1)):
        half = 0.5 * (
            (pooled[1][0] - no_load_current_a) / pooled[1][1] - (pooled[-1][0] - no_load_current_a) / pooled[-1][1]
        )
        half_sd = 0.5 * math.hypot(
            *((pooled[d][0] - no_load_current_a) * pooled[d][2] / pooled[d][1] ** 2 for d in (1, -1))
        )
        note = (
            lag_note + f"; the uncorrected lag asymmetry, about {half:+.2f} +- {half_sd:.2f} deg, is in the uncertainty"
        )
        return half**2 + half_sd**2, note
    return 0.0, lag_note + "; the uncertainty does not include the lag asymmetry"


def lag_correction(contacts, no_load_current_a) -> LagCorrection:
    """Pool the free levels and rise slopes per direction and decide the lag correction (Yi 2.2.1, 4.2.4)."""
    pooled = {}
    for d in (1, -1):
        cs = contacts[d]
        L, _ = _wmean([c.baseline_level_a for c in cs], [c.baseline_level_sd_a for c in cs])
        S, Ssd = _wmean([c.rise_slope_a_per_deg for c in cs], [c.rise_slope_sd_a_per_deg for c in cs])
        pooled[d] = (L, S, Ssd)
    reasons = _lag_refusals(pooled, no_load_current_a)
    corrected = not reasons
    lag = {1: 0.0, -1: 0.0}
    if corrected:
        for d in (1, -1):
            L, S, _ = pooled[d]
            lag[d] = (L - no_load_current_a) / S
        lag_note = (
            f"lag (L - I0)/s corrected per sweep with I0 = {no_load_current_a} A: mean "
            f"{lag[1]:.3f} deg toward +, {lag[-1]:.3f} deg toward -; backlash cancels in the midpoint"
        )
        return LagCorrection(pooled, True, lag, (lag[1], lag[-1]), lag_note, 0.0)
    uncorrected_var, lag_note = _uncorrected_asymmetry(
        pooled, no_load_current_a, "no lag correction: " + "; ".join(reasons)
    )
    return LagCorrection(pooled, False, lag, None, lag_note, uncorrected_var)


def _corrected_contact(c: WallContact, d: int, cov: np.ndarray, no_load_current_a: float) -> tuple[WallContact, float]:
    """The contact moved back by its own lag ``(L - I0) / S``, and its standard deviation.

    ``x = c - (L - I0) / S`` in u (sweep) coordinates: where the contact rise, extended back, meets I0.
    ``L = a + b (c - u0)``; ``S = s + b``, the total slope after the onset (the pulley has stopped, so
    the friction no longer varies with position). The gradient is over the hinge's ``(a, b, s, c)``.
    """
    L, S_ = c.baseline_level_a, c.rise_slope_a_per_deg
    dL = L - no_load_current_a
    cu = d * c.onset_deg
    x = cu - dL / S_
    g = np.array(
        [
            -1.0 / S_,
            -(cu - c.baseline_u0_deg) / S_ + dL / S_**2,
            dL / S_**2,
            1.0 - c.baseline_slope_a_per_deg / S_,
        ]
    )
    sd_x = float(math.sqrt(max(g @ cov @ g, 0.0)))
    return WallContact(**{**c.__dict__, "contact_deg": float(d * x)}), sd_x


def _refuse_inconsistent(d, x, sds, cs, spread, spread_tolerance_deg) -> None:
    """Refuse a wall whose contacts spread over the tolerance *and* beyond the noise (two more than 4 sd apart)."""
    z = max((abs(x[i] - x[j]) / math.hypot(sds[i], sds[j]) for i in range(len(x)) for j in range(i)), default=0.0)
    if spread > spread_tolerance_deg and z > 4.0:
        nm = _wall_name(d)
        raise InconsistentSweepsError(
            f"sweeps toward {nm} disagree by {spread:.2f} deg (tolerance {spread_tolerance_deg} deg): contacts "
            + ", ".join(f"{v:.2f}" for v in x)
            + " deg in sweeps "
            + ", ".join(str(c.sweep) for c in cs)
            + f" ({z:.1f} standard deviations apart)"
        )


def combine_walls(contacts, cov_of, lag: LagCorrection, no_load_current_a, spread_tolerance_deg):
    """Per wall the inverse-variance mean of its (corrected) contacts.

    Returns ``(final, walls, walls_sd, spreads)``: all contacts in sweep order, and per direction the
    wall (deg), its standard uncertainty and the contacts' spread. Raises InconsistentSweepsError.
    """
    final: list[WallContact] = []
    walls, walls_sd, spreads = {}, {}, {}
    for d in (1, -1):
        cs, sds = [], []
        for c in contacts[d]:
            if lag.corrected:
                cc, sd_x = _corrected_contact(c, d, cov_of[(c.sweep)], no_load_current_a)
                cs.append(cc)
                sds.append(sd_x)
            else:
                cs.append(c)
                sds.append(c.onset_sd_deg)
        x = [c.contact_deg for c in cs]
        spread = float(max(x) - min(x))
        _refuse_inconsistent(d, x, sds, cs, spread, spread_tolerance_deg)
        m, se = _wmean(x, sds)
        walls[d], walls_sd[d], spreads[d] = m, se, spread
        final.extend(cs)
    final.sort(key=lambda c: c.sweep)
    return final, walls, walls_sd, spreads


@dataclass(frozen=True)
class HomeUncertainty:
    """The home's variance split: noise (the walls', the Cramer-Rao bound) and systematic (deg^2), the
    standard uncertainty, its noise part and the expanded uncertainty (deg)."""

    var_noise: float
    var_sys: float
    sd: float
    sd_noise: float
    expanded: float


def home_uncertainty(walls_sd, lag: LagCorrection, wall_compliance_ratio, no_load_current_sd_a, coverage_factor):
    """The home's uncertainty: the walls' noise plus the lag correction's systematic terms.

    Where the lag is corrected, the wall compliance (``k / k_wall`` up to ``wall_compliance_ratio``,
    uniform: over sqrt(3)) and the uncertainty of ``I0`` enter; where it is not, the uncorrected
    asymmetry's estimate.
    """
    var_noise = 0.25 * (walls_sd[1] ** 2 + walls_sd[-1] ** 2)
    var_sys = lag.uncorrected_var
    if lag.corrected:
        var_sys += (0.5 * abs(lag.lag[1] - lag.lag[-1]) * wall_compliance_ratio / math.sqrt(3.0)) ** 2
        var_sys += (0.5 * (1.0 / lag.pooled[1][1] - 1.0 / lag.pooled[-1][1]) * no_load_current_sd_a) ** 2
    sd = math.sqrt(var_noise + var_sys)
    return HomeUncertainty(var_noise, var_sys, sd, math.sqrt(var_noise), coverage_factor * sd)


def identified_note(identified, u: HomeUncertainty, walls_sd, lag: LagCorrection, coverage_factor, target_accuracy_deg):
    """Say whether the log determines the home to the target, and if not, the dominant term."""
    unc = u.expanded
    if identified:
        return (
            f"the log determines the home to {target_accuracy_deg:g} deg (expanded uncertainty "
            f"{unc:.3f} deg, k = {coverage_factor:g})"
        )
    # which wall, and how much of its contact's uncertainty is the lag extrapolation back to I0
    worst = max((1, -1), key=lambda d: walls_sd[d])
    parts = [
        f"the current noise alone (Cramer-Rao bound) allows +-{coverage_factor * u.sd_noise:.3f} deg "
        f"(k = {coverage_factor:g}), most of it from the wall toward {'+' if worst > 0 else '-'} (contact sd "
        f"{walls_sd[worst]:.3f} deg)"
    ]
    if lag.corrected:
        parts.append(f"its lag correction extrapolates the contact rise {abs(lag.lag[worst]):.1f} deg back to I0")
    if u.var_sys > 0:
        parts.append(
            f"systematic terms (wall compliance, I0, uncorrected lag) +-{coverage_factor * math.sqrt(u.var_sys):.3f} "
            "deg"
        )
    return (
        f"the log does not determine the home to {target_accuracy_deg:g} deg: expanded uncertainty "
        f"{unc:.3f} deg; " + "; ".join(parts)
    )


def pair_homes(final) -> list[float]:
    """The home of each contact with the next contact on the other wall (contacts in sweep order)."""
    out = []
    for a, b in zip(final[:-1], final[1:]):
        if a.direction != b.direction:
            out.append(0.5 * (a.contact_deg + b.contact_deg))
    return out


@dataclass(frozen=True, eq=False)
class LogAnalysis:
    """Result of :func:`analyse_log` (degrees and amperes).

    ``home_sd_deg`` is the standard uncertainty of the home, ``home_uncertainty_deg`` the expanded
    uncertainty ``coverage_factor * home_sd_deg``. ``walls_deg`` = (toward +, toward -).
    ``lag_deg`` is the lag correction per direction (None when not applied; ``lag_note`` says why).
    ``home_sd_noise_deg`` is the part of ``home_sd_deg`` due to the current noise alone: the Cramer-Rao
    bound of the home for this log, evaluated at the fit (see :func:`analyse_log`). ``identified`` says
    whether the log determines the home to ``target_accuracy_deg`` (``home_uncertainty_deg`` at most
    that); ``identified_note`` says why not.
    ``time_s``, ``position_deg`` (unwrapped) and ``current_a`` are the decoded log.
    """

    home_deg: float
    home_sd_deg: float
    home_uncertainty_deg: float
    coverage_factor: float
    walls_deg: tuple[float, float]
    walls_sd_deg: tuple[float, float]
    contacts: tuple[WallContact, ...]
    sweeps: tuple[SweepSegment, ...]
    pair_homes_deg: tuple[float, ...]
    wall_spread_deg: tuple[float, float]
    lag_deg: tuple[float, float] | None
    lag_note: str
    current_sign: int
    home_sd_noise_deg: float
    target_accuracy_deg: float
    identified: bool
    identified_note: str
    time_s: np.ndarray
    position_deg: np.ndarray
    current_a: np.ndarray

    def table(self) -> list[dict[str, Any]]:
        """One row per contact: the per-wall diagnostics."""
        return [
            {
                "sweep": c.sweep,
                "wall": "+" if c.direction > 0 else "-",
                "onset_deg": c.onset_deg,
                "onset_sd_deg": c.onset_sd_deg,
                "contact_deg": c.contact_deg,
                "baseline_a": c.baseline_level_a,
                "baseline_slope_a_per_deg": c.baseline_slope_a_per_deg,
                "rise_slope_a_per_deg": c.rise_slope_a_per_deg,
                "residual_a": c.residual_a,
                "free_samples": c.free_samples,
                "rise_samples": c.rise_samples,
                "speed_deg_s": c.speed_deg_s,
            }
            for c in self.contacts
        ]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no sample arrays)."""
        return {
            "home_deg": self.home_deg,
            "home_sd_deg": self.home_sd_deg,
            "home_uncertainty_deg": self.home_uncertainty_deg,
            "coverage_factor": self.coverage_factor,
            "walls_deg": list(self.walls_deg),
            "walls_sd_deg": list(self.walls_sd_deg),
            "pair_homes_deg": list(self.pair_homes_deg),
            "wall_spread_deg": list(self.wall_spread_deg),
            "lag_deg": None if self.lag_deg is None else list(self.lag_deg),
            "lag_note": self.lag_note,
            "current_sign": self.current_sign,
            "home_sd_noise_deg": self.home_sd_noise_deg,
            "target_accuracy_deg": self.target_accuracy_deg,
            "identified": self.identified,
            "identified_note": self.identified_note,
            "contacts": self.table(),
            "sweeps": [
                {
                    "index": s.index,
                    "direction": s.direction,
                    "start": s.start,
                    "end": s.end,
                    "speed_deg_s": s.speed_deg_s,
                    "travel_deg": s.travel_deg,
                    "status": s.status,
                }
                for s in self.sweeps
            ],
        }


def _check_arguments(a: dict) -> None:
    """Validate :func:`analyse_log`'s keyword arguments (``a``: name to value); the first bad one raises."""
    if a["units"] not in UNITS:
        raise ValidationError(f"Expected units in {UNITS}, got {a['units']!r}")
    if a["current_sign"] not in (None, 1, -1):
        raise ValidationError(f"Expected current_sign +1, -1 or None, got {a['current_sign']!r}")
    for name in (
        "spread_tolerance_deg",
        "coverage_factor",
        "target_accuracy_deg",
        "rest_speed_deg_s",
        "max_speed_deg_s",
        "min_travel_deg",
        "min_rise_a",
        "free_span_deg",
        "min_free_deg",
    ):
        v = a[name]
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValidationError(f"Expected {name} > 0 and finite, got {v!r}")
    for name in ("no_load_current_sd_a", "transient_margin_deg", "wall_compliance_ratio"):
        v = a[name]
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise ValidationError(f"Expected {name} >= 0 and finite, got {v!r}")
    i0 = a["no_load_current_a"]
    if i0 is not None and not (math.isfinite(i0) and 0 <= i0 < 2.0):
        raise ValidationError(f"Expected no_load_current_a in [0, 2.0) A or None, got {i0!r}")
    for name, low in (("min_sweep_samples", 8), ("min_free_samples", 3), ("min_rise_samples", 2)):
        v = a[name]
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            raise ValidationError(f"Expected {name} an integer >= {low}, got {v!r}")


def _found_current_sign(segs, i_a) -> int:
    """The sign of the current that drives toward +: the sign of the median over the sweeps of the
    median of current times direction."""
    prod = []
    for s, e, d, _ in segs:
        prod.append(np.median(d * i_a[s : e + 1]))
    return 1 if float(np.median(prod)) >= 0 else -1


def _fit_sweeps(segs, q, y, settings):
    """Fit every sweep: ``[(index, direction, SweepFit)]`` and the :class:`SweepSegment` s."""
    fits = []
    sweeps = []
    for k, (s, e, d, speed) in enumerate(segs):
        f = fit_sweep(k, s, e, d, speed, q, y, settings)
        fits.append((k, d, f))
        sweeps.append(SweepSegment(k, d, int(s), int(e), speed, float(d * (q[e] - q[s])), f.status))
    return fits, sweeps


def analyse_log(
    samples,
    *,
    units: str = "si",
    sample_period_s: float | None = None,
    current_sign: int | None = None,
    no_load_current_a: float | None = 0.4,
    no_load_current_sd_a: float = 0.0,
    spread_tolerance_deg: float = 1.0,
    coverage_factor: float = 3.0,
    rest_speed_deg_s: float = 2.0,
    max_speed_deg_s: float = MAX_SPEED_DEG_S,
    min_travel_deg: float = 2.0,
    min_sweep_samples: int = 12,
    min_free_samples: int = 8,
    min_free_deg: float = 1.0,
    min_rise_samples: int = 3,
    min_rise_a: float = 0.1,
    free_span_deg: float = 20.0,
    transient_margin_deg: float = 1.0,
    wall_compliance_ratio: float = 0.1,
    target_accuracy_deg: float = 0.3,
) -> LogAnalysis:
    """Find the home from any recorded log of sweeps between the two walls.

    Parameters
    ----------
    samples : sequence of HomingSample, mapping of columns, or array-like
        ``HomingSample`` objects (s, rad, A; ``units`` is ignored); or a mapping with ``position``
        (or ``present_position``), ``current`` (or ``present_current``) and optionally ``time_s``
        and ``goal_position``; or an array of shape (n, 2) ``(position, current)``, (n, 3)
        ``(time_s, position, current)`` or (n, 4) with ``goal_position`` last.
    units : {"raw", "si"}
        ``"raw"``: positions and goals in register ticks (32-bit, two's complement, 4096 per turn,
        single-turn wraps unwrapped), currents in register units of 3.36 mA (16-bit two's
        complement); ``"si"``: degrees and amperes.
    sample_period_s : float, optional
        Sample period when the samples carry no time (required then; ignored otherwise).
    current_sign : {+1, -1}, optional
        Sign of the current that drives the motor toward + positions (+1 on the MX-106). Default:
        found from the data (the sign of current times velocity in motion).
    no_load_current_a : float or None
        The motor's no-load current ``I0`` for the lag correction (Yi 4.2.4: 0.4 A); None: no
        lag correction.
    no_load_current_sd_a : float
        Standard uncertainty of ``I0`` (propagated into the home's uncertainty).
    spread_tolerance_deg : float
        Largest allowed spread of the contacts on one wall.
    coverage_factor : float
        ``home_uncertainty_deg = coverage_factor * home_sd_deg``.
    wall_compliance_ratio : float
        Upper bound assumed for ``k / k_wall``: the rise slope measures the tendon and wall in
        series, so the lag ``(L - I0) / s`` is overestimated by up to this fraction; the
        difference of the two walls' lags times this ratio over sqrt(3) enters the uncertainty.
    target_accuracy_deg : float
        The accuracy the log is asked to determine the home to (default 0.3 deg). The result
        is ``identified`` when ``home_uncertainty_deg <= target_accuracy_deg``. The noise part of the
        variance, ``sum_walls (1/4) g^T sigma^2 (J^T J)^-1 g`` (``g`` the gradient of the corrected
        contact over the hinge parameters), is the Cramer-Rao bound for Gaussian current noise (the
        Fisher information of ``y = f(theta) + e`` is ``J^T J / sigma^2``), so where
        ``coverage_factor * home_sd_noise_deg`` exceeds the target no estimator that uses this log alone
        can promise it either.

    Other Parameters
    ----------------
    rest_speed_deg_s, max_speed_deg_s, min_travel_deg : float
        The segmentation (``max_speed_deg_s`` is also the position-jump check).
    min_sweep_samples, min_free_samples, min_rise_samples : int
        The sample counts required of a sweep, of its free motion and of its rise.
    min_free_deg, min_rise_a, free_span_deg, transient_margin_deg : float
        The extent required of the free motion and of the rise, and the spans used to fit them.

    Returns
    -------
    LogAnalysis

    Raises
    ------
    ValidationError
        Bad arguments (shapes, units, missing time without ``sample_period_s``).
    TimestampError, PositionJumpError, TooFewSamplesError, ContactBeforeMovementError,
    NoContactError, SingleWallError, InconsistentSweepsError
        The log cannot give a home (each message says which sweep, direction and position).
    """
    settings = {
        "units": units,
        "current_sign": current_sign,
        "no_load_current_a": no_load_current_a,
        "no_load_current_sd_a": no_load_current_sd_a,
        "spread_tolerance_deg": spread_tolerance_deg,
        "coverage_factor": coverage_factor,
        "rest_speed_deg_s": rest_speed_deg_s,
        "max_speed_deg_s": max_speed_deg_s,
        "min_travel_deg": min_travel_deg,
        "min_sweep_samples": min_sweep_samples,
        "min_free_samples": min_free_samples,
        "min_free_deg": min_free_deg,
        "min_rise_samples": min_rise_samples,
        "min_rise_a": min_rise_a,
        "free_span_deg": free_span_deg,
        "transient_margin_deg": transient_margin_deg,
        "wall_compliance_ratio": wall_compliance_ratio,
        "target_accuracy_deg": target_accuracy_deg,
    }
    _check_arguments(settings)
    # 1-2. decode and segment
    log = decode_log(samples, units, sample_period_s, max_speed_deg_s, min_sweep_samples)
    q, i_a = log.position_deg, log.current_a
    segs = find_sweeps(log, rest_speed_deg_s, min_travel_deg, min_rise_a)
    if current_sign is None:
        current_sign = _found_current_sign(segs, i_a)
    # 3. fit each sweep; the contacts toward each wall
    fits, sweeps = _fit_sweeps(segs, q, current_sign * i_a, settings)
    contacts, cov_of = contacts_by_wall(fits, sweeps, q)
    # 4-5. the lag correction, the walls, the home
    lag = lag_correction(contacts, no_load_current_a)
    final, walls, walls_sd, spreads = combine_walls(contacts, cov_of, lag, no_load_current_a, spread_tolerance_deg)
    home = 0.5 * (walls[1] + walls[-1])
    unc = home_uncertainty(walls_sd, lag, wall_compliance_ratio, no_load_current_sd_a, coverage_factor)
    # 6. does the log identify the home to the target?
    identified = unc.expanded <= target_accuracy_deg
    return LogAnalysis(
        home_deg=float(home),
        home_sd_deg=unc.sd,
        home_uncertainty_deg=unc.expanded,
        coverage_factor=float(coverage_factor),
        walls_deg=(walls[1], walls[-1]),
        walls_sd_deg=(walls_sd[1], walls_sd[-1]),
        contacts=tuple(final),
        sweeps=tuple(sweeps),
        pair_homes_deg=tuple(pair_homes(final)),
        wall_spread_deg=(spreads[1], spreads[-1]),
        lag_deg=lag.lag_deg,
        lag_note=lag.note,
        current_sign=int(current_sign),
        home_sd_noise_deg=unc.sd_noise,
        target_accuracy_deg=float(target_accuracy_deg),
        identified=bool(identified),
        identified_note=identified_note(identified, unc, walls_sd, lag, coverage_factor, target_accuracy_deg),
        time_s=freeze_array(np.array(log.time_s, dtype=float), copy=False),
        position_deg=freeze_array(np.array(q, dtype=float), copy=False),
        current_a=freeze_array(np.array(i_a, dtype=float), copy=False),
    )
