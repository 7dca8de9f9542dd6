"""Yi's homing test bed in simulation: MX-106 servo, tendon-sheath, distal pulley, channel walls.

The physics behind the MX-106 emulator (:mod:`trocar.hardware.emulator`) and behind the homing
study when it runs without the pseudo-terminal. Units are SI inside; :meth:`TendonBench.read_raw`
returns raw register values exactly as the servo would (position ticks, signed 16-bit current
units), so the same quantisation reaches the homing algorithm either way.

Model (parameters and sources in :class:`TendonBenchConfig` and ``docs/homing.md``):

- servo: current-based position mode (Operating Mode 5). A profile generator moves the
  reference toward Goal Position at Profile Velocity; the output follows the reference as long
  as the current needed stays within Goal Current, else it stops where the current equals the
  limit. Current ``I = I0 s(omega) + tau_load / K_t`` (Yi 4.2.4, ``T = K_t (I - I0)``), with
  ``K_t = 1.27 N*m/A`` (Yi 4.1.1) and no-load current ``I0 = 0.4 A`` (Yi 4.2.4).
- transmission: :class:`trocar.instruments.tendon.TendonSheath` (capstan friction from the
  sheath's accumulated bend angle, direction-dependent stiffness, backlash).
- distal pulley tip meets the channel walls at ``home +/- contact angle`` (52.7/53.3/53.9 deg,
  Yi 3.3 Fig. 3.7), the walls being stiff springs.
- measurement: encoder quantised to 4096 ticks/turn; current with Gaussian noise, quantised
  to 3.36 mA.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field, replace

import numpy as np

from trocar.calibration.homing import HomingSample, ServoCommandInputs
from trocar.devices import dynamixel as dx
from trocar.errors import ValidationError
from trocar.instruments.tendon import (
    SHEATH_SHAPES,
    TendonSheath,
    distal_equilibrium,
    free_sliding_torque,
    sheath_bend_angle,
)
from trocar.system import GeneratorSnapshot, LeafSystem, check_rate

__all__ = [
    "TendonBenchConfig",
    "TendonBench",
    "BenchServo",
    "TendonBenchSystem",
    "CONTACT_ANGLES_DEG",
    "REPORT_CONTACT_CURRENT_A",
    "setup_config",
    "setup_seeded",
]

CONTACT_ANGLES_DEG = (52.7, 53.3, 53.9)
"""Contact angles of Yi's three wall positions (10/20/30 mm from the edge, Fig. 3.7)."""

REPORT_CONTACT_CURRENT_A = {"straight": 1.2, "half-sine": 1.5, "sine": 1.8}
"""Yi 4.2.3 step 2, measured contact currents; used as the Goal Current cap of each sheath."""

REPORT_BASELINE_CURRENT_A = {"straight": 0.5, "half-sine": 0.7, "sine": 0.8}
"""Yi 4.2.3 step 1: measured free-motion currents, from which mu, T0 and the residual bend
angle are identified (three equations, three unknowns; see ``docs/homing.md``)."""

NO_LOAD_SPEED_RAD_S = 45.0 * 2.0 * math.pi / 60.0  # 45 rev/min at 12 V (Yi 4.1.1, e-Manual)


