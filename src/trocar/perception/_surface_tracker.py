"""Stereo surface tracking: tensor B-spline disparity by Gauss-Newton on a zero-mean SSD.

Hager et al., section IV-B.  With zero-mean left and right images ``L~``, ``R~`` (a
Gaussian-weighted local mean subtracted), the objective over the pixels ``A`` of a region is

    O(p) = sum_{(u_i, v_i) in A} w_i (L~(u_i, v_i) - R~(u_i + d_i, v_i))^2,  d_i = D(p; u_i, v_i)   (15)

Linearising ``R~(p + dp) = R~(p) + I(p) dp`` with ``I = dR~/dp`` and ``E = L~ - R~(p)``:

    O(dp) = || W^(1/2) (E(p) - I(p) dp) ||^2                                               (16)
    J(p) = diag(L_x) J_D(p),   J_D = dD/dp = B (eq. (20))                                   (17)
    (J^T W J) dp = J^T W E                                                                  (18)

and ``p <- p + dp``.  Eq. (17) replaces the warped right derivative ``R~_x(u + d)`` (the
exact ``I``) by the left one; the paper's footnote 2 notes that the right one or a
combination is the correct choice.  ``gradient="mean"`` (default) uses
``(L~_x + R~_x(u + d)) / 2``, a second-order (ESM-like) choice that converges in fewer
iterations; ``"left"`` is the paper's eq. (17); ``"right"`` is exact Gauss-Newton.

Implementation: ``B = Bv (x) Bu`` is separable, so ``J^T W J = Bv2^T C Bu2`` with
``C = w g^2`` an ``h x w`` image and ``Bu2[u, (i, i')] = Bu[u, i] Bu[u, i']``, and
``J^T W E = Bv^T (w g E) Bu``.  The per-pixel warp, residual and weights are one numba loop
with Catmull-Rom interpolation along the scanline (its derivative gives ``R~_x`` at the warped
position); the normal equations are a second, single-threaded numba loop over rows
(``reference = True`` computes them with dense BLAS instead; the tests match the two, and the
sparse ``B^T C B``); both loops are in ``trocar.perception._surface_kernels``.  Everything that
does not change per frame (bases, their products, index grids, buffers) is precomputed.
"""

from __future__ import annotations

import math

import numpy as np

from trocar._optional import require
from trocar.errors import ValidationError
from trocar.perception._bspline import bspline_basis, tensor_basis_matrix
from trocar.perception._surface_kernels import _eval_spline, _normal_rows, _warp_terms

_GRADIENTS = {"left": 0, "right": 1, "mean": 2}


def zero_mean_image(image, mean_sigma_px: float, smooth_sigma_px: float = 0.0) -> np.ndarray:
    """``L~ = L - L * M``: subtract a Gaussian-weighted local mean (IV-B, step 2), float32.

    ``smooth_sigma_px > 0`` first low-passes the image, so ``L~`` is a difference of
    Gaussians (the paper's "approximation to convolving with the Laplacian of a Gaussian").
    """
    cv2 = require("cv2", "stereo surface tracking")

    img = np.asarray(image, dtype=np.float32)
    if smooth_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), smooth_sigma_px)
    return img - cv2.GaussianBlur(img, (0, 0), mean_sigma_px)


