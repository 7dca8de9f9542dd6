"""The offset-circle tracking test as blocks (Sec. 2.4): its records, the trajectory source, the
joint PIDs, the joint drives with their encoders, the optical tracker, and the diagram that wires them
(:func:`make_tracking_bench`, :func:`build_tracking_diagram`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trocar._contract import NAN3
from trocar.devices.haptic import HapticInterface
from trocar.errors import ValidationError
from trocar.sim.haptic.kernels import _drive_state_into, _pid_update, _plant_step
from trocar.sim.haptic.tracking._setup import TrackingConfig, _prepare, true_tip_world
from trocar.system import (
    Diagram,
    DiagramBuilder,
    GeneratorSnapshot,
    LeafSystem,
    Record,
    Recorder,
    all_finite,
    check_finite,
    check_rate,
    freeze_array,
)


@dataclass(frozen=True)
class JointSetpoint(Record):
    """Desired joints ``(q1, q2, q4)`` (pitch, yaw, insertion pinion angle), rad."""

    q_des_rad: np.ndarray


@dataclass(frozen=True)
class DriveState(Record):
    """The drives after a period: motor-side and link-side angles ``(q1, q2, q4)`` and the motor
    encoders' readings (quantised, with the homing offsets), rad."""

    x_motor_rad: np.ndarray
    x_link_rad: np.ndarray
    q_encoder_rad: np.ndarray


@dataclass(frozen=True)
class JointTorques(Record):
    """Joint torque commands ``(pitch, yaw, insertion)``, N*m (at the joint)."""

    tau_nm: np.ndarray


@dataclass(frozen=True)
class PIDInputs(Record):
    q_des_rad: np.ndarray
    q_encoder_rad: np.ndarray


@dataclass(frozen=True)
class TipTrackerInputs(Record):
    x_link_rad: np.ndarray


@dataclass(frozen=True)
class OpticalTipSample(Record):
    """One optical-tracker sample: its time and the tip in the tracker frame, m (before the first:
    time ``-inf`` and a NaN tip)."""

    t_sample_s: float
    p_tip_tracker: np.ndarray


class JointTrajectorySource(LeafSystem):
    """The desired joint trajectory as a periodic source: row ``round(t * rate)`` of a table
    computed once by inverse kinematics (eq. (9)); the last row is held after its end. No inputs."""

    Outputs = JointSetpoint

    on_nan = "none"

    def __init__(self, q_des_rad: np.ndarray, rate_hz: float) -> None:
        q = np.array(q_des_rad, dtype=float)
        if q.ndim != 2 or q.shape[1] != 3 or not np.all(np.isfinite(q)):
            raise ValidationError(f"Expected q_des_rad finite, shape (n, 3), got shape {q.shape}")
        q.flags.writeable = False
        self.q_des_rad = q
        self.rate_hz = check_rate(rate_hz)

    def initial_output(self) -> JointSetpoint:
        return JointSetpoint(self.q_des_rad[0])

    def reset(self) -> None:
        pass

    def step(self, t: float, inputs=None) -> JointSetpoint:
        k = min(int(round(t * self.rate_hz)), len(self.q_des_rad) - 1)
        return JointSetpoint(self.q_des_rad[k])


class JointPIDController(LeafSystem):
    """The independent-joint PIDs on the motor encoders (Sec. 2.4), one step per control period.

    Gains from :meth:`JointDrive.gains` (a triple pole at the design bandwidth); derivative on the
    measurement through a first-order filter at ``deriv_cut`` rad/s, torques saturated at the
    amplifier limits, conditional integration. The first measurement primes the derivative (no
    kick). Inputs are sampled synchronously each period (no sample times, so none is stale or out
    of order); a non-finite setpoint or encoder reading gives zero torque and leaves the
    controller's state unchanged (a sensor fault must not wind the integrator up).
    """

    Inputs = PIDInputs
    Outputs = JointTorques
    on_nan = "fallback"

    def __init__(
        self, gains: np.ndarray, tau_limit_nm: np.ndarray, deriv_cut_rad_s: np.ndarray, rate_hz: float
    ) -> None:
        self.gains = np.array(gains, dtype=float).reshape(3, 3)
        self.tau_limit_nm = np.array(tau_limit_nm, dtype=float).reshape(3)
        self.deriv_cut_rad_s = np.array(deriv_cut_rad_s, dtype=float).reshape(3)
        self.rate_hz = check_rate(rate_hz)
        if self.rate_hz is None:
            raise ValidationError("Expected rate_hz a positive number of Hz for the joint controllers, got None")
        self.dt_s = 1.0 / self.rate_hz
        self.reset()

    def initial_output(self) -> JointTorques:
        return JointTorques(np.zeros(3))

    def reset(self) -> None:
        self._integ = np.zeros(3)
        self._dfilt = np.zeros(3)
        self._prev: np.ndarray | None = None

    def step(self, t: float, inputs: PIDInputs) -> JointTorques:
        q_des, meas = inputs.q_des_rad, inputs.q_encoder_rad
        if self._prev is None:
            if not all_finite(meas):
                return JointTorques(np.zeros(3))
            self._prev = np.array(meas, dtype=float)
        tau = np.empty(3)
        _pid_update(
            q_des,
            meas,
            self._integ,
            self._dfilt,
            self._prev,
            self.gains,
            self.tau_limit_nm,
            self.deriv_cut_rad_s,
            self.dt_s,
            tau,
        )
        return JointTorques(freeze_array(tau, copy=False))  # fresh, filled by the kernel: kept without a copy


