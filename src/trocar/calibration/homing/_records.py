"""The records and parameters of sensorless homing (Yi, sections 3.2, 4.2.2-4.2.5).

:class:`HomingSample` (what the servo measures), :class:`HomingCommand` (what the state machine asks of it),
:class:`HomingConfig` (the parameters of both methods), :class:`Contact` (a detected wall contact) and
:class:`HomingResult` (the home and how it was found). Re-exported by :mod:`trocar.calibration.homing`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from trocar._contract import Record
from trocar.errors import ValidationError

METHODS = ("baseline", "improved")


@dataclass(frozen=True)
class HomingSample(Record):
    """One measurement: time (s), motor position (rad), signed motor current (A)."""

    time_s: float
    position_rad: float
    current_a: float


@dataclass(frozen=True)
class HomingCommand(Record):
    """What the machine asks of the servo; ``None`` fields mean "leave unchanged".

    ``t_sample_s`` is the time of the sample the command answers (stamped by
    :meth:`HomingStateMachine.step`; ``-inf`` for a command made by hand), so that a plant reading a held
    command applies it once. It takes no part in equality.
    """

    goal_position_rad: float | None = None
    profile_velocity_rad_s: float | None = None
    torque: bool | None = None
    done: bool = False
    t_sample_s: float = field(default=-math.inf, compare=False)


@dataclass(frozen=True)
class ServoCommandInputs(Record):
    """The input of a servo block: the homing state machine's latest command (held between its steps;
    the block applies a command once, by its ``t_sample_s``)."""

    command: HomingCommand


@dataclass(frozen=True)
class HomingConfig:
    """Parameters of both homing methods (angles in degrees, currents in A, times in s).

    ``contact_current_a`` is the report's ``I_contact`` of the configuration (4.2.3 step 2);
    ``no_load_current_a`` its ``I0`` (4.2.4), used by the improved method's lag compensation.
    """

    method: str = "improved"
    pairs: int = 3
    sample_period_s: float = 0.005
    baseline_speed_deg_s: float = 60.0
    fast_speed_deg_s: float = 120.0
    slow_speed_deg_s: float = 12.0
    slow_zone_deg: float = 3.0
    backoff_deg: float = 45.0
    max_backoffs: int = 3
    travel_limit_deg: float = 200.0
    window: int = 8
    threshold_fraction: float = 0.7
    contact_current_a: float = 1.2
    no_load_current_a: float = 0.4
    safety_current_a: float = 2.0
    baseline_settle_s: float = 0.3
    baseline_duration_s: float = 0.5
    onset_margin_a: float = 0.45
    flat_span_deg: float = 3.0
    flat_tolerance_a: float = 0.04
    fit_span_deg: float = 18.0
    min_movement_deg: float = 1.0
    stall_time_s: float = 0.5
    timeout_s: float = 0.5
    spread_tolerance_deg: float = 1.0
    max_retries: int = 2

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValidationError(f"Expected method in {METHODS}, got {self.method!r}")
        for name, low, high in (("pairs", 1, 20), ("window", 1, 200), ("max_backoffs", 0, 20), ("max_retries", 0, 10)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not low <= v <= high:
                raise ValidationError(f"Expected {name} an integer in [{low}, {high}], got {v!r}")
        if not 0.0 < self.threshold_fraction < 1.0:
            raise ValidationError(f"Expected threshold_fraction in (0, 1), got {self.threshold_fraction}")
        for name in (
            "sample_period_s",
            "baseline_speed_deg_s",
            "fast_speed_deg_s",
            "slow_speed_deg_s",
            "travel_limit_deg",
            "contact_current_a",
            "safety_current_a",
            "timeout_s",
            "spread_tolerance_deg",
            "onset_margin_a",
            "fit_span_deg",
            "stall_time_s",
            "no_load_current_a",
            "min_movement_deg",
            "slow_zone_deg",
            "backoff_deg",
            "baseline_duration_s",
            "flat_span_deg",
            "flat_tolerance_a",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValidationError(f"Expected {name} > 0 and finite, got {v!r}")
        if not (
            isinstance(self.baseline_settle_s, (int, float))
            and math.isfinite(self.baseline_settle_s)
            and self.baseline_settle_s >= 0
        ):
            raise ValidationError(f"Expected baseline_settle_s >= 0 and finite, got {self.baseline_settle_s!r}")
        if self.contact_current_a >= self.safety_current_a:
            raise ValidationError(
                f"Expected contact_current_a < safety_current_a ({self.safety_current_a} A), got "
                f"{self.contact_current_a}"
            )


@dataclass(frozen=True)
class Contact:
    """A detected wall contact.

    ``position_rad`` is the estimate used for the midpoint (after the method's corrections);
    ``detected_rad`` is the raw detection (threshold crossing or hinge onset).
    """

    direction: int
    position_rad: float
    detected_rad: float
    time_s: float
    level_a: float
    slope_a_per_rad: float
    scout: bool
    sweep: int


@dataclass(frozen=True)
class HomingResult:
    """Outcome of a homing run."""

    method: str
    home_rad: float
    contacts: tuple[Contact, ...]
    pair_homes_rad: tuple[float, ...]
    spread_rad: float
    retries: int
    duration_s: float

    @property
    def home_deg(self) -> float:
        return math.degrees(self.home_rad)

    @property
    def contact_deg(self) -> list[float]:
        """Mean contact estimate toward + and toward - (degrees), the two walls."""
        used = [c for c in self.contacts if not c.scout] or list(self.contacts)
        plus = [c.position_rad for c in used if c.direction > 0]
        minus = [c.position_rad for c in used if c.direction < 0]
        return [math.degrees(float(np.mean(plus))), math.degrees(float(np.mean(minus)))]
