"""Offset-circle tracking of the haptic interface under a 1 kg payload (Sec. 2.4, Figs. 10-11).

The experiment: a desired offset circle for the tool tip, joint trajectories from inverse
kinematics (eq. (9)), an independent-joint PID per actuator on its encoder, a 1 kg weight
hanging at the tip, the joints measured by the encoders ("control trajectory" = forward
kinematics of the encoder readings) and the tip measured by an optical tracker ("actual
trajectory").

Plant (per joint, pitch q1, yaw q2, insertion q4; roll held at 0 and not simulated): a two-mass
model reflected to the joint side,

    J_m  x_m'' = tau_u - tau_t - b_m x_m' - F_m tanh(x_m' / v_eps)
    J_l  x_l'' = tau_t + Q_g(x_l) - b_l x_l' - F_l tanh(x_l' / v_eps)
    tau_t = k dz(x_m - x_l, delta/2) + d (x_m' - x_l') [engaged]

with ``dz`` the backlash dead zone (total play ``delta``), the cable stiffness ``k`` and the
payload's generalised gravity force ``Q_g = m g dz_p/dq`` (gravity along base +z, the home
tool direction). The encoder sits on the motor (``x_m``, quantised); the true tip follows the
link side ``x_l`` plus the shaft's bending under the payload's lateral weight component, and
the tracker sees it through a registration error and its noise. Couplings between joints
other than gravity, and inertial coupling, are neglected (slow motion, Sec. 2.3).

Every parameter's source is listed in :class:`TrackingConfig` and ``docs/haptic.md``; none is
fitted to the paper's numbers. Randomness (tracker noise, registration, homing offsets) comes
only from the ``numpy.random.Generator`` passed to :func:`simulate_tracking`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from trocar._validation import check_positive
from trocar.devices.haptic import HapticInterface
from trocar.errors import ValidationError
from trocar.system import (
    Diagram,
    DiagramBuilder,
    GeneratorSnapshot,
    LeafSystem,
    Record,
    Recorder,
    SimulatedClock,
    all_finite,
    check_finite,
    check_rate,
    freeze_array,
)

__all__ = [
    "JointDrive",
    "TrackingConfig",
    "TrackingResult",
    "offset_circle",
    "default_drives",
    "simulate_tracking",
    "simulate_tracking_kernel",
    "true_tip_world",
    "PAPER_TRACKING",
    "JointSetpoint",
    "DriveState",
    "JointTorques",
    "PIDInputs",
    "TipTrackerInputs",
    "TrackerSample",
    "JointTrajectorySource",
    "JointPIDController",
    "JointDrivePlant",
    "OpticalTracker",
    "TrackingBench",
    "make_tracking_bench",
    "build_tracking_diagram",
]

#: The paper's measured numbers (Sec. 3), for the report only.
PAPER_TRACKING = {
    "joint_max_error_deg": {"pitch": 0.3, "yaw": 0.4, "insertion": 1.8},
    "control_vs_actual_mm": {"max": 2.0, "rms": 0.9},
    "actual_vs_desired_mm": {"max": 2.8, "rms": 1.8},
}

G = 9.81


@dataclass(frozen=True)
class JointDrive:
    """One actuated joint, reflected to the joint side (rad, N*m, kg*m^2; insertion in pinion angle q4).

    Attributes
    ----------
    name : str
    motor_inertia : float
        Rotor inertia times reduction squared, kg*m^2.
    link_inertia : float
        Link-side inertia without the payload, kg*m^2.
    stiffness : float
        Transmission stiffness at the joint, N*m/rad.
    damping : float
        Transmission (cable) damping, N*m*s/rad.
    backlash : float
        Total play at the joint, rad.
    coulomb_motor, coulomb_link : float
        Coulomb friction, N*m, motor and link side.
    viscous_motor, viscous_link : float
        Viscous friction, N*m*s/rad.
    counts_per_rev : float
        Encoder counts per joint revolution (quadrature counts x reduction).
    torque_limit : float
        Peak joint torque the amplifier allows, N*m.
    bandwidth : float
        PID design bandwidth, rad/s (triple closed-loop pole of the rigid model).
    """

    name: str
    motor_inertia: float
    link_inertia: float
    stiffness: float
    damping: float
    backlash: float
    coulomb_motor: float
    coulomb_link: float
    viscous_motor: float
    viscous_link: float
    counts_per_rev: float
    torque_limit: float
    bandwidth: float

    def gains(self, payload_inertia: float = 0.0) -> tuple[float, float, float]:
        """PID gains ``(kp, ki, kd)`` placing a triple pole at ``-bandwidth`` for the rigid
        joint ``(J_m + J_l + J_payload) s^3 + kd s^2 + kp s + ki``."""
        J = self.motor_inertia + self.link_inertia + payload_inertia
        w = self.bandwidth
        return 3.0 * J * w * w, J * w**3, 3.0 * J * w


def default_drives() -> dict[str, JointDrive]:
    """The documented drive parameters (sources in ``docs/haptic.md``, "Tracking simulation").

    - Pitch/yaw: maxon EC 90 flat (rotor 3060 g cm^2) through a 20:1 cable capstan
      (``J_m = 3.06e-4 * 400``); two preloaded 7x19 1.6 mm steel strands (EA ~ 1e5 N each)
      over 0.15 m to a 100 mm drum: ``k = 2 EA / L * R^2 = 1.3e4 N*m/rad``; play 0.1 mm
      of the shaft in the 50 mm-high yoke slot (a clearance fit): ``delta = 2 mrad``;
      encoder 500 CPT x 4 x 20; bandwidth a tenth of the ~500 rad/s transmission resonance.
    - Insertion (pinion angle q4): maxon RE 40 (rotor 134 g cm^2) with a 2:1 cable to the
      pinion; cable over 0.1 m to a 10 mm drum (``k = 200 N*m/rad``); rack backlash 0.1 mm
      at the 6.5 mm pinion (``delta = 15 mrad``); linear bushing + rack friction 1 N;
      encoder 500 CPT x 4 x 2; shaft, handle and carriage 0.5 kg.
    """
    return {
        "pitch": JointDrive(
            "pitch", 3.06e-4 * 400, 0.010, 1.33e4, 2.0, 2e-3, 0.10, 0.05, 0.02, 0.01, 2000 * 20, 26.6, 50.0
        ),
        "yaw": JointDrive(
            "yaw", 3.06e-4 * 400, 0.010, 1.33e4, 2.0, 2e-3, 0.10, 0.05, 0.02, 0.01, 2000 * 20, 26.6, 50.0
        ),
        "insertion": JointDrive(
            "insertion",
            1.34e-5 * 4,
            0.5 * 0.0065**2,
            200.0,
            0.005,
            0.1e-3 / 0.0065,
            0.004,
            1.0 * 0.0065,
            1e-4,
            1e-4,
            2000 * 2,
            1.0,
            50.0,
        ),
    }


@dataclass(frozen=True)
class TrackingConfig:
    """The tracking experiment (geometry of the circle is not printed in the paper: assumed).

    Attributes
    ----------
    circle_radius_m, circle_depth_m, circle_offset_m :
        Circle of radius 40 mm in the plane ``z = 180 mm``, centred 40 mm off the home axis
        along ``x`` (an "offset circle"; the tilt spans 0..24 deg).
    period_s, n_laps : float, int
        10 s per lap (slow, surgeon-like), two laps, with a 1 s speed ramp at the start.
    control_rate_hz, substeps : 1 kHz PID, plant integrated at ``control_rate_hz * substeps``.
    payload_kg : 1 kg hanging weight (Sec. 2.4).
    tracker_rate_hz, tracker_noise_rms_m :
        MicronTracker-class optical tracker: 20 Hz, 0.25 mm RMS (3-D) noise.
    registration_sigma_m, registration_sigma_rad :
        Error of the tracker-to-base registration (a reference marker measured with the same
        tracker): 0.2 mm per axis, 0.1 deg per axis, drawn once per trial.
    homing_sigma_rad : encoder zero offsets per joint (index-pulse homing against a jig), 0.05 deg.
    shaft_ei : bending stiffness of the tool shaft, N*m^2 (12/10 mm stainless tube, E = 193 GPa).
    shaft_free_from_m : the shaft bends as a cantilever from the carriage end (30 mm from the centre).
    imperfections : when False, registration, homing and bending are switched off (ideal mechanics).
    """

    circle_radius_m: float = 0.040
    circle_depth_m: float = 0.180
    circle_offset_m: float = 0.040
    period_s: float = 10.0
    n_laps: int = 2
    ramp_s: float = 1.0
    control_rate_hz: float = 1000.0
    substeps: int = 20
    payload_kg: float = 1.0
    tracker_rate_hz: float = 20.0
    tracker_noise_rms_m: float = 0.25e-3
    registration_sigma_m: float = 0.2e-3
    registration_sigma_rad: float = np.deg2rad(0.1)
    homing_sigma_rad: float = np.deg2rad(0.05)
    shaft_ei: float = 193e9 * np.pi * (0.012**4 - 0.010**4) / 64
    shaft_free_from_m: float = 0.030
    imperfections: bool = True
    drives: dict = field(default_factory=default_drives)

    def __post_init__(self):
        for name in ("circle_radius_m", "circle_depth_m", "period_s", "control_rate_hz", "tracker_rate_hz", "shaft_ei"):
            check_positive(getattr(self, name), name)
        for name in ("payload_kg", "tracker_noise_rms_m", "ramp_s", "circle_offset_m"):
            check_positive(getattr(self, name), name, allow_zero=True)
        if int(self.substeps) < 1 or int(self.n_laps) < 1:
            raise ValidationError(f"Expected substeps >= 1 and n_laps >= 1, got {self.substeps}, {self.n_laps}")

    @property
    def duration_s(self) -> float:
        return self.ramp_s + self.n_laps * self.period_s


def offset_circle(cfg: TrackingConfig, t: np.ndarray) -> np.ndarray:
    """Desired tip positions, shape (len(t), 3), m: a circle with a smooth speed ramp.

    Phase ``phi(t)``: angular speed ramps from 0 to ``2 pi / period`` over ``ramp_s`` with a
    cubic smoothstep, then stays constant.
    """
    w = 2 * np.pi / cfg.period_s
    t = np.asarray(t, float)
    if cfg.ramp_s > 0:
        u = np.clip(t / cfg.ramp_s, 0.0, 1.0)
        # integral of the smoothstep 3u^2 - 2u^3 over [0, u] is u^3 - u^4/2
        phi_ramp = w * cfg.ramp_s * (u**3 - 0.5 * u**4)
        phi = np.where(t < cfg.ramp_s, phi_ramp, w * cfg.ramp_s * 0.5 + w * (t - cfg.ramp_s))
    else:
        phi = w * t
    return np.column_stack(
        [
            cfg.circle_offset_m + cfg.circle_radius_m * np.cos(phi),
            cfg.circle_radius_m * np.sin(phi),
            np.full_like(phi, cfg.circle_depth_m),
        ]
    )


@numba.njit(cache=True)
def backlash_cable_torque(dx, dv, half_gap, k, d):
    """Torque of a cable transmission with a backlash gap ``2 half_gap`` (rad), stiffness ``k``
    (N*m/rad) and damping ``d`` (N*m*s/rad); ``dx``, ``dv`` = motor minus link angle and rate.
    Zero inside the gap; outside, spring-damper that can only pull (never pushes back through
    the gap)."""
    if dx > half_gap:
        t = k * (dx - half_gap) + d * dv
        return t if t > 0.0 else 0.0
    if dx < -half_gap:
        t = k * (dx + half_gap) + d * dv
        return t if t < 0.0 else 0.0
    return 0.0


@numba.njit(cache=True)
def _u_and_dz(q1, q2):
    """Tool axis z-component and its derivatives d u_z / d q1, d u_z / d q2 (u from eq. (4))."""
    c1, s1, c2, s2 = np.cos(q1), np.sin(q1), np.cos(q2), np.sin(q2)
    e = c1 * c1 * s2 * s2 + c2 * c2
    rs = np.sqrt(e)
    nz = c1 * c2
    de1 = -2.0 * c1 * s1 * s2 * s2
    de2 = -2.0 * s1 * s1 * s2 * c2
    uz = nz / rs
    duz1 = -s1 * c2 / rs - nz * de1 / (2.0 * e * rs)
    duz2 = -c1 * s2 / rs - nz * de2 / (2.0 * e * rs)
    return uz, duz1, duz2


@numba.njit(cache=True)
def _simulate(q_des, x0, P, r, m_payload, dt_ctrl, substeps, counts, zero_off, tau_lim, gains, deriv_cut):
    """Integrate the three joints (pitch, yaw, insertion pinion) under PID control.

    P: (3, 10) rows of [J_m, J_l, k, d, delta, Fm, Fl, bm, bl, unused].
    Returns encoder readings, link positions, motor positions and commands at the control rate.
    """
    n = q_des.shape[0]
    xm = x0.copy()
    xl = x0.copy()
    vm = np.zeros(3)
    vl = np.zeros(3)
    integ = np.zeros(3)
    dfilt = np.zeros(3)
    prev_meas = np.zeros(3)
    enc = np.empty((n, 3))
    link = np.empty((n, 3))
    mot = np.empty((n, 3))
    u_log = np.empty((n, 3))
    h = dt_ctrl / substeps
    veps = 1e-3
    tau = np.zeros(3)
    for j in range(3):
        q = 2.0 * np.pi / counts[j]
        prev_meas[j] = np.floor((xm[j] + zero_off[j]) / q) * q
    for k in range(n):
        # --- sensor and controller (1 kHz)
        for j in range(3):
            qz = 2.0 * np.pi / counts[j]
            meas = np.floor((xm[j] + zero_off[j]) / qz) * qz
            enc[k, j] = meas
            e = q_des[k, j] - meas
            raw_d = -(meas - prev_meas[j]) / dt_ctrl  # derivative on measurement
            alpha_d = deriv_cut[j] * dt_ctrl / (1.0 + deriv_cut[j] * dt_ctrl)
            dfilt[j] = dfilt[j] + alpha_d * (raw_d - dfilt[j])
            prev_meas[j] = meas
            kp, ki, kd = gains[j, 0], gains[j, 1], gains[j, 2]
            u = kp * e + ki * integ[j] + kd * dfilt[j]
            if u > tau_lim[j]:
                u = tau_lim[j]
            elif u < -tau_lim[j]:
                u = -tau_lim[j]
            else:
                integ[j] += e * dt_ctrl  # conditional integration (anti-windup)
            tau[j] = u
            u_log[k, j] = u
            link[k, j] = xl[j]
            mot[k, j] = xm[j]
        # --- plant (substeps)
        for _ in range(substeps):
            l = r * xl[2]
            uz, duz1, duz2 = _u_and_dz(xl[0], xl[1])
            Qg0 = m_payload * 9.81 * l * duz1
            Qg1 = m_payload * 9.81 * l * duz2
            Qg2 = m_payload * 9.81 * r * uz
            Jpay0 = m_payload * l * l
            for j in range(3):
                Jm, Jl, kk, dd, delta = P[j, 0], P[j, 1], P[j, 2], P[j, 3], P[j, 4]
                Fm, Fl, bm, bl = P[j, 5], P[j, 6], P[j, 7], P[j, 8]
                if j == 0:
                    Qg = Qg0
                    Jl = Jl + Jpay0
                elif j == 1:
                    Qg = Qg1
                    Jl = Jl + Jpay0
                else:
                    Qg = Qg2
                    Jl = Jl + m_payload * r * r
                tt = backlash_cable_torque(xm[j] - xl[j], vm[j] - vl[j], 0.5 * delta, kk, dd)
                am = (tau[j] - tt - bm * vm[j] - Fm * np.tanh(vm[j] / veps)) / Jm
                al = (tt + Qg - bl * vl[j] - Fl * np.tanh(vl[j] / veps)) / Jl
                vm[j] += h * am
                vl[j] += h * al
                xm[j] += h * vm[j]
                xl[j] += h * vl[j]
    return enc, link, mot, u_log


@dataclass
class TrackingResult:
    """Trajectories (control rate unless noted) and the metrics of the experiment.

    Attributes
    ----------
    t_s : (n,) ; q_des, q_enc, q_link : (n, 3) joint (q1, q2, q4) desired / encoder / link side
    p_des, p_control, p_true : (n, 3) m ; t_tracker_s, p_tracker : tracker samples, m
    tau_nm : (n, 3) joint torque commands
    metrics : dict of floats (deg and mm), see :func:`simulate_tracking`
    """

    t_s: np.ndarray
    q_des: np.ndarray
    q_enc: np.ndarray
    q_link: np.ndarray
    p_des: np.ndarray
    p_control: np.ndarray
    p_true: np.ndarray
    t_tracker_s: np.ndarray
    p_tracker: np.ndarray
    p_des_tracker: np.ndarray
    p_control_tracker: np.ndarray
    tau_nm: np.ndarray
    metrics: dict


def _rot_small(v):
    """Rotation matrix of a small rotation vector (Rodrigues)."""
    th = float(np.linalg.norm(v))
    if th == 0.0:
        return np.eye(3)
    k = v / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def _prepare(cfg: TrackingConfig, rng: np.random.Generator, dev: HapticInterface) -> dict:
    """The trial's fixed parts: the desired circle and its joints (eq. (9)), the drives' parameter
    table and PID gains, and the imperfections drawn once per trial (in this order: homing
    offsets, registration translation, registration rotation)."""
    if not isinstance(rng, np.random.Generator):
        raise ValidationError(f"Expected rng to be a numpy.random.Generator, got {type(rng).__name__}")
    drives = cfg.drives
    dt = 1.0 / cfg.control_rate_hz
    n = int(round(cfg.duration_s * cfg.control_rate_hz)) + 1
    t = np.arange(n) * dt
    p_des = offset_circle(cfg, t)
    q4 = dev.inverse(p_des, 0.0)  # eq. (9); raises if the circle leaves the workspace
    q_des = q4[:, [0, 1, 3]]
    r = dev.transmission_ratio
    P = np.zeros((3, 10))
    gains = np.zeros((3, 3))
    counts = np.zeros(3)
    tau_lim = np.zeros(3)
    l_mid = float(np.mean(np.linalg.norm(p_des, axis=1)))
    for j, name in enumerate(JOINTS):
        d = drives[name]
        P[j, :9] = [
            d.motor_inertia,
            d.link_inertia,
            d.stiffness,
            d.damping,
            d.backlash,
            d.coulomb_motor,
            d.coulomb_link,
            d.viscous_motor,
            d.viscous_link,
        ]
        pay = cfg.payload_kg * (l_mid**2 if j < 2 else r * r)
        gains[j] = d.gains(pay)
        counts[j] = d.counts_per_rev
        tau_lim[j] = d.torque_limit
    # Imperfections drawn once per trial (fixed draw order for reproducibility).
    zero_off = rng.normal(0.0, cfg.homing_sigma_rad, 3) if cfg.imperfections else np.zeros(3)
    reg_t = rng.normal(0.0, cfg.registration_sigma_m, 3) if cfg.imperfections else np.zeros(3)
    reg_R = _rot_small(rng.normal(0.0, cfg.registration_sigma_rad, 3)) if cfg.imperfections else np.eye(3)
    deriv_cut = 5.0 * np.array([drives[k].bandwidth for k in JOINTS])
    return {
        "dt": dt,
        "n": n,
        "t": t,
        "p_des": p_des,
        "q_des": q_des,
        "r": r,
        "P": P,
        "gains": gains,
        "counts": counts,
        "tau_lim": tau_lim,
        "zero_off": zero_off,
        "reg_t": reg_t,
        "reg_R": reg_R,
        "deriv_cut": deriv_cut,
        # start at rest on the first desired pose with the payload hanging (link sag ignored at t = 0)
        "x0": q_des[0].copy(),
        "tracker_step": max(1, int(round(cfg.control_rate_hz / cfg.tracker_rate_hz))),
        "sigma_axis": cfg.tracker_noise_rms_m / np.sqrt(3.0),
    }


def _full(q3cols: np.ndarray) -> np.ndarray:
    """Joint vectors of the device from (q1, q2, q4) rows (q3 = roll = 0)."""
    return np.column_stack([q3cols[:, 0], q3cols[:, 1], np.zeros(len(q3cols)), q3cols[:, 2]])


def true_tip_world(cfg: TrackingConfig, dev: HapticInterface, q_link: np.ndarray) -> np.ndarray:
    """The true tip, shape (n, 3), m, base frame, from link-side joint rows ``(q1, q2, q4)``:
    forward kinematics (eq. (1)-(4)) plus the shaft's bending under the lateral component of the
    payload's weight (a cantilever from the carriage end, ``F L^3 / (3 EI)``)."""
    R_true, p_link = dev.forward(_full(q_link))
    p_true = p_link.copy()
    if cfg.imperfections and cfg.payload_kg > 0:
        z = R_true[:, :, 2]
        F = np.array([0.0, 0.0, cfg.payload_kg * G])
        F_lat = F[None, :] - (z @ F)[:, None] * z
        L_free = np.maximum(np.linalg.norm(p_link, axis=1) - cfg.shaft_free_from_m, 0.0)
        p_true = p_true + F_lat * (L_free**3 / (3.0 * cfg.shaft_ei))[:, None]
    return p_true