class JointDrivePlant(LeafSystem):
    """The three joint drives (two-mass, backlash, friction, payload gravity) with their encoders.

    Each step holds the torques for one control period and integrates it in ``substeps``, then reads the
    encoders: one numba call (:func:`~trocar.sim.haptic.kernels._plant_step`), which also writes the output
    record's three arrays (fresh ones, frozen in place: no copy). A NaN torque propagates into the
    state (a plant model has no fallback; the controller never sends one). ``reset()`` returns
    to the start state.
    """

    Inputs = JointTorques
    Outputs = DriveState

    def __init__(
        self,
        x0_rad: np.ndarray,
        P: np.ndarray,
        r_m: float,
        payload_kg: float,
        substeps: int,
        counts: np.ndarray,
        zero_offset_rad: np.ndarray,
        rate_hz: float,
    ) -> None:
        self.x0_rad = np.array(x0_rad, dtype=float).reshape(3)
        self.P = np.array(P, dtype=float)
        self.r_m = float(r_m)
        self.payload_kg = float(payload_kg)
        self.substeps = int(substeps)
        self.counts = np.array(counts, dtype=float).reshape(3)
        self.zero_offset_rad = np.array(zero_offset_rad, dtype=float).reshape(3)
        self.rate_hz = check_rate(rate_hz)
        if self.rate_hz is None or self.substeps < 1:
            raise ValidationError(
                f"Expected a periodic plant (rate_hz > 0) with substeps >= 1, got {rate_hz!r}, {substeps!r}"
            )
        self.h_s = (1.0 / self.rate_hz) / self.substeps
        self.reset()

    def _out(self) -> DriveState:
        xm, xl, enc = np.empty(3), np.empty(3), np.empty(3)
        _drive_state_into(self._xm, self._xl, self.zero_offset_rad, self.counts, xm, xl, enc)
        return DriveState(freeze_array(xm, copy=False), freeze_array(xl, copy=False), freeze_array(enc, copy=False))

    def initial_output(self) -> DriveState:
        return self._init

    def reset(self) -> None:
        self._xm = self.x0_rad.copy()
        self._xl = self.x0_rad.copy()
        self._vm = np.zeros(3)
        self._vl = np.zeros(3)
        self._init = self._out()

    def step(self, t: float, inputs: JointTorques) -> DriveState:
        xm, xl, enc = np.empty(3), np.empty(3), np.empty(3)
        _plant_step(
            self._xm,
            self._xl,
            self._vm,
            self._vl,
            inputs.tau_nm,
            self.P,
            self.r_m,
            self.payload_kg,
            self.h_s,
            self.substeps,
            self.zero_offset_rad,
            self.counts,
            xm,
            xl,
            enc,
        )
        return DriveState(freeze_array(xm, copy=False), freeze_array(xl, copy=False), freeze_array(enc, copy=False))