@dataclass(frozen=True)
class TendonBenchConfig:
    """Parameters of the simulated test bed.

    Sources: [Y] Yi's report, [E] ROBOTIS e-Manual MX-106(2.0), [I] identified from [Y]'s
    baseline currents, [A] assumption (documented in docs/homing.md).
    """

    sheath: str = "straight"
    contact_deg: float = 53.3  # [Y] Fig. 3.7
    home_motor_deg: float = 180.0  # where the true home sits in motor coordinates
    torque_constant_nm_per_a: float = 1.27  # [Y] 4.1.1, 8.4 N*m / 6.6 A
    no_load_current_a: float = 0.4  # [Y] 4.2.4
    pulley_radius_m: float = 0.012  # [A]
    mu: float = 0.758  # [I]
    pretension_n: float = 21.39  # [I]
    residual_bend_rad: float = 0.3333  # [I] holders and entry bends of the "straight" sheath
    stiffness_nm_per_rad: float = 2.88  # [A] 2 r^2 * 10 kN/m (0.5 mm wire rope in series with coil sheath)
    stiffness_asymmetry: float = 0.0  # [A] k_plus = k (1 + a), k_minus = k (1 - a)
    friction_asymmetry: float = 0.0  # [A] tau_f_plus = tau_f (1 + a), tau_f_minus = tau_f (1 - a)
    backlash_deg: float = 1.0  # [A] total play (0.33 deg gear backlash [E] plus coupling/tendon slack)
    wall_stiffness_nm_per_rad: float = 30.0  # [A] ABS tip on the channel wall
    current_noise_a: float = 0.02  # [A]
    max_speed_rad_s: float = NO_LOAD_SPEED_RAD_S  # [E]
    position_gain_a_per_rad: float = 20.0  # [A] servo stiffness used only when jammed
    substep_s: float = 0.001
    jammed: bool = False  # fault: output shaft cannot move

    def __post_init__(self) -> None:
        if self.sheath not in SHEATH_SHAPES:
            raise ValidationError(f"Expected sheath in {SHEATH_SHAPES}, got {self.sheath!r}")
        if not (0.0 < self.contact_deg < 170.0):
            raise ValidationError(f"Expected contact_deg in (0, 170), got {self.contact_deg}")
        for name in ("stiffness_asymmetry", "friction_asymmetry"):
            v = getattr(self, name)
            if not -0.5 <= v <= 0.5:
                raise ValidationError(f"Expected {name} in [-0.5, 0.5], got {v}")
        if self.current_noise_a < 0:
            raise ValidationError(f"Expected current_noise_a >= 0, got {self.current_noise_a}")
        if not 0 < self.substep_s <= 0.01:
            raise ValidationError(f"Expected substep_s in (0, 0.01], got {self.substep_s}")

    @property
    def bend_angle_rad(self) -> float:
        """Total bend angle ``phi``: the shape's (Yi Fig. 3.4-3.6) plus the residual bends."""
        return sheath_bend_angle(self.sheath) + self.residual_bend_rad

    def transmission(self) -> TendonSheath:
        tau_f = free_sliding_torque(self.pretension_n, self.pulley_radius_m, self.mu, self.bend_angle_rad)
        k = self.stiffness_nm_per_rad
        return TendonSheath(
            k_plus_nm_per_rad=k * (1.0 + self.stiffness_asymmetry),
            k_minus_nm_per_rad=k * (1.0 - self.stiffness_asymmetry),
            backlash_rad=math.radians(self.backlash_deg) / 2.0,
            tau_f_plus_nm=tau_f * (1.0 + self.friction_asymmetry),
            tau_f_minus_nm=tau_f * (1.0 - self.friction_asymmetry),
        )

    def free_current_a(self, direction: int) -> float:
        """Steady free-motion current magnitude in a direction (the report's baseline current)."""
        ts = self.transmission()
        tau = ts.tau_f_plus_nm if direction > 0 else ts.tau_f_minus_nm
        return self.no_load_current_a + tau / self.torque_constant_nm_per_a


def setup_config(sheath: str, contact_deg: float, rng: np.random.Generator, **overrides) -> TendonBenchConfig:
    """A test-bed configuration with the asymmetries of one arrangement of the sheath.

    Every re-arrangement of the sheath (a configuration of Yi's study) threads the antagonistic
    tendons differently, so the two directions differ in stiffness and friction; each asymmetry is
    drawn uniformly in +/-15 % ([A]) from ``rng``.
    """
    a_k, a_f = rng.uniform(-0.15, 0.15, size=2)
    return TendonBenchConfig(
        sheath=sheath,
        contact_deg=float(contact_deg),
        stiffness_asymmetry=float(a_k),
        friction_asymmetry=float(a_f),
        **overrides,
    )