def _result(cfg: TrackingConfig, dev: HapticInterface, prep: dict, enc, link, u, p_tracker) -> TrackingResult:
    """Trajectories and metrics from the logged encoder, link and torque rows (control rate) and the
    tracker samples (every ``tracker_step``-th control instant)."""
    t, q_des, p_des, r, n = prep["t"], prep["q_des"], prep["p_des"], prep["r"], prep["n"]
    _, p_control = dev.forward(_full(enc))
    p_true = true_tip_world(cfg, dev, link)
    idx = np.arange(0, n, prep["tracker_step"])
    after = t[idx] >= cfg.ramp_s
    after_c = t >= cfg.ramp_s

    def dist_stats(a, b):
        d = np.linalg.norm(a - b, axis=1)
        return float(d.max() * 1e3), float(np.sqrt(np.mean(d * d)) * 1e3)

    metrics = {}
    jerr = np.abs(q_des - enc)[after_c]
    for j, name in enumerate(JOINTS):
        metrics[f"joint_max_error_deg_{name}"] = float(np.rad2deg(jerr[:, j].max()))
        metrics[f"joint_rms_error_deg_{name}"] = float(np.rad2deg(np.sqrt(np.mean(jerr[:, j] ** 2))))
        metrics[f"max_torque_nm_{name}"] = float(np.abs(u[after_c, j]).max())
    metrics["insertion_max_error_mm"] = float(jerr[:, 2].max() * r * 1e3)
    pairs = {
        "control_vs_actual": (p_control[idx][after], p_tracker[after]),
        "actual_vs_desired": (p_tracker[after], p_des[idx][after]),
        "control_vs_desired": (p_control[idx][after], p_des[idx][after]),
        "true_vs_desired": (p_true[idx][after], p_des[idx][after]),
    }
    for key, (a, b) in pairs.items():
        mx, rms = dist_stats(a, b)
        metrics[f"{key}_max_mm"] = mx
        metrics[f"{key}_rms_mm"] = rms
    return TrackingResult(
        t, q_des, enc, link, p_des, p_control, p_true, t[idx], p_tracker, p_des[idx], p_control[idx], u, metrics
    )


