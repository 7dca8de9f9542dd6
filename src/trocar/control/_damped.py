"""Damped least-squares solution of a small Jacobian system (singularity-robust inverse)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DampedSolution:
    """Result of :func:`damped_least_squares`.

    Attributes
    ----------
    x : ndarray, shape (n,)
        The damped solution of ``J x = b``.
    sigma_min : float
        Smallest singular value of ``J``.
    damping : float
        The damping factor ``lambda`` that was applied (0 when ``J`` is well conditioned).
    """

    x: np.ndarray
    sigma_min: float
    damping: float

    @property
    def damped(self) -> bool:
        """True when damping was applied (``J`` near singular)."""
        return self.damping > 0.0


def damped_least_squares(J: np.ndarray, b: np.ndarray, sigma_threshold: float, max_damping: float) -> DampedSolution:
    """Solve ``J x = b`` with damping that grows as ``J`` approaches singularity.

    ``x = V diag(s / (s^2 + lambda^2)) U^T b`` (the damped least-squares / Levenberg-Marquardt
    inverse), with the variable damping of Maciejewski & Klein:
    ``lambda^2 = (1 - (s_min / sigma_threshold)^2) max_damping^2`` when
    ``s_min < sigma_threshold``, else 0 (the exact inverse).

    Parameters
    ----------
    J : ndarray, shape (m, n)
    b : ndarray, shape (m,)
    sigma_threshold : float
        Singular value below which damping starts.
    max_damping : float
        Damping ``lambda`` reached at ``s_min = 0``.
    """
    U, s, Vt = np.linalg.svd(J)
    s_min = float(s[-1])
    if s_min < sigma_threshold:
        lam2 = (1.0 - (s_min / sigma_threshold) ** 2) * max_damping**2
    else:
        lam2 = 0.0
    k = min(U.shape[1], Vt.shape[0])
    coeff = s / (s * s + lam2) if lam2 > 0.0 else 1.0 / s
    x = Vt[:k].T @ (coeff * (U[:, :k].T @ b))
    return DampedSolution(x=x, sigma_min=s_min, damping=float(np.sqrt(lam2)))


def _eigvalsh3_min(a11, a12, a13, a22, a23, a33) -> float:
    """Smallest eigenvalue of a symmetric 3x3 matrix, closed form (Smith, CACM 1961)."""
    p1 = a12 * a12 + a13 * a13 + a23 * a23
    if p1 == 0.0:
        return min(a11, a22, a33)
    q = (a11 + a22 + a33) / 3.0
    b11, b22, b33 = a11 - q, a22 - q, a33 - q
    p = math.sqrt((b11 * b11 + b22 * b22 + b33 * b33 + 2.0 * p1) / 6.0)
    if p == 0.0:
        return q
    b11, b22, b33, b12, b13, b23 = b11 / p, b22 / p, b33 / p, a12 / p, a13 / p, a23 / p
    r = 0.5 * (b11 * (b22 * b33 - b23 * b23) - b12 * (b12 * b33 - b23 * b13) + b13 * (b12 * b23 - b22 * b13))
    r = -1.0 if r < -1.0 else (1.0 if r > 1.0 else r)
    phi = math.acos(r) / 3.0
    return q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)


def _solve3(m, v):
    """Solve a 3x3 system by the adjugate (Cramer); ``m`` row-major nested tuples."""
    (a, b, c), (d, e, f), (g, h, i) = m
    A, B, C = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * A + b * B + c * C
    x0 = (A * v[0] + (c * h - b * i) * v[1] + (b * f - c * e) * v[2]) / det
    x1 = (B * v[0] + (a * i - c * g) * v[1] + (c * d - a * f) * v[2]) / det
    x2 = (C * v[0] + (b * g - a * h) * v[1] + (a * e - b * d) * v[2]) / det
    return x0, x1, x2


def damped_step3(J_rows, b1: float, b2: float, b3: float, sigma_threshold: float, max_damping: float):
    """The scalar core of :func:`damped_least_squares3`: ``(x, s_min, damping)`` for ``J`` as nested row tuples
    and ``b`` as three floats, ``x`` a tuple of three floats; ``x`` is ``None`` when ``J`` is singular and no
    damping is allowed (the caller takes the SVD's least-norm solution, :func:`damped_least_squares`)."""
    (j11, j12, j13), (j21, j22, j23), (j31, j32, j33) = J_rows
    a11 = j11 * j11 + j21 * j21 + j31 * j31
    a12 = j11 * j12 + j21 * j22 + j31 * j32
    a13 = j11 * j13 + j21 * j23 + j31 * j33
    a22 = j12 * j12 + j22 * j22 + j32 * j32
    a23 = j12 * j13 + j22 * j23 + j32 * j33
    a33 = j13 * j13 + j23 * j23 + j33 * j33
    s_min = math.sqrt(max(_eigvalsh3_min(a11, a12, a13, a22, a23, a33), 0.0))
    if s_min >= sigma_threshold:
        return _solve3(J_rows, (b1, b2, b3)), s_min, 0.0
    lam2 = (1.0 - (s_min / sigma_threshold) ** 2) * max_damping**2
    if lam2 == 0.0 and s_min == 0.0:  # singular and no damping allowed: least-norm solution
        return None, s_min, 0.0
    jtb = (j11 * b1 + j21 * b2 + j31 * b3, j12 * b1 + j22 * b2 + j32 * b3, j13 * b1 + j23 * b2 + j33 * b3)
    x = _solve3(((a11 + lam2, a12, a13), (a12, a22 + lam2, a23), (a13, a23, a33 + lam2)), jtb)
    return x, s_min, math.sqrt(lam2)


def damped_least_squares3(J: np.ndarray, b: np.ndarray, sigma_threshold: float, max_damping: float) -> DampedSolution:
    """:func:`damped_least_squares` for a 3x3 ``J`` in scalar arithmetic (once per servo tick).

    ``s_min`` comes from the closed-form smallest eigenvalue of ``J^T J``; the solution is
    ``J^-1 b`` (adjugate) when ``s_min >= sigma_threshold`` and
    ``(J^T J + lambda^2 I)^-1 J^T b`` otherwise, equal to the SVD form. Agrees with
    :func:`damped_least_squares` to rounding (tested). The arithmetic is :func:`damped_step3`'s.
    """
    b1, b2, b3 = b.tolist()
    x, s_min, damping = damped_step3(J.tolist(), b1, b2, b3, sigma_threshold, max_damping)
    if x is None:
        return damped_least_squares(J, b, sigma_threshold, max_damping)
    return DampedSolution(x=np.array(x), sigma_min=s_min, damping=damping)
