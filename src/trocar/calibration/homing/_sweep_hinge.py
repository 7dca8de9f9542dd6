"""The continuous two-segment (hinge) fit of one sweep's current against its position (pure).

Yi, *Home position tuning for endoscopic surgical robots*, 3.2 and 4.2.5 find a wall contact as the
point where the motor current leaves its free-motion level. The model of the direction-signed current
``y`` against the direction-signed position ``u`` is::

    y = a + b (u - u0) + s max(0, u - c)                 (free line + contact rise)

fitted by least squares, profiled exactly over the break ``c`` (suffix sums: every break between
samples, then a fine grid around the best, then nested grids). The onset's standard deviation is the
analytic (Gauss-Newton) covariance ``sigma^2 (J^T J)^-1`` of the continuous hinge, which is
asymptotically normal (Feder 1975, *Ann. Statist.* 3, 49-83), with ``sigma^2`` from the residuals,
inflated by ``(1 + rho) / (1 - rho)`` for a positive lag-1 autocorrelation ``rho``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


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