def simulate_tracking_kernel(
    cfg: TrackingConfig, rng: np.random.Generator, device: HapticInterface | None = None
) -> TrackingResult:
    """The offset-circle experiment in one numba kernel (:func:`_simulate`: controller and plant
    substeps in one loop, tracker samples afterwards): the reference the block diagram of
    :func:`simulate_tracking` is tested against (same encoder, link and torque rows bitwise) and
    benchmarked beside."""
    dev = device or HapticInterface()
    prep = _prepare(cfg, rng, dev)
    enc, link, _mot, u = _simulate(
        prep["q_des"],
        prep["x0"],
        prep["P"],
        prep["r"],
        cfg.payload_kg,
        prep["dt"],
        int(cfg.substeps),
        prep["counts"],
        prep["zero_off"],
        prep["tau_lim"],
        prep["gains"],
        prep["deriv_cut"],
    )
    idx = np.arange(0, prep["n"], prep["tracker_step"])
    p_true = true_tip_world(cfg, dev, link[idx])
    p_tracker = (p_true @ prep["reg_R"].T) + prep["reg_t"] + rng.normal(0.0, prep["sigma_axis"], (len(idx), 3))
    return _result(cfg, dev, prep, enc, link, u, p_tracker)


def simulate_tracking(
    cfg: TrackingConfig, rng: np.random.Generator, device: HapticInterface | None = None
) -> TrackingResult:
    """Run the offset-circle experiment once, as the block diagram of :func:`build_tracking_diagram`.

    Metrics (after the start ramp): ``joint_max_error_deg_{pitch,yaw,insertion}`` (|desired -
    encoder|, insertion as the pinion angle q4), ``control_vs_actual_{max,rms}_mm``,
    ``actual_vs_desired_{max,rms}_mm``, ``control_vs_desired_{max,rms}_mm`` (tip distances,
    at the tracker samples), ``true_vs_desired_{max,rms}_mm`` (noise-free), ``max_torque_nm_*``.
    """
    dev = device or HapticInterface()
    bench = make_tracking_bench(cfg, rng, dev)
    diagram = build_tracking_diagram(bench)
    SimulatedClock(diagram, cfg.control_rate_hz).run(bench.prep["n"] / cfg.control_rate_hz)
    log = diagram.system("log").columns()
    tracker = diagram.system("tracker_log").columns()
    enc, link, u = (np.array(log[k]) for k in ("q_encoder_rad", "x_link_rad", "tau_nm"))
    p_tracker = np.array(tracker["p_tip_tracker"]).reshape(-1, 3)
    return _result(cfg, dev, bench.prep, enc, link, u, p_tracker)


