"""Least-squares rigid registration of corresponding point sets, FRE and predicted TRE.

Hager et al., sec. V-B: the Optotrak-to-camera transform is found from LED markers seen by
both ("standard least square fitting techniques"), and the robot-to-camera transform follows;
their average error was about 2.5 mm.  We implement the standard method:

- **Arun / Umeyama (SVD)**: with centroids ``a_bar``, ``b_bar`` and the (optionally weighted)
  cross-covariance ``H = sum_i w_i (a_i - a_bar)(b_i - b_bar)^T = U S V^T``, the rotation that
  minimises ``sum_i w_i |R a_i + t - b_i|^2`` is ``R = V diag(1, 1, det(V U^T)) U^T`` -- the
  ``det`` term handles the reflection case (Umeyama 1991, which Arun et al. 1987 left out:
  for noisy or coplanar points plain ``V U^T`` can be a reflection) -- and ``t = b_bar - R a_bar``.
- **Fiducial registration error** ``FRE = sqrt(sum_i w_i |R a_i + t - b_i|^2 / sum_i w_i)``.
- **Target registration error** (Fitzpatrick, West & Maurer 1998, eq. (46)): for i.i.d.
  isotropic fiducial localisation error of RMS ``FLE``,

      <TRE^2(r)> ~= FLE^2 / N * (1 + (1/3) sum_k d_k^2 / f_k^2),

  where ``d_k`` is the distance of the target ``r`` from the k-th principal axis of the
  fiducial configuration and ``f_k`` the RMS distance of the fiducials from that axis.  The
  expected FRE is ``<FRE^2> = (1 - 2/N) FLE^2`` (their eq. (10)), which gives an FLE estimate
  from a measured FRE.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trocar._validation import check_array
from trocar.errors import ValidationError

__all__ = [
    "RigidRegistration",
    "register_points",
    "fiducial_registration_error",
    "target_registration_error",
    "fle_from_fre",
]


@dataclass(frozen=True)
class RigidRegistration:
    """A fitted rigid transform ``b = R a + t`` with its residual.

    Attributes
    ----------
    R : ndarray, shape (3, 3)
        Proper rotation ``R_b_a``.
    t : ndarray, shape (3,)
        Translation, in the units of the points.
    fre : float
        Fiducial registration error (weighted RMS residual).
    reflection_corrected : bool
        The unconstrained SVD solution was a reflection and was corrected (Umeyama).
    n : int
        Number of point pairs.
    """

    R: np.ndarray
    t: np.ndarray
    fre: float
    reflection_corrected: bool
    n: int

    @property
    def T(self) -> np.ndarray:
        """Homogeneous 4x4 form ``T_b_a``."""
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.t
        return T

    def apply(self, points_a) -> np.ndarray:
        """Map points from frame ``a`` into frame ``b``; shape (3,) or (N, 3)."""
        p = check_array(points_a, "points_a")
        if p.shape[-1] != 3 or p.ndim > 2:
            raise ValidationError(f"Expected points_a with shape (3,) or (N, 3), got {p.shape}")
        return p @ self.R.T + self.t


def _pairs(points_a, points_b, weights):
    a = check_array(points_a, "points_a")
    b = check_array(points_b, "points_b")
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValidationError(f"Expected points_a with shape (N, 3), got {a.shape}")
    if b.shape != a.shape:
        raise ValidationError(f"Expected points_b with the shape of points_a {a.shape}, got {b.shape}")
    if a.shape[0] < 3:
        raise ValidationError(f"Expected at least 3 point pairs for a rigid registration, got {a.shape[0]}")
    if weights is None:
        w = np.ones(a.shape[0])
    else:
        w = check_array(weights, "weights", (a.shape[0],))
        if np.any(w < 0) or w.sum() <= 0:
            raise ValidationError(f"Expected non-negative weights with a positive sum, got {w}")
    return a, b, w


def register_points(points_a, points_b, weights=None) -> RigidRegistration:
    """Least-squares rigid transform ``b ~= R a + t`` (Arun-Umeyama SVD, reflection-safe).

    Parameters
    ----------
    points_a, points_b : array-like, shape (N, 3)
        Corresponding points in frames ``a`` and ``b`` (N >= 3).
    weights : array-like, shape (N,), optional
        Non-negative weights (e.g. inverse localisation variances).

    Raises
    ------
    ValidationError
        Wrong shapes, fewer than 3 pairs, or a degenerate (collinear) configuration whose
        rotation is not determined.
    """
    a, b, w = _pairs(points_a, points_b, weights)
    ws = w / w.sum()
    ca = ws @ a
    cb = ws @ b
    A = a - ca
    B = b - cb
    H = (A * ws[:, None]).T @ B
    U, S, Vt = np.linalg.svd(H)
    scale = max(S[0], 1e-300)
    if S[1] <= 1e-12 * scale:
        raise ValidationError(
            f"Expected non-collinear points (rank >= 2 spread), got singular values {S} of the cross-covariance"
        )
    d = float(np.sign(np.linalg.det(Vt.T @ U.T)))
    if d == 0.0:
        d = 1.0
    D = np.diag([1.0, 1.0, d])
    R = Vt.T @ D @ U.T
    t = cb - R @ ca
    res = a @ R.T + t - b
    fre = float(np.sqrt(ws @ np.sum(res * res, axis=1)))
    return RigidRegistration(R, t, fre, d < 0, a.shape[0])


def fiducial_registration_error(reg: RigidRegistration, points_a, points_b) -> float:
    """RMS distance ``sqrt(mean |R a_i + t - b_i|^2)`` of the fiducials after registration."""
    a, b, _ = _pairs(points_a, points_b, None)
    res = reg.apply(a) - b
    return float(np.sqrt(np.mean(np.sum(res * res, axis=1))))


def fle_from_fre(fre: float, n: int) -> float:
    """RMS fiducial localisation error from a measured FRE: ``FLE^2 = FRE^2 N / (N - 2)``."""
    if n <= 2:
        raise ValidationError(f"Expected n > 2 fiducials to estimate FLE from FRE, got {n}")
    return float(fre) * np.sqrt(n / (n - 2.0))


def target_registration_error(fiducials, targets, fle_rms: float) -> np.ndarray:
    """Expected RMS target registration error (Fitzpatrick et al. 1998, eq. (46)).

    Parameters
    ----------
    fiducials : array-like, shape (N, 3)
        Fiducial positions (either frame; only their configuration matters).
    targets : array-like, shape (3,) or (M, 3)
        Target positions in the same frame.
    fle_rms : float
        RMS fiducial localisation error (3-D), same unit.

    Returns
    -------
    float or ndarray, shape (M,)
        ``sqrt(<TRE^2>)`` at each target.
    """
    f = check_array(fiducials, "fiducials")
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 3:
        raise ValidationError(f"Expected fiducials with shape (N >= 3, 3), got {f.shape}")
    r = check_array(targets, "targets")
    single = r.ndim == 1
    r = np.atleast_2d(r)
    if r.shape[1] != 3:
        raise ValidationError(f"Expected targets with shape (3,) or (M, 3), got {r.shape}")
    n = f.shape[0]
    c = f.mean(axis=0)
    X = f - c
    _, _, Vt = np.linalg.svd(X, full_matrices=False)  # principal axes (rows of Vt)
    Y = r - c
    ratio = np.zeros(r.shape[0])
    for k in range(3):
        e = Vt[k]
        # squared distance from axis k: |p|^2 - (p . e)^2
        dk2 = np.sum(Y * Y, axis=1) - (Y @ e) ** 2
        fk2 = np.mean(np.sum(X * X, axis=1) - (X @ e) ** 2)
        if fk2 <= 0:
            raise ValidationError("Expected fiducials not all on one line (an axis with zero spread)")
        ratio += dk2 / fk2
    tre = float(fle_rms) * np.sqrt((1.0 + ratio / 3.0) / n)
    return float(tre[0]) if single else tre
