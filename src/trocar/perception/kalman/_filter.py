"""The tool-tip Kalman filter: kinematics, vision and tracker updates, out-of-sequence fusion.

Hager et al., sec. IV-C, Fig. 9, 10. The state, the process and measurement models, the gate, the
Joseph-form update and the out-of-sequence rule are described in :mod:`trocar.perception.kalman`
(the package, which exports the public names defined here); the arithmetic runs in the numba kernels of
:mod:`trocar.perception.kalman._kernels`.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from trocar._validation import check_array, check_positive
from trocar.errors import ValidationError
from trocar.perception.kalman._kernels import _OK, _REASONS, _predict_kernel, _update_kernel

N_STATE = 9
#: Measurement matrix of the kinematic stream: ``z = p + b``.
H_KINEMATICS = np.hstack([np.eye(3), np.zeros((3, 3)), np.eye(3)])
#: Measurement matrix of the visual tracker: ``z = p``.
H_VISION = np.hstack([np.eye(3), np.zeros((3, 6))])
H_KINEMATICS.setflags(write=False)
H_VISION.setflags(write=False)

_KIND_VISION = 0.0
_KIND_KINEMATICS = 1.0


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