# ----------------------------------------------------------------------------- the bench as blocks

JOINTS = ("pitch", "yaw", "insertion")


@numba.njit(cache=True)
def _encoder(xm, zero_off, counts):
    """Encoder readings of the motor angles: ``floor((x_m + offset) / q) q`` with ``q = 2 pi / counts``."""
    out = np.empty(3)
    for j in range(3):
        qz = 2.0 * np.pi / counts[j]
        out[j] = np.floor((xm[j] + zero_off[j]) / qz) * qz
    return out


@numba.njit(cache=True)
def _pid_update(q_des, meas, integ, dfilt, prev_meas, gains, tau_lim, deriv_cut, dt_ctrl):
    """One period of the three independent-joint PIDs (the controller half of :func:`_simulate`):
    derivative on the measurement through a first-order filter, torque saturation, conditional
    integration (anti-windup). Updates ``integ``, ``dfilt``, ``prev_meas`` in place and returns the
    torques; if any setpoint or measurement is not finite, returns zero torques and changes nothing."""
    tau = np.zeros(3)
    for j in range(3):
        if not (np.isfinite(q_des[j]) and np.isfinite(meas[j])):
            return tau
    for j in range(3):
        e = q_des[j] - meas[j]
        raw_d = -(meas[j] - prev_meas[j]) / dt_ctrl
        alpha_d = deriv_cut[j] * dt_ctrl / (1.0 + deriv_cut[j] * dt_ctrl)
        dfilt[j] = dfilt[j] + alpha_d * (raw_d - dfilt[j])
        prev_meas[j] = meas[j]
        kp, ki, kd = gains[j, 0], gains[j, 1], gains[j, 2]
        u = kp * e + ki * integ[j] + kd * dfilt[j]
        if u > tau_lim[j]:
            u = tau_lim[j]
        elif u < -tau_lim[j]:
            u = -tau_lim[j]
        else:
            integ[j] += e * dt_ctrl
        tau[j] = u
    return tau