class OpticalTracker(LeafSystem):
    """The optical tracker (MicronTracker class, 20 Hz): the true tip (:func:`true_tip_world` of the
    link-side joints) seen through the tracker-to-base registration and the tracker's noise.

    Each step is one sample at the step time; noise from ``rng`` (three normals per sample,
    ``sigma = rms / sqrt(3)`` per axis). A non-finite joint is refused with a ``ValidationError``
    naming ``x_link_rad`` (the forward kinematics has no meaning for it; the plant gives one only
    if the simulation diverged). The joints are read synchronously (no stale or out-of-order input).
    Before the first sample the time is ``-inf`` and the tip NaN.
    """

    Inputs = TipTrackerInputs
    Outputs = OpticalTipSample
    on_nan = "raise"

    def __init__(
        self,
        cfg: TrackingConfig,
        device: HapticInterface,
        R_registration: np.ndarray,
        t_registration_m: np.ndarray,
        rng: np.random.Generator,
        rate_hz: float | None = None,
    ) -> None:
        if not isinstance(rng, np.random.Generator):
            raise ValidationError(f"Expected rng to be a numpy.random.Generator, got {type(rng).__name__}")
        self.cfg, self.device = cfg, device
        self.R_registration = np.array(R_registration, dtype=float).reshape(3, 3)
        self.t_registration_m = np.array(t_registration_m, dtype=float).reshape(3)
        self.sigma_axis_m = cfg.tracker_noise_rms_m / np.sqrt(3.0)
        self.rate_hz = check_rate(cfg.tracker_rate_hz if rate_hz is None else rate_hz)
        self.rng = rng
        self._rng0 = GeneratorSnapshot(rng)

    def initial_output(self) -> OpticalTipSample:
        return OpticalTipSample(-math.inf, NAN3)

    def reset(self) -> None:
        self._rng0.restore()

    def step(self, t: float, inputs: TipTrackerInputs) -> OpticalTipSample:
        check_finite(inputs, "x_link_rad")
        p_true = true_tip_world(self.cfg, self.device, np.asarray(inputs.x_link_rad, dtype=float)[None, :])
        p = (p_true @ self.R_registration.T) + self.t_registration_m + self.rng.normal(0.0, self.sigma_axis_m, 3)
        return OpticalTipSample(float(t), p[0])


@dataclass
class TrackingBench:
    """The blocks of one tracking trial (built by :func:`make_tracking_bench`)."""

    cfg: TrackingConfig
    device: HapticInterface
    prep: dict
    reference: JointTrajectorySource
    controller: JointPIDController
    plant: JointDrivePlant
    tracker: OpticalTracker


def make_tracking_bench(
    cfg: TrackingConfig, rng: np.random.Generator, device: HapticInterface | None = None
) -> TrackingBench:
    """Draw the trial (homing offsets, registration; then the tracker's noise as it runs, all from
    ``rng``) and build the blocks."""
    dev = device or HapticInterface()
    prep = _prepare(cfg, rng, dev)
    rate = cfg.control_rate_hz
    return TrackingBench(
        cfg,
        dev,
        prep,
        JointTrajectorySource(prep["q_des"], rate),
        JointPIDController(prep["gains"], prep["tau_lim"], prep["deriv_cut"], rate),
        JointDrivePlant(
            prep["x0"], prep["P"], prep["r"], cfg.payload_kg, int(cfg.substeps), prep["counts"], prep["zero_off"], rate
        ),
        OpticalTracker(cfg, dev, prep["reg_R"], prep["reg_t"], rng, rate / prep["tracker_step"]),
    )


def build_tracking_diagram(bench: TrackingBench) -> Diagram:
    """The tracking experiment of Sec. 2.4 as a diagram::

        reference  --q_des_rad------------------> controller
        plant      --q_encoder_rad--------------> controller
        controller --tau_nm---------------------> plant
        plant      --x_link_rad-----------------> tracker
        tracker    --t_sample_s, p_tip_tracker--> tracker_log
        plant, controller --q_encoder_rad, x_link_rad, x_motor_rad, tau_nm--> log

    Order within a control period: the reference's setpoint, the tracker's sample of the tip (on
    its 20 Hz instants), the PIDs on the encoders, the log of the state the period starts from
    with its torques, then the plant integrates the period.
    """
    rate = bench.cfg.control_rate_hz
    b = DiagramBuilder()
    b.add("reference", bench.reference)
    b.add("tracker", bench.tracker)
    b.add("tracker_log", Recorder({"t_sample_s": float, "p_tip_tracker": np.ndarray}))
    b.add("controller", bench.controller)
    b.add(
        "log",
        Recorder(
            {"q_encoder_rad": np.ndarray, "x_link_rad": np.ndarray, "x_motor_rad": np.ndarray, "tau_nm": np.ndarray},
            rate_hz=rate,
        ),
    )
    b.add("plant", bench.plant)
    b.connect("reference", "controller")
    b.connect("plant", "controller")
    b.connect("controller", "plant")
    b.connect("plant", "tracker")
    b.connect("tracker", "tracker_log")
    b.connect("plant", "log")
    b.connect("controller", "log")
    return b.build()
