"""Reading a recorded homing sweep log: its registers decoded into time, unwrapped position and current, and
the log cut into sweeps from the motion itself (pure) -- steps 1 and 2 of
:func:`~trocar.calibration.homing.analyse_log`.

Yi, *Home position tuning for endoscopic surgical robots*, 4.2.5 logs the MX-106's registers as
read: Present Position in ticks of 360/4096 deg (two's complement, single-turn registers wrap at
4096 ticks) and Present Current in units of 3.36 mA (two's complement), both unsigned as logged.
:func:`decode_log` accepts those raw registers or degrees and amperes, unwraps the position, and
refuses timestamps that do not increase and position steps larger than the fastest motion allows.

The home is found from sweeps between the two walls (Yi 3.2). A sweep (:class:`SweepSegment`) is a run of one
direction of motion (:func:`find_sweeps`): the velocity over a centred time window, rests where it is below
``rest_speed_deg_s``, a sweep per run of one sign (reversals), extended to the sample where the motor stopped
advancing (so a stall against a wall is cut off). Where a goal position is logged, a sweep also ends at the first
sample whose goal lies behind the motor (the reversal was commanded).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from trocar.calibration.homing._errors import (
    ContactBeforeMovementError,
    PositionJumpError,
    TimestampError,
    TooFewSamplesError,
)
from trocar.devices.dynamixel import CURRENT_A_PER_UNIT, DEG_PER_TICK
from trocar.errors import ValidationError

UNITS = ("raw", "si")
MAX_SPEED_DEG_S = 270.0  # 45 rev/min no-load speed at 12 V (Yi 4.1.1, e-Manual)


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


@dataclass(frozen=True)
class DecodedLog:
    """A log in degrees and amperes: ``time_s``, ``position_deg`` (unwrapped), ``current_a`` and
    ``goal_deg`` (None when not logged, or when the position wrapped: a wrapped goal register cannot be
    put on the position's turn), with ``dt_s`` the sample intervals."""

    time_s: np.ndarray
    position_deg: np.ndarray
    current_a: np.ndarray
    goal_deg: np.ndarray | None
    dt_s: np.ndarray


def _columns_checked(samples, sample_period_s, min_sweep_samples):
    """The columns of ``samples`` with a time column (from ``sample_period_s`` where the log has none).

    Returns ``(t, pos, cur, goal, is_homing_samples, dt)``; refuses columns of unequal length, a log too
    short for two sweeps of ``min_sweep_samples`` and timestamps that do not increase.
    """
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
    return t, pos, cur, goal, is_hs, dt


def decode_log(samples, units: str, sample_period_s, max_speed_deg_s: float, min_sweep_samples: int) -> DecodedLog:
    """Decode, check and unwrap a log (the arguments as :func:`trocar.calibration.analyse_log` takes them).

    Raises
    ------
    ValidationError
        Columns of the wrong shape or unequal length, non-finite values, raw values outside their
        registers, no time column and no ``sample_period_s``.
    TooFewSamplesError, TimestampError, PositionJumpError
        Fewer than two sweeps' samples, timestamps that do not increase, a position jump that is
        neither a whole turn nor within the motion.
    """
    t, pos, cur, goal, is_hs, dt = _columns_checked(samples, sample_period_s, min_sweep_samples)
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
    return DecodedLog(t, q, i_a, g, dt)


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


def _refuse_blocked_start(log: DecodedLog, segs, min_rise_a: float) -> None:
    """Refuse a log blocked before moving: it starts at rest with the current at its maximum."""
    t, q, i_a = log.time_s, log.position_deg, log.current_a
    n = q.size
    first = segs[0][0] if segs else n
    lead = slice(0, max(first, 1))
    if first > 0 or not segs:
        i_lead = float(np.median(np.abs(i_a[lead])))
        i_max = float(np.percentile(np.abs(i_a), 99.5))
        if i_lead >= 0.8 * i_max and i_lead >= 2 * min_rise_a:
            raise ContactBeforeMovementError(
                f"current {i_lead:.3f} A (the log's maximum is {i_max:.3f} A) from the first sample while the motor "
                "stood "
                f"at {q[0]:.2f} deg for {t[max(first - 1, 0)] - t[0]:.2f} s: blocked before moving"
            )


def find_sweeps(log: DecodedLog, rest_speed_deg_s: float, min_travel_deg: float, min_rise_a: float):
    """The sweeps of a decoded log: ``(start, end, direction, median speed)`` each (end inclusive).

    The velocity window is ``max(0.05 s, 1.5 sample periods)`` (centred).

    Raises
    ------
    ContactBeforeMovementError
        The log starts at rest with the current at its maximum (blocked before moving).
    TooFewSamplesError
        No sweep of ``min_travel_deg`` at more than ``rest_speed_deg_s``.
    """
    t, q = log.time_s, log.position_deg
    period = float(np.median(log.dt_s))
    half_window = max(0.05, 1.5 * period)
    segs = _segments(t, q, log.goal_deg, rest_speed_deg_s, half_window, min_travel_deg)
    _refuse_blocked_start(log, segs, min_rise_a)
    if not segs:
        raise TooFewSamplesError(
            f"no sweep found: the motor never moved {min_travel_deg} deg at more than "
            f"{rest_speed_deg_s} deg/s ({q.size} samples over {q.max() - q.min():.2f} deg)"
        )
    return segs
