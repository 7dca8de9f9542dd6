"""Static error models of the flexion bench's EM tracker (Ascension miniBIRD 800, Beasley & Howe II-F).

The paper reports only the trackers' rms *noise* (0.13 mm, 0.00056 rad) and says that "no magnetic field
calibration was performed". A real 6-DOF EM tracker also has *static* errors: repeatable functions of the
sensor's location, caused by the transmitter's imperfect dipole model and by metal near the field
(field distortion), plus the errors of the set-up: how each sensor is mounted on the rod, and the
registration that maps tracker coordinates into the robot's (world) frame. This module models the three,
each optional, with sources in ``docs/flexion-study.md``:

- :class:`DistortionField` -- a smooth random vector field ``e(p)`` (sum of random Fourier modes with a
  Gaussian correlation of length ``correlation_length_m``): the static position error (m) or the static
  orientation error (a rotation vector, rad) that the tracker reports at location ``p``. The same field acts
  on both sensors (it is a property of the room and the transmitter, not of a sensor).
- mounting misalignment -- a fixed rotation of each sensor's frame on the rod.
- registration -- the tracker-to-world transform is *estimated* with
  :func:`trocar.calibration.registration.register_points` from fiducials whose tracker readings carry the
  same distortion field, a pointer/divot localisation error and averaged noise; the estimated transform,
  not the true one, maps every measurement into the world frame.

:func:`draw_sensor_errors` draws one realisation (:class:`SensorErrors`) from a generator; the bench
(:class:`trocar.sim.flexion.rod_sensors.RodAndSensors`) applies it before the per-sample noise. With
:class:`EMErrorModel` left at its defaults (all zero, no registration) the realisation is exact (the
identity), and the bench's behaviour is today's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trocar.calibration.registration import RigidRegistration, register_points
from trocar.errors import ValidationError
from trocar.geometry import matrix_from_rotation_vector

__all__ = [
    "EMErrorModel",
    "DistortionField",
    "SensorErrors",
    "draw_sensor_errors",
    "REALISTIC_MINIBIRD",
    "fiducial_box",
]


@dataclass(frozen=True)
class EMErrorModel:
    """Parameters of the static EM-tracker errors (SI; see ``docs/flexion-study.md`` for sources).

    Attributes
    ----------
    position_bias_rms_m : float
        3-D rms of the static position error field over the working volume.
    orientation_bias_rms_rad : float
        3-D rms (rotation-vector norm) of the static orientation error field.
    correlation_length_m : float
        Correlation length of both fields (``exp(-r^2 / (2 l^2))``); sets their gradient
        (about ``rms / l`` per metre).
    modes : int
        Random Fourier modes per field.
    misalignment_rms_rad : float
        rms *per axis* of a fixed mounting rotation of each sensor on the rod.
    registration : bool
        Estimate the tracker-to-world transform from fiducials (``True``) or take it as exact.
    n_fiducials : int
        Fiducials (corners of a box, then its face centres; 4..14).
    fiducial_box_m : tuple of 3 floats
        Edge lengths of the fiducial box (x, y, z), centred on ``fiducial_center`` given to
        :func:`draw_sensor_errors`.
    pointer_error_rms_m : float
        3-D rms localisation error of the tracked pointer in a fiducial divot (besides the field).
    samples_per_fiducial : int
        Tracker samples averaged per fiducial (their noise shrinks by ``sqrt`` of this).
    """

    position_bias_rms_m: float = 0.0
    orientation_bias_rms_rad: float = 0.0
    correlation_length_m: float = 0.10
    modes: int = 8
    misalignment_rms_rad: float = 0.0
    registration: bool = False
    n_fiducials: int = 8
    fiducial_box_m: tuple = (0.50, 0.10, 0.30)
    pointer_error_rms_m: float = 0.25e-3
    samples_per_fiducial: int = 144

    def __post_init__(self):
        for name in ("position_bias_rms_m", "orientation_bias_rms_rad", "misalignment_rms_rad", "pointer_error_rms_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValidationError(f"Expected {name} finite and >= 0, got {v!r}")
        if not (math.isfinite(self.correlation_length_m) and self.correlation_length_m > 0.0):
            raise ValidationError(f"Expected correlation_length_m > 0, got {self.correlation_length_m!r}")
        if int(self.modes) != self.modes or self.modes < 1:
            raise ValidationError(f"Expected modes an integer >= 1, got {self.modes!r}")
        if int(self.n_fiducials) != self.n_fiducials or not (4 <= self.n_fiducials <= 14):
            raise ValidationError(f"Expected n_fiducials an integer in [4, 14], got {self.n_fiducials!r}")
        if len(self.fiducial_box_m) != 3 or min(self.fiducial_box_m) <= 0.0:
            raise ValidationError(f"Expected fiducial_box_m three positive edge lengths, got {self.fiducial_box_m!r}")
        if int(self.samples_per_fiducial) != self.samples_per_fiducial or self.samples_per_fiducial < 1:
            raise ValidationError(f"Expected samples_per_fiducial an integer >= 1, got {self.samples_per_fiducial!r}")

    @property
    def is_ideal(self) -> bool:
        """True when the model adds no error at all."""
        return (
            self.position_bias_rms_m == 0.0
            and self.orientation_bias_rms_rad == 0.0
            and self.misalignment_rms_rad == 0.0
            and not self.registration
        )


REALISTIC_MINIBIRD = EMErrorModel(
    position_bias_rms_m=1.0e-3,
    orientation_bias_rms_rad=math.radians(0.2),
    correlation_length_m=0.10,
    misalignment_rms_rad=math.radians(0.1),
    registration=True,
)
"""The study's ``sensor_model="realistic"``: a 6-DOF EM tracker of the paper's era in a lab with some
metal and no field calibration (sources: docs/flexion-study.md, section 4, "Sensor error models")."""


class DistortionField:
    """A smooth random static error field ``e(p) = sum_k a_k cos(w_k . p + phi_k)`` (vector, 3 components).

    ``w_k ~ N(0, I / l^2)`` gives the Gaussian covariance ``exp(-|r|^2 / (2 l^2))`` (in the limit of many
    modes); ``a_k`` are i.i.d. normal with variance ``2 sigma^2 / K`` per component, ``sigma = rms / sqrt(3)``,
    so that ``E |e(p)|^2 = rms^2`` at every ``p``.
    """

    def __init__(self, rng: np.random.Generator, rms: float, correlation_length_m: float, modes: int = 8):
        self.rms = float(rms)
        K = int(modes)
        sigma = self.rms / math.sqrt(3.0)
        self.W = rng.normal(0.0, 1.0 / correlation_length_m, (K, 3))
        self.phi = rng.uniform(0.0, 2.0 * math.pi, K)
        self.A = rng.normal(0.0, sigma * math.sqrt(2.0 / K), (K, 3))

    def __call__(self, p) -> np.ndarray:
        """The field at ``p`` (shape (3,) -> (3,), or (N, 3) -> (N, 3))."""
        p = np.asarray(p, dtype=float)
        c = np.cos(p @ self.W.T + self.phi)  # (K,) or (N, K)
        return c @ self.A

    def gradient(self, p) -> np.ndarray:
        """Jacobian ``de_i / dp_j`` at one point ``p`` (3x3)."""
        s = -np.sin(np.asarray(p, dtype=float) @ self.W.T + self.phi)  # (K,)
        return (self.A * s[:, None]).T @ self.W


def fiducial_box(center, edges, n: int) -> np.ndarray:
    """``n`` fiducial positions: the 8 corners of a box (``edges`` x, y, z, centred on ``center``), then face
    centres."""
    c = np.asarray(center, dtype=float)
    h = 0.5 * np.asarray(edges, dtype=float)
    corners = [c + h * np.array([sx, sy, sz]) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    faces = [
        c + h * e
        for e in (
            np.array([1, 0, 0]),
            np.array([-1, 0, 0]),
            np.array([0, 1, 0]),
            np.array([0, -1, 0]),
            np.array([0, 0, 1]),
            np.array([0, 0, -1]),
        )
    ]
    # with fewer than 8, take corners of a tetrahedron first (non-coplanar)
    order = [0, 3, 5, 6, 1, 2, 4, 7]
    pts = [corners[i] for i in order] + faces
    return np.array(pts[:n])


def _rotate(w: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``exp([w]x) v`` (Rodrigues), in scalar arithmetic (called twice per tracker sample)."""
    wx, wy, wz = float(w[0]), float(w[1]), float(w[2])
    vx, vy, vz = float(v[0]), float(v[1]), float(v[2])
    th = math.sqrt(wx * wx + wy * wy + wz * wz)
    if th < 1e-12:
        return np.array([vx + wy * vz - wz * vy, vy + wz * vx - wx * vz, vz + wx * vy - wy * vx])
    kx, ky, kz = wx / th, wy / th, wz / th
    c, s = math.cos(th), math.sin(th)
    kv = (kx * vx + ky * vy + kz * vz) * (1.0 - c)
    return np.array(
        [
            vx * c + (ky * vz - kz * vy) * s + kx * kv,
            vy * c + (kz * vx - kx * vz) * s + ky * kv,
            vz * c + (kx * vy - ky * vx) * s + kz * kv,
        ]
    )


