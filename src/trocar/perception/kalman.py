"""Kalman fusion of robot kinematics and visual tool tracking (Hager et al., sec. IV-C, Fig. 9, 10).

The paper fuses the tool position reported by the robot (biased: calibration offsets, cable
stretch, flexion under load; Fig. 13 and the constant 5 mm offset of Fig. 17) with the position
measured by the visual tracker, and "just the Kalman prediction is used at the next time step"
when the visual match is poor.  We write that filter out:

State (9): ``x = [p, v, b]`` -- tool tip position ``p`` (m) and velocity ``v`` (m/s) in the
camera frame, and the kinematic offset ``b`` (m) of the robot's report in that frame.

Process model (constant velocity, white-noise acceleration of spectral density ``q_acc``
m^2/s^3 per axis, offset a random walk of ``q_bias`` m^2/s per axis)::

    F(dt) = [[I, dt I, 0], [0, I, 0], [0, 0, I]]
    Q(dt) = [[dt^3/3 qa I, dt^2/2 qa I, 0], [dt^2/2 qa I, dt qa I, 0], [0, 0, dt qb I]]

Measurements (3-D, asynchronous, each at its own timestamp):

- kinematics ``z_k = p + b + n_k``, ``H_k = [I, 0, I]`` (robot at ~100 Hz or 1 kHz, EM tracker
  at 40-144 Hz: the same model with its own ``R``);
- vision ``z_v = p + n_v``, ``H_v = [I, 0, 0]`` (triangulated stereo tip, 30 Hz), applied only
  when the tracker's match passed (``update_vision`` is simply not called otherwise, so the
  filter coasts on the kinematics);
- another registered tracker (EM at 40-144 Hz, Optotrak), unbiased like vision with its own
  ``R`` (:meth:`ToolKalmanFilter.update_tracker`).

Observability: the offset ``b`` is separated from ``p`` only by the unbiased sources; while
vision is lost, the kinematics keep ``p + b`` known and ``b`` keeps its last estimate (its
variance grows by ``q_bias`` per second), so the fused estimate stays on the corrected
kinematics -- the paper's "corrected kinematics data".

Every update first predicts the state to the measurement time, then gates the innovation
``y = z - H x`` by its squared Mahalanobis distance ``d^2 = y^T S^-1 y`` (``S = H P H^T + R``)
against the chi-square quantile of 3 degrees of freedom (an outlier is rejected, not averaged
in), then applies the gain ``K = P H^T S^-1`` and the Joseph-form covariance update
``P = (I - K H) P (I - K H)^T + K R K^T``, symmetrised.  The arithmetic is the textbook one
(and filterpy's), so the two agree to rounding on the same sequence (tested to 1e-9); it runs
in one numba kernel on preallocated arrays.

Out-of-sequence measurements (``history_s > 0``). A measurement arrives *after* its capture
time when the sensor has a processing latency (the stereo tool tracker delivers a frame's tip about
a frame period after capture, while 1 kHz kinematics have already advanced the filter). With a
history the filter keeps every update of the last ``history_s`` seconds (measurement and the state
after it); a late measurement rolls the filter back to the last state at or before its timestamp,
is fused there, and the later measurements are fused again on top (each re-gated), after which the
filter is predicted back to where it was (the per-source counters keep each measurement's first
outcome; a re-fused one may be gated differently). The result equals in-order processing to rounding
(tested): the exact "reprocessing" solution of the out-of-sequence problem (Bar-Shalom, *IEEE
Trans. AES* 38(3), 2002, discusses it as the reference that cheaper one-step OOSM filters
approximate). A measurement older than the history is ``"stale"``. Without a history
(``history_s = 0``, the default) every out-of-order measurement is ``"stale"``.

Bad input never corrupts the state: a non-finite measurement, one older than the filter time
(out of order, beyond the history) or further ahead than ``max_horizon_s`` (a corrupted
timestamp), or one whose innovation covariance is singular is rejected and reported in the
:class:`UpdateResult`; a wrong shape, a non-finite time or an invalid ``R`` raises
:class:`ValidationError`.
"""

from __future__ import annotations

import bisect
import copy
import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numba import njit

from trocar._contract import EVENT, LeafSystem, Record, check_rate
from trocar._validation import check_array, check_positive
from trocar.errors import ValidationError

__all__ = [
    "ToolKalmanFilter",
    "FusionEstimator",
    "FusionEstimatorInputs",
    "FusionEstimatorOutputs",
    "UpdateResult",
    "transition_matrix",
    "process_noise",
    "H_KINEMATICS",
    "H_VISION",
    "chi2_gate",
]

