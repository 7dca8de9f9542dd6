"""Tensor B-spline disparity basis (Hager et al., eq. (19)-(20)).

The disparity over a region of interest of ``h`` rows and ``w`` columns is

    D(p; alpha, beta) = sum_{i<m} sum_{j<n} N_{i,q}(alpha) N_{j,q}(beta) p_{ji}        (19)

with ``alpha`` the column (position along a scanline), ``beta`` the row, ``m`` control points
along a scanline and ``n`` across the rows, ``q`` the degree.  The knots are clamped and
uniform over ``[0, w - 1]`` and ``[0, h - 1]`` so that the spline reproduces every polynomial
of degree <= q exactly (a plane's disparity, affine in ``(u, v)``, is represented without
error).  Stacking the ``N`` pixels gives ``D = B p`` (20) with the sparse ``N x mn`` matrix
``B = Bv (x) Bu`` (Kronecker product, row-major pixels, ``p`` flattened as ``p[j, i]``).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.interpolate import BSpline

from trocar.errors import ValidationError


def clamped_uniform_knots(length: float, count: int, degree: int) -> np.ndarray:
    """Clamped uniform knot vector for ``count`` basis functions over ``[0, length]``."""
    if count < degree + 1:
        raise ValidationError(
            f"Expected at least degree + 1 = {degree + 1} control points per axis for degree {degree}, got {count}"
        )
    if not length > 0:
        raise ValidationError(f"Expected a positive axis length, got {length!r}")
    inner = np.linspace(0.0, float(length), count - degree + 1)
    return np.concatenate([np.zeros(degree), inner, np.full(degree, float(length))])


def bspline_basis(coords, length: float, count: int, degree: int) -> np.ndarray:
    """Dense basis matrix ``N[k, i] = N_{i,degree}(coords[k])``, shape ``(len(coords), count)``.

    ``coords`` must lie in ``[0, length]``; each row sums to 1 (partition of unity).
    """
    x = np.asarray(coords, dtype=np.float64)
    t = clamped_uniform_knots(length, count, degree)
    x = np.clip(x, 0.0, float(length))
    return BSpline.design_matrix(x, t, degree).toarray()


def tensor_basis_matrix(Bv: np.ndarray, Bu: np.ndarray) -> sp.csr_matrix:
    """Sparse ``B`` of eq. (20): row ``v * w + u``, column ``j * m + i``, entry ``Bv[v, j] Bu[u, i]``."""
    return sp.kron(sp.csr_matrix(Bv), sp.csr_matrix(Bu), format="csr")
