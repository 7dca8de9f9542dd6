"""The wall contact of one sweep: the hinge fit of its current against its position (pure).

Yi, *Home position tuning for endoscopic surgical robots*, 3.2 and 4.2.5: a sweep has reached a wall
where the motor current rises out of its free-motion band. Each sweep is fitted with the continuous
hinge of :func:`trocar.calibration.homing._sweep_hinge.fit_hinge` (direction-signed current against
direction-signed position), using the whole rise and up to ``free_span_deg`` of free motion before it.
The transient at the start of a sweep (the tendons unloading and reloading after a reversal, a current
that climbs to the free line) is found by a mirrored hinge and left out; one robust pass leaves out
samples more than 5 robust sigma off the fit. A sweep has reached a wall when the fitted rise exceeds
``max(min_rise_a, 3 sigma)`` and six times its own standard deviation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trocar.calibration.homing._sweep_hinge import HingeFit, fit_hinge
from trocar.calibration.homing._sweep_results import WallContact
from trocar.devices.dynamixel import CURRENT_A_PER_UNIT


@dataclass
class SweepFit:
    """The outcome of :func:`fit_sweep`: the contact (None unless ``status == "contact"``), the status of
    the sweep, the kind of outcome, the rise and the band it had to clear (A), the fit's covariance."""

    contact: WallContact | None
    status: str
    reason_kind: str  # "contact", "free", "few", "few-rise", "few-free"
    rise_a: float = 0.0
    band_a: float = 0.0
    cov: np.ndarray | None = None


def _drop_turning_point(u_all, y_all, e, min_rise_a):
    """Leave out up to three last samples whose current already fell (the reversal began at that tick)."""
    if u_all.size > 4:
        sig = float(np.median(np.abs(np.diff(y_all)))) / 0.954
        for _ in range(3):
            if u_all.size > 4 and y_all[-1] < y_all[-2] - max(min_rise_a, 6.0 * sig):
                u_all, y_all, e = u_all[:-1], y_all[:-1], e - 1
            else:
                break
    return u_all, y_all, e


def _free_start(u, y, p) -> int:
    """The first sample that reaches the band of a provisional free level (median over the middle half of
    the travel): the transient after a reversal (current climbing to the free line) is before it."""
    n = u.size
    sig = float(np.median(np.abs(np.diff(y)))) / 0.954
    mid = (u >= u[0] + 0.25 * (u[-1] - u[0])) & (u <= u[0] + 0.75 * (u[-1] - u[0]))
    level0 = float(np.median(y[mid])) if mid.sum() >= p["min_free_samples"] else float(np.median(y))
    reach = np.nonzero(y >= level0 - 3.0 * sig)[0]
    lo0 = int(reach[0]) if reach.size else 0
    if n - lo0 < p["min_sweep_samples"]:
        lo0 = 0
    return lo0


def _transient_end(u, y, fit: HingeFit, lo0: int, p) -> int:
    """The first sample after the transient at the start of the sweep (a mirrored hinge: the current
    dropping, seen backwards from the contact); ``lo0`` when there is no real transient."""
    n = u.size
    lo = lo0
    before = np.nonzero(u < fit.c)[0]
    if before.size >= 2 * p["min_free_samples"]:
        w, yw = -u[before][::-1], y[before][::-1]
        left = fit_hinge(w, yw, sign=-1, min_before=p["min_free_samples"], min_after=2, polish=False)
        if left is not None:
            c_left = -left.c
            drop = -left.s * (c_left - u[0])
            lo_t = int(np.searchsorted(u, c_left + p["transient_margin_deg"]))
            keeps = int(np.count_nonzero((u >= u[min(lo_t, n - 1)]) & (u < fit.c)))
            # a real transient: a significant drop, and free motion left between it and the contact
            if drop > max(p["min_rise_a"], 5.0 * left.sigma) and keeps >= 2 * p["min_free_samples"]:
                lo = max(lo0, lo_t)
    return lo


def _refit_near_contact(u, y, fit: HingeFit, lo: int, p) -> tuple[HingeFit, int]:
    """Refit over ``free_span_deg`` before the contact (twice, the second polished).

    Returns the fit and the first sample of its span.
    """
    for it in range(2):
        start = max(lo, int(np.searchsorted(u, fit.c - p["free_span_deg"])))
        f2 = fit_hinge(u[start:], y[start:], min_before=p["min_free_samples"], min_after=2, polish=it == 1)
        if f2 is None:
            break
        fit = f2
    start = max(lo, int(np.searchsorted(u, fit.c - p["free_span_deg"])))
    return fit, start


def _robust_refit(uu, yy, fit: HingeFit, p):
    """One robust pass: refit without the samples more than 5 robust sigma off the fit.

    Returns ``(fit, uu, yy)``, the samples those the fit used.
    """
    r = yy - fit.predict(uu)
    mad = float(np.median(np.abs(r - np.median(r)))) / 0.6745
    # (floor: the register resolution; a noise-free quantised log has a zero MAD and would lose most samples)
    keep = np.abs(r) <= 5.0 * max(mad, CURRENT_A_PER_UNIT)
    if not keep.all():
        f3 = fit_hinge(uu[keep], yy[keep], min_before=p["min_free_samples"], min_after=2)
        if f3 is not None:
            fit, uu, yy = f3, uu[keep], yy[keep]
    return fit, uu, yy