N_STATE = 9
#: Measurement matrix of the kinematic stream: ``z = p + b``.
H_KINEMATICS = np.hstack([np.eye(3), np.zeros((3, 3)), np.eye(3)])
#: Measurement matrix of the visual tracker: ``z = p``.
H_VISION = np.hstack([np.eye(3), np.zeros((3, 6))])
H_KINEMATICS.setflags(write=False)
H_VISION.setflags(write=False)

_KIND_VISION = 0.0
_KIND_KINEMATICS = 1.0

# Result codes of the kernel.
_OK, _GATED, _NON_FINITE, _SINGULAR = 0, 1, 2, 3
_REASONS = {_OK: "ok", _GATED: "gated", _NON_FINITE: "non_finite", _SINGULAR: "singular"}


def chi2_gate(probability: float, dof: int = 3) -> float:
    """Chi-square quantile: the squared-Mahalanobis gate that keeps ``probability`` of inliers."""
    from scipy.stats import chi2

    if not 0.0 < probability <= 1.0:
        raise ValidationError(f"Expected gate probability in (0, 1], got {probability!r}")
    if probability == 1.0:
        return math.inf  # no gate
    return float(chi2.ppf(probability, dof))


def transition_matrix(dt_s: float) -> np.ndarray:
    """``F(dt)`` of the constant-velocity model with a constant offset, shape (9, 9)."""
    F = np.eye(N_STATE)
    F[0:3, 3:6] = dt_s * np.eye(3)
    return F


def process_noise(dt_s: float, q_acc: float, q_bias: float) -> np.ndarray:
    """``Q(dt)`` (discretised white-noise acceleration + offset random walk), shape (9, 9)."""
    Q = np.zeros((N_STATE, N_STATE))
    I = np.eye(3)
    Q[0:3, 0:3] = dt_s**3 / 3.0 * q_acc * I
    Q[0:3, 3:6] = Q[3:6, 0:3] = dt_s**2 / 2.0 * q_acc * I
    Q[3:6, 3:6] = dt_s * q_acc * I
    Q[6:9, 6:9] = dt_s * q_bias * I
    return Q


# ----------------------------------------------------------------------------- kernels
@njit(cache=True, fastmath=False)
def _predict_kernel(x, P, dt, qa, qb, A):
    """In place: ``x = F x``, ``P = F P F^T + Q``, symmetrised.  ``A`` is 9x9 scratch."""
    if dt == 0.0:
        return
    for i in range(3):
        x[i] += dt * x[i + 3]
    # A = F P  (rows 0..2 get dt * rows 3..5)
    for i in range(9):
        for j in range(9):
            A[i, j] = P[i, j]
    for i in range(3):
        for j in range(9):
            A[i, j] += dt * P[i + 3, j]
    # P = A F^T  (columns 0..2 get dt * columns 3..5)
    for i in range(9):
        for j in range(9):
            P[i, j] = A[i, j]
    for i in range(9):
        for j in range(3):
            P[i, j] += dt * A[i, j + 3]
    q11 = dt * dt * dt / 3.0 * qa
    q12 = dt * dt / 2.0 * qa
    q22 = dt * qa
    for i in range(3):
        P[i, i] += q11
        P[i, i + 3] += q12
        P[i + 3, i] += q12
        P[i + 3, i + 3] += q22
        P[i + 6, i + 6] += dt * qb
    for i in range(9):
        for j in range(i + 1, 9):
            s = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = s
            P[j, i] = s


