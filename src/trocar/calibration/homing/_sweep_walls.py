"""From the contacts of the sweeps to the walls and the home, with its uncertainty (pure).

Yi, *Home position tuning for endoscopic surgical robots*, 3.2 and 4.2.5: the home is the midpoint of
the two wall contacts, ``theta_home = (theta_1 + theta_2) / 2``.

- **Friction lag** (Yi 2.2.1, 4.2.4): in free sliding the motor leads the distal pulley by
  ``b_l + tau_f / k``; with ``tau_f = K_t (L - I0)`` and ``k = K_t s`` each onset is corrected by
  ``(L - I0) / s``, only where the data identify it (``I0`` given, both rise slopes determined to a
  third, both free levels above ``I0``); otherwise a rough estimate of the uncorrected asymmetry enters
  the uncertainty. The backlash ``b_l`` is common to both directions and cancels in the midpoint.
- **Walls**: per wall the inverse-variance mean of the corrected contacts, inflated by the Birge ratio
  when they scatter more than their uncertainties say; sweeps to one wall that spread more than the
  tolerance (and beyond their noise) are refused.
- **Home**: the midpoint of the walls; its variance is the walls' (the Cramer-Rao bound of the log for
  Gaussian current noise) plus the systematic terms of the lag correction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trocar.calibration.homing._errors import (
    InconsistentSweepsError,
    NoContactError,
    SingleWallError,
    TooFewSamplesError,
)
from trocar.calibration.homing._sweep_results import WallContact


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