@dataclass
class TendonBench:
    """State and dynamics of the test bed; advanced by :meth:`advance`, read by :meth:`read_raw`.

    Angles are absolute motor-frame radians. The true home (distal centre between the walls,
    unloaded transmission) is at ``config.home_motor_deg``.
    """

    config: TendonBenchConfig
    q_motor: float = 0.0
    q_distal: float = 0.0
    time_s: float = 0.0
    torque_enabled: bool = False
    goal_position_rad: float = 0.0
    profile_velocity_rad_s: float = 0.0  # 0: as fast as possible
    goal_current_a: float = 2.0
    current_a: float = 0.0
    velocity_rad_s: float = 0.0
    _q_ref: float = 0.0
    _ts: TendonSheath | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self._ts = self.config.transmission()
        c = self.config
        home = math.radians(c.home_motor_deg)
        self.wall_lo = home - math.radians(c.contact_deg)
        self.wall_hi = home + math.radians(c.contact_deg)

    @classmethod
    def at_start(cls, config: TendonBenchConfig, start_offset_deg: float, distal_lag_deg: float = 0.0) -> TendonBench:
        """A bench whose motor starts ``start_offset_deg`` from home, the distal pulley lagging by
        ``distal_lag_deg`` (any state inside the hysteresis band)."""
        home = math.radians(config.home_motor_deg)
        q = home + math.radians(start_offset_deg)
        b = cls(config=config, q_motor=q, q_distal=q - math.radians(distal_lag_deg))
        b.goal_position_rad = q
        b._q_ref = q
        b.q_distal, _ = distal_equilibrium(
            b._ts, b.q_motor, b.q_distal, b.wall_lo, b.wall_hi, config.wall_stiffness_nm_per_rad
        )
        return b

    @property
    def true_home_rad(self) -> float:
        return math.radians(self.config.home_motor_deg)

    def set_goal(self, goal_position_rad: float) -> None:
        """New Goal Position: the profile restarts from the present position (a blocked motor does
        not first have to unwind a reference that ran ahead of it)."""
        self.goal_position_rad = float(goal_position_rad)
        self._q_ref = self.q_motor

    def set_torque(self, enabled: bool) -> None:
        if enabled and not self.torque_enabled:
            self._q_ref = self.q_motor
            self.goal_position_rad = self.q_motor
        self.torque_enabled = bool(enabled)
        if not enabled:
            self.current_a = 0.0

    def _current_for(self, q_m: float, q_m_prev: float, h: float) -> tuple[float, float]:
        c = self.config
        qd, tau = distal_equilibrium(
            self._ts, q_m, self.q_distal, self.wall_lo, self.wall_hi, c.wall_stiffness_nm_per_rad
        )
        omega = (q_m - q_m_prev) / h
        s = max(-1.0, min(1.0, omega / 0.02))
        return c.no_load_current_a * s + tau / c.torque_constant_nm_per_a, qd

    def advance(self, dt: float) -> None:
        """Advance the physics by ``dt`` seconds (sub-stepped at ``config.substep_s``)."""
        c = self.config
        n = max(1, int(round(dt / c.substep_s)))
        h = dt / n
        for _ in range(n):
            self.time_s += h
            q_prev = self.q_motor
            if not self.torque_enabled:
                self.current_a = 0.0
                self.velocity_rad_s = 0.0
                continue
            v = self.profile_velocity_rad_s if self.profile_velocity_rad_s > 0 else c.max_speed_rad_s
            v = min(v, c.max_speed_rad_s)
            err = self.goal_position_rad - self._q_ref
            step = max(-v * h, min(v * h, err))
            self._q_ref += step
            lim = max(self.goal_current_a, 0.0)
            if c.jammed:
                i = c.position_gain_a_per_rad * (self._q_ref - self.q_motor)
                self.current_a = max(-lim, min(lim, i))
                self.velocity_rad_s = 0.0
                continue
            target = self._q_ref
            i, qd = self._current_for(target, q_prev, h)
            if abs(i) > lim:
                lo, hi = q_prev, target
                i_lo, qd_lo = self._current_for(lo, q_prev, h)
                if abs(i_lo) > lim:
                    target, i, qd = lo, math.copysign(lim, i_lo), qd_lo
                else:
                    for _ in range(30):
                        mid = 0.5 * (lo + hi)
                        i_mid, _ = self._current_for(mid, q_prev, h)
                        if abs(i_mid) > lim:
                            hi = mid
                        else:
                            lo = mid
                    target = lo
                    i, qd = self._current_for(target, q_prev, h)
            self.q_motor = target
            self.q_distal = qd
            self.current_a = i
            self.velocity_rad_s = (self.q_motor - q_prev) / h

    def read_raw(self, rng: np.random.Generator | None) -> tuple[int, int, int]:
        """(Present Position ticks as signed int, Present Current as *unsigned* 16-bit word,
        Present Velocity units as signed int), as the MX-106 reports them."""
        c = self.config
        noise = c.current_noise_a * float(rng.standard_normal()) if (rng is not None and c.current_noise_a > 0) else 0.0
        i_meas = self.current_a + noise if self.torque_enabled else 0.0
        pos = dx.ticks_from_rad(self.q_motor)
        cur = dx.current_raw_from_amps(i_meas)
        vel = dx.velocity_raw_from_rad_s(self.velocity_rad_s) if self.velocity_rad_s != 0 else 0
        return pos, cur, vel

    def with_config(self, **changes) -> TendonBench:
        """A copy of the bench with some configuration fields changed (state kept)."""
        nb = TendonBench(
            config=replace(self.config, **changes),
            q_motor=self.q_motor,
            q_distal=self.q_distal,
            time_s=self.time_s,
            torque_enabled=self.torque_enabled,
        )
        return nb