@njit(cache=True, fastmath=False)
def _update_kernel(x, P, z, kind, R, gate, PHt, K, IKH, A, out):
    """Gated Joseph-form update in place; ``out[0]`` = code, ``out[1]`` = d^2.

    ``kind`` is 0 (vision, ``H = [I 0 0]``) or 1 (kinematics, ``H = [I 0 I]``).
    """
    for i in range(3):
        if not math.isfinite(z[i]):
            out[0] = 2.0
            out[1] = math.nan
            return
    # y = z - H x
    y0 = z[0] - x[0] - kind * x[6]
    y1 = z[1] - x[1] - kind * x[7]
    y2 = z[2] - x[2] - kind * x[8]
    # PHt = P H^T (9x3)
    for i in range(9):
        for j in range(3):
            PHt[i, j] = P[i, j] + kind * P[i, j + 6]
    # S = H P H^T + R (3x3)
    s00 = PHt[0, 0] + kind * PHt[6, 0] + R[0, 0]
    s01 = PHt[0, 1] + kind * PHt[6, 1] + R[0, 1]
    s02 = PHt[0, 2] + kind * PHt[6, 2] + R[0, 2]
    s10 = PHt[1, 0] + kind * PHt[7, 0] + R[1, 0]
    s11 = PHt[1, 1] + kind * PHt[7, 1] + R[1, 1]
    s12 = PHt[1, 2] + kind * PHt[7, 2] + R[1, 2]
    s20 = PHt[2, 0] + kind * PHt[8, 0] + R[2, 0]
    s21 = PHt[2, 1] + kind * PHt[8, 1] + R[2, 1]
    s22 = PHt[2, 2] + kind * PHt[8, 2] + R[2, 2]
    # inverse by cofactors
    c00 = s11 * s22 - s12 * s21
    c01 = s02 * s21 - s01 * s22
    c02 = s01 * s12 - s02 * s11
    det = s00 * c00 + s10 * c01 + s20 * c02
    scale = abs(s00) + abs(s11) + abs(s22)
    if not (math.isfinite(det) and det > 1e-30 * scale * scale * scale and scale > 0.0):
        out[0] = 3.0
        out[1] = math.nan
        return
    inv = 1.0 / det
    i00 = c00 * inv
    i01 = c01 * inv
    i02 = c02 * inv
    i10 = (s12 * s20 - s10 * s22) * inv
    i11 = (s00 * s22 - s02 * s20) * inv
    i12 = (s02 * s10 - s00 * s12) * inv
    i20 = (s10 * s21 - s11 * s20) * inv
    i21 = (s01 * s20 - s00 * s21) * inv
    i22 = (s00 * s11 - s01 * s10) * inv
    w0 = i00 * y0 + i01 * y1 + i02 * y2
    w1 = i10 * y0 + i11 * y1 + i12 * y2
    w2 = i20 * y0 + i21 * y1 + i22 * y2
    d2 = y0 * w0 + y1 * w1 + y2 * w2
    out[1] = d2
    if not (d2 <= gate):
        out[0] = 1.0
        return
    # K = PHt S^-1 (9x3); x += K y
    for i in range(9):
        a0 = PHt[i, 0]
        a1 = PHt[i, 1]
        a2 = PHt[i, 2]
        K[i, 0] = a0 * i00 + a1 * i10 + a2 * i20
        K[i, 1] = a0 * i01 + a1 * i11 + a2 * i21
        K[i, 2] = a0 * i02 + a1 * i12 + a2 * i22
        x[i] += K[i, 0] * y0 + K[i, 1] * y1 + K[i, 2] * y2
    # IKH = I - K H
    for i in range(9):
        for j in range(9):
            IKH[i, j] = 0.0
        IKH[i, i] = 1.0
        for j in range(3):
            IKH[i, j] -= K[i, j]
            IKH[i, j + 6] -= kind * K[i, j]
    # A = IKH P
    for i in range(9):
        for j in range(9):
            s = 0.0
            for k in range(9):
                s += IKH[i, k] * P[k, j]
            A[i, j] = s
    # P = A IKH^T + K R K^T
    for i in range(9):
        kr0 = K[i, 0] * R[0, 0] + K[i, 1] * R[1, 0] + K[i, 2] * R[2, 0]
        kr1 = K[i, 0] * R[0, 1] + K[i, 1] * R[1, 1] + K[i, 2] * R[2, 1]
        kr2 = K[i, 0] * R[0, 2] + K[i, 1] * R[1, 2] + K[i, 2] * R[2, 2]
        for j in range(9):
            s = 0.0
            for k in range(9):
                s += A[i, k] * IKH[j, k]
            P[i, j] = s + kr0 * K[j, 0] + kr1 * K[j, 1] + kr2 * K[j, 2]
    for i in range(9):
        for j in range(i + 1, 9):
            s = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = s
            P[j, i] = s
    out[0] = 0.0


# ----------------------------------------------------------------------------- public API
@dataclass(frozen=True)
class UpdateResult:
    """What a measurement update did.

    Attributes
    ----------
    accepted : bool
        The measurement was applied.
    reason : str
        ``"ok"``, ``"gated"`` (innovation outside the Mahalanobis gate), ``"non_finite"``,
        ``"stale"`` (older than the filter time), ``"future"`` (further ahead than
        ``max_horizon_s``) or ``"singular"`` (innovation covariance not positive definite).
    mahalanobis2 : float
        Squared Mahalanobis distance of the innovation (NaN when not computed).
    t_s : float
        Measurement time.
    """

    accepted: bool
    reason: str
    mahalanobis2: float
    t_s: float