class _Level:
    """Precomputed bases and index grids of one pyramid level."""

    def __init__(self, level, roi, crop_y0, image_shape_l, m, n, degree, weights):
        x0, y0, w, h = roi
        s = 2**level
        self.level = level
        self.scale = float(s)
        cols = np.arange(math.ceil(x0 / s), (x0 + w - 1) // s + 1)
        rows = np.arange(math.ceil(y0 / s), (y0 + h - 1) // s + 1)
        self.cols = cols.astype(np.int64)  # column index at this level (full image)
        self.rows = (rows - crop_y0 // s).astype(np.int64)  # row index in the cropped band
        self.u = cols * s - x0  # full-res ROI coordinate of each sample
        self.v = rows * s - y0
        self.Bu = bspline_basis(self.u, max(w - 1, 1), m, degree)
        self.Bv = bspline_basis(self.v, max(h - 1, 1), n, degree)
        self.Bu2 = (self.Bu[:, :, None] * self.Bu[:, None, :]).reshape(len(cols), m * m)
        self.Bv2 = (self.Bv[:, :, None] * self.Bv[:, None, :]).reshape(len(rows), n * n)
        self.m, self.n = m, n
        if weights is None:
            self.wts = np.ones((len(rows), len(cols)))
        else:
            self.wts = np.ascontiguousarray(weights[np.ix_(self.v, self.u)], dtype=np.float64)
        self.H2 = np.zeros((n * n, m * m))
        self.G = np.zeros((n, m))
        self.sums = np.zeros(6)
        self.c = np.empty((len(rows), len(cols)))
        self.b = np.empty((len(rows), len(cols)))
        self.width = image_shape_l[1]

    def disparity(self, P):
        """Disparity at this level's samples, in this level's pixels."""
        return _eval_spline(
            self.Bv,
            np.ascontiguousarray(P, dtype=np.float64),
            self.Bu,
            self.scale,
            np.empty((self.Bv.shape[0], self.Bu.shape[0])),
        )

    def accumulate(self, P, Rz, Lz, Lx, mode):
        """Warp and normal equations (numba, single thread): ``(H, g, n_valid)`` of eq. (18)."""
        self.sums = _warp_terms(Rz, Lz, Lx, self.rows, self.cols, self.disparity(P), self.wts, mode, self.c, self.b)
        _normal_rows(self.c, self.b, self.Bu2, self.Bv2, self.Bu, self.Bv, self.H2, self.G)
        m, n = self.m, self.n
        H = self.H2.reshape(n, n, m, m).transpose(0, 2, 1, 3).reshape(n * m, n * m)
        return H, self.G.ravel().copy(), int(self.sums[4])

    def normal_equations(self):
        """Reference: ``(H, g)`` of eq. (18) by dense BLAS from the filled ``c``, ``b``."""
        m, n = self.m, self.n
        H = (self.Bv2.T @ (self.c @ self.Bu2)).reshape(n, n, m, m).transpose(0, 2, 1, 3).reshape(n * m, n * m)
        g = (self.Bv.T @ self.b @ self.Bu).ravel()
        return H, g


def _check_roi(roi) -> tuple[int, int, int, int]:
    """The region of interest as ``(x, y, width, height)`` integers, ``x, y >= 0``, sides ``>= 2``."""
    try:
        roi_t = tuple(int(r) for r in roi)
    except (TypeError, ValueError) as exc:
        raise ValidationError(f"Expected roi as (x, y, width, height) integers, got {roi!r}") from exc
    if len(roi_t) != 4 or any(float(a) != float(b) for a, b in zip(roi_t, roi)):
        raise ValidationError(f"Expected roi as (x, y, width, height) integers, got {roi!r}")
    x0, y0, w, h = roi_t
    if x0 < 0 or y0 < 0 or w < 2 or h < 2:
        raise ValidationError(f"Expected roi with x, y >= 0 and width, height >= 2, got {roi!r}")
    return roi_t


def _check_knots(knots, degree, w: int, h: int) -> tuple[int, int, int]:
    """``(m, n, degree)``: a degree in [1, 5] and ``degree + 1 <= m <= w``, ``degree + 1 <= n <= h``."""
    if int(degree) != degree or degree < 1 or degree > 5:
        raise ValidationError(f"Expected degree an integer in [1, 5], got {degree!r}")
    degree = int(degree)
    try:
        m, n = (int(k) for k in knots)
    except (TypeError, ValueError) as exc:
        raise ValidationError(f"Expected knots as (m, n) integers, got {knots!r}") from exc
    if m < degree + 1 or n < degree + 1:
        raise ValidationError(
            f"Expected knots (m, n) >= degree + 1 = {degree + 1} control points per axis for degree {degree}, got "
            f"{knots!r}"
        )
    if m > w or n > h:
        raise ValidationError(
            f"Expected at most one control point per pixel (m <= width={w}, n <= height={h}), got {knots!r}"
        )
    return m, n, degree


def _check_disparity_range(disparity_range) -> tuple[float, float]:
    """``(dmin, dmax)``, finite with ``dmin < dmax``, pixels."""
    try:
        dmin, dmax = (float(d) for d in disparity_range)
    except (TypeError, ValueError) as exc:
        raise ValidationError(f"Expected disparity_range as (dmin, dmax), got {disparity_range!r}") from exc
    if not (np.isfinite(dmin) and np.isfinite(dmax) and dmin < dmax):
        raise ValidationError(f"Expected disparity_range (dmin, dmax) finite with dmin < dmax, got {disparity_range!r}")
    return dmin, dmax


def _check_solver(iterations, gradient, levels, track_levels, mean_sigma_px, tolerance_px, smooth_sigma_px) -> None:
    """The Gauss-Newton settings: iterations, gradient, pyramid levels, image filters, tolerance."""
    if int(iterations) != iterations or iterations < 1:
        raise ValidationError(f"Expected iterations a positive integer, got {iterations!r}")
    if gradient not in _GRADIENTS:
        raise ValidationError(f"Expected gradient in {sorted(_GRADIENTS)}, got {gradient!r}")
    for name, val, lo in (("levels", levels, 1), ("track_levels", track_levels, 1)):
        if int(val) != val or val < lo or val > 6:
            raise ValidationError(f"Expected {name} an integer in [1, 6], got {val!r}")
    for name, val in (("mean_sigma_px", mean_sigma_px), ("tolerance_px", tolerance_px)):
        if not (np.isfinite(val) and val > 0):
            raise ValidationError(f"Expected {name} > 0, got {val!r}")
    if not (np.isfinite(smooth_sigma_px) and smooth_sigma_px >= 0):
        raise ValidationError(f"Expected smooth_sigma_px >= 0, got {smooth_sigma_px!r}")


def _check_decisions(min_confidence, backend, min_texture, damping) -> None:
    """The lost-track thresholds, the normal-equation backend and the Levenberg damping."""
    if not (-1.0 <= min_confidence <= 1.0):
        raise ValidationError(f"Expected min_confidence in [-1, 1], got {min_confidence!r}")
    if backend not in ("numba", "blas"):
        raise ValidationError(f"Expected backend in ['blas', 'numba'], got {backend!r}")
    if not (np.isfinite(min_texture) and min_texture >= 0):
        raise ValidationError(f"Expected min_texture >= 0, got {min_texture!r}")
    if not (np.isfinite(damping) and damping >= 0):
        raise ValidationError(f"Expected damping >= 0, got {damping!r}")


def _check_weights(weights, w: int, h: int) -> np.ndarray | None:
    """Per-pixel weights of eq. (15), shape ``(h, w)``, finite, ``>= 0``, not all zero (or ``None``)."""
    if weights is None:
        return None
    wts = np.asarray(weights, dtype=np.float64)
    if wts.shape != (h, w):
        raise ValidationError(f"Expected weights with the ROI shape ({h}, {w}), got {wts.shape}")
    if not np.all(np.isfinite(wts)) or np.any(wts < 0) or not np.any(wts > 0):
        raise ValidationError("Expected weights finite, >= 0 and not all zero")
    return wts


class SurfaceTracker:
    """Track the disparity surface of a region of a rectified stereo pair (Hager et al. IV-B).

    Parameters
    ----------
    roi : (x, y, width, height)
        Region of interest in the left image, pixels (``x`` column, ``y`` row of its top-left
        corner).
    knots : (m, n)
        Control points along a scanline (columns) and across rows.
    degree : int
        B-spline degree ``q`` (needs ``m, n >= q + 1``).
    disparity_range : (dmin, dmax)
        Disparities the first frame is searched over, pixels, paper's convention (left
        ``(u, v)`` matches right ``(u + d, v)``; negative for a right camera at ``+x``).
    iterations : int
        Maximum Gauss-Newton iterations per pyramid level.
    weights : array-like, shape (height, width), optional
        Non-negative per-pixel weights ``w_i`` of eq. (15).
    levels : int
        Pyramid levels used by the (re-)initialisation (coarse search at the coarsest).
    track_levels : int
        Pyramid levels used when tracking from the previous frame's solution.
    mean_sigma_px : float
        Standard deviation of the Gaussian local mean ``M`` (step 2), pixels (assumption:
        the paper does not give it).
    smooth_sigma_px : float
        Pre-smoothing before differentiation (noise), pixels.
    min_confidence : float
        Tracking is declared lost when the zero-mean normalised cross-correlation between
        ``L~`` and the warped ``R~`` falls below it (or fewer than half the pixels have a
        valid warp); the next :meth:`update` then re-initialises.
    tolerance_px : float
        Stop iterating when no control point moves by more than this, pixels.
    gradient : {"mean", "left", "right"}
        Which derivative builds ``J`` (see the module docstring; ``"left"`` is eq. (17)).
    min_texture : float
        Tracking is also declared lost when the RMS of the zero-mean left ROI is below this
        many grey levels (a texture-less region carries no disparity information).
    backend : {"numba", "blas"}
        How the normal equations (18) are accumulated: a single-threaded numba loop
        (default: predictable when several trackers or study workers share the cores) or
        dense BLAS matrix products (faster on an idle machine; OpenBLAS threads contend
        badly on a loaded one).  Both give the same result to rounding.
    damping : float
        Levenberg damping relative to the mean diagonal of ``J^T W J`` (keeps control points
        over texture-less parts well posed).

    Attributes (after :meth:`update`)
    ---------------------------------
    confidence_ : float
        ZNCC of the final warp, in [-1, 1]; 0 when the left image has less texture than
        ``min_texture`` (a blank pair would otherwise match itself with ZNCC 1).
    residual_ : float
        RMS zero-mean residual ``sqrt(O(p) / sum w)``, grey levels.
    lost_ : bool
        Whether the last frame lost the surface.
    initialised_ : bool
        Whether the last frame (re-)initialised by a coarse search.
    iterations_ : int
        Gauss-Newton iterations the last frame used (all levels).
    """

    def __init__(
        self,
        roi,
        knots=(8, 6),
        degree: int = 3,
        disparity_range=(-64.0, 0.0),
        iterations: int = 10,
        weights=None,
        *,
        levels: int = 3,
        track_levels: int = 1,
        mean_sigma_px: float = 4.0,
        smooth_sigma_px: float = 1.0,
        min_confidence: float = 0.5,
        tolerance_px: float = 5e-3,
        gradient: str = "mean",
        damping: float = 1e-6,
        min_texture: float = 0.5,
        backend: str = "numba",
    ):
        roi_t = _check_roi(roi)
        x0, y0, w, h = roi_t
        m, n, degree = _check_knots(knots, degree, w, h)
        dmin, dmax = _check_disparity_range(disparity_range)
        _check_solver(iterations, gradient, levels, track_levels, mean_sigma_px, tolerance_px, smooth_sigma_px)
        _check_decisions(min_confidence, backend, min_texture, damping)
        weights = _check_weights(weights, w, h)
        self.roi = roi_t
        self.knots = (m, n)
        self.degree = degree
        self.disparity_range = (dmin, dmax)
        self.iterations = int(iterations)
        self.weights = weights
        self.levels = int(levels)
        self.track_levels = int(track_levels)
        self.mean_sigma_px = float(mean_sigma_px)
        self.smooth_sigma_px = float(smooth_sigma_px)
        self.min_confidence = float(min_confidence)
        self.tolerance_px = float(tolerance_px)
        self.gradient = gradient
        self.damping = float(damping)
        self.min_texture = float(min_texture)
        self.backend = backend
        self.reference = backend == "blas"  # normal equations by the dense-BLAS path
        self._shape = None
        self._levels = None
        self._P = None
        self._disparity = None
        self.confidence_ = float("nan")
        self.residual_ = float("nan")
        self.lost_ = True
        self.initialised_ = False
        self.iterations_ = 0

    # ------------------------------------------------------------------ set-up
    def _prepare(self, shape):
        """Precompute the per-level bases for an image shape (once per shape)."""
        x0, y0, w, h = self.roi
        H, W = shape
        if x0 + w > W or y0 + h > H:
            raise ValidationError(
                f"Expected roi (x={x0}, y={y0}, width={w}, height={h}) inside the image of width {W} and height {H}"
            )
        n_levels = max(self.levels, self.track_levels)
        # Do not go coarser than ~8 samples or 2 per control point on an axis.
        while n_levels > 1 and (
            min(w, h) / 2 ** (n_levels - 1) < 8
            or w / 2 ** (n_levels - 1) < 2 * self.knots[0]
            or h / 2 ** (n_levels - 1) < 2 * self.knots[1]
        ):
            n_levels -= 1
        S = 2 ** (n_levels - 1)
        pad = int(3 * (self.mean_sigma_px + self.smooth_sigma_px)) + 2 * S + 2
        crop_y0 = max(0, ((y0 - pad) // S) * S)
        crop_y1 = min(H, y0 + h + pad)
        self._crop = (crop_y0, crop_y1)
        levels = []
        band = (crop_y1 - crop_y0, W)
        for lv in range(n_levels):
            levels.append(_Level(lv, self.roi, crop_y0, band, *self.knots, self.degree, self.weights))
            band = ((band[0] + 1) // 2, (band[1] + 1) // 2)
        self._levels = levels
        self._shape = (H, W)

    def _check_images(self, left, right):
        L = np.asarray(left)
        R = np.asarray(right)
        if L.ndim != 2 or R.ndim != 2:
            raise ValidationError(f"Expected rectified grayscale images (2-D), got left {L.shape} and right {R.shape}")
        if L.shape != R.shape:
            raise ValidationError(f"Expected left and right images of the same shape, got {L.shape} and {R.shape}")
        for name, img in (("left", L), ("right", R)):
            if not (np.issubdtype(img.dtype, np.integer) or np.issubdtype(img.dtype, np.floating)):
                raise ValidationError(f"Expected {name} image of integer or float dtype, got {img.dtype}")
            if np.issubdtype(img.dtype, np.floating) and not np.all(np.isfinite(img)):
                raise ValidationError(
                    f"Expected {name} image pixels to be finite, got {int(np.sum(~np.isfinite(img)))} non-finite"
                )
        return L, R

    def _pyramids(self, L, R, n_levels):
        import cv2

        y0c, y1c = self._crop
        zl = zero_mean_image(L[y0c:y1c], self.mean_sigma_px, self.smooth_sigma_px)
        zr = zero_mean_image(R[y0c:y1c], self.mean_sigma_px, self.smooth_sigma_px)
        pl, pr = [zl], [zr]
        for _ in range(1, n_levels):
            pl.append(cv2.pyrDown(pl[-1]))
            pr.append(cv2.pyrDown(pr[-1]))
        gx = []
        for z in pl:
            g = np.zeros_like(z)
            g[:, 1:-1] = 0.5 * (z[:, 2:] - z[:, :-2])
            gx.append(g)
        return pl, pr, gx

    # ------------------------------------------------------------------ solver
    def _gauss_newton(self, lev: _Level, P, Lz, Rz, Lx):
        mode = _GRADIENTS[self.gradient]
        nm = P.size
        sums = None
        it = 0
        converged = False
        for it in range(1, self.iterations + 1):  # noqa: B007 -- the count is returned
            if self.reference:
                sums = _warp_terms(Rz, Lz, Lx, lev.rows, lev.cols, lev.disparity(P), lev.wts, mode, lev.c, lev.b)
                nv = sums[4]
                H, g = lev.normal_equations()
            else:
                H, g, nv = lev.accumulate(P, Rz, Lz, Lx, mode)
                sums = lev.sums
            if nv < 0.25 * lev.c.size:
                break
            lam = self.damping * max(float(np.trace(H)) / nm, 1e-12) + 1e-12
            H[np.diag_indices(nm)] += lam
            try:
                dP = np.linalg.solve(H, g) * lev.scale
            except np.linalg.LinAlgError:
                break
            P = P + dP.reshape(P.shape)
            if float(np.max(np.abs(dP))) < self.tolerance_px:
                converged = True
                break
        return P, it, sums, converged

    def _initial_guess(self, lev: _Level, Lz, Rz):
        """Coarse search: block ZSSD over integer shifts at the coarsest level, robust spline fit."""
        import cv2

        s = lev.scale
        dmin, dmax = self.disparity_range
        ks = np.arange(math.floor(dmin / s) - 1, math.ceil(dmax / s) + 2)
        hl, wl = len(lev.rows), len(lev.cols)
        Lroi = Lz[np.ix_(lev.rows, lev.cols)]
        win = max(5, (min(hl, wl) // 6) | 1)
        W = Rz.shape[1]
        cost = np.empty((len(ks), hl, wl), dtype=np.float32)
        for a, k in enumerate(ks):
            x = lev.cols + k
            ok = (x >= 0) & (x < W)
            Rs = Rz[np.ix_(lev.rows, np.clip(x, 0, W - 1))]
            diff = (Lroi - Rs) ** 2
            diff[:, ~ok] = 4.0 * float(np.mean(Lroi**2)) + 1.0
            cost[a] = cv2.blur(diff.astype(np.float32), (win, win))
        best = np.argmin(cost, axis=0)
        inner = (best > 0) & (best < len(ks) - 1)
        bi = np.clip(best, 1, len(ks) - 2)
        ii, jj = np.indices(best.shape)
        cm, c0, cp = cost[bi - 1, ii, jj], cost[bi, ii, jj], cost[bi + 1, ii, jj]
        curv = cm + cp - 2.0 * c0
        with np.errstate(divide="ignore", invalid="ignore"):
            delta = np.where(curv > 0, 0.5 * (cm - cp) / curv, 0.0)
        delta = np.clip(delta, -0.5, 0.5)
        d_wta = (ks[bi] + delta) * s  # full-res pixels
        wfit = np.where(inner & (curv > 0), curv, 0.0).astype(np.float64) * lev.wts
        wfit[~np.isfinite(wfit)] = 0.0
        if not np.any(wfit > 0):
            d0 = 0.5 * (dmin + dmax)
            return np.full((self.knots[1], self.knots[0]), d0)
        m, n = self.knots
        nm = m * n
        P = np.full((n, m), float(np.median(d_wta[wfit > 0])))
        for _ in range(4):  # IRLS with a Cauchy-like down-weighting of outliers
            r = d_wta - lev.disparity(P) * s
            wi = np.ascontiguousarray(wfit / (1.0 + (r / (1.0 * s)) ** 2))
            _normal_rows(wi, np.ascontiguousarray(wi * r), lev.Bu2, lev.Bv2, lev.Bu, lev.Bv, lev.H2, lev.G)
            H = lev.H2.reshape(n, n, m, m).transpose(0, 2, 1, 3).reshape(nm, nm)
            g = lev.G.ravel().copy()
            lam = 1e-3 * max(float(np.trace(H)) / nm, 1e-12)
            H[np.diag_indices(nm)] += lam
            P = P + np.linalg.solve(H, g).reshape(n, m)
        return np.clip(P, dmin - s, dmax + s)

    # ------------------------------------------------------------------ public
    def update(self, left, right) -> np.ndarray:
        """Track one rectified pair; return the ROI disparity, shape (height, width), pixels.

        The first call (and the first after a lost frame) initialises itself by a coarse
        search within ``disparity_range``; later calls start from the previous solution.
        """
        L, R = self._check_images(left, right)
        if self._shape != L.shape:
            self._prepare(L.shape)
            self._P = None
        init = self._P is None or self.lost_
        n_levels = len(self._levels) if init else min(self.track_levels, len(self._levels))
        pl, pr, gx = self._pyramids(L, R, n_levels)
        total = 0
        if init:
            top = self._levels[n_levels - 1]
            P = self._initial_guess(top, pl[n_levels - 1], pr[n_levels - 1])
        else:
            P = self._P
        for lv in range(n_levels - 1, -1, -1):
            P, it, sums, converged = self._gauss_newton(self._levels[lv], P, pl[lv], pr[lv], gx[lv])
            total += it
        lev0 = self._levels[0]
        if sums is None or not converged:
            # Statistics of the final solution (converged: those of the last evaluated iterate,
            # which differs from it by less than tolerance_px).
            sums = _warp_terms(
                pr[0],
                pl[0],
                gx[0],
                lev0.rows,
                lev0.cols,
                lev0.disparity(P),
                lev0.wts,
                _GRADIENTS[self.gradient],
                lev0.c,
                lev0.b,
            )
        e2, ll, rr, lr, nvalid, wsum = (float(x) for x in sums)
        conf = lr / math.sqrt(ll * rr) if ll > 0 and rr > 0 else 0.0
        frac = nvalid / lev0.c.size
        self.confidence_ = conf if np.isfinite(conf) else 0.0
        self.residual_ = math.sqrt(e2 / wsum) if wsum > 0 else float("inf")
        span = self.disparity_range[1] - self.disparity_range[0]
        d = self._full_disparity(P)
        out_of_range = (np.max(d) > self.disparity_range[1] + span) or (np.min(d) < self.disparity_range[0] - span)
        texture = math.sqrt(ll / wsum) if wsum > 0 else 0.0
        if texture < self.min_texture:  # a texture-less pair matches itself perfectly: no evidence, no confidence
            self.confidence_ = 0.0
        self.lost_ = bool(
            self.confidence_ < self.min_confidence
            or frac < 0.5
            or texture < self.min_texture
            or not np.all(np.isfinite(P))
            or out_of_range
        )
        self.initialised_ = bool(init)
        self.iterations_ = total
        self._P = P
        self._disparity = d
        return d.copy()

    def _full_disparity(self, P):
        x0, y0, w, h = self.roi
        if not hasattr(self, "_Bu_full"):
            m, n = self.knots
            self._Bu_full = bspline_basis(np.arange(w), max(w - 1, 1), m, self.degree)
            self._Bv_full = bspline_basis(np.arange(h), max(h - 1, 1), n, self.degree)
        return _eval_spline(
            self._Bv_full, np.ascontiguousarray(P, dtype=np.float64), self._Bu_full, 1.0, np.empty((h, w))
        )

    def reset(self) -> None:
        """Forget the current solution: the next :meth:`update` re-initialises."""
        self._P = None
        self.lost_ = True

    @property
    def control_points(self) -> np.ndarray | None:
        """Control points ``p_{ji}``, shape (n, m), pixels of disparity (``None`` before a frame)."""
        return None if self._P is None else self._P.copy()

    @property
    def disparity(self) -> np.ndarray | None:
        """The last frame's ROI disparity, shape (height, width), pixels."""
        return None if self._disparity is None else self._disparity.copy()

    def basis_matrix(self):
        """Sparse ``B`` of eq. (20) over the ROI pixels (row-major), shape (h*w, m*n)."""
        x0, y0, w, h = self.roi
        m, n = self.knots
        Bu = bspline_basis(np.arange(w), max(w - 1, 1), m, self.degree)
        Bv = bspline_basis(np.arange(h), max(h - 1, 1), n, self.degree)
        return tensor_basis_matrix(Bv, Bu)

    def surface_points(self, camera) -> np.ndarray:
        """3-D surface points of the ROI in the left camera frame, shape (height, width, 3), m."""
        if self._disparity is None:
            raise ValidationError("Expected update() to have run before surface_points() (no disparity yet)")
        x0, y0, w, h = self.roi
        v, u = np.mgrid[y0 : y0 + h, x0 : x0 + w].astype(np.float64)
        return camera.points_from_disparity(self._disparity, u, v)
