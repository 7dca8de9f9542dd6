"""Sensorless home-position calibration from motor current (pure state machine).

Yi, *Home position tuning for endoscopic surgical robots*, sections 3.2, 4.2.2-4.2.5: the distal
pulley is swept until its tip meets one channel wall (the motor current rises), then the other,
and the home is the midpoint of the two contact angles, ``theta_home = (theta_1 + theta_2) / 2``
(4.2.5), averaged over several sweeps.

:class:`HomingStateMachine` consumes samples ``(time_s, position_rad, current_a)`` and emits
:class:`HomingCommand` objects (goal position, profile velocity, torque). It holds no clock and
does no I/O, so the same code runs on the emulator, on a servo and on a recorded log
(:func:`replay`). Two methods:

``baseline`` (the report's): moving-average filter of window 8 with its delay ``(N - 1) / 2``
samples compensated (4.2.2), baseline current ``I_b`` measured at the start, threshold
``I_th = I_b + 0.7 (I_c - I_b)`` (4.2.3, with the contact current ``I_c`` of the configuration),
stop and record the (delay-compensated) position at the threshold crossing, sweep to the other
wall, midpoint, several sweeps averaged.

``improved``: (i) the contact *onset* is found by fitting a hinge ``I = L + s max(0, d (q - q_on))``
to the raw current against position (no threshold, no filter delay); (ii) the friction lag of the
tendon-sheath is compensated per direction: in free sliding the motor leads the distal pulley by
``b + tau_f / k``, with ``tau_f = K_t (L - I0)`` (4.2.4) and ``k = K_t s`` from the post-contact
slope, so each onset is corrected by ``(L - I0) / s`` (the backlash ``b`` is common to both
directions and cancels in the midpoint); (iii) after a fast scouting pair, the approach slows down
near the predicted contact. The report's limitation (5.2.5, "simple averaging assumes a linear and
symmetric response") is what (ii) removes.

Errors (each names what happened and where): :class:`NoContactError`,
:class:`ContactBeforeMovementError`, :class:`SafetyLimitError`, :class:`CommunicationTimeoutError`,
:class:`InconsistentSweepsError` (and, for logs, :class:`SingleWallError`, :class:`TooFewSamplesError`,
:class:`TimestampError`, :class:`PositionJumpError`; all defined in ``_errors``). When one is
raised the caller must switch torque off (the hardware runner does so in a ``finally``);
:attr:`HomingStateMachine.final_command` is ``torque=False`` after any failure.

This module holds the state machine, :func:`replay`, and the contact detection the two methods run, as pure
functions (Yi 4.2.2-4.2.4): the baseline method's moving average (:func:`moving_average`, 4.2.2), threshold
(:func:`threshold_current`, 4.2.3) and delay-compensated threshold crossing (:func:`detect_threshold_contact`);
the improved method's least-squares hinge fit of the contact onset (:func:`fit_contact_onset`). The records and
the configuration are defined in ``_records``, and :func:`analyse_log`, which finds the home in *any* recorded
sweep log, in ``_log_analysis``. All are imported from the package, :mod:`trocar.calibration.homing`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from trocar._contract import EVENT, LeafSystem
from trocar.calibration.homing._errors import (
    CommunicationTimeoutError,
    ContactBeforeMovementError,
    HomingError,
    InconsistentSweepsError,
    NoContactError,
    SafetyLimitError,
)
from trocar.calibration.homing._records import Contact, HomingCommand, HomingConfig, HomingResult, HomingSample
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


@dataclass
class _Sweep:
    direction: int
    index: int
    scout: bool
    start_pos: float
    start_time: float
    slow_from: float | None  # direction-signed position where the slow approach begins
    positions: list[float] = field(default_factory=list)
    currents: list[float] = field(default_factory=list)  # direction-signed
    times: list[float] = field(default_factory=list)
    slowed: bool = False
    level_a: float | None = None
    level_index: int | None = None


class HomingStateMachine(LeafSystem):
    """Pure homing state machine: ``step(t, sample) -> HomingCommand`` (a leaf system of :mod:`trocar.system`).

    Event-driven: it consumes one :class:`HomingSample` per step (``t`` is the executor's time; the
    machine uses the sample's own ``time_s``, so a replayed log gives the same result under any
    clock). Every returned command is stamped with the sample's time (``t_sample_s``).

    Bad input: a non-finite sample, a gap longer than ``timeout_s`` or a current above the safety
    limit *fails* the homing: the step raises the named :class:`HomingError` (the run stops) and
    :attr:`final_command` turns the torque off. After ``done`` or ``failed`` every step returns
    :attr:`final_command`. ``reset()`` returns to ``idle``.

    Parameters
    ----------
    config : HomingConfig

    Attributes
    ----------
    state : str
        ``"idle"``, ``"sweeping"``, ``"done"`` or ``"failed"``.
    result_ : HomingResult or None
        Set when ``state == "done"``.
    final_command : HomingCommand or None
        Torque-off command after a failure, the move to home after success.
    """

    Inputs = HomingSample
    Outputs = HomingCommand
    on_nan = "fault"  # a non-finite sample fails the homing (CommunicationTimeoutError)
    rate_hz = EVENT

    def __init__(self, config: HomingConfig) -> None:
        if not isinstance(config, HomingConfig):
            raise ValidationError(f"Expected config a HomingConfig, got {type(config).__name__}")
        self.config = config
        self.reset()

    def initial_output(self) -> HomingCommand:
        """Before the first sample: no request."""
        return HomingCommand()

    def reset(self) -> None:
        """Back to ``idle`` with no contacts (a fresh machine with the same configuration)."""
        self.state = "idle"
        self._final_out: HomingCommand | None = None
        self.result_: HomingResult | None = None
        self.final_command: HomingCommand | None = None
        self.error_: HomingError | None = None
        self._contacts: list[Contact] = []
        self._sweep: _Sweep | None = None
        self._sweep_count = 0
        self._baseline_a: float | None = None
        self._last_time: float | None = None
        self._start_time = 0.0
        self._retries = 0
        self._rejected: list[float] = []
        self._backoff: tuple[int, float] | None = None
        self._backoffs = 0

    @property
    def contacts(self) -> tuple[Contact, ...]:
        """Contacts detected so far (current estimates)."""
        return tuple(self._contacts)

    # ------------------------------------------------------------------ helpers
    def _fail(self, exc: HomingError) -> HomingError:
        self.state = "failed"
        self.error_ = exc
        self.final_command = HomingCommand(torque=False, done=True)
        return exc

    def _speed(self, fast: bool) -> float:
        c = self.config
        if c.method == "baseline":
            return math.radians(c.baseline_speed_deg_s)
        return math.radians(c.fast_speed_deg_s if fast else c.slow_speed_deg_s)

    def _dir_name(self, d: int) -> str:
        return "+" if d > 0 else "-"

    def _start_sweep(self, direction: int, pos: float, t: float) -> HomingCommand:
        c = self.config
        scout = c.method == "improved" and not any(ct.direction == direction for ct in self._contacts)
        slow_from = None
        if c.method == "improved" and not scout:
            prev = [ct.detected_rad for ct in self._contacts if ct.direction == direction]
            slow_from = direction * prev[-1] - math.radians(c.slow_zone_deg)
        self._sweep = _Sweep(direction, self._sweep_count, scout, pos, t, slow_from)
        self._sweep_count += 1
        goal = pos + direction * math.radians(c.travel_limit_deg)
        fast = c.method == "baseline" or scout or slow_from is None or direction * pos < slow_from
        if c.method == "improved" and not fast:
            self._sweep.slowed = True
        return HomingCommand(goal_position_rad=goal, profile_velocity_rad_s=self._speed(fast), torque=True)

    def _stalled(self, sw: _Sweep) -> bool:
        """The motor has not advanced for ``stall_time_s`` (current-limited against a wall)."""
        c = self.config
        if not sw.times or sw.times[-1] - sw.start_time < c.stall_time_s:
            return False
        t_from = sw.times[-1] - c.stall_time_s
        k = int(np.searchsorted(np.asarray(sw.times), t_from))
        return sw.direction * (sw.positions[-1] - sw.positions[k]) < math.radians(c.min_movement_deg) / 4

    def _pooled(self, direction: int) -> tuple[float, float]:
        """Mean free level and post-contact slope of all contacts toward ``direction``."""
        cts = [ct for ct in self._contacts if ct.direction == direction and ct.slope_a_per_rad > 0]
        if any(not ct.scout for ct in cts):
            cts = [ct for ct in cts if not ct.scout]
        if not cts:
            return self.config.no_load_current_a, math.inf
        return float(np.mean([ct.level_a for ct in cts])), float(np.mean([ct.slope_a_per_rad for ct in cts]))

    def _position(self, ct: Contact) -> float:
        """Contact estimate of the improved method with the pooled per-direction lag
        ``(L - I0) / s`` (the motor's lead over the distal pulley in free sliding, less the
        backlash common to both directions)."""
        if self.config.method == "baseline":
            return ct.detected_rad
        level, slope = self._pooled(ct.direction)
        lag = (level - self.config.no_load_current_a) / slope if math.isfinite(slope) else 0.0
        return ct.detected_rad - ct.direction * lag

    # ------------------------------------------------------------------ main step
    def step(self, t: float, sample: HomingSample) -> HomingCommand:
        """Consume one sample and return the command for the servo (may be empty), stamped with the
        sample's time. ``t`` (s) is the executor's time (unused: the sample carries its own)."""
        if self.state in ("done", "failed"):  # the final command, stamped once (a plant applies it once)
            if self._final_out is None:
                self._final_out = replace(
                    self.final_command or HomingCommand(done=True), t_sample_s=float(sample.time_s)
                )
            return self._final_out
        out = replace(self._step(sample), t_sample_s=float(sample.time_s))
        if self.state in ("done", "failed"):
            self._final_out = out
        return out

    def _step(self, sample: HomingSample) -> HomingCommand:
        if self.state in ("done", "failed"):
            return self.final_command or HomingCommand(done=True)
        t, q, i = self._checked(sample)
        if self.state == "idle":
            self.state = "sweeping"
            self._start_time = t
            return self._start_sweep(+1, q, t)
        if self._backoff is not None:
            return self._backing_off(q, t)
        sw = self._sweep
        assert sw is not None
        self._record(sw, q, i, t)
        if not self._moving(sw, q, t):
            return HomingCommand()
        if self.config.method == "baseline":
            cmd, contact = HomingCommand(), self._threshold_contact(sw, q, t)
        else:
            cmd, contact = self._improved_contact(sw, q, t)
        if contact is None:
            return cmd
        return self._on_contact(contact, q, t)

    # ------------------------------------------------------------------ the steps of a step
    def _where(self) -> str:
        """Where the machine is, for an error message: the sweep and its direction, or the start."""
        sw = self._sweep
        return f"sweep {sw.index} toward {self._dir_name(sw.direction)}" if sw else "start"

    def _checked(self, sample: HomingSample) -> tuple[float, float, float]:
        """The sample as floats ``(t, q, I)``; fails on a non-finite sample, a gap over ``timeout_s`` or a
        current over the safety limit (the machine's bad-input rules)."""
        c = self.config
        t, q, i = float(sample.time_s), float(sample.position_rad), float(sample.current_a)
        if not (math.isfinite(t) and math.isfinite(q) and math.isfinite(i)):
            raise self._fail(CommunicationTimeoutError(f"non-finite sample t={t}, q={q}, I={i}"))
        if self._last_time is not None and t - self._last_time > c.timeout_s:
            raise self._fail(
                CommunicationTimeoutError(
                    f"no sample for {t - self._last_time:.3f} s (limit {c.timeout_s} s) during {self._where()}, at "
                    f"{math.degrees(q):.2f} deg"
                )
            )
        self._last_time = t
        if abs(i) > c.safety_current_a:
            raise self._fail(
                SafetyLimitError(
                    f"current {i:.3f} A above the safety limit {c.safety_current_a} A during {self._where()}, at "
                    f"{math.degrees(q):.2f} deg, t={t:.3f} s"
                )
            )
        return t, q, i

    def _backing_off(self, q: float, t: float) -> HomingCommand:
        """During a back-off: the next sweep once the motor is back at the target (or after 3 s), else nothing."""
        d_next, target = self._backoff
        if -d_next * (q - target) >= -math.radians(0.5) or t - self._backoff_t > 3.0:
            self._backoff = None
            return self._start_sweep(d_next, q, t)
        return HomingCommand()

    def _record(self, sw: _Sweep, q: float, i: float, t: float) -> None:
        """Append the sample to the sweep (current signed in the sweep direction); the baseline method
        measures its baseline current ``I_b`` once the settling time is over (4.2.3 step 1)."""
        c = self.config
        sw.positions.append(q)
        sw.currents.append(sw.direction * i)
        sw.times.append(t)
        if c.method == "baseline" and self._baseline_a is None:
            if t - sw.start_time >= c.baseline_settle_s + c.baseline_duration_s:
                sel = [y for y, tt in zip(sw.currents, sw.times) if tt - sw.start_time >= c.baseline_settle_s]
                self._baseline_a = float(np.mean(sel)) if sel else float(sw.currents[-1])

    def _moving(self, sw: _Sweep, q: float, t: float) -> bool:
        """Whether the sweep has moved far enough to look for a contact; fails if it is blocked before moving
        (:class:`ContactBeforeMovementError`) or has gone the whole travel limit without one
        (:class:`NoContactError`)."""
        c = self.config
        d = sw.direction
        moved = d * (q - sw.start_pos)
        elapsed = t - sw.start_time
        if moved < math.radians(c.min_movement_deg):
            ma_now = float(np.mean(sw.currents[-c.window :]))
            high = ma_now >= threshold_current(c.no_load_current_a, c.contact_current_a, c.threshold_fraction)
            if elapsed > c.stall_time_s and (high or moved < math.radians(c.min_movement_deg) / 4):
                raise self._fail(
                    ContactBeforeMovementError(
                        f"motor moved {math.degrees(moved):.2f} deg in {elapsed:.2f} s at the start of sweep "
                        f"{sw.index} "
                        f"toward {self._dir_name(d)} (current {d * ma_now:.3f} A), from "
                        f"{math.degrees(sw.start_pos):.2f} deg"
                    )
                )
            return False
        if moved > math.radians(c.travel_limit_deg) - math.radians(0.5):
            raise self._fail(
                NoContactError(
                    f"no contact within {c.travel_limit_deg} deg of travel in sweep {sw.index} toward "
                    f"{self._dir_name(d)}, from {math.degrees(sw.start_pos):.2f} deg to {math.degrees(q):.2f} deg"
                )
            )
        return True

    def _threshold_contact(self, sw: _Sweep, q: float, t: float) -> Contact | None:
        """The baseline method (4.2.2-4.2.3): a contact where the moving average crosses ``I_th`` (or the motor
        stalls), at the delay-compensated position; None before the baseline is measured or the crossing."""
        c = self.config
        if self._baseline_a is None:
            return None
        n = len(sw.currents)
        i_th = threshold_current(self._baseline_a, c.contact_current_a, c.threshold_fraction)
        k0 = max(0, n - c.window)
        ma = float(np.mean(sw.currents[k0:]))
        if not (ma >= i_th or self._stalled(sw)):
            return None
        hit = detect_threshold_contact(sw.positions, sw.currents, i_th, c.window)
        k, pos = hit if hit is not None else (n - 1, q)
        return Contact(sw.direction, pos, pos, t, self._baseline_a, 0.0, False, sw.index)

    def _improved_contact(self, sw: _Sweep, q: float, t: float) -> tuple[HomingCommand, Contact | None]:
        """The improved method: slow down near the predicted wall, back off if the wall comes before the free
        level, measure the free level, then fit the onset once the current rises; returns the command and
        the contact (None until it is found)."""
        c = self.config
        cmd = self._slow_down(sw, q)
        ma = moving_average(sw.currents, c.window)
        if sw.level_a is None and (self._stalled(sw) or ma[-1] >= 0.9 * c.contact_current_a):
            return self._back_off(sw, q, t), None
        if sw.level_a is None:
            self._measure_level(sw, ma)
        elif ma[-1] > sw.level_a + c.onset_margin_a or self._stalled(sw):
            return cmd, self._fitted_contact(sw, t)
        return cmd, None

    def _slow_down(self, sw: _Sweep, q: float) -> HomingCommand:
        """The slow approach's command once the sweep reaches ``slow_from`` (once a sweep), else nothing."""
        c = self.config
        d = sw.direction
        if not sw.slowed and sw.slow_from is not None and d * q >= sw.slow_from:
            sw.slowed = True
            return HomingCommand(
                goal_position_rad=sw.start_pos + d * math.radians(c.travel_limit_deg),
                profile_velocity_rad_s=self._speed(False),
            )
        return HomingCommand()

    def _back_off(self, sw: _Sweep, q: float, t: float) -> HomingCommand:
        """Contact before the free level could be measured (a start close to the wall): move back by
        ``backoff_deg`` and sweep again; fails after ``max_backoffs``."""
        c = self.config
        d = sw.direction
        if self._backoffs >= c.max_backoffs:
            raise self._fail(
                NoContactError(
                    f"contact reached before a free-sliding level could be measured in sweep {sw.index} toward "
                    f"{self._dir_name(d)} at {math.degrees(q):.2f} deg, after {self._backoffs} back-offs"
                )
            )
        self._backoffs += 1
        target = q - d * math.radians(c.backoff_deg)
        self._backoff = (d, target)
        self._backoff_t = t
        return HomingCommand(goal_position_rad=target, profile_velocity_rad_s=self._speed(True))

    def _measure_level(self, sw: _Sweep, ma: np.ndarray) -> None:
        """The free plateau: the smoothed current flat over ``flat_span_deg`` of motion sets the sweep's
        free-sliding level ``L`` and where it starts."""
        c = self.config
        n = len(sw.currents)
        span = math.radians(c.flat_span_deg)
        qd = sw.direction * np.asarray(sw.positions)
        j = min(int(np.searchsorted(np.maximum.accumulate(qd), qd[-1] - span)), n - 2 * c.window)
        if j > 0 and qd[-1] - qd[0] > span:
            seg = ma[j:]
            # noise from first differences (Gaussian: median |diff| = 0.954 sigma)
            sigma = float(np.median(np.abs(np.diff(sw.currents[j:])))) / 0.954
            tol = max(c.flat_tolerance_a, 6.0 * sigma / math.sqrt(c.window))
            if float(seg.max() - seg.min()) < tol:
                sw.level_a = float(np.median(sw.currents[j:]))
                sw.level_index = j

    def _fitted_contact(self, sw: _Sweep, t: float) -> Contact:
        """The hinge fit of the last ``fit_span_deg`` before the stop (:func:`fit_contact_onset`) and its
        friction-lag correction ``(L - I0) / s`` (4.2.4)."""
        c = self.config
        d = sw.direction
        n = len(sw.currents)
        lo_q = d * sw.positions[-1] - math.radians(c.fit_span_deg)
        # the last `window` samples decided the stop (selection bias): leave them out of the fit
        js = [k for k in range(sw.level_index or 0, n - c.window) if d * sw.positions[k] >= lo_q]
        pq = [sw.positions[k] for k in js]
        pc = [sw.currents[k] for k in js]
        q_on, level, slope = fit_contact_onset(pq, pc, d)
        lag = (level - c.no_load_current_a) / slope if slope > 0 else 0.0
        return Contact(d, q_on - d * lag, q_on, t, level, slope, sw.scout, sw.index)

    def _on_contact(self, contact: Contact, q: float, t: float) -> HomingCommand:
        c = self.config
        self._contacts.append(contact)
        if c.method == "improved":
            self._contacts = [replace(ct, position_rad=self._position(ct)) for ct in self._contacts]
        used = [ct for ct in self._contacts if not ct.scout]
        plus = [ct for ct in used if ct.direction > 0]
        minus = [ct for ct in used if ct.direction < 0]
        npairs = min(len(plus), len(minus))
        if npairs >= c.pairs and len(plus) == len(minus):
            homes = [0.5 * (p.position_rad + m.position_rad) for p, m in zip(plus[-c.pairs :], minus[-c.pairs :])]
            spread = max(homes) - min(homes)
            if spread > math.radians(c.spread_tolerance_deg):
                if self._retries >= c.max_retries:
                    raise self._fail(
                        InconsistentSweepsError(
                            f"home estimates of the last {c.pairs} sweep pairs spread {math.degrees(spread):.2f} deg "
                            f"(tolerance {c.spread_tolerance_deg} deg) after {self._retries} retries; estimates "
                            f"{', '.join(f'{math.degrees(h):.2f}' for h in homes)} deg"
                        )
                    )
                self._retries += 1
                for ct in used:
                    self._contacts.remove(ct)
                    self._rejected.append(ct.position_rad)
            else:
                home = float(np.mean(homes))
                self.state = "done"
                self.result_ = HomingResult(
                    c.method, home, tuple(self._contacts), tuple(homes), spread, self._retries, t - self._start_time
                )
                self.final_command = HomingCommand(
                    goal_position_rad=home, profile_velocity_rad_s=self._speed(True), torque=True, done=True
                )
                return self.final_command
        return self._start_sweep(-contact.direction, q, t)


def replay(samples: Iterable[HomingSample], config: HomingConfig) -> tuple[HomingResult, list[HomingCommand]]:
    """Run the state machine over recorded samples; returns the result and the commands emitted.

    Raises the machine's :class:`HomingError` if the log ends in a failure, or
    :class:`HomingError` if it ends before homing finished.
    """
    m = HomingStateMachine(config)
    cmds = []
    for s in samples:
        cmds.append(m.step(s.time_s, s))
        if m.state == "done":
            break
    if m.result_ is None:
        raise HomingError(f"log ended before homing finished ({len(cmds)} samples, state {m.state})")
    return m.result_, cmds
