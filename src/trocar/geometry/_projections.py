"""Projection operators of guidance virtual fixtures, Hager et al. section IV-A.

For a matrix ``D`` (n x k) whose columns span the preferred directions,

- the span projection ``[D] = D (D^T D)^+ D^T`` projects onto the column space of ``D``;
- the kernel projection ``<D> = I - [D]`` projects onto its orthogonal complement.

With the pseudo-inverse both are defined for rank-deficient and zero ``D``
(``[0] = 0``, ``<0> = I``). Listed properties, each tested: symmetry ``[D]^T = [D]``,
idempotence ``[D][D] = [D]``, scale invariance ``[cD] = [D]`` for ``c != 0``, orthogonality
``<D>[D] = 0``, completeness ``[D] + <D> = I``, and the equivalences ``[<D>] = <D>`` and
``<<D>> = [D]``.
"""

from __future__ import annotations

import numpy as np

from trocar._validation import check_array

#: Singular values below ``RANK_RTOL * s_max`` count as zero: directions closer to dependent
#: than this (about 1e-10 rad between two unit vectors) are treated as one direction, so a
#: ``D`` built by arithmetic (``I - [D]``, rounding) gets its intended rank.
RANK_RTOL = 1e-10


def _as_direction_matrix(D) -> np.ndarray:
    D = check_array(D, "D")
    if D.ndim == 1:
        D = D[:, None]
    if D.ndim != 2 or D.shape[0] == 0:
        raise ValueError(f"Expected D with shape (n,) or (n, k), got {np.shape(D)}")
    return D


def _orthonormal_range(D: np.ndarray) -> np.ndarray:
    """Orthonormal basis (n x r) of the column space of ``D``, rank by a relative SVD tolerance."""
    if D.shape[1] == 0:
        return np.zeros((D.shape[0], 0))
    U, s, _ = np.linalg.svd(D, full_matrices=False)
    if s.size == 0 or s[0] == 0.0:
        return np.zeros((D.shape[0], 0))
    return U[:, s > RANK_RTOL * s[0]]


def span_projection(D) -> np.ndarray:
    """Span projection ``[D] = D (D^T D)^+ D^T`` (eq. (5) of Hager et al.).

    Parameters
    ----------
    D : array-like, shape (n,) or (n, k)
        Preferred directions as columns; any rank, including zero.

    Returns
    -------
    ndarray, shape (n, n)
        Symmetric idempotent projector onto the column space of ``D``.
    """
    D = _as_direction_matrix(D)
    if D.shape[1] == 1:  # closed form for one direction, the common case
        scale = float(np.max(np.abs(D)))
        if scale == 0.0:
            return np.zeros((D.shape[0], D.shape[0]))
        d = D[:, 0] / scale  # scaled first, so tiny or huge directions neither underflow nor overflow
        return np.outer(d, d) / float(d @ d)
    U = _orthonormal_range(D)
    if U.shape[1] == D.shape[0]:  # full rank: exactly the identity, so <D> is exactly zero
        return np.eye(D.shape[0])
    return U @ U.T


def kernel_projection(D) -> np.ndarray:
    """Kernel projection ``<D> = I - [D]`` (eq. (6) of Hager et al.)."""
    D = _as_direction_matrix(D)
    return np.eye(D.shape[0]) - span_projection(D)


def projection_rank(D) -> int:
    """Rank of ``D`` with the tolerance the projections use."""
    return int(_orthonormal_range(_as_direction_matrix(D)).shape[1])
