"""Multi-template SSD tool tracker for the da Vinci tool (Hager et al., sec. IV-C.2, Fig. 10-11).

"A candidate region in the current image is selected and warped based on the current pose
estimate provided by the Kalman filter, and then the current pose is updated by template
matching.  If a sufficient percentage of the pixels ``epsilon`` are matched in the current view
then the tracker estimate is incorporated in the Kalman update step, otherwise just the Kalman
prediction is used."  Our implementation:

- **Templates** (:class:`ToolTemplate`): grey windows of the tool in the canonical frame
  (rows along the axis from beyond the tip toward the shaft, tip at ``tip_row``) at a
  reference depth, with a mask of tool pixels (background and saturated pixels excluded), each
  keyed to a range of the two out-of-plane rotations (elevation of the axis toward the camera,
  roll about it).  The tracker switches templates by the *predicted* orientation.
- **Warp**: the search window is cut out of the image around the predicted tip, rotated by the
  predicted image angle and scaled by ``z_ref / z_pred`` (the rest of the appearance change,
  "compensated for by image warping").
- **SSD with outlier rejection**: for each integer shift in ``[-S, S]^2`` (coarse step 2, then
  +-2 at step 1), the mean truncated squared difference ``min((I - T)^2, tau^2)`` over the
  template's tool pixels whose image pixel is not specular (``I < specular_level``: the
  highlights "cannot and should not be matched"); the minimum is refined to sub-pixel by a
  parabola along each axis.
- **Ratio test**: the fraction of template pixels matched (``|I - T| < tau`` and not
  specular) at the best shift must reach the tool's ``epsilon``, estimated once per tool in a
  calibration phase (:func:`estimate_epsilon`: mean minus 3 standard deviations of the ratio
  on calibration frames).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from trocar._optional import require
from trocar._validation import check_positive
from trocar.errors import ValidationError
from trocar.perception import StereoCamera
from trocar.perception.tool_color import ImageToolEstimate, StereoToolEstimate, stereo_estimate

__all__ = [
    "ToolTemplate",
    "TemplateToolTracker",
    "StereoTemplateTracker",
    "TemplateMatch",
    "estimate_epsilon",
    "warp_scaled_window",
]


def warp_scaled_window(
    image,
    tip_uv,
    angle_rad: float,
    scale: float,
    shape: tuple[int, int],
    tip_row: float,
    tip_col: float | None = None,
    axial_scale: float | None = None,
) -> np.ndarray:
    """Window pixel ``(r, c)`` samples ``tip + k (c - tip_col) n + k_a (r - tip_row) a`` (bilinear),
    with ``k = scale`` across the axis and ``k_a = axial_scale`` (default ``scale``) along it."""
    rows, cols = shape
    ca, sa = math.cos(angle_rad), math.sin(angle_rad)
    c0 = (cols - 1) / 2.0 if tip_col is None else float(tip_col)
    u, v = float(tip_uv[0]), float(tip_uv[1])
    k = float(scale)
    ka = k if axial_scale is None else float(axial_scale)
    M = np.array(
        [
            [-sa * k, ca * ka, u + k * c0 * sa - ka * tip_row * ca],
            [ca * k, sa * ka, v - k * c0 * ca - ka * tip_row * sa],
        ]
    )
    cv2 = require("cv2", "tool tracking")
    return cv2.warpAffine(
        image, M, (cols, rows), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE
    )


@dataclass(frozen=True)
class ToolTemplate:
    """One appearance of the tool.

    Attributes
    ----------
    image : ndarray (h, w) float32
        Canonical window (tip at ``tip_row``, centre column), grey levels.
    mask : ndarray (h, w) bool
        Tool pixels used for matching.
    elevation_range_rad, roll_range_rad : (lo, hi)
        Out-of-plane rotations this template is keyed to.
    depth_ref_m : float
        Depth at which the template was taken (sets the warp scale).
    tip_row : int
    foreshortening_ref : float
        Image length per unit axis length (``|a_perp|`` to the viewing ray) when the template
        was taken; the warp stretches the window along the axis by the predicted
        foreshortening over this one.
    """

    image: np.ndarray
    mask: np.ndarray
    elevation_range_rad: tuple[float, float]
    roll_range_rad: tuple[float, float]
    depth_ref_m: float
    tip_row: int
    foreshortening_ref: float = 1.0

    def __post_init__(self):
        if self.image.ndim != 2 or self.mask.shape != self.image.shape:
            raise ValidationError(
                f"Expected a 2-D template image and a mask of its shape, got {self.image.shape} and {self.mask.shape}"
            )
        if int(np.count_nonzero(self.mask)) < 16:
            raise ValidationError(
                f"Expected a template mask of at least 16 tool pixels, got {int(np.count_nonzero(self.mask))}"
            )

    def contains(self, elevation_rad: float, roll_rad: float) -> bool:
        e0, e1 = self.elevation_range_rad
        r0, r1 = self.roll_range_rad
        return e0 <= elevation_rad < e1 and r0 <= roll_rad < r1

    def distance(self, elevation_rad: float, roll_rad: float) -> float:
        ce = 0.5 * sum(self.elevation_range_rad)
        cr = 0.5 * sum(self.roll_range_rad)
        return math.hypot(elevation_rad - ce, roll_rad - cr)


@dataclass(frozen=True)
class TemplateMatch:
    """Result in one image: estimate, matched ratio, template index, shift (window px)."""

    estimate: ImageToolEstimate
    ratio: float
    template: int
    shift: tuple[float, float]
    ssd: float


@njit(cache=True)
def _ssd_at(win, T, M, dy, dx, spec, tau2):
    h, w = T.shape
    acc = 0.0
    n = 0
    for r in range(h):
        for c in range(w):
            if M[r, c]:
                I = win[r + dy, c + dx]
                if I < spec:
                    e = I - T[r, c]
                    e2 = e * e
                    acc += e2 if e2 < tau2 else tau2
                    n += 1
    if n == 0:
        return 1e30
    return acc / n


@njit(cache=True)
def _match(win, T, M, S, spec, tau, out):
    """Coarse-to-fine SSD search; out = [dx, dy, ssd, ratio] (sub-pixel shifts from the centre)."""
    tau2 = tau * tau
    best = 1e30
    by = S
    bx = S
    for dy in range(0, 2 * S + 1, 2):
        for dx in range(0, 2 * S + 1, 2):
            e = _ssd_at(win, T, M, dy, dx, spec, tau2)
            if e < best:
                best = e
                by = dy
                bx = dx
    cy = by
    cx = bx
    for dy in range(max(0, cy - 2), min(2 * S, cy + 2) + 1):
        for dx in range(max(0, cx - 2), min(2 * S, cx + 2) + 1):
            e = _ssd_at(win, T, M, dy, dx, spec, tau2)
            if e < best:
                best = e
                by = dy
                bx = dx
    fx = 0.0
    fy = 0.0
    if 0 < bx < 2 * S:
        em = _ssd_at(win, T, M, by, bx - 1, spec, tau2)
        ep = _ssd_at(win, T, M, by, bx + 1, spec, tau2)
        d = em - 2 * best + ep
        if d > 0:
            fx = 0.5 * (em - ep) / d
    if 0 < by < 2 * S:
        em = _ssd_at(win, T, M, by - 1, bx, spec, tau2)
        ep = _ssd_at(win, T, M, by + 1, bx, spec, tau2)
        d = em - 2 * best + ep
        if d > 0:
            fy = 0.5 * (em - ep) / d
    # matched-pixel ratio at the best integer shift
    h, w = T.shape
    nm = 0
    nt = 0
    for r in range(h):
        for c in range(w):
            if M[r, c]:
                nt += 1
                I = win[r + by, c + bx]
                if I < spec and abs(I - T[r, c]) < tau:
                    nm += 1
    out[0] = bx - S + fx
    out[1] = by - S + fy
    out[2] = best
    out[3] = nm / nt if nt > 0 else 0.0


class TemplateToolTracker:
    """SSD tracker over a set of orientation-keyed templates (one image stream).

    Parameters
    ----------
    templates : sequence of ToolTemplate
        Same shape and ``tip_row``.
    epsilon : float
        Matched-pixel ratio threshold (per tool; from :func:`estimate_epsilon`).
    tau : float
        Residual (grey levels) below which a pixel counts as matched; also the truncation
        of the robust SSD (assumption: 25, about 12 noise standard deviations).
    specular_level : float
        Image grey level at and above which a pixel is specular (saturated highlight).
    search_px : int
        Half-range ``S`` of the shift search, window pixels.
    """

    def __init__(
        self, templates, *, epsilon: float = 0.5, tau: float = 25.0, specular_level: float = 235.0, search_px: int = 8
    ):
        ts = list(templates)
        if not ts:
            raise ValidationError("Expected at least one template, got none")
        shape = ts[0].image.shape
        for t in ts:
            if t.image.shape != shape or t.tip_row != ts[0].tip_row:
                raise ValidationError(
                    f"Expected all templates with shape {shape} and tip_row {ts[0].tip_row}, got {t.image.shape}, "
                    f"{t.tip_row}"
                )
        self.templates = ts
        self._T = [np.ascontiguousarray(t.image, dtype=np.float32) for t in ts]
        self._M = [np.ascontiguousarray(t.mask, dtype=np.bool_) for t in ts]
        self.epsilon = float(epsilon)
        self.tau = check_positive(tau, "tau")
        self.specular_level = float(specular_level)
        self.search_px = int(search_px)
        if not 1 <= self.search_px <= 64:
            raise ValidationError(f"Expected search_px in [1, 64], got {search_px}")
        self._out = np.zeros(4)

    def select(self, elevation_rad: float, roll_rad: float) -> int:
        """Index of the template keyed to the predicted out-of-plane rotations (nearest if none)."""
        for i, t in enumerate(self.templates):
            if t.contains(elevation_rad, roll_rad):
                return i
        return int(np.argmin([t.distance(elevation_rad, roll_rad) for t in self.templates]))

    def match(
        self,
        image,
        tip_uv_pred,
        angle_pred_rad: float,
        depth_pred_m: float,
        elevation_rad: float,
        roll_rad: float,
        *,
        foreshortening: float | None = None,
        search_px: int | None = None,
    ) -> TemplateMatch:
        """Match at a predicted pose; ``estimate.ok`` is the ratio test ``ratio >= epsilon``.

        ``foreshortening`` is the predicted image length per unit axis length relative to the
        viewing ray (default ``cos(elevation)``, exact on the optical axis).
        """
        if not isinstance(image, np.ndarray) or image.ndim != 2 or image.dtype not in (np.uint8, np.float32):
            raise ValidationError(
                f"Expected a grey (H, W) uint8 or float32 image, got {type(image).__name__} "
                f"{getattr(image, 'dtype', None)} with shape {getattr(image, 'shape', None)}"
            )
        tip = np.array([float(tip_uv_pred[0]), float(tip_uv_pred[1])])
        vals = (tip[0], tip[1], angle_pred_rad, depth_pred_m, elevation_rad, roll_rad)
        if not all(math.isfinite(float(x)) for x in vals) or depth_pred_m <= 0:
            raise ValidationError(f"Expected a finite predicted pose with depth > 0, got {vals}")
        H, W = image.shape
        S = self.search_px if search_px is None else int(search_px)
        i = self.select(elevation_rad, roll_rad)
        tpl = self.templates[i]
        if not (0 <= tip[0] < W and 0 <= tip[1] < H):
            return TemplateMatch(
                ImageToolEstimate(tip, float(angle_pred_rad), False, 0.0, "outside"), 0.0, i, (0.0, 0.0), math.nan
            )
        h, w = tpl.image.shape
        scale = tpl.depth_ref_m / float(depth_pred_m)
        fs = math.cos(elevation_rad) if foreshortening is None else float(foreshortening)
        axial = scale * fs / tpl.foreshortening_ref
        win = warp_scaled_window(
            image, tip, angle_pred_rad, scale, (h + 2 * S, w + 2 * S), tpl.tip_row + S, (w - 1) / 2.0 + S, axial
        )
        if win.dtype != np.float32:
            win = win.astype(np.float32)
        out = self._out
        _match(win, self._T[i], self._M[i], S, self.specular_level, self.tau, out)
        dx, dy, ssd, ratio = out
        ca, sa = math.cos(angle_pred_rad), math.sin(angle_pred_rad)
        # the template's tip moved by (dx, dy) window px: column along n, row along a
        new_tip = tip + np.array([scale * dx * -sa + axial * dy * ca, scale * dx * ca + axial * dy * sa])
        ok = ratio >= self.epsilon
        est = ImageToolEstimate(new_tip, float(angle_pred_rad), bool(ok), float(ratio), "ok" if ok else "ratio")
        return TemplateMatch(est, float(ratio), i, (float(dx), float(dy)), float(ssd))


class StereoTemplateTracker:
    """Template tracking in both rectified images, the stereo check and triangulation."""

    #: The :class:`~trocar.perception.ToolPrediction` fields it reads (tips, angles and the pose prior).
    prediction_fields = (
        "tip_left_uv_px",
        "angle_left_rad",
        "tip_right_uv_px",
        "angle_right_rad",
        "depth_m",
        "elevation_rad",
        "roll_rad",
    )

    def __init__(
        self,
        camera: StereoCamera,
        templates_left,
        templates_right,
        *,
        max_dv_px: float = 2.0,
        sigma_uv_px: float = 0.5,
        sigma_d_px: float = 0.7,
        **kw,
    ):
        self.camera = camera
        self.left = TemplateToolTracker(templates_left, **kw)
        self.right = TemplateToolTracker(templates_right, **kw)
        self.max_dv_px = check_positive(max_dv_px, "max_dv_px")
        self.sigma_uv_px = sigma_uv_px
        self.sigma_d_px = sigma_d_px

    @property
    def epsilon(self) -> float:
        return self.left.epsilon

    @epsilon.setter
    def epsilon(self, value: float) -> None:
        self.left.epsilon = self.right.epsilon = float(value)

    def track(
        self,
        left,
        right,
        tip_left,
        angle_left,
        tip_right,
        angle_right,
        depth_m,
        elevation_rad,
        roll_rad,
        search_px=None,
        foreshortening=(None, None),
    ) -> tuple[StereoToolEstimate, TemplateMatch, TemplateMatch]:
        ml = self.left.match(
            left,
            tip_left,
            angle_left,
            depth_m,
            elevation_rad,
            roll_rad,
            search_px=search_px,
            foreshortening=foreshortening[0],
        )
        mr = self.right.match(
            right,
            tip_right,
            angle_right,
            depth_m,
            elevation_rad,
            roll_rad,
            search_px=search_px,
            foreshortening=foreshortening[1],
        )
        est = stereo_estimate(self.camera, ml.estimate, mr.estimate, self.max_dv_px, self.sigma_uv_px, self.sigma_d_px)
        return est, ml, mr

    def track_predicted(self, left, right, prediction) -> StereoToolEstimate:
        """The stereo trackers' common signature: :meth:`track` at a
        :class:`~trocar.perception.ToolPrediction` (tips, angles, depth, elevation, roll, search range and
        foreshortenings); the stereo estimate only."""
        p = prediction
        est, _, _ = self.track(
            left,
            right,
            p.tip_left_uv_px,
            p.angle_left_rad,
            p.tip_right_uv_px,
            p.angle_right_rad,
            p.depth_m,
            p.elevation_rad,
            p.roll_rad,
            search_px=p.search_px,
            foreshortening=(p.foreshortening_left, p.foreshortening_right),
        )
        return est


def estimate_epsilon(ratios, *, k_sigma: float = 3.0, floor: float = 0.2) -> float:
    """Per-tool ratio threshold from a calibration phase: ``mean - k_sigma * std`` of the matched
    ratios on frames where the tool is unoccluded, clipped to ``[floor, 1]``."""
    r = np.asarray(ratios, dtype=np.float64)
    r = r[np.isfinite(r)]
    if r.size < 3:
        raise ValidationError(f"Expected at least 3 calibration ratios to estimate epsilon, got {r.size}")
    return float(np.clip(r.mean() - k_sigma * r.std(ddof=1), floor, 1.0))
