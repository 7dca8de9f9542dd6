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

This module holds the public entry point; the steps live beside it, one concept each: decoding
(``_sweep_decode``), segmentation (``_sweep_segments``), the hinge model (``_sweep_hinge``), one
sweep's contact (``_sweep_contact``), the lag correction, walls and home (``_sweep_walls``) and the
result types (``_sweep_results``); :mod:`trocar.calibration.homing` exports ``analyse_log``, ``HingeFit``,
``fit_hinge``, the result types and ``UNITS``. Everything is pure: no clock, no I/O, no randomness.
"""

from __future__ import annotations

import math

import numpy as np

from trocar.calibration.homing._sweep_contact import fit_sweep
from trocar.calibration.homing._sweep_decode import MAX_SPEED_DEG_S, UNITS, decode_log
from trocar.calibration.homing._sweep_results import LogAnalysis, SweepSegment
from trocar.calibration.homing._sweep_segments import find_sweeps
from trocar.calibration.homing._sweep_walls import (
    combine_walls,
    contacts_by_wall,
    home_uncertainty,
    identified_note,
    lag_correction,
    pair_homes,
)
from trocar.errors import ValidationError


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


def _read_only(x) -> np.ndarray:
    """A read-only float copy (the result is frozen)."""
    a = np.array(x, dtype=float)
    a.flags.writeable = False
    return a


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
        time_s=_read_only(log.time_s),
        position_deg=_read_only(q),
        current_a=_read_only(i_a),
    )