class BenchServo:
    """The runner's servo interface on the bench directly (no pty): each read advances the physics
    by ``step_s``, exactly as the lockstep emulator does, and returns raw register words.

    ``reset()`` puts the bench (a copy of the one given, as it was given) and the generator back
    where they were at construction (the servo blocks of :mod:`trocar.hardware.homing_run` call it).
    """

    def __init__(self, bench: TendonBench, rng: np.random.Generator | None, step_s: float = 0.01) -> None:
        self.bench = bench
        self.rng = rng
        self.step_s = float(step_s)
        self._bench0 = copy.deepcopy(bench)
        self._rng0 = GeneratorSnapshot(rng) if rng is not None else None

    def reset(self) -> None:
        self.bench = copy.deepcopy(self._bench0)
        if self._rng0 is not None:
            self._rng0.restore()

    def read_raw(self) -> tuple[float, int, int]:
        self.bench.advance(self.step_s)
        pos, cur, _ = self.bench.read_raw(self.rng)
        return round(self.bench.time_s, 6), dx.to_unsigned(pos, 32), cur

    def command(self, cmd) -> int | None:
        b = self.bench
        if cmd.torque is False:
            b.set_torque(False)
            return None
        if cmd.torque is True and not b.torque_enabled:
            b.set_torque(True)
        if cmd.profile_velocity_rad_s is not None:
            units = max(1, abs(dx.velocity_raw_from_rad_s(cmd.profile_velocity_rad_s)))
            b.profile_velocity_rad_s = abs(dx.rad_s_from_velocity_raw(units))
        if cmd.goal_position_rad is not None:
            ticks = dx.ticks_from_rad(cmd.goal_position_rad)
            b.set_goal(dx.rad_from_ticks(ticks))
            return ticks
        return None

    def torque_off(self) -> None:
        self.bench.set_torque(False)


