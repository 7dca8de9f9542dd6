"""The offset-circle tracking test's set-up (Sec. 2.4): its configuration, the desired circle and its
joints (eq. (9)), the drives' table and PID gains, the imperfections drawn once per trial, and the
true tip (forward kinematics of the link side plus the shaft's bending under the payload).

Every parameter's source is in :class:`TrackingConfig` and ``docs/haptic.md``; none is fitted to the
paper's numbers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from trocar._validation import check_positive
from trocar.devices.haptic import HapticInterface
from trocar.errors import ValidationError
from trocar.sim.haptic.drives import JOINTS, default_drives, drive_table

#: Gravity, m/s^2 (along base +z, the home tool direction).
G = 9.81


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
    P, counts = drive_table(drives)
    gains = np.zeros((3, 3))
    tau_lim = np.zeros(3)
    l_mid = float(np.mean(np.linalg.norm(p_des, axis=1)))
    for j, name in enumerate(JOINTS):
        d = drives[name]
        pay = cfg.payload_kg * (l_mid**2 if j < 2 else r * r)
        gains[j] = d.gains(pay)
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
