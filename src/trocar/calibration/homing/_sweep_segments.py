"""Segmenting a decoded sweep log into sweeps from the motion itself (pure).

Yi, *Home position tuning for endoscopic surgical robots*, 3.2: the home is found from sweeps between
the two walls. A sweep here is a run of one direction of motion: the velocity over a centred time
window, rests where it is below ``rest_speed_deg_s``, a sweep per run of one sign (reversals),
extended to the sample where the motor stopped advancing (so a stall against a wall is cut off).
Where a goal position is logged, a sweep also ends at the first sample whose goal lies behind the
motor (the reversal was commanded).
"""

from __future__ import annotations

import numpy as np

from trocar.calibration.homing._errors import ContactBeforeMovementError, TooFewSamplesError
from trocar.calibration.homing._sweep_decode import DecodedLog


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