@numba.njit(cache=True)
def _plant_period(xm, xl, vm, vl, tau, P, r, m_payload, h, substeps):
    """One control period of the two-mass joints under the held torques ``tau`` (the plant half of
    :func:`_simulate`, semi-implicit Euler at ``h``): updates the state arrays in place."""
    veps = 1e-3
    for _ in range(substeps):
        l = r * xl[2]
        uz, duz1, duz2 = _u_and_dz(xl[0], xl[1])
        Qg0 = m_payload * 9.81 * l * duz1
        Qg1 = m_payload * 9.81 * l * duz2
        Qg2 = m_payload * 9.81 * r * uz
        Jpay0 = m_payload * l * l
        for j in range(3):
            Jm, Jl, kk, dd, delta = P[j, 0], P[j, 1], P[j, 2], P[j, 3], P[j, 4]
            Fm, Fl, bm, bl = P[j, 5], P[j, 6], P[j, 7], P[j, 8]
            if j == 0:
                Qg = Qg0
                Jl = Jl + Jpay0
            elif j == 1:
                Qg = Qg1
                Jl = Jl + Jpay0
            else:
                Qg = Qg2
                Jl = Jl + m_payload * r * r
            tt = backlash_cable_torque(xm[j] - xl[j], vm[j] - vl[j], 0.5 * delta, kk, dd)
            am = (tau[j] - tt - bm * vm[j] - Fm * np.tanh(vm[j] / veps)) / Jm
            al = (tt + Qg - bl * vl[j] - Fl * np.tanh(vl[j] / veps)) / Jl
            vm[j] += h * am
            vl[j] += h * al
            xm[j] += h * vm[j]
            xl[j] += h * vl[j]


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
class TrackerSample(Record):
    """One optical-tracker sample: its time and the tip in the tracker frame, m (before the first:
    time ``-inf`` and a NaN tip)."""

    t_sample_s: float
    p_tip_tracker: np.ndarray


