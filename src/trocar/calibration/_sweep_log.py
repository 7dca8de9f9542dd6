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

Everything here is pure: no clock, no I/O, no randomness.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from trocar.calibration._homing_errors import (
    ContactBeforeMovementError,
    InconsistentSweepsError,
    NoContactError,
    PositionJumpError,
    SingleWallError,
    TimestampError,
    TooFewSamplesError,
)
from trocar.errors import ValidationError

__all__ = ["HingeFit", "fit_hinge", "SweepSegment", "WallContact", "LogAnalysis", "analyse_log", "UNITS"]

UNITS = ("raw", "si")
TICKS_PER_REV = 4096  # MX-106(2.0) e-Manual, Present Position (== trocar.devices.dynamixel, tested)
DEG_PER_TICK = 360.0 / TICKS_PER_REV
CURRENT_A_PER_UNIT = 3.36e-3  # MX-106(2.0) e-Manual, Present Current
MAX_SPEED_DEG_S = 270.0  # 45 rev/min no-load speed at 12 V (Yi 4.1.1, e-Manual)


# ---------------------------------------------------------------------------------- hinge fit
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
        Finish with a golden-section search between the fine grid's neighbours (to ~1e-6 of a
        sample interval).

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

    def suffix(x):
        return np.concatenate([np.cumsum(x[::-1])[::-1], [0.0]])

    S0 = np.arange(n, -1, -1, dtype=float)
    sums = (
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
    c, s_, a_, b_ = float(allc[j]), float(s[j]), float(a[j]), float(b[j])
    # polish: three nested dense grids around the best point (the SSE is smooth between samples)
    step = float(fine[1] - fine[0]) if fine.size > 1 else 0.0
    best = sse[j]
    for _ in range(3 if (step > 0 and polish) else 0):
        grid = np.linspace(c - step, c + step, 101)
        pr = _profile(uc, y, sums, grid, sign)
        e = np.where((pr[4] >= min_before) & (pr[5] >= min_after), pr[0], np.inf)
        k2 = int(np.argmin(e))
        if e[k2] <= best:
            best, c, s_, a_, b_ = e[k2], float(grid[k2]), float(pr[1][k2]), float(pr[2][k2]), float(pr[3][k2])
        step /= 50.0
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


# ---------------------------------------------------------------------------------- results
@dataclass(frozen=True)
class SweepSegment:
    """One sweep found in the log (samples ``start`` to ``end`` inclusive).

    ``status`` is ``"contact"``, ``"free"`` (no wall reached) or ``"rejected: <reason>"``.
    """

    index: int
    direction: int
    start: int
    end: int
    speed_deg_s: float
    travel_deg: float
    status: str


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


# ---------------------------------------------------------------------------------- decoding
def _column(samples, names: Sequence[str]):
    for nm in names:
        if nm in samples and samples[nm] is not None:
            return samples[nm]
    return None


def _as_array(x, name: str) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValidationError(f"Expected {name} to be numeric, got {type(x).__name__}") from exc
    if a.ndim != 1:
        raise ValidationError(f"Expected {name} with shape (n,), got {a.shape}")
    if not np.isfinite(a).all():
        k = int(np.nonzero(~np.isfinite(a))[0][0])
        raise ValidationError(f"Expected finite {name}, got {a[k]} at sample {k}")
    return a


def _split(samples) -> tuple[np.ndarray | None, np.ndarray, np.ndarray, np.ndarray | None, bool]:
    """(time, position, current, goal, is_homing_samples) from the accepted input shapes."""
    if isinstance(samples, Mapping):
        t = _column(samples, ("time_s",))
        p = _column(samples, ("position", "present_position", "position_deg"))
        i = _column(samples, ("current", "present_current", "current_a"))
        g = _column(samples, ("goal_position", "goal"))
        if p is None or i is None:
            raise ValidationError(f"Expected samples with position and current columns, got {sorted(samples)}")
        return (
            None if t is None else _as_array(t, "time_s"),
            _as_array(p, "position"),
            _as_array(i, "current"),
            None if g is None else _as_array(g, "goal_position"),
            False,
        )
    seq = list(samples) if not isinstance(samples, np.ndarray) else samples
    if len(seq) and hasattr(seq[0], "position_rad"):
        t = np.array([s.time_s for s in seq], dtype=float)
        p = np.degrees(np.array([s.position_rad for s in seq], dtype=float))
        i = np.array([s.current_a for s in seq], dtype=float)
        return _as_array(t, "time_s"), _as_array(p, "position"), _as_array(i, "current"), None, True
    a = np.asarray(seq, dtype=float)
    if a.ndim != 2 or a.shape[1] not in (2, 3, 4):
        raise ValidationError(
            f"Expected samples as HomingSample objects, a mapping of columns, or an array of shape (n, 2|3|4) "
            f"(position, current | time_s, position, current[, goal_position]), got shape {a.shape}"
        )
    if a.shape[1] == 2:
        return None, _as_array(a[:, 0], "position"), _as_array(a[:, 1], "current"), None, False
    g = _as_array(a[:, 3], "goal_position") if a.shape[1] == 4 else None
    return _as_array(a[:, 0], "time_s"), _as_array(a[:, 1], "position"), _as_array(a[:, 2], "current"), g, False


def _decode_position_raw(p: np.ndarray) -> np.ndarray:
    if (p < -(2**31)).any() or (p >= 2**32).any() or (p != np.round(p)).any():
        raise ValidationError("Expected raw positions as 32-bit register values (integers in [-2^31, 2^32))")
    return np.where(p >= 2**31, p - 2.0**32, p)


def _decode_current_raw(i: np.ndarray) -> np.ndarray:
    if (i < -(2**15)).any() or (i >= 2**16).any() or (i != np.round(i)).any():
        raise ValidationError("Expected raw currents as 16-bit register values (integers in [-2^15, 2^16))")
    return np.where(i >= 2**15, i - 2.0**16, i) * CURRENT_A_PER_UNIT


def _unwrap(q_deg: np.ndarray, t: np.ndarray, max_speed_deg_s: float, quantum_deg: float) -> tuple[np.ndarray, bool]:
    """Unwrap single-turn wraps (360 deg) and refuse other jumps larger than the motion allows.

    Returns the unwrapped positions and whether any wrap was found."""
    dq = np.diff(q_deg)
    allowed = max_speed_deg_s * np.diff(t) + 2.0 * quantum_deg
    turns = np.round(dq / 360.0)
    resid = dq - 360.0 * turns
    bad = np.abs(resid) > allowed
    if bad.any():
        k = int(np.nonzero(bad)[0][0])
        raise PositionJumpError(
            f"position jumps {dq[k]:+.2f} deg between samples {k} and {k + 1} (t={t[k]:.4f}-{t[k + 1]:.4f} s), more "
            f"than the motion allows ({allowed[k]:.2f} deg at {max_speed_deg_s:g} deg/s) and not a whole turn: a "
            f"corrupted position register"
        )
    return q_deg[0] + np.concatenate([[0.0], np.cumsum(dq - 360.0 * turns)]), bool((turns != 0).any())


# ---------------------------------------------------------------------------------- segmentation
def _velocity(t: np.ndarray, q: np.ndarray, half_window_s: float) -> np.ndarray:
    qa = np.interp(t + half_window_s, t, q)
    qb = np.interp(t - half_window_s, t, q)
    ta = np.minimum(t + half_window_s, t[-1])
    tb = np.maximum(t - half_window_s, t[0])
    dt = np.maximum(ta - tb, 1e-12)
    return (qa - qb) / dt


def _segments(t, q, goal, rest_speed, half_window_s, min_travel):
    """``(start, end, direction, median speed)`` of each sweep (a run of one direction of motion; end inclusive)."""
    v = _velocity(t, q, half_window_s)
    sgn = np.where(v > rest_speed, 1, np.where(v < -rest_speed, -1, 0))
    n = q.size
    change = np.nonzero(np.diff(sgn) != 0)[0] + 1
    bounds = np.concatenate([[0], change, [n]])
    out = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        d = int(sgn[a])
        if d == 0:
            continue
        # extend to where the motor stopped advancing (the top of the rise before a reversal or stall)
        e = b - 1
        qmax = d * q[e]
        while e + 1 < n and d * q[e + 1] >= qmax:
            e += 1
            qmax = d * q[e]
        # and back to where it left its previous position
        s = a
        floor = out[-1][1] if out else 0
        while s > floor and d * q[s - 1] < d * q[s] and sgn[s - 1] == 0:  # not into a rest (equal positions)
            s -= 1
        u = d * q[s : e + 1]
        e = s + int(np.argmax(u))  # first sample at the furthest position: a stall is cut off
        if goal is not None:
            ahead = d * (goal[s : e + 1] - q[s : e + 1])
            first_ahead = np.nonzero(ahead > 1e-9)[0]
            if first_ahead.size:
                behind = np.nonzero(ahead[first_ahead[0] :] < -1e-9)[0]
                if behind.size:
                    e = min(e, s + int(first_ahead[0] + behind[0]) - 1)
        if e <= s or d * (q[e] - q[s]) < min_travel:
            continue
        if out and out[-1][2] == d and s <= out[-1][1]:
            continue
        out.append((s, e, d, float(np.median(np.abs(v[a:b])))))
    return out


# ---------------------------------------------------------------------------------- one sweep
@dataclass
class _SweepFit:
    contact: WallContact | None
    status: str
    reason_kind: str  # "contact", "free", "few", "few-rise", "few-free"
    rise_a: float = 0.0
    band_a: float = 0.0
    cov: np.ndarray | None = None


def _fit_sweep(idx, s, e, d, speed, q, y_signed, p) -> _SweepFit:
    u_all = d * q[s : e + 1]
    y_all = d * y_signed[s : e + 1]
    # the turning point: a last sample whose current already fell (the reversal began at that tick)
    if u_all.size > 4:
        sig = float(np.median(np.abs(np.diff(y_all)))) / 0.954
        for _ in range(3):
            if u_all.size > 4 and y_all[-1] < y_all[-2] - max(p["min_rise_a"], 6.0 * sig):
                u_all, y_all, e = u_all[:-1], y_all[:-1], e - 1
            else:
                break
    order = np.argsort(u_all, kind="stable")
    u, y, gidx = u_all[order], y_all[order], np.arange(s, e + 1)[order]
    n = u.size
    if n < p["min_sweep_samples"]:
        return _SweepFit(None, f"rejected: {n} samples (at least {p['min_sweep_samples']} needed)", "few")
    # a provisional free level (median over the middle half of the travel) and the first sample that
    # reaches its band: the transient after a reversal (current climbing to the free line) is before it
    sig = float(np.median(np.abs(np.diff(y)))) / 0.954
    mid = (u >= u[0] + 0.25 * (u[-1] - u[0])) & (u <= u[0] + 0.75 * (u[-1] - u[0]))
    level0 = float(np.median(y[mid])) if mid.sum() >= p["min_free_samples"] else float(np.median(y))
    reach = np.nonzero(y >= level0 - 3.0 * sig)[0]
    lo0 = int(reach[0]) if reach.size else 0
    if n - lo0 < p["min_sweep_samples"]:
        lo0 = 0
    fit = fit_hinge(u[lo0:], y[lo0:], min_before=p["min_free_samples"], min_after=2, polish=False)
    if fit is None:
        return _SweepFit(None, "free", "free")
    lo = lo0
    # the transient at the start of the sweep (current climbing to the free line): a mirrored hinge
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
    for it in range(2):
        start = max(lo, int(np.searchsorted(u, fit.c - p["free_span_deg"])))
        f2 = fit_hinge(u[start:], y[start:], min_before=p["min_free_samples"], min_after=2, polish=it == 1)
        if f2 is None:
            break
        fit = f2
    start = max(lo, int(np.searchsorted(u, fit.c - p["free_span_deg"])))
    uu, yy = u[start:], y[start:]
    # one robust pass: leave out samples more than 5 robust sigma off the fit
    r = yy - fit.predict(uu)
    mad = float(np.median(np.abs(r - np.median(r)))) / 0.6745
    # (floor: the register resolution; a noise-free quantised log has a zero MAD and would lose most samples)
    keep = np.abs(r) <= 5.0 * max(mad, CURRENT_A_PER_UNIT)
    if not keep.all():
        f3 = fit_hinge(uu[keep], yy[keep], min_before=p["min_free_samples"], min_after=2)
        if f3 is not None:
            fit, uu, yy = f3, uu[keep], yy[keep]
    free = uu <= fit.c
    sigma_free = float(np.sqrt(np.mean((yy[free] - fit.predict(uu[free])) ** 2))) if free.any() else fit.sigma
    rise = fit.s * (uu[-1] - fit.c)
    g_rise = np.array([0.0, 0.0, uu[-1] - fit.c, -fit.s])
    rise_sd = float(math.sqrt(max(g_rise @ fit.cov @ g_rise, 0.0)))
    # a wall is reached when the rise clears the free-motion band (3 sigma, at least min_rise_a) and is
    # determined to better than 1/6 of itself (a few noisy samples at the end of a free sweep are not)
    band = max(p["min_rise_a"], 3.0 * max(sigma_free, fit.sigma), 6.0 * rise_sd)
    if rise < band:
        return _SweepFit(None, "free", "free", rise, band)
    if fit.n_after < p["min_rise_samples"]:
        return _SweepFit(
            None,
            f"rejected: {fit.n_after} samples in the contact rise (at least {p['min_rise_samples']} needed)",
            "few-rise",
            rise,
            band,
        )
    if fit.n_before < p["min_free_samples"] or (uu[free].max() - uu[0] if free.any() else 0.0) < p["min_free_deg"]:
        return _SweepFit(
            None,
            f"rejected: {int(free.sum())} free-motion samples over "
            f"{(uu[free].max() - uu[0]) if free.any() else 0.0:.2f} deg before the contact (at least "
            f"{p['min_free_samples']} over {p['min_free_deg']} deg needed)",
            "few-free",
            rise,
            band,
        )
    c = fit.c
    cov = fit.cov
    wc = WallContact(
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
        residual_a=float(math.sqrt(fit.sse / max(uu.size, 1))),
        free_samples=int(fit.n_before),
        rise_samples=int(fit.n_after),
        speed_deg_s=speed,
        fit_start=int(gidx[start:].min()),
        fit_end=int(gidx[start:].max()),
        baseline_u0_deg=fit.u0,
    )
    return _SweepFit(wc, "contact", "contact", rise, band, cov)


def _wmean(x, sd):
    x, sd = np.asarray(x, float), np.maximum(np.asarray(sd, float), 1e-12)
    w = 1.0 / sd**2
    m = float((w * x).sum() / w.sum())
    se = float(1.0 / math.sqrt(w.sum()))
    if x.size > 1:
        birge = float((w * (x - m) ** 2).sum() / (x.size - 1))
        se *= math.sqrt(max(1.0, birge))
    return m, se


# ---------------------------------------------------------------------------------- main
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
    if units not in UNITS:
        raise ValidationError(f"Expected units in {UNITS}, got {units!r}")
    if current_sign not in (None, 1, -1):
        raise ValidationError(f"Expected current_sign +1, -1 or None, got {current_sign!r}")
    for name, v in (
        ("spread_tolerance_deg", spread_tolerance_deg),
        ("coverage_factor", coverage_factor),
        ("target_accuracy_deg", target_accuracy_deg),
        ("rest_speed_deg_s", rest_speed_deg_s),
        ("max_speed_deg_s", max_speed_deg_s),
        ("min_travel_deg", min_travel_deg),
        ("min_rise_a", min_rise_a),
        ("free_span_deg", free_span_deg),
        ("min_free_deg", min_free_deg),
    ):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValidationError(f"Expected {name} > 0 and finite, got {v!r}")
    for name, v in (
        ("no_load_current_sd_a", no_load_current_sd_a),
        ("transient_margin_deg", transient_margin_deg),
        ("wall_compliance_ratio", wall_compliance_ratio),
    ):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise ValidationError(f"Expected {name} >= 0 and finite, got {v!r}")
    if no_load_current_a is not None and not (math.isfinite(no_load_current_a) and 0 <= no_load_current_a < 2.0):
        raise ValidationError(f"Expected no_load_current_a in [0, 2.0) A or None, got {no_load_current_a!r}")
    for name, v, low in (
        ("min_sweep_samples", min_sweep_samples, 8),
        ("min_free_samples", min_free_samples, 3),
        ("min_rise_samples", min_rise_samples, 2),
    ):
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            raise ValidationError(f"Expected {name} an integer >= {low}, got {v!r}")

    t, pos, cur, goal, is_hs = _split(samples)
    n = pos.size
    if n != cur.size or (t is not None and t.size != n) or (goal is not None and goal.size != n):
        raise ValidationError("Expected time, position, current and goal columns of equal length")
    if t is None:
        if sample_period_s is None:
            raise ValidationError("Expected sample_period_s (the log has no time_s column), got None")
        if not (isinstance(sample_period_s, (int, float)) and math.isfinite(sample_period_s) and sample_period_s > 0):
            raise ValidationError(f"Expected sample_period_s > 0 and finite, got {sample_period_s!r}")
        t = np.arange(n) * float(sample_period_s)
    if n < 2 * min_sweep_samples:
        raise TooFewSamplesError(
            f"log has {n} samples; at least {2 * min_sweep_samples} are needed (two sweeps of {min_sweep_samples})"
        )
    dt = np.diff(t)
    if not (dt > 0).all():
        k = int(np.nonzero(~(dt > 0))[0][0])
        raise TimestampError(f"timestamps do not increase at sample {k + 1}: t={t[k]:.6f} s then {t[k + 1]:.6f} s")

    if is_hs or units == "si":
        q = pos.astype(float)
        i_a = cur.astype(float)
        g = goal
        quantum = 0.0
    else:
        q = _decode_position_raw(pos) * DEG_PER_TICK
        i_a = _decode_current_raw(cur)
        g = None if goal is None else _decode_position_raw(goal) * DEG_PER_TICK
        quantum = DEG_PER_TICK
    q, wrapped = _unwrap(q, t, max_speed_deg_s, quantum)
    if wrapped:  # a wrapped goal register cannot be put on the position's turn: segment from motion alone
        g = None

    period = float(np.median(dt))
    half_window = max(0.05, 1.5 * period)
    segs = _segments(t, q, g, rest_speed_deg_s, half_window, min_travel_deg)

    # blocked before moving: the log starts at rest with the current at its maximum
    first = segs[0][0] if segs else n
    lead = slice(0, max(first, 1))
    if first > 0 or not segs:
        i_lead = float(np.median(np.abs(i_a[lead])))
        i_max = float(np.percentile(np.abs(i_a), 99.5))
        if i_lead >= 0.8 * i_max and i_lead >= 2 * min_rise_a:
            raise ContactBeforeMovementError(
                f"current {i_lead:.3f} A (the log's maximum is {i_max:.3f} A) from the first sample while the motor stood "
                f"at {q[0]:.2f} deg for {t[max(first - 1, 0)] - t[0]:.2f} s: blocked before moving"
            )
    if not segs:
        raise TooFewSamplesError(
            f"no sweep found: the motor never moved {min_travel_deg} deg at more than "
            f"{rest_speed_deg_s} deg/s ({n} samples over {q.max() - q.min():.2f} deg)"
        )

    if current_sign is None:
        prod = []
        for s, e, d, _ in segs:
            prod.append(np.median(d * i_a[s : e + 1]))
        current_sign = 1 if float(np.median(prod)) >= 0 else -1
    y = current_sign * i_a

    p = {
        "min_sweep_samples": min_sweep_samples,
        "min_free_samples": min_free_samples,
        "min_rise_samples": min_rise_samples,
        "min_rise_a": min_rise_a,
        "free_span_deg": free_span_deg,
        "transient_margin_deg": transient_margin_deg,
        "min_free_deg": min_free_deg,
    }
    fits = []
    sweeps = []
    for k, (s, e, d, speed) in enumerate(segs):
        f = _fit_sweep(k, s, e, d, speed, q, y, p)
        fits.append((k, d, f))
        sweeps.append(SweepSegment(k, d, int(s), int(e), speed, float(d * (q[e] - q[s])), f.status))

    contacts: dict[int, list[WallContact]] = {1: [], -1: []}
    cov_of = {}
    for k, d, f in fits:
        if f.contact is not None:
            contacts[d].append(f.contact)
            cov_of[k] = f.cov
    for d in (1, -1):
        name = "+" if d > 0 else "-"
        if contacts[d]:
            continue
        mine = [(k, f) for k, dd, f in fits if dd == d]
        if not mine:
            other = "-" if d > 0 else "+"
            raise SingleWallError(
                f"only one wall reached: the log has no sweep toward {name} ({len(segs)} sweep(s), all toward {other}, "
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

    # lag correction (L - I0)/s, per sweep with the fit's full covariance, only where the data identify it
    pooled = {}
    for d in (1, -1):
        cs = contacts[d]
        L, _ = _wmean([c.baseline_level_a for c in cs], [c.baseline_level_sd_a for c in cs])
        S, Ssd = _wmean([c.rise_slope_a_per_deg for c in cs], [c.rise_slope_sd_a_per_deg for c in cs])
        pooled[d] = (L, S, Ssd)
    reasons = []
    if no_load_current_a is None:
        reasons.append("no no-load current given")
    else:
        for d in (1, -1):
            L, S, Ssd = pooled[d]
            nm = "+" if d > 0 else "-"
            if not (S > 0 and Ssd / S < 1.0 / 3.0):
                reasons.append(f"rise slope toward {nm} not determined ({S:.4f} +- {Ssd:.4f} A/deg)")
            if L <= no_load_current_a:
                reasons.append(f"free level toward {nm} {L:.3f} A not above I0 = {no_load_current_a} A")
    corrected = not reasons
    lag = {1: 0.0, -1: 0.0}
    if corrected:
        for d in (1, -1):
            L, S, _ = pooled[d]
            lag[d] = (L - no_load_current_a) / S
        lag_deg = (lag[1], lag[-1])
        lag_note = (
            f"lag (L - I0)/s corrected per sweep with I0 = {no_load_current_a} A: mean "
            f"{lag[1]:.3f} deg toward +, {lag[-1]:.3f} deg toward -; backlash cancels in the midpoint"
        )
    else:
        lag_deg = None
        lag_note = "no lag correction: " + "; ".join(reasons)
    # without the correction the midpoint is off by (lag+ - lag-) / 2; where a rough estimate exists it
    # enters the uncertainty as a systematic term (its value and its own uncertainty)
    uncorrected_var = 0.0
    if not corrected and no_load_current_a is not None and all(pooled[d][1] > 0 for d in (1, -1)):
        half = 0.5 * (
            (pooled[1][0] - no_load_current_a) / pooled[1][1] - (pooled[-1][0] - no_load_current_a) / pooled[-1][1]
        )
        half_sd = 0.5 * math.hypot(
            *((pooled[d][0] - no_load_current_a) * pooled[d][2] / pooled[d][1] ** 2 for d in (1, -1))
        )
        uncorrected_var = half**2 + half_sd**2
        lag_note += f"; the uncorrected lag asymmetry, about {half:+.2f} +- {half_sd:.2f} deg, is in the uncertainty"
    elif not corrected:
        lag_note += "; the uncertainty does not include the lag asymmetry"

    final: list[WallContact] = []
    walls, walls_sd, spreads = {}, {}, {}
    for d in (1, -1):
        cs, sds = [], []
        for c in contacts[d]:
            if corrected:
                # x = c - (L - I0) / S in u (sweep) coordinates: where the contact rise, extended back, meets
                # I0. L = a + b (c - u0); S = s + b, the total slope after the onset (the pulley has
                # stopped, so the friction no longer varies with position). Gradient over (a, b, s, c).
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
                sd_x = float(math.sqrt(max(g @ cov_of[(c.sweep)] @ g, 0.0)))
                cs.append(WallContact(**{**c.__dict__, "contact_deg": float(d * x)}))
                sds.append(sd_x)
            else:
                cs.append(c)
                sds.append(c.onset_sd_deg)
        x = [c.contact_deg for c in cs]
        spread = float(max(x) - min(x))
        # inconsistent: spread over the tolerance *and* beyond the noise (two contacts more than 4 sd apart)
        z = max((abs(x[i] - x[j]) / math.hypot(sds[i], sds[j]) for i in range(len(x)) for j in range(i)), default=0.0)
        if spread > spread_tolerance_deg and z > 4.0:
            nm = "+" if d > 0 else "-"
            raise InconsistentSweepsError(
                f"sweeps toward {nm} disagree by {spread:.2f} deg (tolerance {spread_tolerance_deg} deg): contacts "
                + ", ".join(f"{v:.2f}" for v in x)
                + " deg in sweeps "
                + ", ".join(str(c.sweep) for c in cs)
                + f" ({z:.1f} standard deviations apart)"
            )
        m, se = _wmean(x, sds)
        walls[d], walls_sd[d], spreads[d] = m, se, spread
        final.extend(cs)
    final.sort(key=lambda c: c.sweep)
    home = 0.5 * (walls[1] + walls[-1])
    var_noise = 0.25 * (walls_sd[1] ** 2 + walls_sd[-1] ** 2)
    var_sys = uncorrected_var
    if corrected:
        var_sys += (0.5 * abs(lag[1] - lag[-1]) * wall_compliance_ratio / math.sqrt(3.0)) ** 2
        var_sys += (0.5 * (1.0 / pooled[1][1] - 1.0 / pooled[-1][1]) * no_load_current_sd_a) ** 2
    sd = math.sqrt(var_noise + var_sys)
    sd_noise = math.sqrt(var_noise)
    unc = coverage_factor * sd
    identified = unc <= target_accuracy_deg
    if identified:
        identified_note = (
            f"the log determines the home to {target_accuracy_deg:g} deg (expanded uncertainty "
            f"{unc:.3f} deg, k = {coverage_factor:g})"
        )
    else:
        # which wall, and how much of its contact's uncertainty is the lag extrapolation back to I0
        worst = max((1, -1), key=lambda d: walls_sd[d])
        parts = [
            f"the current noise alone (Cramer-Rao bound) allows +-{coverage_factor * sd_noise:.3f} deg "
            f"(k = {coverage_factor:g}), most of it from the wall toward {'+' if worst > 0 else '-'} (contact sd "
            f"{walls_sd[worst]:.3f} deg)"
        ]
        if corrected:
            parts.append(f"its lag correction extrapolates the contact rise {abs(lag[worst]):.1f} deg back to I0")
        if var_sys > 0:
            parts.append(
                f"systematic terms (wall compliance, I0, uncorrected lag) +-{coverage_factor * math.sqrt(var_sys):.3f} deg"
            )
        identified_note = (
            f"the log does not determine the home to {target_accuracy_deg:g} deg: expanded uncertainty "
            f"{unc:.3f} deg; " + "; ".join(parts)
        )
    # pair homes: each contact with the next contact on the other wall
    pair_homes = []
    for a, b in zip(final[:-1], final[1:]):
        if a.direction != b.direction:
            pair_homes.append(0.5 * (a.contact_deg + b.contact_deg))

    def ro(x):  # the result is frozen: read-only copies of the decoded samples
        a = np.array(x, dtype=float)
        a.flags.writeable = False
        return a

    return LogAnalysis(
        home_deg=float(home),
        home_sd_deg=sd,
        home_uncertainty_deg=unc,
        coverage_factor=float(coverage_factor),
        walls_deg=(walls[1], walls[-1]),
        walls_sd_deg=(walls_sd[1], walls_sd[-1]),
        contacts=tuple(final),
        sweeps=tuple(sweeps),
        pair_homes_deg=tuple(pair_homes),
        wall_spread_deg=(spreads[1], spreads[-1]),
        lag_deg=lag_deg,
        lag_note=lag_note,
        current_sign=int(current_sign),
        home_sd_noise_deg=sd_noise,
        target_accuracy_deg=float(target_accuracy_deg),
        identified=bool(identified),
        identified_note=identified_note,
        time_s=ro(t),
        position_deg=ro(q),
        current_a=ro(i_a),
    )
