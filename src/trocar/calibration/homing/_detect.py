"""Contact detection from the motor current of one sweep (Yi, sections 4.2.2-4.2.4), pure functions.

The baseline method's moving average (4.2.2), threshold (4.2.3) and delay-compensated threshold crossing;
the improved method's least-squares hinge fit of the contact onset. Used by
:class:`~trocar.calibration.homing.HomingStateMachine` and re-exported by :mod:`trocar.calibration.homing`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from trocar.errors import ValidationError


def moving_average(x: Sequence[float], window: int) -> np.ndarray:
    """Trailing moving average ``MA_t = (1/N) sum_{i<N} x_{t-i}`` (Yi 4.2.2); shorter at the start."""
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        return a
    c = np.cumsum(np.insert(a, 0, 0.0))
    idx = np.arange(1, a.size + 1)
    lo = np.maximum(0, idx - window)
    return (c[idx] - c[lo]) / (idx - lo)


def threshold_current(baseline_a: float, contact_a: float, fraction: float = 0.7) -> float:
    """``I_th = I_b + fraction (I_c - I_b)`` (Yi 4.2.3 step 3).

    With the report's sin(x) values, ``0.8 + 0.7 (1.8 - 0.8) = 1.5 A`` (the report prints 1.7 A,
    having used 1.0 A as the baseline; see DESIGN.md errata).
    """
    return baseline_a + fraction * (contact_a - baseline_a)


def detect_threshold_contact(
    positions_rad: Sequence[float], currents_dir_a: Sequence[float], threshold_a: float, window: int
) -> tuple[int, float] | None:
    """First crossing of ``threshold_a`` by the moving average of the direction-signed current.

    Returns ``(index, delay-compensated position)``, where the position is interpolated at the
    sample index ``k - (window - 1) / 2`` (the trailing average's group delay), or None.
    """
    ma = moving_average(currents_dir_a, window)
    hits = np.nonzero(ma >= threshold_a)[0]
    if hits.size == 0:
        return None
    k = int(hits[0])
    t = max(0.0, k - (window - 1) / 2.0)
    pos = np.asarray(positions_rad, dtype=float)
    i0 = int(math.floor(t))
    i1 = min(i0 + 1, pos.size - 1)
    frac = t - i0
    return k, float(pos[i0] * (1.0 - frac) + pos[i1] * frac)


def fit_contact_onset(
    positions_rad: Sequence[float], currents_dir_a: Sequence[float], direction: int, grid_step_rad: float = 2e-4
) -> tuple[float, float, float]:
    """Least-squares hinge fit ``I = L + s max(0, d (q - q_on))`` of a sweep's contact knee.

    Parameters
    ----------
    positions_rad, currents_dir_a : sequences of equal length
        Motor positions and currents signed in the sweep direction (``d * I``), from the free
        plateau through the start of the contact rise.
    direction : {+1, -1}

    Returns
    -------
    q_on : float
        Onset position (rad).
    level_a : float
        Free-sliding current ``L`` (A).
    slope_a_per_rad : float
        Post-contact slope ``s`` (A/rad, in the sweep direction).
    """
    q = np.asarray(positions_rad, dtype=float)
    y = np.asarray(currents_dir_a, dtype=float)
    if q.size < 6:
        raise ValidationError(f"Expected at least 6 samples for the onset fit, got {q.size}")
    u = direction * q
    lo, hi = float(u.min()), float(u.max())
    cands = np.arange(lo, hi, grid_step_rad)
    if cands.size < 2:
        cands = np.array([lo, hi])
    x = np.maximum(0.0, u[None, :] - cands[:, None])  # (C, n)
    n = y.size
    sx = x.sum(axis=1)
    sxx = (x * x).sum(axis=1)
    sy = y.sum()
    sxy = x @ y
    den = n * sxx - sx * sx
    ok = den > 1e-18
    s = np.where(ok, (n * sxy - sx * sy) / np.where(ok, den, 1.0), 0.0)
    L = (sy - s * sx) / n
    resid = y[None, :] - L[:, None] - s[:, None] * x
    sse = np.where(ok & (s > 0), (resid * resid).sum(axis=1), np.inf)
    j = int(np.argmin(sse))
    if not np.isfinite(sse[j]):
        return float(direction * hi), float(np.median(y)), 0.0
    return float(direction * cands[j]), float(L[j]), float(s[j])
