"""Large-deflection cantilever relation of Beasley & Howe eq. (15) (corrected), tabulated once.

A cantilever of length ``l`` clamped with zero slope and loaded at its free end by a force ``F``
of fixed direction, perpendicular to the clamp's tangent, bends to an end slope ``phi0``. With the
load parameter ``alpha = F l^2 / (2 EI)`` (eq. (13)-(14)) the exact elastica gives
(Bisshopp & Drucker 1945; DESIGN.md erratum: the square root was lost in the extraction of eq. (15))::

    alpha = (1/4) * ( integral_0^phi0 dphi / sqrt(sin phi0 - sin phi) )^2          (15, corrected)

and the reach of the end along the clamp's tangent is ``l_reach = sqrt(2 EI / F) sqrt(sin phi0)``
(eq. (17)-(18)), so the reach ratio is ``rho(alpha) = l_reach / l = sqrt(sin(phi0) / alpha)``, which
tends to 1 as ``alpha -> 0`` (no division by zero at zero load).

The table is built once (vectorised Gauss-Jacobi quadrature over ``phi0 in [0, 0.5]`` rad, the
range of the paper) and resampled on a uniform grid of ``alpha`` with the values and derivatives of
``rho`` so that the servo-rate lookup is a scalar cubic Hermite interpolation (C1, so the flexion
Jacobian stays consistent with finite differences).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.special import roots_jacobi

from trocar.errors import ValidationError

PHI0_MAX_RAD = 0.5
"""Largest cantilever end slope of the table (rad), as in the paper."""


def cantilever_load_parameter(phi0, n_nodes: int = 24) -> np.ndarray:
    """Load parameter ``alpha(phi0)`` of eq. (15) (corrected), vectorised over ``phi0``.

    Parameters
    ----------
    phi0 : array-like, rad
        End slopes in ``[0, pi/2)``.
    n_nodes : int, optional
        Gauss-Jacobi nodes. The integrand is split as ``(1 - v)^(-1/2) H(v)`` with ``H`` analytic,
        so 24 nodes reach machine precision for ``phi0 <= 0.5``.

    Returns
    -------
    ndarray, same shape as ``phi0``

    Notes
    -----
    With ``phi = phi0 v`` and ``sin phi0 - sin(phi0 v) = 2 cos(phi0 (1 + v) / 2) sin(phi0 (1 - v) / 2)``,
    ``integral = sqrt(phi0) integral_0^1 (1 - v)^(-1/2) H(v) dv`` with
    ``H(v) = sqrt( (z / sin z) / cos(phi0 (1 + v) / 2) )``, ``z = phi0 (1 - v) / 2``; so
    ``alpha = phi0 (sum_i w_i H(v_i))^2 / 8`` for the Gauss-Jacobi rule of weight ``(1 - x)^(-1/2)``
    on ``[-1, 1]`` (``v = (1 + x) / 2``). At small ``phi0``, ``alpha -> phi0`` (linear beam theory:
    ``phi0 = F l^2 / (2 EI)``).
    """
    p = np.asarray(phi0, dtype=np.float64)
    if np.any(~np.isfinite(p)) or np.any(p < 0) or np.any(p >= np.pi / 2):
        raise ValidationError(f"Expected phi0 in [0, pi/2) rad, got values in [{np.min(p):g}, {np.max(p):g}]")
    x, w = roots_jacobi(int(n_nodes), -0.5, 0.0)
    v = 0.5 * (1.0 + x)
    P = p[..., None]
    z = 0.5 * P * (1.0 - v)
    H = np.sqrt(1.0 / (np.sinc(z / np.pi) * np.cos(0.5 * P * (1.0 + v))))
    return p * (H @ w) ** 2 / 8.0


@dataclass(frozen=True)
class CantileverTable:
    """Uniform-``alpha`` table of the reach ratio ``rho(alpha)`` and its derivative.

    Attributes
    ----------
    alpha_step : float
        Grid spacing of ``alpha``.
    alpha_max : float
        ``alpha(PHI0_MAX_RAD)``, the largest tabulated load parameter.
    rho : ndarray, shape (N,)
        ``rho(k * alpha_step)``.
    drho : ndarray, shape (N,)
        ``d rho / d alpha`` at the same nodes.
    """

    alpha_step: float
    alpha_max: float
    rho: np.ndarray
    drho: np.ndarray


@lru_cache(maxsize=4)
def cantilever_table(n_alpha: int = 1025, n_phi0: int = 2001) -> CantileverTable:
    """Build (once, cached) the table of ``rho(alpha) = sqrt(sin(phi0(alpha)) / alpha)``.

    ``alpha(phi0)`` is evaluated on ``n_phi0`` points of ``[0, 0.5]`` rad in one vectorised call,
    ``rho`` is interpolated in ``alpha`` with a cubic spline and resampled (value and derivative)
    on ``n_alpha`` uniform nodes of ``[0, alpha_max]``.
    """
    phi0 = np.linspace(0.0, PHI0_MAX_RAD, int(n_phi0))
    alpha = cantilever_load_parameter(phi0)
    rho = np.ones_like(phi0)
    rho[1:] = np.sqrt(np.sin(phi0[1:]) / alpha[1:])
    spline = CubicSpline(alpha, rho)
    grid = np.linspace(0.0, alpha[-1], int(n_alpha))
    r = spline(grid)
    dr = spline(grid, 1)
    r.setflags(write=False)
    dr.setflags(write=False)
    return CantileverTable(alpha_step=float(grid[1] - grid[0]), alpha_max=float(alpha[-1]), rho=r, drho=dr)


def cantilever_reach_ratio(alpha) -> np.ndarray:
    """Reach ratio ``rho(alpha) = l_reach / l`` of a cantilever with load parameter ``alpha`` (eq. (13)-(18)).

    Vectorised; cubic Hermite interpolation of :func:`cantilever_table`.

    Parameters
    ----------
    alpha : array-like
        Load parameters ``F l^2 / (2 EI)`` in ``[0, alpha_max]`` (``|F|`` is used by callers).

    Raises
    ------
    ValidationError
        If ``alpha`` is outside the table (end slope above 0.5 rad).
    """
    t = cantilever_table()
    a = np.asarray(alpha, dtype=np.float64)
    if np.any(~np.isfinite(a)) or np.any(a < 0) or np.any(a > t.alpha_max):
        raise ValidationError(
            f"Expected alpha in [0, {t.alpha_max:.6g}] (cantilever end slope <= {PHI0_MAX_RAD} rad), "
            f"got values in [{np.min(a):g}, {np.max(a):g}]"
        )
    u = a / t.alpha_step
    i = np.minimum(u.astype(np.int64), t.rho.size - 2)
    s = u - i
    h = t.alpha_step
    s2, s3 = s * s, s * s * s
    return (
        (2 * s3 - 3 * s2 + 1) * t.rho[i]
        + (s3 - 2 * s2 + s) * h * t.drho[i]
        + (-2 * s3 + 3 * s2) * t.rho[i + 1]
        + (s3 - s2) * h * t.drho[i + 1]
    )