def _owned(a: np.ndarray) -> np.ndarray:
    """Mark a fresh array (made by this step, referenced nowhere else) read-only, so that the
    output record keeps it without a copy."""
    a.flags.writeable = False
    return a


class JointTrajectorySource(LeafSystem):
    """The desired joint trajectory as a periodic source: row ``round(t * rate)`` of a table
    computed once by inverse kinematics (eq. (9)); the last row is held after its end. No inputs."""

    Outputs = JointSetpoint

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
        tau = _pid_update(
            q_des,
            meas,
            self._integ,
            self._dfilt,
            self._prev,
            self.gains,
            self.tau_limit_nm,
            self.deriv_cut_rad_s,
            self.dt_s,
        )
        return JointTorques(_owned(tau))


class JointDrivePlant(LeafSystem):
    """The three joint drives (two-mass, backlash, friction, payload gravity) with their encoders.

    Each step holds the torques for one control period and integrates it in ``substeps`` (one
    numba call, :func:`_plant_period`), then reads the encoders. A NaN torque propagates into the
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
        return DriveState(
            freeze_array(self._xm),
            freeze_array(self._xl),
            _owned(_encoder(self._xm, self.zero_offset_rad, self.counts)),
        )

    def initial_output(self) -> DriveState:
        return self._init

    def reset(self) -> None:
        self._xm = self.x0_rad.copy()
        self._xl = self.x0_rad.copy()
        self._vm = np.zeros(3)
        self._vl = np.zeros(3)
        self._init = self._out()

    def step(self, t: float, inputs: JointTorques) -> DriveState:
        _plant_period(
            self._xm,
            self._xl,
            self._vm,
            self._vl,
            np.asarray(inputs.tau_nm, dtype=float),
            self.P,
            self.r_m,
            self.payload_kg,
            self.h_s,
            self.substeps,
        )
        return self._out()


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
    Outputs = TrackerSample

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

    def initial_output(self) -> TrackerSample:
        return TrackerSample(-math.inf, np.full(3, np.nan))

    def reset(self) -> None:
        self._rng0.restore()

    def step(self, t: float, inputs: TipTrackerInputs) -> TrackerSample:
        check_finite(inputs, "x_link_rad")
        p_true = true_tip_world(self.cfg, self.device, np.asarray(inputs.x_link_rad, dtype=float)[None, :])
        p = (p_true @ self.R_registration.T) + self.t_registration_m + self.rng.normal(0.0, self.sigma_axis_m, 3)
        return TrackerSample(float(t), p[0])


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