def _check_cov(R, name: str) -> np.ndarray:
    R = check_array(R, name, (3, 3))
    if np.max(np.abs(R - R.T)) > 1e-12 * max(1.0, float(np.max(np.abs(R)))):
        raise ValidationError(f"Expected {name} to be symmetric, got max |R - R^T| = {np.max(np.abs(R - R.T)):.3g}")
    w = np.linalg.eigvalsh(R)
    if w[0] <= 0.0:
        raise ValidationError(f"Expected {name} to be positive definite, got smallest eigenvalue {w[0]:.3g}")
    return np.ascontiguousarray(0.5 * (R + R.T))


def _cov_from(sigma_or_cov, name: str) -> np.ndarray:
    a = np.asarray(sigma_or_cov, dtype=np.float64)
    if a.ndim == 0:
        s = check_positive(float(a), name)
        return np.eye(3) * s * s
    if a.shape == (3,):
        a = check_array(a, name, (3,))
        if np.any(a <= 0):
            raise ValidationError(f"Expected {name} (per-axis standard deviations, m) > 0, got {a}")
        return np.diag(a * a)
    return _check_cov(a, name)


class ToolKalmanFilter:
    """Kinematics + vision fusion filter of Hager et al. Fig. 9 / Fig. 10 (see module docstring).

    Parameters
    ----------
    p0_m : array-like, shape (3,)
        Initial tip position, m (e.g. the first kinematic report).
    t0_s : float
        Time of the initial state, s.
    v0_m_s, b0_m : array-like, shape (3,), optional
        Initial velocity and kinematic offset (default zero).
    sigma_p0_m, sigma_v0_m_s, sigma_b0_m : float
        Initial standard deviations (per axis) of position, velocity and offset.  The offset's
        prior should cover the expected calibration error (default 10 mm: the paper's offset
        is 5 mm).
    q_acc : float
        Spectral density of the white-noise acceleration, m^2/s^3.
    q_bias : float
        Random-walk spectral density of the offset, m^2/s (slow drift: cable stretch, load).
    r_kinematics, r_vision : float, (3,) or (3, 3)
        Default measurement noise: a standard deviation (m), per-axis deviations, or a full
        covariance (m^2).  Each update may pass its own ``R``.
    gate_probability : float
        Inlier probability of the chi-square (3 dof) innovation gate (0.999 -> d^2 < 16.27;
        1.0 disables the gate).
    max_horizon_s : float
        A measurement more than this ahead of the filter time is rejected as ``"future"``.
    history_s : float
        How far back an out-of-sequence measurement is still fused exactly (by rolling back and
        re-fusing, see the module docstring); 0 (default): out-of-order measurements are
        ``"stale"``. Memory and the cost of a late update grow with the number of updates in it.
    """

    def __init__(
        self,
        p0_m,
        *,
        t0_s: float = 0.0,
        v0_m_s=None,
        b0_m=None,
        sigma_p0_m: float = 0.01,
        sigma_v0_m_s: float = 0.05,
        sigma_b0_m: float = 0.01,
        q_acc: float = 0.05,
        q_bias: float = 1e-8,
        r_kinematics=3e-4,
        r_vision=3e-4,
        gate_probability: float = 0.999,
        max_horizon_s: float = 1.0,
        history_s: float = 0.0,
    ):
        p0 = check_array(p0_m, "p0_m", (3,))
        v0 = np.zeros(3) if v0_m_s is None else check_array(v0_m_s, "v0_m_s", (3,))
        b0 = np.zeros(3) if b0_m is None else check_array(b0_m, "b0_m", (3,))
        t0 = float(t0_s)
        if not math.isfinite(t0):
            raise ValidationError(f"Expected t0_s to be finite, got {t0_s!r}")
        self._x = np.concatenate([p0, v0, b0])
        sp = check_positive(sigma_p0_m, "sigma_p0_m")
        sv = check_positive(sigma_v0_m_s, "sigma_v0_m_s")
        sb = check_positive(sigma_b0_m, "sigma_b0_m")
        self._P = np.diag(np.repeat([sp * sp, sv * sv, sb * sb], 3))
        self.q_acc = check_positive(q_acc, "q_acc", allow_zero=True)
        self.q_bias = check_positive(q_bias, "q_bias", allow_zero=True)
        self._R_kin = _cov_from(r_kinematics, "r_kinematics")
        self._R_vis = _cov_from(r_vision, "r_vision")
        self.gate_chi2 = chi2_gate(gate_probability, 3)
        self.max_horizon_s = check_positive(max_horizon_s, "max_horizon_s")
        self._t = t0
        self._A = np.empty((9, 9))
        self._IKH = np.empty((9, 9))
        self._PHt = np.empty((9, 3))
        self._K = np.empty((9, 3))
        self._out = np.empty(2)
        self.n_accepted = {"kinematics": 0, "vision": 0}
        self.n_rejected = {"kinematics": 0, "vision": 0}
        self.history_s = check_positive(history_s, "history_s", allow_zero=True)
        # updates of the last history_s: (t, kind, z, R, x after, P after); _base = the state before the oldest
        self._log: deque = deque()
        self._log_t: deque = deque()
        self._base = (t0, self._x.copy(), self._P.copy())
        #: Out-of-sequence measurements fused by rolling back (count).
        self.n_out_of_sequence = 0

    # ---------------------------------------------------------------- read-only views
    @property
    def t_s(self) -> float:
        """Time of the current estimate, s."""
        return self._t

    @property
    def x(self) -> np.ndarray:
        """State ``[p, v, b]`` (copy), shape (9,)."""
        return self._x.copy()

    @property
    def P(self) -> np.ndarray:
        """State covariance (copy), shape (9, 9)."""
        return self._P.copy()

    @property
    def p_m(self) -> np.ndarray:
        """Fused tip position, m (camera frame)."""
        return self._x[0:3].copy()

    @property
    def v_m_s(self) -> np.ndarray:
        """Tip velocity, m/s."""
        return self._x[3:6].copy()

    @property
    def b_m(self) -> np.ndarray:
        """Estimated kinematic offset ``b`` (kinematic report minus true tip), m."""
        return self._x[6:9].copy()

    def position_at(self, t_s: float) -> np.ndarray:
        """Predicted tip position at ``t_s`` without changing the filter (for the tracker's warp)."""
        dt = float(t_s) - self._t
        return self._x[0:3] + max(dt, 0.0) * self._x[3:6]

    def position_covariance(self) -> np.ndarray:
        """Covariance of the fused position, m^2, shape (3, 3)."""
        return self._P[0:3, 0:3].copy()

    # ---------------------------------------------------------------- time and updates
    def _time(self, t_s) -> float:
        t = float(t_s)
        if not math.isfinite(t):
            raise ValidationError(f"Expected t_s to be finite, got {t_s!r}")
        return t

    def predict(self, t_s: float) -> None:
        """Advance the estimate to ``t_s`` (no-op if ``t_s`` equals the filter time).

        Raises
        ------
        ValidationError
            If ``t_s`` is not finite or is earlier than the filter time (time never runs back).
        """
        t = self._time(t_s)
        if t < self._t:
            raise ValidationError(f"Expected t_s >= filter time {self._t!r} s, got {t!r} (time runs forward)")
        _predict_kernel(self._x, self._P, t - self._t, self.q_acc, self.q_bias, self._A)
        self._t = t

    def _update(self, t_s, z_m, R, kind: float, source: str) -> UpdateResult:
        t = float(t_s)
        if not math.isfinite(t):
            raise ValidationError(f"Expected t_s to be finite, got {t_s!r}")
        if type(z_m) is np.ndarray and z_m.dtype == np.float64 and z_m.shape == (3,):
            z = z_m
        else:
            try:
                z = np.asarray(z_m, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise ValidationError(f"Expected z_m to be a numeric array of shape (3,), got {z_m!r}") from exc
            if z.shape != (3,):
                raise ValidationError(f"Expected z_m with shape (3,), got {z.shape}")
        if R is None:
            Rm = self._R_kin if kind == _KIND_KINEMATICS else self._R_vis
        else:
            Rm = _check_cov(R, "R")
        if source not in self.n_accepted:
            self.n_accepted[source] = 0
            self.n_rejected[source] = 0
        late = t < self._t
        if late and (self.history_s == 0.0 or t < self._base[0]):
            self.n_rejected[source] += 1
            return UpdateResult(False, "stale", math.nan, t)
        if t - self._t > self.max_horizon_s:
            self.n_rejected[source] += 1
            return UpdateResult(False, "future", math.nan, t)
        if not (math.isfinite(z[0]) and math.isfinite(z[1]) and math.isfinite(z[2])):
            self.n_rejected[source] += 1
            return UpdateResult(False, "non_finite", math.nan, t)
        if late:
            code, d2 = self._fuse_out_of_sequence(t, z, Rm, kind)
        else:
            code, d2 = self._fuse(t, z, Rm, kind)
            if self.history_s > 0.0:
                self._remember(len(self._log), t, kind, z, Rm)
                self._forget()
        if code == _OK:
            self.n_accepted[source] += 1
            return UpdateResult(True, "ok", d2, t)
        self.n_rejected[source] += 1
        return UpdateResult(False, _REASONS[code], d2, t)

    def _fuse(self, t: float, z, Rm, kind: float) -> tuple[int, float]:
        """Predict to ``t`` (>= filter time) and apply one measurement; the kernel's code and d^2."""
        _predict_kernel(self._x, self._P, t - self._t, self.q_acc, self.q_bias, self._A)
        self._t = t
        out = self._out
        _update_kernel(self._x, self._P, z, kind, Rm, self.gate_chi2, self._PHt, self._K, self._IKH, self._A, out)
        return int(out[0]), float(out[1])

    def _remember(self, i: int, t: float, kind: float, z, Rm) -> None:
        entry = (t, kind, z.copy(), Rm, self._x.copy(), self._P.copy())
        if i == len(self._log):
            self._log.append(entry)
            self._log_t.append(t)
        else:
            self._log[i] = entry

    def _forget(self) -> None:
        horizon = self._t - self.history_s
        while self._log and self._log_t[0] < horizon:
            t0, _, _, _, x0, P0 = self._log.popleft()
            self._log_t.popleft()
            self._base = (t0, x0, P0)

    def _fuse_out_of_sequence(self, t: float, z, Rm, kind: float) -> tuple[int, float]:
        """Roll back to the last state at or before ``t``, fuse there, re-fuse the later updates."""
        t_now = self._t
        i = bisect.bisect_right(self._log_t, t)
        if i == 0:
            t0, x0, P0 = self._base
        else:
            t0, _, _, _, x0, P0 = self._log[i - 1]
        self._x[:] = x0
        self._P[:] = P0
        self._t = t0
        code, d2 = self._fuse(t, z, Rm, kind)
        later = [self._log[j] for j in range(i, len(self._log))]
        while len(self._log) > i:
            self._log.pop()
            self._log_t.pop()
        self._remember(i, t, kind, z, Rm)
        for tj, kj, zj, Rj, _, _ in later:
            self._fuse(tj, zj, Rj, kj)
            self._remember(len(self._log), tj, kj, zj, Rj)
        if t_now > self._t:
            _predict_kernel(self._x, self._P, t_now - self._t, self.q_acc, self.q_bias, self._A)
            self._t = t_now
        self.n_out_of_sequence += 1
        return code, d2

    def update_kinematics(self, t_s: float, z_m, R=None) -> UpdateResult:
        """Fuse a kinematic (robot or EM tracker) tip report ``z = p + b + n`` at ``t_s``.

        Parameters
        ----------
        t_s : float
            Measurement timestamp, s.
        z_m : array-like, shape (3,), m, camera frame
        R : array-like, shape (3, 3), m^2, optional
            Measurement covariance (default ``r_kinematics``).
        """
        return self._update(t_s, z_m, R, _KIND_KINEMATICS, "kinematics")

    def update_vision(self, t_s: float, z_m, R=None) -> UpdateResult:
        """Fuse a visual (triangulated) tip measurement ``z = p + n`` at ``t_s``.

        Call it only when the tracker's match passed (its ratio test / stereo check); the
        Mahalanobis gate then rejects what still disagrees with the prediction.
        """
        return self._update(t_s, z_m, R, _KIND_VISION, "vision")

    def update_tracker(self, t_s: float, z_m, R, source: str = "em") -> UpdateResult:
        """Fuse an unbiased position from another tracker registered into the camera frame
        (EM tracker at 40-144 Hz, Optotrak): ``z = p + n`` with covariance ``R`` (m^2, required).

        Counted under ``source`` in :attr:`n_accepted` / :attr:`n_rejected`.
        """
        if R is None:
            raise ValidationError("Expected R (3 x 3 covariance, m^2) for a tracker update, got None")
        return self._update(t_s, z_m, R, _KIND_VISION, str(source))


# ----------------------------------------------------------------------------- the estimator component
_SOURCES = ("em", "vision", "kinematics")


@dataclass(frozen=True)
class FusionEstimatorInputs(Record):
    """The latest sample of each tip source, each with its own time (``None``: none yet / not wired).

    All positions in the filter's frame (``world``: the frame every source is registered into; the
    camera frame when the filter runs in it). A sample-and-hold bus may present one sample several
    times: it is fused once, when its time is newer than the last one of its source.

    Attributes
    ----------
    p_em_world, t_em_s : ndarray (3,), m / float, s
        Registered tracker (EM) tip, unbiased (``update_tracker``).
    p_vision_world, t_vision_capture_s, R_vision_m2 : ndarray (3,), m / float, s / ndarray (3, 3), m^2
        Stereo tool tracker's tip at its *capture* time (``None`` position: the tracker rejected the
        frame), with its covariance (``None``: the estimator's default).
    p_kinematics_world, t_kinematics_s : ndarray (3,), m / float, s
        Kinematic tip report ``z = p + b + n`` (biased).
    """

    p_em_world: np.ndarray | None = None
    t_em_s: float | None = None
    p_vision_world: np.ndarray | None = None
    t_vision_capture_s: float | None = None
    R_vision_m2: np.ndarray | None = None
    p_kinematics_world: np.ndarray | None = None
    t_kinematics_s: float | None = None


@dataclass(frozen=True)
class FusionEstimatorOutputs(Record):
    """The fused tip at the step time ``t``: position (m), velocity (m/s), kinematic offset ``b`` (m),
    the filter's own time (its last measurement, s), whether this step fused a vision measurement
    (``None``: none delivered) and how many vision measurements are in flight (captured, not yet
    delivered)."""

    p_tip_world: np.ndarray
    v_tip_world: np.ndarray
    offset_world: np.ndarray
    t_filter_s: float
    vision_accepted: bool | None
    vision_in_flight: int


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


class FusionEstimator(LeafSystem):
    """The tip-fusion estimator of Hager et al. (Fig. 9, 10) as one component over a :class:`ToolKalmanFilter`.

    Each step (time ``t``, s, non-decreasing):

    1. a new vision sample (capture time newer than the last) is queued for delivery at
       ``t_capture + vision_latency_s`` (the stereo tracker's processing latency);
    2. every queued vision sample due at or before ``t`` is fused *at its capture time* (exactly, out of
       sequence, when the filter keeps a history ``history_s`` covering the latency; otherwise the
       filter rejects it as ``"stale"``);
    3. a new EM sample, then a new kinematic sample (each: time newer than its source's last) are fused
       at their own times (earlier first; EM first on a tie);
    4. the output is the filter's position predicted to ``t`` without changing the filter
       (:meth:`ToolKalmanFilter.position_at`): the filter's state depends only on the measurements.

    Switched-off sources are ignored (counted in :attr:`ignored`). Per source, :attr:`accepted` and
    :attr:`rejected` count the filter's verdicts (the filter's gate, staleness and horizon rules).

    Contract: a non-finite sample is rejected by the filter (counted; the estimate holds); a sample
    not newer than its source's last is not fused again (sample-and-hold); an out-of-order vision
    sample is fused at its capture time (history) or rejected as stale; ``reset()`` restores the filter
    as constructed and forgets the queue and counters.

    Parameters
    ----------
    kf : ToolKalmanFilter
        The filter (its state at construction is what ``reset()`` restores).
    vision_latency_s : float
        Delay between a frame's capture and its tip reaching the filter (0: immediately).
    R_em_m2 : ndarray (3, 3), optional
        EM tracker covariance (required when EM samples are fused).
    R_vision_m2 : ndarray (3, 3), optional
        Default vision covariance (``None``: the filter's ``r_vision``), used when a sample has none.
    em, vision, kinematics : bool
        Which sources are switched on.
    rate_hz : float or None
        Declared rate (default event-driven: stepped after any source produced a sample).
    """

    Inputs = FusionEstimatorInputs
    Outputs = FusionEstimatorOutputs

    def __init__(self, kf: ToolKalmanFilter, *, vision_latency_s: float = 0.0, R_em_m2=None, R_vision_m2=None,
                 em: bool = True, vision: bool = True, kinematics: bool = True, rate_hz: float | None = EVENT):  # fmt: skip
        if not isinstance(kf, ToolKalmanFilter):
            raise ValidationError(f"Expected kf a ToolKalmanFilter, got {type(kf).__name__}")
        self.kf = kf
        self._kf0 = copy.deepcopy(kf)
        self.vision_latency_s = check_positive(vision_latency_s, "vision_latency_s", allow_zero=True)
        self.R_em_m2 = None if R_em_m2 is None else _check_cov(R_em_m2, "R_em_m2")
        self.R_vision_m2 = None if R_vision_m2 is None else _check_cov(R_vision_m2, "R_vision_m2")
        self.enabled = {"em": bool(em), "vision": bool(vision), "kinematics": bool(kinematics)}
        self.rate_hz = check_rate(rate_hz)
        self.reset()

    def reset(self) -> None:
        """The filter as constructed; no vision in flight; counters zero."""
        self.kf = copy.deepcopy(self._kf0)
        self._pending: deque = deque()  # (t_due, t_capture, z, R)
        self._t_last = {"em": -math.inf, "vision": -math.inf, "kinematics": -math.inf}
        self.accepted = dict.fromkeys(_SOURCES, 0)
        self.rejected = dict.fromkeys(_SOURCES, 0)
        self.ignored = dict.fromkeys(_SOURCES, 0)

    @property
    def vision_in_flight(self) -> int:
        """Vision measurements captured but not yet delivered to the filter."""
        return len(self._pending)

    def _count(self, name: str, res: UpdateResult) -> bool:
        (self.accepted if res.accepted else self.rejected)[name] += 1
        return res.accepted

    def _new(self, name: str, p, t_s) -> bool:
        """True if ``(p, t_s)`` is a new sample of source ``name`` (and remember its time)."""
        if p is None or t_s is None:
            return False
        t = float(t_s)
        if not t > self._t_last[name]:
            return False
        self._t_last[name] = t
        return True

    def _deliver(self, t: float):
        accepted = None
        while self._pending and self._pending[0][0] <= t:
            _, t_cap, z, R = self._pending.popleft()
            accepted = self._count("vision", self.kf.update_vision(t_cap, z, R))
        return accepted

    # the three per-source updates (the fusion front-ends of the loops call them one at a time)
    def queue_vision(self, t_capture_s: float, p_world, R_m2=None) -> bool:
        """Queue a vision sample captured at ``t_capture_s`` for delivery ``vision_latency_s`` later
        (``p_world`` None: the tracker rejected the frame; ignored). Whether it was queued."""
        if not self.enabled["vision"] or p_world is None:
            self.ignored["vision"] += 1
            return False
        self._pending.append((t_capture_s + self.vision_latency_s, t_capture_s, np.array(p_world, dtype=np.float64),
                              self.R_vision_m2 if R_m2 is None else R_m2))  # fmt: skip
        return True

    def fuse_em(self, t_s: float, p_world) -> bool:
        """Fuse an EM sample at ``t_s`` now (no queue); whether the filter accepted it."""
        if not self.enabled["em"]:
            self.ignored["em"] += 1
            return False
        if self.R_em_m2 is None:
            raise ValidationError("Expected R_em_m2 (the EM covariance) for an estimator fusing EM samples, got None")
        return self._count("em", self.kf.update_tracker(t_s, p_world, self.R_em_m2, "em"))

    def fuse_kinematics(self, t_s: float, p_world) -> bool:
        """Fuse a kinematic report at ``t_s`` now; whether the filter accepted it."""
        if not self.enabled["kinematics"]:
            self.ignored["kinematics"] += 1
            return False
        return self._count("kinematics", self.kf.update_kinematics(t_s, p_world))

    def deliver(self, t: float) -> bool | None:
        """Fuse every queued vision sample due at or before ``t`` (at its capture time); whether the last was accepted."""
        return self._deliver(float(t))

    def initial_output(self) -> FusionEstimatorOutputs:
        kf = self.kf
        return FusionEstimatorOutputs(_frozen(kf.p_m), _frozen(kf.v_m_s), _frozen(kf.b_m), kf.t_s, None, 0)

    def estimate(self, t: float) -> FusionEstimatorOutputs:
        """The output record at ``t`` (no measurement fused)."""
        kf = self.kf
        return FusionEstimatorOutputs(
            _frozen(kf.position_at(t)), _frozen(kf.v_m_s), _frozen(kf.b_m), kf.t_s, None, len(self._pending)
        )

    def step(self, t: float, inputs: FusionEstimatorInputs) -> FusionEstimatorOutputs:
        t = float(t)
        tv = inputs.t_vision_capture_s
        if tv is not None and float(tv) > self._t_last["vision"]:
            self._t_last["vision"] = float(tv)
            self.queue_vision(
                float(tv), inputs.p_vision_world, inputs.R_vision_m2
            )  # a rejected frame (None) is counted as ignored
        accepted = self._deliver(t)
        todo = []
        if self._new("em", inputs.p_em_world, inputs.t_em_s):
            todo.append((self._t_last["em"], 0, inputs.p_em_world))
        if self._new("kinematics", inputs.p_kinematics_world, inputs.t_kinematics_s):
            todo.append((self._t_last["kinematics"], 1, inputs.p_kinematics_world))
        for tm, kind, z in sorted(todo, key=lambda e: (e[0], e[1])):
            if kind == 0:
                self.fuse_em(tm, z)
            else:
                self.fuse_kinematics(tm, z)
        kf = self.kf
        return FusionEstimatorOutputs(
            _frozen(kf.position_at(t)), _frozen(kf.v_m_s), _frozen(kf.b_m), kf.t_s, accepted, len(self._pending)
        )
