"""A safety monitor for the servo loop, with dVRK-like explicit states (pure state machine).

Every servo loop passes the controller's requested wrist setpoint through
:meth:`SafetyMonitor.step` before it reaches the robot's inner loop. States and transitions::

    ENABLED --(non-finite input | a sample older than max_sample_age_s)--> HOLD
    HOLD    --(all inputs finite and fresh)---------------------------------> ENABLED
    ENABLED | HOLD --(|setpoint - measured wrist| on an axis > limit)-------> FAULT
    FAULT   --(acknowledge(), an explicit operator action)------------------> ENABLED

- HOLD: the setpoint sent to the robot stays where it was (the watchdog of dVRK's
  ``mtsIntuitiveResearchKit``: stale sensor data never moves the arm).
- FAULT: the setpoint is frozen, the fault is reported once (``event == "fault"`` with the axis and
  the error), later steps report no new event, and nothing but :meth:`acknowledge` leaves FAULT.
- In ENABLED, the setpoint moves toward the request at most ``max_speed_m_s * dt`` per step
  (``dt`` since the previous step, capped at ``max_sample_age_s`` so a late step after a gap
  cannot jump; the first step may not move it at all), so the commanded wrist speed is bounded
  whatever the controller asks. A non-finite time holds, like a non-finite input.

The monitor holds its state (current setpoint, state, time of the last step); ``step`` is
deterministic given its inputs, so it can be replayed from a log.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from enum import Enum

import numpy as np

from trocar._contract import EVENT, LeafSystem, Record, check_rate, finite3
from trocar._validation import check_positive, check_vector
from trocar.errors import ValidationError

__all__ = ["SafetyState", "SafetyInputs", "SafetyOutputs", "SafetyMonitor", "EVENTS"]


class SafetyState(str, Enum):
    """Explicit states of :class:`SafetyMonitor`."""

    ENABLED = "ENABLED"
    HOLD = "HOLD"
    FAULT = "FAULT"


EVENTS = ("", "hold_stale", "hold_nonfinite", "resumed", "fault", "speed_limited")
"""Values of :attr:`SafetyOutputs.event` (``""``: nothing new)."""

_AXES = ("x", "y", "z")


@dataclass(frozen=True)
class SafetyInputs(Record):
    """One servo tick of the monitor.

    Attributes
    ----------
    p_wrist_requested_world : ndarray, shape (3,), m
        The controller's requested wrist setpoint.
    p_wrist_measured_world : ndarray, shape (3,), m
        The measured wrist position.
    sample_times_s : tuple of float
        Time stamps of the sensor samples this tick relies on (wrist, tip, ...), s.
    """

    p_wrist_requested_world: np.ndarray
    p_wrist_measured_world: np.ndarray
    sample_times_s: tuple = ()


@dataclass(frozen=True)
class SafetyOutputs(Record):
    """What the monitor lets through.

    Attributes
    ----------
    state : SafetyState
    p_wrist_setpoint_world : ndarray, shape (3,), m
        The setpoint to send to the robot's inner loop.
    event : str
        One of :data:`EVENTS`: the transition (or speed limiting) that happened at this step.
    fault_axis : str or None
        ``"x"``, ``"y"`` or ``"z"`` of the tracking-error fault (on the step that reports it, and after).
    message : str
        Human-readable description of ``event`` (empty when none).
    """

    state: SafetyState
    p_wrist_setpoint_world: np.ndarray
    event: str
    fault_axis: str | None
    message: str


class SafetyMonitor(LeafSystem):
    """Watchdog, tracking-error limit and speed bound on the wrist setpoint (see module docstring).

    A leaf system (:mod:`trocar.system`): NaN inputs hold (``event="hold_nonfinite"``, the setpoint
    stays, outputs finite); a stale sample (older than ``max_sample_age_s``, by the sample times the
    inputs carry) holds (``"hold_stale"``); an out-of-order sample is stale or fresh by the same rule.

    Parameters
    ----------
    p_wrist_initial_world : array-like, shape (3,), m
        Setpoint before the first step (where the robot is).
    max_sample_age_s : float
        A sample older than this puts the loop in HOLD (30 ms by default).
    tracking_error_limit_m : float or array-like, shape (3,), m
        Per-axis limit of ``|setpoint - measured wrist|``; exceeded -> FAULT.
    max_speed_m_s : float
        Bound on the commanded wrist speed.
    rate_hz : float or None
        Declared rate (default event-driven: stepped once per controller output).
    """

    Inputs = SafetyInputs
    Outputs = SafetyOutputs
    on_nan = "hold"
    on_stale = "fallback"

    def __init__(
        self,
        p_wrist_initial_world,
        *,
        max_sample_age_s: float = 0.030,
        tracking_error_limit_m=0.010,
        max_speed_m_s: float = 0.2,
        rate_hz: float | None = EVENT,
    ):
        self.rate_hz = check_rate(rate_hz)
        self.max_sample_age_s = check_positive(max_sample_age_s, "max_sample_age_s")
        raw = np.asarray(tracking_error_limit_m, dtype=np.float64)
        if raw.shape not in ((), (1,), (3,)):
            raise ValidationError(f"Expected tracking_error_limit_m as a scalar or shape (3,), got shape {raw.shape}")
        lim = np.broadcast_to(raw, (3,)).copy()
        if not (np.all(np.isfinite(lim)) and np.all(lim > 0)):
            raise ValidationError(f"Expected tracking_error_limit_m > 0 per axis, got {lim.tolist()}")
        self.tracking_error_limit_m = lim
        self.max_speed_m_s = check_positive(max_speed_m_s, "max_speed_m_s")
        self._initial = check_vector(p_wrist_initial_world, "p_wrist_initial_world").copy()
        self.reset()

    def reset(self) -> None:
        """Back to ENABLED at the initial setpoint, with no history."""
        self.state = SafetyState.ENABLED
        self.setpoint = self._initial.copy()
        self.fault_axis: str | None = None
        self._t_prev: float | None = None
        self.faults_reported = 0

    def initial_output(self) -> SafetyOutputs:
        """Before the first step: ENABLED at the initial setpoint."""
        sp = self._initial.copy()
        sp.flags.writeable = False
        return SafetyOutputs(SafetyState.ENABLED, sp, "", None, "")

    def acknowledge(self, p_wrist_measured_world) -> None:
        """Explicit recovery from FAULT: re-enable with the setpoint at the measured wrist."""
        p = check_vector(p_wrist_measured_world, "p_wrist_measured_world")
        self.state = SafetyState.ENABLED
        self.setpoint = p.copy()
        self.fault_axis = None
        self._t_prev = None

    def _out(self, event: str, message: str = "") -> SafetyOutputs:
        sp = self.setpoint.copy()
        sp.flags.writeable = False
        return SafetyOutputs(self.state, sp, event, self.fault_axis, message)

    def step(self, t: float, inputs: SafetyInputs) -> SafetyOutputs:
        """Check one tick and return the setpoint to send (see the transition table)."""
        if not isinstance(inputs, SafetyInputs):
            raise ValidationError(f"Expected inputs to be SafetyInputs, got {type(inputs).__name__}")
        t = float(t)
        if not math.isfinite(t):  # a NaN clock would make the speed bound NaN, i.e. no bound
            if self.state is SafetyState.FAULT:
                return self._out("")
            return self._hold("hold_nonfinite", f"non-finite time t={t}; setpoint held")
        # A late step (a gap in the loop) may move at most what one watchdog period allows.
        dt = 0.0 if self._t_prev is None else min(max(t - self._t_prev, 0.0), self.max_sample_age_s)
        self._t_prev = t
        if self.state is SafetyState.FAULT:
            return self._out("")
        measured = finite3(inputs.p_wrist_measured_world)
        requested = finite3(inputs.p_wrist_requested_world)
        times = tuple(inputs.sample_times_s or ())
        if (
            measured is None
            or requested is None
            or not all(isinstance(x, numbers.Real) and math.isfinite(x) for x in times)
        ):
            return self._hold("hold_nonfinite", "rejected a non-finite input; setpoint held")
        err = np.abs(self.setpoint - measured)
        over = err > self.tracking_error_limit_m
        if over.any():
            k = int(np.argmax(err / self.tracking_error_limit_m))
            self.state = SafetyState.FAULT
            self.fault_axis = _AXES[k]
            self.faults_reported += 1
            return self._out(
                "fault",
                f"tracking error on axis {_AXES[k]}: |setpoint - measured| = {err[k] * 1e3:.3f} mm > limit "
                f"{self.tracking_error_limit_m[k] * 1e3:.3f} mm",
            )
        oldest = min(times) if times else t
        if t - oldest > self.max_sample_age_s:
            return self._hold(
                "hold_stale",
                f"sensor sample {1e3 * (t - oldest):.1f} ms old > {1e3 * self.max_sample_age_s:.1f} ms; setpoint held",
            )
        event = ""
        if self.state is SafetyState.HOLD:
            self.state = SafetyState.ENABLED
            event = "resumed"
        d = requested - self.setpoint
        n = math.sqrt(float(d @ d))
        max_move = self.max_speed_m_s * dt
        if n > max_move:
            self.setpoint = self.setpoint + d * (max_move / n)
            return self._out(
                event or "speed_limited",
                "" if event else f"setpoint change {n * 1e3:.3f} mm limited to {max_move * 1e3:.3f} mm",
            )
        self.setpoint = requested.copy()
        return self._out(event)

    def _hold(self, event: str, message: str) -> SafetyOutputs:
        was = self.state
        self.state = SafetyState.HOLD
        return self._out(event if was is not SafetyState.HOLD else "", message)
