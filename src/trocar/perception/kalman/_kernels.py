"""The numba kernels of the tool-tip Kalman filter (Hager et al., sec. IV-C, Fig. 9, 10).

In place on preallocated arrays, no allocation per update: the prediction ``x = F x``,
``P = F P F^T + Q`` of the constant-velocity model with an offset, and the gated Joseph-form
measurement update (innovation, cofactor inverse of ``S``, squared Mahalanobis gate, gain, state,
covariance). The model, the measurement matrices and the textbook arithmetic they follow are in
:mod:`trocar.perception.kalman`; :class:`~trocar.perception.kalman.ToolKalmanFilter` calls them.
Compiled with ``fastmath=False``: the operations run in the order written, so the result does not
depend on how the work is split across the helpers.
"""

from __future__ import annotations

import math

from numba import njit

# Result codes of the kernel.
_OK, _GATED, _NON_FINITE, _SINGULAR = 0, 1, 2, 3
_REASONS = {_OK: "ok", _GATED: "gated", _NON_FINITE: "non_finite", _SINGULAR: "singular"}


@njit(cache=True, fastmath=False)
def _symmetrise(P):
    """In place: ``P = (P + P^T) / 2`` of a 9x9 covariance (the upper triangle's pairs averaged)."""
    for i in range(9):
        for j in range(i + 1, 9):
            s = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = s
            P[j, i] = s


@njit(cache=True, fastmath=False)
def _joseph_covariance(P, K, kind, R, IKH, A):
    """In place: the Joseph-form update ``P = (I - K H) P (I - K H)^T + K R K^T``, symmetrised.

    ``K`` is the 9x3 gain, ``kind`` 0 (vision, ``H = [I 0 0]``) or 1 (kinematics, ``H = [I 0 I]``);
    ``IKH`` and ``A`` are 9x9 scratch.
    """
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
    _symmetrise(P)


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
    _symmetrise(P)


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
    _joseph_covariance(P, K, kind, R, IKH, A)
    out[0] = 0.0
