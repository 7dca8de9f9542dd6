"""The numba loops of the stereo surface tracker (Hager et al., sec. IV-B, eq. (15)-(20)).

Single-threaded, ``nogil``: the per-pixel warp of ``R~`` along the scanline by the disparity with
Catmull-Rom interpolation, its residual and the weighted products ``c = w g^2``, ``b = w g E``
(:func:`_warp_terms`); the tensor-spline disparity ``Bv P Bu^T`` (:func:`_eval_spline`); and the
normal equations (18) in the separable form of ``B^T C B`` and ``B^T b`` with ``B = Bv (x) Bu``
(:func:`_normal_rows`). :class:`~trocar.perception.SurfaceTracker` calls them.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, fastmath=True)
def _warp_terms(Rz, Lz, Lx, rows, cols, dl, wts, mode, c, b):  # pragma: no cover - numba
    """Warp ``R~`` by ``dl`` along rows; fill ``c = w g^2``, ``b = w g E``; return sums.

    Returns ``[sum w E^2, sum w L^2, sum w R^2, sum w L R, n_valid, sum w]``.
    """
    W = Rz.shape[1]
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    s3 = 0.0
    s4 = 0.0
    s5 = 0.0
    for i in range(rows.shape[0]):
        r = rows[i]
        for j in range(cols.shape[0]):
            cj = cols[j]
            ww = wts[i, j]
            x = cj + dl[i, j]
            xi = int(math.floor(x))
            if xi < 1 or xi > W - 3 or ww <= 0.0:
                c[i, j] = 0.0
                b[i, j] = 0.0
                continue
            t = x - xi
            p0 = Rz[r, xi - 1]
            p1 = Rz[r, xi]
            p2 = Rz[r, xi + 1]
            p3 = Rz[r, xi + 2]
            a1 = p2 - p0
            a2 = 2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3
            a3 = 3.0 * (p1 - p2) + p3 - p0
            val = p1 + 0.5 * t * (a1 + t * (a2 + t * a3))
            der = 0.5 * a1 + t * (a2 + 1.5 * t * a3)
            lv = Lz[r, cj]
            e = lv - val
            if mode == 0:
                g = Lx[r, cj]
            elif mode == 1:
                g = der
            else:
                g = 0.5 * (Lx[r, cj] + der)
            c[i, j] = ww * g * g
            b[i, j] = ww * g * e
            s0 += ww * e * e
            s1 += ww * lv * lv
            s2 += ww * val * val
            s3 += ww * lv * val
            s4 += 1.0
            s5 += ww
    out = np.empty(6)
    out[0] = s0
    out[1] = s1
    out[2] = s2
    out[3] = s3
    out[4] = s4
    out[5] = s5
    return out


@njit(cache=True, nogil=True, fastmath=True)
def _eval_spline(Bv, P, Bu, scale, out):  # pragma: no cover - numba
    """``out = Bv @ P @ Bu.T / scale`` without BLAS (whose thread pool would wake up and
    spin beside the single-threaded tracker on a shared 2-core machine)."""
    h, n = Bv.shape
    w, m = Bu.shape
    Pv = np.zeros(m)
    for i in range(h):
        for k in range(m):
            acc = 0.0
            for j in range(n):
                acc += Bv[i, j] * P[j, k]
            Pv[k] = acc / scale
        for u in range(w):
            acc = 0.0
            for k in range(m):
                acc += Pv[k] * Bu[u, k]
            out[i, u] = acc
    return out


@njit(cache=True, nogil=True, fastmath=True)
def _normal_rows(c, b, Bu2, Bv2, Bu, Bv, H2, G):  # pragma: no cover - numba
    """Normal equations (18) from ``c = w g^2`` and ``b = w g E``, row by row (single thread).

    ``H2[(j, j'), (i, i')] = sum_v Bv[v, j] Bv[v, j'] sum_u c[v, u] Bu[u, i] Bu[u, i']`` and
    ``G[j, i] = sum_v Bv[v, j] sum_u b[v, u] Bu[u, i]``: the separable form of ``B^T C B`` and
    ``B^T b`` with ``B = Bv (x) Bu``; contiguous inner loops that LLVM vectorises.
    """
    h, w = c.shape
    mm = Bu2.shape[1]
    nn = Bv2.shape[1]
    m = Bu.shape[1]
    n = Bv.shape[1]
    H2[:] = 0.0
    G[:] = 0.0
    Tv = np.zeros(mm)
    rv = np.zeros(m)
    for v in range(h):
        Tv[:] = 0.0
        rv[:] = 0.0
        for u in range(w):
            cv = c[v, u]
            if cv == 0.0:
                continue
            bb = b[v, u]
            for k in range(mm):
                Tv[k] += cv * Bu2[u, k]
            for k in range(m):
                rv[k] += bb * Bu[u, k]
        for jj in range(nn):
            wv = Bv2[v, jj]
            if wv == 0.0:
                continue
            for k in range(mm):
                H2[jj, k] += wv * Tv[k]
        for j in range(n):
            wv = Bv[v, j]
            if wv == 0.0:
                continue
            for k in range(m):
                G[j, k] += wv * rv[k]
