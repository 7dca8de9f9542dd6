"""Colour-segmentation tool tracker for the eye-surgery tool (Hager et al., sec. IV-C.1, Fig. 8).

The tool is a mono-coloured cylinder.  Per image:

1. **Colour models.** Gaussian densities ``N(mu_t, Sigma_t)`` of the tool and
   ``N(mu_b, Sigma_b)`` of the background, from a first-frame selection.  A pixel of colour
   ``c`` is tool if its Mahalanobis distance to the tool model is below 3 *and* its tool
   log-likelihood exceeds the background's.  The tool mean adapts on the pixels that pass,
   eq. (21): ``mu_k = a mu_(k-1) + (1 - a) mu``; the covariance is not updated (as the paper).
2. **Warped window.** The motion is image-plane rotation and translation (three parameters,
   the tip ``(u, v)`` and the axis angle ``theta``).  A fixed-size window aligned with the
   predicted axis is cut out of the image (bilinear, ``cv2.warpAffine`` on the window only):
   window row ``r`` runs along the axis from beyond the tip toward the shaft, column ``c``
   across it; the predicted tip sits at row ``tip_row``, centre column.
3. **Localisation** in the segmented window (XVision line tracking):
   x-centre -- box filter at least as wide as the tool along x, summed along y, maximum
   (refined by the column-sum centroid around it); orientation -- the box-filtered response
   summed along shallow diagonals (shears ``tan(k * angle_step)``), maximum refined by
   parabolic interpolation; tip -- the segmented image summed across the (corrected) axis
   gives a step edge along it, located at half the shaft level (sub-pixel, linear).
   A few iterations re-warp the window at the updated parameters.
4. **Stereo.** Tip and axis are found independently in the left and right rectified images;
   if ``|v_left - v_right|`` is below a threshold the tip is triangulated (disparity
   ``d = u_R - u_L``, the :class:`~trocar.perception.StereoCamera`) and the two image
   lines give the 3-D axis (intersection of the two back-projected planes).

A match is reported *poor* (``ok=False``) when the fraction of the reference shaft pixels
found drops below ``min_fill`` (occlusion), the edge is missing, the tip jumps further than
``max_jump_px`` or the window leaves the image -- the filter then coasts on kinematics.

The per-window segmentation (step 1) and localisation (step 3) are numba kernels in
``trocar.perception._tool_color_kernels``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trocar._contract import NAN3
from trocar._optional import require
from trocar._validation import check_array, check_positive
from trocar.errors import ValidationError
from trocar.perception import StereoCamera
from trocar.perception._tool_color_kernels import _localise, _segment

__all__ = [
    "GaussianColourModel",
    "ImageToolEstimate",
    "StereoToolEstimate",
    "ColourToolTracker",
    "StereoColourTracker",
    "warp_window",
    "triangulate_tip",
    "triangulation_covariance",
    "axis_from_image_lines",
    "stereo_estimate",
]


# ----------------------------------------------------------------------------- colour model
@dataclass(frozen=True)
class GaussianColourModel:
    """A Gaussian colour density: ``mean`` (3,), ``cov`` (3, 3) in grey levels."""

    mean: np.ndarray
    cov: np.ndarray

    @classmethod
    def fit(cls, pixels, name: str = "pixels", ridge: float = 1.0) -> GaussianColourModel:
        """Maximum-likelihood model of ``pixels`` (N, 3) with a ``ridge`` (grey levels^2) on the
        diagonal (quantisation and noise floor) so a flat colour stays invertible."""
        p = np.asarray(pixels, dtype=np.float64).reshape(-1, 3) if np.size(pixels) else np.empty((0, 3))
        if p.shape[0] < 4:
            raise ValidationError(
                f"Expected {name} to hold at least 4 pixels (a non-empty selection), got {p.shape[0]}"
            )
        mean = p.mean(axis=0)
        cov = np.cov(p.T) + ridge * np.eye(3)
        return cls(mean, cov)

    @property
    def cov_inv(self) -> np.ndarray:
        return np.linalg.inv(self.cov)

    @property
    def log_norm(self) -> float:
        """``-0.5 log det(2 pi Sigma)``."""
        return float(-0.5 * np.log(np.linalg.det(2 * np.pi * self.cov)))

    def mahalanobis(self, colours) -> np.ndarray:
        """Mahalanobis distance ``d`` of colours (..., 3) to the model."""
        x = np.asarray(colours, dtype=np.float64) - self.mean
        return np.sqrt(np.einsum("...i,ij,...j->...", x, self.cov_inv, x))

    def log_likelihood(self, colours) -> np.ndarray:
        x = np.asarray(colours, dtype=np.float64) - self.mean
        return self.log_norm - 0.5 * np.einsum("...i,ij,...j->...", x, self.cov_inv, x)


@dataclass(frozen=True)
class ImageToolEstimate:
    """Tool pose in one image: tip ``(u, v)`` px, axis angle (tip -> shaft, ``atan2(dv, du)``)."""

    tip_uv: np.ndarray
    angle_rad: float
    ok: bool
    fill: float
    reason: str = "ok"


@dataclass(frozen=True)
class StereoToolEstimate:
    """Stereo tool estimate: per-image estimates, 3-D tip and axis (left camera frame)."""

    left: ImageToolEstimate
    right: ImageToolEstimate
    ok: bool
    p_tip_m: np.ndarray
    axis: np.ndarray
    R_m2: np.ndarray
    dv_px: float
    reason: str = "ok"


# ----------------------------------------------------------------------------- geometry helpers
def warp_window(image: np.ndarray, tip_uv, angle_rad: float, shape: tuple[int, int], tip_row: float) -> np.ndarray:
    """Cut the axis-aligned window (rows along the axis, tip at ``tip_row``) out of ``image``.

    Window pixel ``(r, c)`` samples the image at ``tip + (c - c0) n + (r - tip_row) a`` with
    ``a = (cos theta, sin theta)``, ``n = (-sin theta, cos theta)``, ``c0 = (cols - 1) / 2``.
    """
    rows, cols = shape
    ca, sa = math.cos(angle_rad), math.sin(angle_rad)
    c0 = (cols - 1) / 2.0
    u, v = float(tip_uv[0]), float(tip_uv[1])
    M = np.array([[-sa, ca, u + c0 * sa - tip_row * ca], [ca, sa, v - c0 * ca - tip_row * sa]])
    cv2 = require("cv2", "tool tracking")
    return cv2.warpAffine(
        image, M, (cols, rows), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE
    )


def _window_to_image(tip_uv, angle_rad, r, c, cols, tip_row):
    ca, sa = math.cos(angle_rad), math.sin(angle_rad)
    c0 = (cols - 1) / 2.0
    return np.array([tip_uv[0] + (c - c0) * -sa + (r - tip_row) * ca, tip_uv[1] + (c - c0) * ca + (r - tip_row) * sa])


def triangulate_tip(camera: StereoCamera, uv_left, uv_right) -> np.ndarray:
    """3-D point (left camera frame, m) from rectified left/right pixels (rows averaged)."""
    d = float(uv_right[0]) - float(uv_left[0])
    v = 0.5 * (float(uv_left[1]) + float(uv_right[1]))
    return camera.points_from_disparity(np.array([d]), np.array([float(uv_left[0])]), np.array([v]))[0]


def triangulation_covariance(camera: StereoCamera, p_m, sigma_uv_px: float, sigma_d_px: float) -> np.ndarray:
    """Covariance (m^2) of a triangulated point from pixel noise: ``J diag(su^2, sv^2, sd^2) J^T``.

    With ``Z = f B / (c_x' - c_x - d)``: ``dZ/dd = Z^2 / (f B)``, ``dX/du = dY/dv = Z / f``,
    ``dX/dd = X / Z dZ/dd``, ``dY/dd = Y / Z dZ/dd``.
    """
    X, Y, Z = (float(x) for x in p_m)
    f, B = camera.f_px, camera.baseline_m
    dzdd = Z * Z / (f * B)
    J = np.array([[Z / f, 0.0, X / Z * dzdd], [0.0, Z / f, Y / Z * dzdd], [0.0, 0.0, dzdd]])
    return J @ np.diag([sigma_uv_px**2, sigma_uv_px**2, sigma_d_px**2]) @ J.T


def axis_from_image_lines(camera: StereoCamera, uv_left, angle_left, uv_right, angle_right) -> np.ndarray:
    """3-D unit axis from the two image lines (intersection of their back-projected planes).

    Returns NaNs when the planes coincide (axis in an epipolar plane: horizontal image lines).
    """
    f = camera.f_px
    cxr = camera.cx_right_px if camera.cx_right_px is not None else camera.cx_px

    def plane_normal(uv, ang, cx):
        r1 = np.array([(uv[0] - cx) / f, (uv[1] - camera.cy_px) / f, 1.0])
        r2 = np.array([math.cos(ang) / f, math.sin(ang) / f, 0.0])  # direction of the line on the image plane
        n = np.cross(r1, r2)
        return n / (np.linalg.norm(n) + 1e-300)

    nl = plane_normal(uv_left, angle_left, camera.cx_px)
    nr = plane_normal(uv_right, angle_right, cxr)
    a = np.cross(nl, nr)
    na = np.linalg.norm(a)
    if na < 1e-6:
        return np.full(3, np.nan)
    a /= na
    # sign: the projected direction must agree with the left image direction
    if a[0] * math.cos(angle_left) + a[1] * math.sin(angle_left) < 0:
        a = -a
    return a


# ----------------------------------------------------------------------------- trackers
class ColourToolTracker:
    """Colour tool tracker for one image stream (IV-C.1); see the module docstring.

    Parameters
    ----------
    window : (rows, cols)
        Warped window size, px (rows along the axis).
    tip_row : int
        Row of the predicted tip in the window (rows above it look beyond the tip).
    alpha : float
        Mean adaptation ``a`` of eq. (21), in [0, 1] (design parameter; 1 = frozen).
    gate : float
        Mahalanobis gate of the tool model (the paper's ``d < 3``).
    angle_step_deg, n_angles : float, int
        Shallow-diagonal angles ``k * angle_step`` for ``|k| <= n_angles``.
    iterations : int
        Localisation iterations per frame.
    min_fill : float
        A match is poor when fewer than this fraction of the reference shaft pixels are found.
    max_jump_px : float
        A match is poor when the tip moves further than this from the prediction.
    """

    def __init__(
        self,
        *,
        window: tuple[int, int] = (96, 48),
        tip_row: int = 24,
        alpha: float = 0.9,
        gate: float = 3.0,
        angle_step_deg: float = 1.5,
        n_angles: int = 4,
        iterations: int = 2,
        min_fill: float = 0.6,
        max_jump_px: float = 12.0,
    ):
        rows, cols = int(window[0]), int(window[1])
        if rows < 16 or cols < 8:
            raise ValidationError(f"Expected a window of at least 16 x 8 px, got {window}")
        if not 2 <= tip_row < rows - 8:
            raise ValidationError(f"Expected tip_row in [2, {rows - 8}), got {tip_row}")
        if not 0.0 <= alpha <= 1.0:
            raise ValidationError(f"Expected alpha in [0, 1], got {alpha}")
        self.window = (rows, cols)
        self.tip_row = int(tip_row)
        self.alpha = float(alpha)
        self.gate = check_positive(gate, "gate")
        self.angle_step = math.radians(check_positive(angle_step_deg, "angle_step_deg"))
        self.n_angles = int(n_angles)
        self.iterations = int(iterations)
        self.min_fill = float(min_fill)
        self.max_jump_px = check_positive(max_jump_px, "max_jump_px")
        self._mask = np.zeros(window, dtype=np.float64)
        self._csum = np.zeros(3)
        self._out = np.zeros(5)

    @staticmethod
    def _check_image(image, name="image"):
        if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3:
            raise ValidationError(
                f"Expected {name} as an (H, W, 3) RGB array, got {type(image).__name__} "
                f"with shape {getattr(image, 'shape', None)}"
            )
        if image.dtype not in (np.uint8, np.float32):
            raise ValidationError(f"Expected {name} of dtype uint8 or float32, got {image.dtype}")
        return image

    def init(self, image, selection, tip_uv, angle_rad: float) -> ColourToolTracker:
        """Build the colour models from a first-frame selection and store the reference.

        Parameters
        ----------
        image : ndarray (H, W, 3) uint8 or float32
        selection : ndarray of bool (H, W)
            The user's selection of tool pixels (e.g. a painted mask); non-empty.
        tip_uv : (2,) tip pixel; angle_rad : axis angle (tip -> shaft) in the image.
        """
        img = self._check_image(image)
        sel = np.asarray(selection, dtype=bool)
        if sel.shape != img.shape[:2]:
            raise ValidationError(f"Expected selection with shape {img.shape[:2]}, got {sel.shape}")
        if sel.sum() < 4:
            raise ValidationError(f"Expected a non-empty selection of tool pixels (>= 4), got {int(sel.sum())}")
        tip = check_array(tip_uv, "tip_uv", (2,))
        self.tool_ = GaussianColourModel.fit(img[sel], "selection")
        bg = img[~sel][::7]
        self.background_ = GaussianColourModel.fit(bg, "background")
        self._mu_t = self.tool_.mean.copy()
        self._prep()
        # reference shaft count and tool width at the true pose
        win = warp_window(img, tip, angle_rad, self.window, self.tip_row)
        n = _segment(
            win,
            self._mu_t,
            self._Si_t,
            self._ln_t,
            self.background_.mean,
            self._Si_b,
            self._ln_b,
            self.gate**2,
            self._mask,
            self._csum,
        )
        rows_shaft = self.window[0] - (self.tip_row + 3)
        shaft = self._mask[self.tip_row + 3 :].sum()
        if n == 0 or shaft == 0:
            raise ValidationError(
                "Expected the selection to be segmented as tool at the given tip and angle; got no tool pixels"
            )
        self.width_px_ = shaft / rows_shaft
        self._half = max(1, int(math.ceil(self.width_px_ / 2.0)))
        self.reference_count_ = float(shaft)
        # Reference location (the paper's "reference template and reference location"): where the
        # localisation finds the tip at the known pose; later offsets are measured against it, which
        # removes the bias of the hard segmentation at the step edge (mixed pixels count as background).
        self._r_ref, self._c_ref = float(self.tip_row), (self.window[1] - 1) / 2.0
        _localise(self._mask, self.tip_row, self._half, self.n_angles, self.angle_step, self._out)
        if self._out[4] == 0.0:
            raise ValidationError(
                "Expected the tool's end to be visible in the first frame at the given tip; no step edge found"
            )
        xc, shear, r_tip = self._out[0], self._out[1], self._out[2]
        r_mid = 0.5 * (self.tip_row + 3 + self.window[0] - 1)
        self._r_ref = float(r_tip)
        self._c_ref = float(xc + shear * (r_tip - r_mid))
        return self

    def _prep(self):
        self._Si_t = np.linalg.inv(self.tool_.cov)
        self._ln_t = self.tool_.log_norm
        self._Si_b = np.linalg.inv(self.background_.cov)
        self._ln_b = self.background_.log_norm

    @property
    def tool_mean_(self) -> np.ndarray:
        """Current (adapted) tool colour mean."""
        return self._mu_t.copy()

    def track(self, image, tip_uv_pred, angle_pred_rad: float) -> ImageToolEstimate:
        """Localise the tool near a predicted pose; adapts the tool mean on success."""
        if not hasattr(self, "tool_"):
            raise ValidationError("Expected init() before track()")
        img = self._check_image(image)
        tip = np.array([float(tip_uv_pred[0]), float(tip_uv_pred[1])])
        ang = float(angle_pred_rad)
        if not (np.all(np.isfinite(tip)) and math.isfinite(ang)):
            raise ValidationError(f"Expected a finite predicted pose, got tip {tip}, angle {ang}")
        H, W = img.shape[:2]
        if not (0 <= tip[0] < W and 0 <= tip[1] < H):
            return ImageToolEstimate(tip, ang, False, 0.0, "outside")
        tip0 = tip.copy()
        rows, cols = self.window
        out = self._out
        n = 0
        for _ in range(self.iterations):
            win = warp_window(img, tip, ang, self.window, self.tip_row)
            n = _segment(
                win,
                self._mu_t,
                self._Si_t,
                self._ln_t,
                self.background_.mean,
                self._Si_b,
                self._ln_b,
                self.gate**2,
                self._mask,
                self._csum,
            )
            _localise(self._mask, self.tip_row, self._half, self.n_angles, self.angle_step, out)
            if out[4] == 0.0:
                return ImageToolEstimate(tip, ang, False, float(out[3]) / self.reference_count_, "no_edge")
            xc, shear, r_tip = out[0], out[1], out[2]
            r_mid = 0.5 * (self.tip_row + 3 + rows - 1)
            c_tip = xc + shear * (r_tip - r_mid)
            c0 = (cols - 1) / 2.0
            tip = _window_to_image(
                tip, ang, r_tip - (self._r_ref - self.tip_row), c_tip - (self._c_ref - c0), cols, self.tip_row
            )
            ang = ang + math.atan(shear)
        fill = float(out[3]) / self.reference_count_
        jump = float(np.hypot(*(tip - tip0)))
        if fill < self.min_fill:
            return ImageToolEstimate(tip, ang, False, fill, "low_fill")
        if jump > self.max_jump_px:
            return ImageToolEstimate(tip, ang, False, fill, "jump")
        if n > 0 and self.alpha < 1.0:
            self._mu_t = self.alpha * self._mu_t + (1.0 - self.alpha) * (self._csum / n)  # eq. (21)
        return ImageToolEstimate(tip, ang, True, fill)


class StereoColourTracker:
    """Two :class:`ColourToolTracker` (left, right rectified images) with the stereo check.

    Parameters
    ----------
    camera : StereoCamera
    max_dv_px : float
        Stereo check: the tip rows must agree within this (rectified pair).
    sigma_uv_px, sigma_d_px : float
        Pixel noise of the tip, used for the 3-D measurement covariance (assumption: 0.5 px
        per image, so ~0.7 px in disparity).
    """

    #: The :class:`~trocar.perception.ToolPrediction` fields it reads (the pose prior is not used).
    prediction_fields = ("tip_left_uv_px", "angle_left_rad", "tip_right_uv_px", "angle_right_rad")

    def __init__(
        self,
        camera: StereoCamera,
        *,
        max_dv_px: float = 2.0,
        sigma_uv_px: float = 0.5,
        sigma_d_px: float = 0.7,
        **tracker_kw,
    ):
        self.camera = camera
        self.max_dv_px = check_positive(max_dv_px, "max_dv_px")
        self.sigma_uv_px = check_positive(sigma_uv_px, "sigma_uv_px")
        self.sigma_d_px = check_positive(sigma_d_px, "sigma_d_px")
        self.left = ColourToolTracker(**tracker_kw)
        self.right = ColourToolTracker(**tracker_kw)

    def init(
        self, left, right, sel_left, sel_right, tip_left, angle_left, tip_right, angle_right
    ) -> StereoColourTracker:
        self.left.init(left, sel_left, tip_left, angle_left)
        self.right.init(right, sel_right, tip_right, angle_right)
        return self

    def track(self, left, right, tip_left, angle_left, tip_right, angle_right) -> StereoToolEstimate:
        el = self.left.track(left, tip_left, angle_left)
        er = self.right.track(right, tip_right, angle_right)
        return stereo_estimate(self.camera, el, er, self.max_dv_px, self.sigma_uv_px, self.sigma_d_px)

    def track_predicted(self, left, right, prediction) -> StereoToolEstimate:
        """The stereo trackers' common signature: :meth:`track` at a
        :class:`~trocar.perception.ToolPrediction` (its per-image tips and angles)."""
        p = prediction
        return self.track(left, right, p.tip_left_uv_px, p.angle_left_rad, p.tip_right_uv_px, p.angle_right_rad)


def stereo_estimate(
    camera, el: ImageToolEstimate, er: ImageToolEstimate, max_dv_px, sigma_uv_px, sigma_d_px
) -> StereoToolEstimate:
    """Combine two image estimates: stereo check, triangulated tip, axis and covariance."""
    dv = float(el.tip_uv[1] - er.tip_uv[1])
    if not (el.ok and er.ok):
        return StereoToolEstimate(
            el, er, False, NAN3, NAN3, np.full((3, 3), np.nan), dv, el.reason if not el.ok else er.reason
        )
    if abs(dv) > max_dv_px:
        return StereoToolEstimate(el, er, False, NAN3, NAN3, np.full((3, 3), np.nan), dv, "stereo_check")
    d = float(er.tip_uv[0] - el.tip_uv[0])
    if not d < camera.disparity_offset_px:
        return StereoToolEstimate(el, er, False, NAN3, NAN3, np.full((3, 3), np.nan), dv, "disparity")
    p = triangulate_tip(camera, el.tip_uv, er.tip_uv)
    axis = axis_from_image_lines(camera, el.tip_uv, el.angle_rad, er.tip_uv, er.angle_rad)
    R = triangulation_covariance(camera, p, sigma_uv_px, sigma_d_px)
    return StereoToolEstimate(el, er, True, p, axis, R, dv)