def _rise_and_band(fit: HingeFit, uu, yy, free, p) -> tuple[float, float]:
    """The fitted rise at the last sample and the band it must clear to be a wall.

    A wall is reached when the rise clears the free-motion band (3 sigma, at least ``min_rise_a``) and
    is determined to better than 1/6 of itself (a few noisy samples at the end of a free sweep are not).
    """
    sigma_free = float(np.sqrt(np.mean((yy[free] - fit.predict(uu[free])) ** 2))) if free.any() else fit.sigma
    rise = fit.s * (uu[-1] - fit.c)
    g_rise = np.array([0.0, 0.0, uu[-1] - fit.c, -fit.s])
    rise_sd = float(math.sqrt(max(g_rise @ fit.cov @ g_rise, 0.0)))
    band = max(p["min_rise_a"], 3.0 * max(sigma_free, fit.sigma), 6.0 * rise_sd)
    return rise, band


def _wall_contact(idx, d, speed, fit: HingeFit, n_used: int, gidx_used) -> WallContact:
    """The contact of sweep ``idx`` (direction ``d``) from its fit over ``n_used`` samples."""
    c = fit.c
    cov = fit.cov
    return WallContact(
        sweep=idx,
        direction=d,
        onset_deg=float(d * c),
        onset_sd_deg=fit.c_sd,
        contact_deg=float(d * c),
        baseline_level_a=fit.level_at(c),
        baseline_level_sd_a=fit.level_sd_at(c),
        baseline_slope_a_per_deg=fit.b,
        rise_slope_a_per_deg=fit.s + fit.b,
        rise_slope_sd_a_per_deg=float(math.sqrt(max(cov[1, 1] + cov[2, 2] + 2.0 * cov[1, 2], 0.0))),
        residual_a=float(math.sqrt(fit.sse / max(n_used, 1))),
        free_samples=int(fit.n_before),
        rise_samples=int(fit.n_after),
        speed_deg_s=speed,
        fit_start=int(gidx_used.min()),
        fit_end=int(gidx_used.max()),
        baseline_u0_deg=fit.u0,
    )


def _too_few(fit: HingeFit, uu, free, rise, band, p) -> SweepFit | None:
    """The rejection of a sweep whose rise or free motion has too few samples (None if neither)."""
    if fit.n_after < p["min_rise_samples"]:
        return SweepFit(
            None,
            f"rejected: {fit.n_after} samples in the contact rise (at least {p['min_rise_samples']} needed)",
            "few-rise",
            rise,
            band,
        )
    if fit.n_before < p["min_free_samples"] or (uu[free].max() - uu[0] if free.any() else 0.0) < p["min_free_deg"]:
        return SweepFit(
            None,
            f"rejected: {int(free.sum())} free-motion samples over "
            f"{(uu[free].max() - uu[0]) if free.any() else 0.0:.2f} deg before the contact (at least "
            f"{p['min_free_samples']} over {p['min_free_deg']} deg needed)",
            "few-free",
            rise,
            band,
        )
    return None


def fit_sweep(idx, s, e, d, speed, q, y_signed, p) -> SweepFit:
    """Fit sweep ``idx`` (samples ``s`` to ``e`` inclusive, direction ``d``) and judge its contact.

    Parameters
    ----------
    idx, s, e, d, speed
        The sweep's index, first and last sample, direction (+1, -1) and median speed (deg/s).
    q, y_signed : np.ndarray
        The log's unwrapped position (deg) and current signed toward + (A).
    p : dict
        ``min_sweep_samples``, ``min_free_samples``, ``min_rise_samples``, ``min_rise_a``,
        ``free_span_deg``, ``transient_margin_deg``, ``min_free_deg`` (as :func:`analyse_log` takes them).

    Returns
    -------
    SweepFit
    """
    u_all = d * q[s : e + 1]
    y_all = d * y_signed[s : e + 1]
    u_all, y_all, e = _drop_turning_point(u_all, y_all, e, p["min_rise_a"])
    order = np.argsort(u_all, kind="stable")
    u, y, gidx = u_all[order], y_all[order], np.arange(s, e + 1)[order]
    n = u.size
    if n < p["min_sweep_samples"]:
        return SweepFit(None, f"rejected: {n} samples (at least {p['min_sweep_samples']} needed)", "few")
    lo0 = _free_start(u, y, p)
    fit = fit_hinge(u[lo0:], y[lo0:], min_before=p["min_free_samples"], min_after=2, polish=False)
    if fit is None:
        return SweepFit(None, "free", "free")
    lo = _transient_end(u, y, fit, lo0, p)
    fit, start = _refit_near_contact(u, y, fit, lo, p)
    fit, uu, yy = _robust_refit(u[start:], y[start:], fit, p)
    free = uu <= fit.c
    rise, band = _rise_and_band(fit, uu, yy, free, p)
    if rise < band:
        return SweepFit(None, "free", "free", rise, band)
    rejected = _too_few(fit, uu, free, rise, band, p)
    if rejected is not None:
        return rejected
    return SweepFit(_wall_contact(idx, d, speed, fit, uu.size, gidx[start:]), "contact", "contact", rise, band, fit.cov)
