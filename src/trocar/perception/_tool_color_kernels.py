"""The numba kernels of the colour tool tracker (Hager et al., sec. IV-C.1, Fig. 8).

Per warped window: the colour segmentation (tool if within the Mahalanobis gate of the tool model
and more likely tool than background, with the colour sum of the tool pixels for the adaptation of
eq. (21)), and the XVision-style localisation in the segmented window -- the shaft's x-centre, its
orientation and the tip's step edge (steps 1 and 3 of :mod:`trocar.perception.tool_color`, whose
trackers call them).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _segment(win, mu_t, Si_t, ln_t, mu_b, Si_b, ln_b, gate2, mask, csum):
    """Tool mask of a float32 (H, W, 3) window; returns the count; ``csum`` += tool colours."""
    H, W = mask.shape
    n = 0
    csum[0] = 0.0
    csum[1] = 0.0
    csum[2] = 0.0
    for r in range(H):
        for c in range(W):
            x0 = win[r, c, 0] - mu_t[0]
            x1 = win[r, c, 1] - mu_t[1]
            x2 = win[r, c, 2] - mu_t[2]
            dt2 = (
                x0 * (Si_t[0, 0] * x0 + Si_t[0, 1] * x1 + Si_t[0, 2] * x2)
                + x1 * (Si_t[1, 0] * x0 + Si_t[1, 1] * x1 + Si_t[1, 2] * x2)
                + x2 * (Si_t[2, 0] * x0 + Si_t[2, 1] * x1 + Si_t[2, 2] * x2)
            )
            m = 0
            if dt2 < gate2:
                y0 = win[r, c, 0] - mu_b[0]
                y1 = win[r, c, 1] - mu_b[1]
                y2 = win[r, c, 2] - mu_b[2]
                db2 = (
                    y0 * (Si_b[0, 0] * y0 + Si_b[0, 1] * y1 + Si_b[0, 2] * y2)
                    + y1 * (Si_b[1, 0] * y0 + Si_b[1, 1] * y1 + Si_b[1, 2] * y2)
                    + y2 * (Si_b[2, 0] * y0 + Si_b[2, 1] * y1 + Si_b[2, 2] * y2)
                )
                if ln_t - 0.5 * dt2 > ln_b - 0.5 * db2:
                    m = 1
                    n += 1
                    csum[0] += win[r, c, 0]
                    csum[1] += win[r, c, 1]
                    csum[2] += win[r, c, 2]
            mask[r, c] = m
    return n


@njit(cache=True)
def _shaft_centre(mask, r_lo, half, out):
    """x-centre of the shaft in rows ``r_lo`` .. end of a segmented window (XVision line tracking).

    The column sums over those rows, box-filtered ``2 half + 1`` wide, give the maximum, refined by
    the column-sum centroid within ``2 half`` of it. ``out[3]`` = the shaft's pixel count; 0.0 is
    returned (and ``out[3] <= 0``) when the rows hold no tool pixel.
    """
    H, W = mask.shape
    # column sums over the shaft rows
    s = np.zeros(W)
    for r in range(r_lo, H):
        for c in range(W):
            s[c] += mask[r, c]
    total = 0.0
    for c in range(W):
        total += s[c]
    out[3] = total
    if total <= 0:
        return 0.0
    # box filter along x, maximum
    best = -1.0
    cb = 0
    for c in range(W):
        acc = 0.0
        for j in range(-half, half + 1):
            k = c + j
            if 0 <= k < W:
                acc += s[k]
        if acc > best:
            best = acc
            cb = c
    num = 0.0
    den = 0.0
    for c in range(max(0, cb - 2 * half), min(W, cb + 2 * half + 1)):
        num += c * s[c]
        den += s[c]
    return num / den


@njit(cache=True)
def _shaft_shear(mask, r_lo, xc, half, n_ang, ang_step):
    """Shear ``tan(angle)`` of the shaft through column ``xc`` (at the middle shaft row).

    The box-filtered window (row cumulative sums) summed along ``2 n_ang + 1`` shallow diagonals
    (shears ``tan(j ang_step)``, bilinear in x); the maximum refined by parabolic interpolation.
    """
    H, W = mask.shape
    # horizontal box-filtered image via row cumulative sums
    cs = np.zeros((H, W + 1))
    for r in range(H):
        for c in range(W):
            cs[r, c + 1] = cs[r, c] + mask[r, c]
    r_mid = 0.5 * (r_lo + H - 1)
    resp = np.zeros(2 * n_ang + 1)
    for j in range(-n_ang, n_ang + 1):
        sh = math.tan(j * ang_step)
        acc = 0.0
        for r in range(r_lo, H):
            x = xc + sh * (r - r_mid)
            i0 = int(math.floor(x))
            fr = x - i0
            for k, wgt in ((i0, 1.0 - fr), (i0 + 1, fr)):
                a = k - half
                b = k + half + 1
                if a < 0:
                    a = 0
                if b > W:
                    b = W
                if b > a:
                    acc += wgt * (cs[r, b] - cs[r, a])
        resp[j + n_ang] = acc
    jb = 0
    for j in range(2 * n_ang + 1):
        if resp[j] > resp[jb]:
            jb = j
    delta = 0.0
    if 0 < jb < 2 * n_ang:
        den2 = resp[jb - 1] - 2 * resp[jb] + resp[jb + 1]
        if den2 < 0:
            delta = 0.5 * (resp[jb - 1] - resp[jb + 1]) / den2
    return math.tan((jb - n_ang + delta) * ang_step)


@njit(cache=True)
def _tip_edge(mask, r_lo, xc, shear, half):
    """Sub-pixel row of the tip: the step edge of the profile across the corrected axis.

    The window summed ``2 half + 1`` wide across the axis ``x = xc + shear (r - r_mid)`` gives a
    profile along it; the tip is where it last rises through half the shaft level (rows ``r_lo`` ..
    end), linearly interpolated. NaN when the shaft level is at most 0.5 or no edge is found.
    """
    H, W = mask.shape
    r_mid = 0.5 * (r_lo + H - 1)
    # profile across the corrected axis
    p = np.zeros(H)
    for r in range(H):
        x = xc + shear * (r - r_mid)
        ci = int(math.floor(x + 0.5))
        for c in range(max(0, ci - half), min(W, ci + half + 1)):
            p[r] += mask[r, c]
    level = 0.0
    for r in range(r_lo, H):
        level += p[r]
    level /= H - r_lo
    if level <= 0.5:
        return math.nan
    half_level = 0.5 * level
    r = H - 1
    while r >= 0 and p[r] >= half_level:
        r -= 1
    if r < 0 or r >= H - 1:
        return math.nan
    return r + (half_level - p[r]) / (p[r + 1] - p[r])


@njit(cache=True)
def _localise(mask, tip_row, half, n_ang, ang_step, out):
    """XVision-style localisation in a segmented window: x-centre, orientation, tip (module docstring, step 3).

    out = [x_centre, shear, tip_row_found, shaft_count, ok]
    """
    H = mask.shape[0]
    r_lo = int(tip_row) + 3
    out[4] = 0.0
    if r_lo >= H - 2:
        return
    xc = _shaft_centre(mask, r_lo, half, out)
    if out[3] <= 0:
        return
    shear = _shaft_shear(mask, r_lo, xc, half, n_ang, ang_step)
    r_tip = _tip_edge(mask, r_lo, xc, shear, half)
    if math.isnan(r_tip):
        return
    out[0] = xc
    out[1] = shear
    out[2] = r_tip
    out[4] = 1.0