@dataclass(frozen=True)
class SensorErrors:
    """One realisation of the static errors (see :func:`draw_sensor_errors`).

    Attributes
    ----------
    position_field, orientation_field : DistortionField or None
    R_mount_wrist, R_mount_tip : ndarray (3, 3)
    registration : RigidRegistration or None
        Estimated tracker-to-world transform (``p_world = R p_tracker + t``); ``None`` = exact (identity).
    fiducials_world : ndarray (N, 3) or None
    fle_rms_m : float
        Realised rms fiducial localisation error (NaN without registration).
    """

    position_field: DistortionField | None
    orientation_field: DistortionField | None
    R_mount_wrist: np.ndarray
    R_mount_tip: np.ndarray
    registration: RigidRegistration | None
    fiducials_world: np.ndarray | None = None
    fle_rms_m: float = math.nan

    @property
    def fre_m(self) -> float:
        return self.registration.fre if self.registration is not None else math.nan

    def tracker_position(self, p_true) -> np.ndarray:
        """Tracker reading (tracker frame == true world frame) of a sensor at ``p_true``, without noise."""
        p = np.asarray(p_true, dtype=float)
        return p + self.position_field(p) if self.position_field is not None else p.copy()

    def measure(self, p_true, tangent_true, which: str) -> tuple[np.ndarray, np.ndarray]:
        """(position, unit tangent) of the ``"wrist"`` or ``"tip"`` sensor, in the *registered* world frame, noise-free.

        Mounting rotation, then the orientation field at the sensor, then the position field, then the
        estimated registration.
        """
        if which not in ("wrist", "tip"):
            raise ValidationError(f"Expected which in ('wrist', 'tip'), got {which!r}")
        p = np.asarray(p_true, dtype=float)
        d = (self.R_mount_wrist if which == "wrist" else self.R_mount_tip) @ np.asarray(tangent_true, dtype=float)
        if self.orientation_field is not None:
            d = _rotate(self.orientation_field(p), d)
        q = self.tracker_position(p)
        if self.registration is not None:
            q = self.registration.R @ q + self.registration.t
            d = self.registration.R @ d
        return q, d / math.sqrt(float(d @ d))

    def static_tip_error(self, p_true, tangent_true, offset_m: float) -> np.ndarray:
        """Static error (world, m) of the tracked tip ``sensor + offset * tangent`` for a sensor at ``p_true``."""
        q, d = self.measure(p_true, tangent_true, "tip")
        t = np.asarray(tangent_true, dtype=float)
        return (q + offset_m * d) - (np.asarray(p_true, dtype=float) + offset_m * t / np.linalg.norm(t))