class TendonBenchSystem(LeafSystem):
    """The test bed as a periodic plant of a diagram (the contract of :mod:`trocar.system`).

    Each step at ``rate_hz`` first applies the latest servo command if it is new (its ``t_sample_s``
    later than the last one applied: a held command is applied once; an unstamped (``-inf``) or
    NaN-stamped command is never applied), quantised to register units exactly as :class:`BenchServo.command`,
    then advances the physics by one period and reads the registers as the servo reports them
    (:class:`~trocar.calibration.HomingSample`: time since the first sample, position from the signed
    ticks, current from the 16-bit word), current noise from ``rng``. ``reset()`` restores the
    bench as constructed and the generator's position.

    Parameters
    ----------
    bench : TendonBench
        The initial state (copied; the system owns its own).
    rng : numpy.random.Generator or None
        Current noise (``None``: noise-free reads).
    rate_hz : float
        Sample rate (100 Hz: ``HomingConfig.sample_period_s`` of 10 ms).
    """

    Inputs = ServoCommandInputs
    Outputs = HomingSample
    #: A non-finite goal or speed is refused by the servo model (a ValidationError naming its argument);
    #: the command stamp is not read.
    on_nan = {"*": "fault", "t_sample_s": "ignore"}

    def __init__(self, bench: TendonBench, rng: np.random.Generator | None, rate_hz: float = 100.0) -> None:
        if not isinstance(bench, TendonBench):
            raise ValidationError(f"Expected bench a TendonBench, got {type(bench).__name__}")
        self.rate_hz = check_rate(rate_hz)
        if self.rate_hz is None:
            raise ValidationError("Expected rate_hz a positive number of Hz for the bench (a periodic plant), got None")
        self._bench0 = copy.deepcopy(bench)
        self.rng = rng
        self._rng0 = GeneratorSnapshot(rng) if rng is not None else None
        self.reset()

    def reset(self) -> None:
        self.servo = BenchServo(copy.deepcopy(self._bench0), self.rng, 1.0 / self.rate_hz)
        if self._rng0 is not None:
            self._rng0.restore()
        self._t_applied = -math.inf
        self._t0: float | None = None

    @property
    def bench(self) -> TendonBench:
        return self.servo.bench

    def initial_output(self) -> HomingSample:
        b = self._bench0
        pos, cur, _ = b.read_raw(None)
        return HomingSample(0.0, dx.rad_from_ticks(pos), dx.amps_from_current_raw(cur))

    def step(self, t: float, inputs: ServoCommandInputs) -> HomingSample:
        cmd = inputs.command
        if cmd.t_sample_s > self._t_applied:  # -inf (unstamped) or NaN: never
            self._t_applied = float(cmd.t_sample_s)
            self.servo.command(cmd)
        t_s, pos_u32, cur_u16 = self.servo.read_raw()
        if self._t0 is None:
            self._t0 = t_s
        pos = dx.to_signed(pos_u32 & 0xFFFFFFFF, 32)
        return HomingSample(
            round(t_s - self._t0, 6), dx.rad_from_ticks(pos), dx.amps_from_current_raw(cur_u16 & 0xFFFF)
        )


def setup_seeded(sheath: str, contact_deg: float, setup_seed: int, **overrides) -> TendonBenchConfig:
    """:func:`setup_config` with the per-arrangement draws seeded from ``setup_seed`` and the
    configuration (``[setup_seed, sheath index, round(10 contact_deg)]``): the same physical
    test bed for a given seed, sheath and contact angle, in the study and in ``trocar home``."""
    from trocar.instruments.tendon import SHEATH_SHAPES

    if sheath not in SHEATH_SHAPES:
        raise ValidationError(f"Expected sheath in {SHEATH_SHAPES}, got {sheath!r}")
    rng = np.random.default_rng([int(setup_seed), SHEATH_SHAPES.index(sheath), int(round(contact_deg * 10))])
    return setup_config(sheath, contact_deg, rng, **overrides)
