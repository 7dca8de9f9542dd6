"""The wall contact of one sweep (:class:`WallContact`): the continuous two-segment (hinge) fit of its current
against its position (pure) -- step 3 of :func:`~trocar.calibration.homing.analyse_log`.

Yi, *Home position tuning for endoscopic surgical robots*, 3.2 and 4.2.5 find a wall contact as the
point where the motor current leaves its free-motion level. The model of the direction-signed current
``y`` against the direction-signed position ``u`` is::

    y = a + b (u - u0) + s max(0, u - c)                 (free line + contact rise)

fitted by least squares (:func:`fit_hinge`), profiled exactly over the break ``c`` (suffix sums: every break
between samples, then a fine grid around the best, then nested grids). The onset's standard deviation is the
analytic (Gauss-Newton) covariance ``sigma^2 (J^T J)^-1`` of the continuous hinge, which is
asymptotically normal (Feder 1975, *Ann. Statist.* 3, 49-83), with ``sigma^2`` from the residuals,
inflated by ``(1 + rho) / (1 - rho)`` for a positive lag-1 autocorrelation ``rho``.

A sweep is fitted (:func:`fit_sweep`) with the hinge of its direction-signed current against its direction-signed
position, using the whole rise and up to ``free_span_deg`` of free motion before it. The transient at the start of
a sweep (the tendons unloading and reloading after a reversal, a current that climbs to the free line) is found by
a mirrored hinge and left out; one robust pass leaves out samples more than 5 robust sigma off the fit. A sweep
has reached a wall when the fitted rise exceeds ``max(min_rise_a, 3 sigma)`` and six times its own standard
deviation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trocar.devices.dynamixel import CURRENT_A_PER_UNIT


@dataclass(frozen=True)
class HingeFit:
    """Least-squares continuous hinge ``y = a + b (u - u0) + s max(0, u - c)``.

    ``cov`` is the covariance of ``(a, b, s, c)``; ``sigma`` the residual standard deviation
    (after the autocorrelation inflation); ``n_before`` / ``n_after`` the samples on each side.
    """

    c: float
    a: float
    b: float
    s: float
    u0: float
    sse: float
    sigma: float
    cov: np.ndarray
    n_before: int
    n_after: int

    @property
    def c_sd(self) -> float:
        return float(math.sqrt(max(self.cov[3, 3], 0.0)))

    def level_at(self, u: float) -> float:
        """Free-line value ``a + b (u - u0)``."""
        return self.a + self.b * (u - self.u0)

    def level_sd_at(self, u: float) -> float:
        g = np.array([1.0, u - self.u0, 0.0, self.b])
        return float(math.sqrt(max(g @ self.cov @ g, 0.0)))

    def predict(self, u) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        return self.a + self.b * (u - self.u0) + self.s * np.maximum(0.0, u - self.c)


def _profile(u, y, sums, cands, sign):
    """SSE, s, a, b of the hinge at each break in ``cands`` (exact, O(1) per break)."""
    n, su2, sy, suy, syy, S0, S1, S2, Sy, Suy = sums
    j = np.searchsorted(u, cands, side="right")
    m = S0[j]
    cc = cands
    X1 = S1[j] - cc * m
    X2 = S2[j] - 2.0 * cc * S1[j] + cc * cc * m
    Xu = S2[j] - cc * S1[j]
    Xy = Suy[j] - cc * Sy[j]
    # project the hinge column out of span{1, u} (u centred, so the two are orthogonal)
    xx = X2 - X1 * X1 / n - Xu * Xu / su2
    xy = Xy - X1 * sy / n - Xu * suy / su2
    ok = xx > 1e-12 * np.maximum(X2, 1e-300)
    s = np.where(ok, xy / np.where(ok, xx, 1.0), 0.0)
    sse_lin = syy - sy * sy / n - suy * suy / su2
    sse = np.where(ok & (sign * s > 0), sse_lin - s * xy, np.inf)
    a = (sy - s * X1) / n
    b = (suy - s * Xu) / su2
    return sse, s, a, b, n - m, m


def _suffix_sums(uc: np.ndarray, y: np.ndarray, su2: float) -> tuple:
    """The totals and suffix sums :func:`_profile` reads: ``(n, su2, sy, suy, syy, S0, S1, S2, Sy, Suy)``.

    ``uc`` are the centred positions, ``su2 = uc @ uc``.
    """

    def suffix(x):
        return np.concatenate([np.cumsum(x[::-1])[::-1], [0.0]])

    n = uc.size
    S0 = np.arange(n, -1, -1, dtype=float)
    return (
        float(n),
        su2,
        float(y.sum()),
        float(uc @ y),
        float(y @ y),
        S0,
        suffix(uc),
        suffix(uc * uc),
        suffix(y),
        suffix(uc * y),
    )


def _best_break(uc, y, sums, sign, min_before, min_after, refine):
    """The best break over the samples, then over a fine grid of the neighbouring sample intervals.

    Returns ``(c, s, a, b, sse, step)`` (``step`` the fine grid's spacing) or None when no break with
    a slope of the required sign exists.
    """
    n = uc.size
    lo, hi = min_before - 1, n - min_after - 1
    if hi < lo:
        return None
    cands = uc[lo : hi + 1]
    sse, *_ = _profile(uc, y, sums, cands, sign)
    if not np.isfinite(sse).any():
        return None
    k = lo + int(np.argmin(sse))
    # fine grid over the neighbouring sample intervals (the SSE is smooth between samples)
    g_lo, g_hi = uc[max(lo, k - 2)], uc[min(hi, k + 2)]
    fine = np.linspace(g_lo, g_hi, refine * 4 + 1)
    allc = np.concatenate([cands, fine])
    sse, s, a, b, nb, na = _profile(uc, y, sums, allc, sign)
    valid = (nb >= min_before) & (na >= min_after)
    sse = np.where(valid, sse, np.inf)
    if not np.isfinite(sse).any():
        return None
    j = int(np.argmin(sse))
    step = float(fine[1] - fine[0]) if fine.size > 1 else 0.0
    return float(allc[j]), float(s[j]), float(a[j]), float(b[j]), sse[j], step


def _polish_break(uc, y, sums, sign, min_before, min_after, best_fit, rounds):
    """``rounds`` nested dense grids around the best break (the SSE is smooth between samples).

    ``best_fit`` is :func:`_best_break`'s result; returns the polished ``(c, s, a, b)``.
    """
    c, s_, a_, b_, best, step = best_fit
    for _ in range(rounds if step > 0 else 0):
        grid = np.linspace(c - step, c + step, 101)
        pr = _profile(uc, y, sums, grid, sign)
        e = np.where((pr[4] >= min_before) & (pr[5] >= min_after), pr[0], np.inf)
        k2 = int(np.argmin(e))
        if e[k2] <= best:
            best, c, s_, a_, b_ = e[k2], float(grid[k2]), float(pr[1][k2]), float(pr[2][k2]), float(pr[3][k2])
        step /= 50.0
    return c, s_, a_, b_


def _hinge_fit_at(uc, y, u0, c, a_, b_, s_) -> HingeFit:
    """The fit at the break ``c`` (centred): residuals, autocorrelation-inflated variance, covariance."""
    n = uc.size
    x = np.maximum(0.0, uc - c)
    r = y - a_ - b_ * uc - s_ * x
    sse_ = float(r @ r)
    dof = max(n - 4, 1)
    var = sse_ / dof
    rho = float(r[1:] @ r[:-1]) / sse_ if sse_ > 0 else 0.0
    if rho > 0:
        var *= (1.0 + rho) / (1.0 - min(rho, 0.95))
    J = np.column_stack([np.ones(n), uc, x, -s_ * (uc > c)])
    try:
        cov = var * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((4, 4), np.inf)
    n_after = int(np.count_nonzero(uc > c))
    return HingeFit(c + u0, a_, b_, s_, u0, sse_, math.sqrt(var), cov, n - n_after, n_after)


def fit_hinge(
    u, y, *, sign: int = 1, min_before: int = 3, min_after: int = 2, refine: int = 16, polish: bool = True
) -> HingeFit | None:
    """Profile least-squares fit of a continuous hinge with a sloped free line.

    Parameters
    ----------
    u : array-like, shape (n,), ascending
        Position along the sweep (any unit; the result is in the same unit).
    y : array-like, shape (n,)
        Current (A).
    sign : {+1, -1}
        Required sign of the hinge slope ``s``.
    min_before, min_after : int
        Minimum samples on each side of the break.
    refine : int
        Points per sample interval of the fine grid around the best break.
    polish : bool
        Finish with three nested grids around the fine grid's best break, each 50 times finer
        (to ~1e-6 of a sample interval).

    Returns
    -------
    HingeFit or None
        None when no break with a slope of the required sign exists.
    """
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    n = u.size
    if n < min_before + min_after + 2 or u[-1] - u[0] <= 0:
        return None
    u0 = float(u.mean())
    uc = u - u0
    su2 = float(uc @ uc)
    if su2 <= 0:
        return None
    sums = _suffix_sums(uc, y, su2)
    best_fit = _best_break(uc, y, sums, sign, min_before, min_after, refine)
    if best_fit is None:
        return None
    c, s_, a_, b_ = _polish_break(uc, y, sums, sign, min_before, min_after, best_fit, 3 if polish else 0)
    return _hinge_fit_at(uc, y, u0, c, a_, b_, s_)


@dataclass(frozen=True)
class WallContact:
    """A contact found in one sweep (degrees, amperes; currents signed in the sweep direction).

    ``onset_deg`` is the hinge break (motor position), ``contact_deg`` the onset after the lag
    correction (equal to it when no correction was applied); ``baseline_level_a`` the free-line
    current at the onset, ``baseline_slope_a_per_deg`` its slope along the sweep,
    ``rise_slope_a_per_deg`` the contact rise, ``residual_a`` the rms residual of the fit,
    ``free_samples`` / ``rise_samples`` the samples before / after the onset used by the fit,
    ``fit_start`` / ``fit_end`` the sample indices of the fitted span.
    """

    sweep: int
    direction: int
    onset_deg: float
    onset_sd_deg: float
    contact_deg: float
    baseline_level_a: float
    baseline_level_sd_a: float
    baseline_slope_a_per_deg: float
    rise_slope_a_per_deg: float
    rise_slope_sd_a_per_deg: float
    residual_a: float
    free_samples: int
    rise_samples: int
    speed_deg_s: float
    fit_start: int
    fit_end: int
    baseline_u0_deg: float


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