def draw_sensor_errors(
    model: EMErrorModel, rng: np.random.Generator, *, fiducial_center, noise_rms_m: float = 0.0
) -> SensorErrors:
    """Draw one realisation of ``model``: fields, mounting rotations and the estimated registration.

    Parameters
    ----------
    model : EMErrorModel
    rng : numpy.random.Generator
        Everything random (a lab and a set-up session: draw once, reuse for every trial in that set-up).
    fiducial_center : array-like (3,), m, world
        Centre of the fiducial box.
    noise_rms_m : float
        The tracker's 3-D rms position noise per sample (averaged over ``samples_per_fiducial``).
    """
    pf = (
        DistortionField(rng, model.position_bias_rms_m, model.correlation_length_m, model.modes)
        if model.position_bias_rms_m > 0
        else None
    )
    of = (
        DistortionField(rng, model.orientation_bias_rms_rad, model.correlation_length_m, model.modes)
        if model.orientation_bias_rms_rad > 0
        else None
    )
    m = model.misalignment_rms_rad
    Rw = matrix_from_rotation_vector(rng.normal(0.0, m, 3)) if m > 0 else np.eye(3)
    Rt = matrix_from_rotation_vector(rng.normal(0.0, m, 3)) if m > 0 else np.eye(3)
    reg = None
    fid = None
    fle = math.nan
    if model.registration:
        fid = fiducial_box(fiducial_center, model.fiducial_box_m, model.n_fiducials)
        n = fid.shape[0]
        meas = fid + (pf(fid) if pf is not None else 0.0)
        meas = meas + rng.normal(0.0, model.pointer_error_rms_m / math.sqrt(3.0), (n, 3))
        meas = meas + rng.normal(0.0, noise_rms_m / math.sqrt(3.0 * model.samples_per_fiducial), (n, 3))
        fle = float(np.sqrt(np.mean(np.sum((meas - fid) ** 2, axis=1))))
        reg = register_points(meas, fid)  # tracker -> world
    return SensorErrors(pf, of, Rw, Rt, reg, fid, fle)
