"""The image-guided bench's vision tip source: the stereo tool tracker on the endoscope's frames, either the
colour tracker on the rod rendered into them (:class:`RenderedToolTracker`) or a measurement model
(:class:`VisionToolModel`), their blocks, and the rendered tracker's accuracy demo. One concept -- the bench's
stereo tool tracker -- kept in one module (the two trackers are interchangeable blocks of one output record,
:class:`VisionTipSample`).

:class:`VisionToolModel` is the measurement model (true tip + Gaussian noise, frames dropped at a rate; its
numbers in :class:`~trocar.sim.image_guided.tips.TipSourceConfig`). :class:`RenderedToolTracker` replaces it
with the real colour tracker of Hager et al. IV-C.1 (:class:`trocar.perception.tool_color.StereoColourTracker`)
on images:

1. **Background.** The breathing silicone's frame nearest the capture time, exactly as the surface tracker
   saw it (:func:`trocar.sim.image_guided.scene.track_surface_sequence` keeps its uint8 frames: camera
   noise, quantisation and smoke dropouts included), grey, as RGB.
2. **Rod.** The rod's distal part, a straight cylinder along the rod's true tangent at the tip (2.38 mm, the
   bench's rod), composited in both cameras with :func:`trocar.sim.render.tool_render.render_tool` (exact ray
   cast of the axis, one-pixel antialiasing): a coloured **marker sleeve** on the distal ``sleeve_length_m``
   (green, :data:`MARKER_SLEEVE`) and the stainless rod (matte grey, :data:`STEEL_ROD`) beyond it, up to
   where it leaves the camera's view. The part beneath the silicone is seen through the clear gel
   (RTV 6166); refraction at the surface is neglected by default (``refractive_index=1``; with ``n > 1``
   the submerged part is drawn at its paraxial apparent depth ``d / n``: a diagnostic of the bias a real
   system would have to correct).
3. **Camera noise.** Tool pixels get fresh Gaussian noise of the scene's sigma from this tracker's own
   generator, weighted so that every pixel's total noise variance stays ``sigma^2``
   (``sigma sqrt(1 - (1 - c)^2)`` for coverage ``c``; the background's noise is already in the frame), then
   uint8 quantisation.
4. **Tracking.** The first frame initialises the tracker from the exact tool mask (the user's selection,
   as in the vision-tool study) at the true pose. Every later frame is tracked from a predicted pose: the
   caller's ``p_pred_world`` (e.g. the fused tip) if given, else the tracker's last estimate; the image
   angle comes from the passed tangent (in the bench the EM tracker gives it to 0.56 mrad). The stereo
   estimate is triangulated (left camera frame) and mapped into the world by
   :class:`~trocar.sim.image_guided.scene.CameraPose`.
   Rejected frames (``low_fill``, ``no_edge``, ``jump``, ``outside``, ``stereo_check``, ``disparity``,
   ``init``) return ``None`` and are counted in :attr:`RenderedToolTracker.reasons`.

Camera, texture and surface motion are the image-guided scene's (``docs/image-guided.md``): 160 x 120,
f = 200 px, B = 12 mm, 100 mm in front of the surface. There one pixel of disparity is 4.2 mm of depth --
along the surface normal, the direction the forbidden region cares about -- and the tracker reaches only
~2.4 mm rms along it. The tool tracker therefore sees the same optics at ``resolution_factor`` (default 4)
times the pixels: 640 x 480, f = 800 px, the vision-tool study's camera, of which the surface tracker's frames
are the 4 x 4 binning; the rod is rendered at that resolution over the upsampled frame, and the colour
tracker keeps its vision-tool settings (96 x 48 window, tip row 24).

Blocks of the image-guided diagram (:mod:`trocar.system`), both on the frames of the endoscope's shutter
(:class:`~trocar.sim.image_guided.scene.EndoscopeCapture`): :class:`RenderedToolTrackerSystem` (inputs
:class:`ToolTrackerBlockInputs`: the frame's scene and the fused tip's prediction for the window) and
:class:`VisionModelSystem`.

The demo: a tip path like the bench subjects' (:func:`bench_tip_path`), measured frame by frame
(:func:`run_path`), and the rod's visible length over the working circle (:func:`visibility_over_circle`).
``python -m trocar.sim.image_guided.vision`` prints the accuracy, rejections and per-frame cost
(``docs/image-guided-vision.md``).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, replace

import numpy as np

from trocar._optional import require
from trocar._validation import check_in_range, check_positive, check_unit_vector, check_vector
from trocar.errors import ValidationError
from trocar.perception.tool_color import StereoColourTracker
from trocar.perception.tool_pipeline import predicted_image_pose
from trocar.sim.flexion.plant import BenchConfig, BenchGeometry
from trocar.sim.image_guided.scene import SURFACE_KINDS, BreathingSurface, EndoscopeView, track_surface_sequence
from trocar.sim.image_guided.tips import TipSourceConfig
from trocar.sim.render.stereo_scenes import default_stereo_camera
from trocar.sim.render.tool_render import ToolModel, render_tool
from trocar.system import GeneratorSnapshot, LeafSystem, Record, check_finite, check_rate

__all__ = [
    "MARKER_SLEEVE",
    "STEEL_ROD",
    "RenderedToolTracker",
    "visible_rod_length",
    "VisionToolModel",
    "VisionTipSample",
    "VisionModelSystem",
    "ToolTrackerBlockInputs",
    "RenderedToolTrackerSystem",
    "bench_tip_path",
    "run_path",
    "visibility_over_circle",
]

_R_ROD = 2.38e-3 / 2.0
#: The coloured marker sleeve on the rod's distal end (green: the vision-tool study's tool colour; assumption).
MARKER_SLEEVE = ToolModel(radius_m=_R_ROD, length_m=0.030, colour=(40.0, 190.0, 90.0))
#: The bench's stainless rod (2.38 mm), matte grey (assumption: no highlight; the colour tracker ignores grey).
STEEL_ROD = ToolModel(radius_m=_R_ROD, length_m=0.100, colour=(150.0, 150.0, 150.0))

#: Tip pixel noise for the measurement covariance per resolution factor: this tracker's measured per-axis rms
#: (``python -m trocar.sim.image_guided.vision [--factor 1]``: 0.36 / 0.32 px at f = 4, 0.67 / 0.55 px at f = 1),
#: rounded up; other factors keep the colour tracker's defaults (0.5 / 0.7 px, unmeasured here).
_SIGMA_UV_PX = {**{f: 0.5 for f in range(1, 9)}, 1: 0.7, 4: 0.4}
_SIGMA_D_PX = {**{f: 0.7 for f in range(1, 9)}, 1: 0.6, 4: 0.4}


def visible_rod_length(
    camera, p_tip_cam, axis_cam, *, max_length_m: float = 0.2, step_m: float = 5e-4, min_depth_m: float = 0.01
) -> float:
    """Length (m) of the rod from its tip that projects inside both images (0 if the tip is outside one).

    The rod is ``p_tip + s axis`` (camera frame, ``axis`` from the tip toward the shaft); sampled every
    ``step_m`` up to ``max_length_m`` or until the depth drops below ``min_depth_m``.
    """
    s = np.arange(0.0, max_length_m + step_m, step_m)
    P = np.asarray(p_tip_cam, dtype=np.float64)[None, :] + s[:, None] * np.asarray(axis_cam, dtype=np.float64)[None, :]
    ok = P[:, 2] > min_depth_m
    with np.errstate(divide="ignore", invalid="ignore"):
        for right in (False, True):
            uv = camera.pixels(np.where(ok[:, None], P, 1.0), right)
            ok &= (uv[:, 0] >= 0) & (uv[:, 0] <= camera.width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= camera.height - 1)
    if not ok[0]:
        return 0.0
    bad = np.nonzero(~ok)[0]
    return float(s[bad[0] - 1]) if bad.size else float(s[-1])


#: Rejections that mean the window was not on the tool (retry elsewhere), as opposed to a bad stereo match.
_LOST_REASONS = ("no_edge", "low_fill", "jump", "outside")


class RenderedToolTracker:
    """The stereo colour tool tracker on rendered endoscope frames of the breathing silicone (module doc).

    Parameters
    ----------
    kind, duration_s, seed, dropouts, width, working_distance_m, noise_sigma, respiration_amp_m, heart_amp_m, fps
        The scene, exactly as :func:`~trocar.sim.image_guided.scene.track_surface_sequence` takes them (the
        cached sequence is shared with the surface tracking of the same trial).
    rng : numpy.random.Generator
        This tracker's own image noise on the tool pixels.
    resolution_factor : int in [1, 8]
        The tool tracker's images have ``resolution_factor`` times the surface tracker's pixels per axis, with the
        same optics (default 4: 640 x 480, f = 800 px, the vision-tool study's camera; the surface tracker works on
        the 4x-binned image). The background is the 160 x 120 frame upsampled (bilinear); the rod is rendered at
        full resolution. 1 runs the tool tracker on the 160 x 120 frames themselves (2.3 mm rms along the normal).
    sleeve_length_m : float
        Length of the coloured marker sleeve from the tip, in (0, 0.1] m (assumption: 30 mm).
    refractive_index : float
        Of the silicone gel, in [1, 2]; 1 (default) neglects refraction.
    max_dv_px, alpha
        Colour-tracker settings (:class:`~trocar.perception.tool_color.StereoColourTracker`): the stereo row
        check (default ``0.5 * resolution_factor`` px: the tracker's 2 px at 640 x 480) and the colour adaptation.
        The window is the vision-tool study's 96 x 48 (tip row 24) scaled by ``resolution_factor / 4``, the jump
        limit ``4 * resolution_factor`` px (2 mm at 100 mm).
    sigma_uv_px, sigma_d_px : float, optional
        Pixel noise of the tip used for the measurement covariance (``triangulation_covariance``); the defaults
        are this tracker's measured per-axis errors rounded up (``docs/image-guided-vision.md``).
    reacquire_after : int
        Recovery. When a window placed at ``p_pred_world`` misses the tool (``no_edge``, ``low_fill``, ``jump``,
        ``outside``), the same frame is searched again around the tracker's last good estimate (``n_retries``);
        after ``reacquire_after`` consecutive rejected frames (default 3: 0.1 s) the tool counts as lost and the
        next frame re-detects the marker sleeve as the first frame did (``n_reacquisitions``). The re-detection
        is modelled as an ideal detector (the exact sleeve mask, like the first frame's selection): a green
        sleeve on the grey tissue is what a colour threshold finds (assumption).

    Attributes
    ----------
    n_frames, n_rejected, n_retries, n_reacquisitions : int
    reasons : collections.Counter of the rejection reasons
    R_world : ndarray (3, 3) or None
        Measurement covariance (m^2, world frame) of the last accepted measurement.
    last_estimate : StereoToolEstimate or None
    """

    def __init__(
        self,
        kind: str,
        duration_s: float,
        seed: int,
        rng: np.random.Generator,
        *,
        dropouts: tuple = (),
        width: int = 160,
        working_distance_m: float = 0.10,
        noise_sigma: float = 2.0,
        respiration_amp_m: float = 2e-3,
        heart_amp_m: float = 0.5e-3,
        fps: float = 30.0,
        resolution_factor: int = 4,
        sleeve_length_m: float = 0.030,
        refractive_index: float = 1.0,
        max_dv_px: float | None = None,
        alpha: float = 0.9,
        sigma_uv_px: float | None = None,
        sigma_d_px: float | None = None,
        reacquire_after: int = 3,
    ):
        if kind not in SURFACE_KINDS:
            raise ValidationError(f"Expected kind in {SURFACE_KINDS}, got {kind!r}")
        if not isinstance(rng, np.random.Generator):
            raise ValidationError(f"Expected rng to be a numpy.random.Generator, got {type(rng).__name__}")
        check_positive(duration_s, "duration_s")
        check_in_range(width, "width", 64, 1280)
        check_in_range(working_distance_m, "working_distance_m", 0.02, 0.5)
        check_positive(noise_sigma, "noise_sigma", allow_zero=True)
        check_in_range(fps, "fps", 1.0, 1000.0)
        self.sleeve_length_m = check_in_range(sleeve_length_m, "sleeve_length_m", 0.0, 0.1, low_open=True)
        self.refractive_index = check_in_range(refractive_index, "refractive_index", 1.0, 2.0)
        self.seq = track_surface_sequence(
            kind,
            duration_s,
            seed,
            dropouts=dropouts,
            width=width,
            working_distance_m=working_distance_m,
            noise_sigma=noise_sigma,
            respiration_amp_m=respiration_amp_m,
            heart_amp_m=heart_amp_m,
            fps=fps,
        )
        if self.seq.frames_left is None:
            raise ValidationError("Expected a tracked surface sequence that keeps its frames, got one without")
        geo = BenchGeometry.from_config(BenchConfig())
        self.surface = BreathingSurface.for_bench(
            geo, kind, respiration_amp_m=respiration_amp_m, heart_amp_m=heart_amp_m
        )
        f = int(check_in_range(resolution_factor, "resolution_factor", 1, 8))
        if f != resolution_factor:
            raise ValidationError(f"Expected resolution_factor to be an integer in [1, 8], got {resolution_factor!r}")
        self.resolution_factor = f
        lo = self.seq.camera
        self.camera = default_stereo_camera(lo.width * f, lo.height * f)  # the same optics, f times the pixels
        self.pose = self.seq.pose
        window, tip_row = (24 * f, 12 * f), 6 * f  # the vision-tool study's 96 x 48 / 24 at f = 4 (640 x 480)
        self._crop_radius = math.hypot(window[0] - tip_row, window[1] / 2.0) + 8 * f
        max_dv_px = 0.5 * f if max_dv_px is None else max_dv_px
        sigma_uv_px = _SIGMA_UV_PX[f] if sigma_uv_px is None else sigma_uv_px
        sigma_d_px = _SIGMA_D_PX[f] if sigma_d_px is None else sigma_d_px
        self.rng = rng
        self.noise_sigma = float(noise_sigma)
        self.fps = float(fps)
        self.sleeve = ToolModel(MARKER_SLEEVE.radius_m, self.sleeve_length_m, MARKER_SLEEVE.colour)
        self.tracker = StereoColourTracker(
            self.camera,
            max_dv_px=max_dv_px,
            sigma_uv_px=sigma_uv_px,
            sigma_d_px=sigma_d_px,
            window=window,
            tip_row=tip_row,
            alpha=alpha,
            max_jump_px=4.0 * f,
        )
        self.initialised = False
        self.n_frames = 0
        self.n_rejected = 0
        self.reasons: Counter = Counter()
        self.R_world: np.ndarray | None = None
        self.last_estimate = None
        self._last_world: np.ndarray | None = None
        if int(reacquire_after) != reacquire_after or reacquire_after < 1:
            raise ValidationError(f"Expected reacquire_after an integer >= 1, got {reacquire_after!r}")
        self.reacquire_after = int(reacquire_after)
        self._misses = 0
        self.n_retries = 0
        self.n_reacquisitions = 0

    # ------------------------------------------------------------------ rendering
    def _apparent(self, t_s: float, p_world) -> np.ndarray:
        """Paraxial apparent position of a point beneath the gel (depth ``d`` appears at ``d / n``)."""
        if self.refractive_index == 1.0:
            return p_world
        d = self.surface.depth(t_s, p_world)
        if d <= 0.0:
            return p_world
        return p_world + d * (1.0 - 1.0 / self.refractive_index) * self.surface.normal_out

    def _background(self, k: int, right: bool) -> np.ndarray:
        """Frame ``k`` as the tool tracker's RGB uint8 image (upsampled by ``resolution_factor``)."""
        cv2 = require("cv2", "the rendered stereo tool tracker")
        g = (self.seq.frames_right if right else self.seq.frames_left)[k]
        f = self.resolution_factor
        if f > 1:
            g = cv2.resize(g, (g.shape[1] * f, g.shape[0] * f), interpolation=cv2.INTER_LINEAR)
        return cv2.cvtColor(g, cv2.COLOR_GRAY2RGB)

    def render(self, t_s: float, p_tip_world, tangent_world, p_pred_world=None, *, full: bool = False):
        """The stereo pair at ``t_s`` with the rod: ``(left, right, sleeve_mask_left, sleeve_mask_right)``.

        Images are uint8 RGB at the tool tracker's resolution. Only a crop around the true and predicted tip
        (large enough for the tracker's window) is composited and noised, unless ``full``; the masks are the
        exact sleeve coverage > 0.5 (the first frame's selection). Draws this tracker's noise (call once per
        frame).
        """
        t = float(t_s)
        k = self._frame(t)
        cam = self.camera
        p = np.asarray(p_tip_world, dtype=np.float64)
        a_w = -np.asarray(tangent_world, dtype=np.float64)  # tip -> shaft
        smoke = any(a <= self.seq.t_s[k] < b for a, b in self.seq.dropouts)
        segs = [] if smoke else self._segments(t, p, a_w)  # the smoke hides the rod too
        centres = [self.pose.to_camera(self._apparent(t, p))]
        if p_pred_world is not None:
            centres.append(self.pose.to_camera(np.asarray(p_pred_world, dtype=np.float64)))
        imgs, masks = [], []
        for right in (False, True):
            img = self._background(k, right)
            H, W = img.shape[:2]
            if full:
                u0, v0, u1, v1 = 0, 0, W, H
            else:
                uv = np.array([cam.pixels(c, right) for c in centres if c[2] > 1e-3] or [[W / 2.0, H / 2.0]])
                r = self._crop_radius
                u0 = int(np.clip(math.floor(uv[:, 0].min() - r), 0, W))
                u1 = int(np.clip(math.ceil(uv[:, 0].max() + r) + 1, 0, W))
                v0 = int(np.clip(math.floor(uv[:, 1].min() - r), 0, H))
                v1 = int(np.clip(math.ceil(uv[:, 1].max() + r) + 1, 0, H))
            mask = np.zeros((H, W), dtype=bool)
            if segs and u1 > u0 and v1 > v0:
                cx_r = cam.cx_right_px
                camc = replace(
                    cam,
                    cx_px=cam.cx_px - u0,
                    cy_px=cam.cy_px - v0,
                    width=u1 - u0,
                    height=v1 - v0,
                    cx_right_px=None if cx_r is None else cx_r - u0,
                )
                sub = img[v0:v1, u0:u1].astype(np.float64)
                cov_all = np.zeros(sub.shape[:2])
                cov_sl = np.zeros(sub.shape[:2])
                for p_c, a_c, model, is_sleeve in segs:
                    sub, cov = render_tool(camc, sub, p_c, a_c, 0.0, model, right=right)
                    np.maximum(cov_all, cov, out=cov_all)
                    if is_sleeve:
                        np.maximum(cov_sl, cov, out=cov_sl)
                if self.noise_sigma > 0:
                    ys, xs = np.nonzero(cov_all > 0)
                    if ys.size:
                        c = cov_all[ys, xs]
                        w = self.noise_sigma * np.sqrt(1.0 - (1.0 - c) ** 2)
                        sub[ys, xs] += w[:, None] * self.rng.standard_normal((ys.size, 3))
                img[v0:v1, u0:u1] = np.clip(np.rint(sub), 0, 255).astype(np.uint8)
                mask[v0:v1, u0:u1] = cov_sl > 0.5
            imgs.append(img)
            masks.append(mask)
        return imgs[0], imgs[1], masks[0], masks[1]

    def _segments(self, t, p, a_w):
        """Rod pieces in the left camera frame: ``(tip, axis, model, is_sleeve)`` (the sleeve, then the steel)."""
        to_cam, R = self.pose.to_camera, self.pose.R_world_cam
        col_s, col_r, Ls = self.sleeve.colour, STEEL_ROD.colour, self.sleeve_length_m
        pieces = []
        if self.refractive_index != 1.0 and self.surface.depth(t, p) > 0.0:
            # the submerged part p .. q (q: where the straight rod crosses the surface) drawn at its apparent depth
            s_e = self._entry_arclength(t, p, a_w)
            p_app, q = self._apparent(t, p), p + s_e * a_w
            d = q - p_app
            L_app = float(np.linalg.norm(d))
            a_app = d / max(L_app, 1e-12)
            if Ls <= s_e:
                f = Ls / s_e
                pieces.append((p_app, a_app, ToolModel(_R_ROD, L_app * f, col_s), True))
                pieces.append((p_app + a_app * L_app * f, a_app, ToolModel(_R_ROD, L_app * (1.0 - f), col_r), False))
                start = q
            else:
                pieces.append((p_app, a_app, ToolModel(_R_ROD, L_app, col_s), True))
                pieces.append((q, a_w, ToolModel(_R_ROD, Ls - s_e, col_s), True))
                start = p + Ls * a_w
        else:
            pieces.append((p, a_w, self.sleeve, True))
            start = p + Ls * a_w
        a_c = a_w @ R
        out = [(to_cam(pp), aa @ R, m, sl) for pp, aa, m, sl in pieces if m.length_m > 0]
        L = visible_rod_length(self.camera, to_cam(start), a_c, max_length_m=0.15)
        if L > 0:
            out.append((to_cam(start), a_c, ToolModel(_R_ROD, L + 2e-3, col_r), False))
        return out

    def _entry_arclength(self, t, p, a_w):
        """Arclength from the tip (along ``a_w``, tip -> shaft) where the straight rod crosses the moving surface."""
        an = max(float(a_w @ self.surface.normal_out), 1e-6)
        s = 0.0
        for _ in range(4):  # Newton-like fixed point on depth(p + s a) = 0 (the slope of h is small)
            s += self.surface.depth(t, p + s * a_w) / an
        return max(s, 0.0)

    def _frame(self, t: float) -> int:
        ts = self.seq.t_s
        if not (ts[0] - 0.5 / self.fps <= t <= ts[-1] + 0.5 / self.fps):
            raise ValidationError(f"Expected t_s in [{ts[0]:.4g}, {ts[-1]:.4g}] s (the rendered sequence), got {t!r}")
        return int(np.clip(round(t * self.fps), 0, len(ts) - 1))

    # ------------------------------------------------------------------ tracking
    def _reject(self, reason: str):
        self.n_rejected += 1
        self.reasons[reason] += 1
        return None

    def measure(self, t_s: float, p_tip_world, tangent_world, p_pred_world=None) -> np.ndarray | None:
        """Render the frame captured at ``t_s``, track the tool, return the tip (world, m) or None (rejected).

        Parameters
        ----------
        t_s : float
            Capture time, inside the rendered sequence.
        p_tip_world : (3,)
            The rod's true tip (centre of its end face), world, m.
        tangent_world : (3,)
            The rod's unit tangent at the tip, pointing toward the tip (as ``DiscreteRod.point_at`` returns).
        p_pred_world : (3,), optional
            Predicted tip for the tracker's window (e.g. the fused tip); default the last estimate.
        """
        try:
            t = float(t_s)
        except (TypeError, ValueError) as exc:
            raise ValidationError(f"Expected t_s to be a number, got {t_s!r}") from exc
        p = check_vector(p_tip_world, "p_tip_world")
        tan = check_unit_vector(tangent_world, "tangent_world", atol=1e-3)
        pred = None if p_pred_world is None else check_vector(p_pred_world, "p_pred_world")
        self._frame(t)
        self.n_frames += 1
        base = pred if pred is not None else (self._last_world if self._last_world is not None else p)
        left, right, ml, mr = self.render(t, p, tan, None if not self.initialised else base, full=not self.initialised)
        cam, R = self.camera, self.pose.R_world_cam
        a_c = -tan @ R
        if not self.initialised:
            p_c = self.pose.to_camera(self._apparent(t, p))
            tl, al = predicted_image_pose(cam, p_c, a_c, False)
            tr, ar = predicted_image_pose(cam, p_c, a_c, True)
            inside = all(0 <= uv[0] <= cam.width - 1 and 0 <= uv[1] <= cam.height - 1 for uv in (tl, tr))
            if not inside or ml.sum() < 4 or mr.sum() < 4:
                return self._reject("init")
            try:
                self.tracker.init(left, right, ml, mr, tl, al, tr, ar)
            except ValidationError:
                return self._reject("init")
            self.initialised = True
        else:
            p_c = self.pose.to_camera(base)
            if not p_c[2] > 1e-3:
                return self._reject("outside")
            tl, al = predicted_image_pose(cam, p_c, a_c, False)
            tr, ar = predicted_image_pose(cam, p_c, a_c, True)
        est = self.tracker.track(left, right, tl, al, tr, ar)
        if not est.ok and est.reason in _LOST_REASONS and pred is not None and self._last_world is not None:
            # the prediction put the window off the tool: search again around the last good estimate
            self.n_retries += 1
            p_c = self.pose.to_camera(self._last_world)
            if p_c[2] > 1e-3:
                tl, al = predicted_image_pose(cam, p_c, a_c, False)
                tr, ar = predicted_image_pose(cam, p_c, a_c, True)
                est = self.tracker.track(left, right, tl, al, tr, ar)
        self.last_estimate = est
        if not est.ok:
            self._misses += 1
            if self._misses >= self.reacquire_after:  # lost: re-detect the sleeve on the next frame
                self.initialised = False
                self._last_world = None
                self.n_reacquisitions += 1
                self._misses = 0
            return self._reject(est.reason)
        self._misses = 0
        p_w = self.pose.to_world(est.p_tip_m)
        self.R_world = R @ est.R_m2 @ R.T
        self._last_world = p_w
        return p_w

    @property
    def rejected_share(self) -> float:
        return self.n_rejected / self.n_frames if self.n_frames else math.nan


class VisionToolModel:
    """The stereo tool tracker as a measurement model: ``z = p_true + n`` or None (match rejected)."""

    def __init__(self, cfg: TipSourceConfig, rng: np.random.Generator):
        if not isinstance(rng, np.random.Generator):
            raise ValidationError(f"Expected rng to be a numpy.random.Generator, got {type(rng).__name__}")
        self.cfg, self.rng = cfg, rng
        self.sigma = cfg.vision_rms_m / math.sqrt(3.0)
        self.R = np.eye(3) * self.sigma**2
        self.n_frames = 0
        self.n_rejected = 0

    def measure(self, p_tip_true) -> np.ndarray | None:
        self.n_frames += 1
        noise = self.rng.normal(0.0, self.sigma, 3)
        if self.rng.uniform() < self.cfg.vision_dropout:
            self.n_rejected += 1
            return None
        return np.asarray(p_tip_true, dtype=np.float64) + noise


# ---------------------------------------------------------------------------------------------- the blocks
@dataclass(frozen=True)
class VisionTipSample(Record):
    """A stereo tool tracker's tip (m, world) of the frame captured at ``t_capture_s`` (s), with its covariance
    (m^2; ``None``: the estimator's default); ``p_tip_world`` None: the frame was rejected."""

    t_capture_s: float
    p_tip_world: np.ndarray | None
    R_world_m2: np.ndarray | None


class VisionModelSystem(LeafSystem):
    """:class:`VisionToolModel` (true tip + noise, frames dropped) as a block on the endoscope's frames.

    Each new visible frame (capture time newer than the last) is measured once; otherwise the last sample is
    held. ``reset()`` restores the generator and the counters. NaN: a non-finite true tip propagates into the
    measurement (the estimator rejects it).
    """

    Inputs = EndoscopeView
    Outputs = VisionTipSample
    on_nan = {
        "*": "propagate",
        "t_capture_s": "hold",
        "p_tip_end_true_world": "ignore",
        "tip_direction_true_world": "ignore",
    }
    on_stale = "hold"

    def __init__(self, cfg: TipSourceConfig, rng: np.random.Generator, *, rate_hz: float | None = None):
        self.cfg = cfg
        self.rng = rng
        self.rate_hz = check_rate(cfg.vision_rate_hz if rate_hz is None else rate_hz)
        self._rng0 = GeneratorSnapshot(rng)
        self.reset()

    def reset(self) -> None:
        self._rng0.restore()
        self.model = VisionToolModel(self.cfg, self.rng)
        self._last = self.initial_output()

    def initial_output(self) -> VisionTipSample:
        return VisionTipSample(-math.inf, None, None)

    def step(self, t: float, inputs: EndoscopeView) -> VisionTipSample:
        if inputs.visible and inputs.t_capture_s > self._last.t_capture_s:
            z = self.model.measure(inputs.p_tip_true_world)
            self._last = VisionTipSample(inputs.t_capture_s, z, None)
        return self._last


@dataclass(frozen=True)
class ToolTrackerBlockInputs(Record):
    """The frame's scene (:class:`~trocar.sim.image_guided.scene.EndoscopeView`) and the predicted tip for the
    tracker's window (m, world; the fused estimate at the capture time)."""

    view: EndoscopeView
    p_tip_predicted_world: np.ndarray | None = None


class RenderedToolTrackerSystem(LeafSystem):
    """:class:`RenderedToolTracker` as a block: renders and tracks each new visible frame once (capture time
    newer than the last), holding its last sample in between.

    Built from the tracker's own arguments (``RenderedToolTracker(kind, duration_s, seed, rng, **kwargs)``, kept
    in :attr:`tracker`); ``reset()`` rebuilds it and restores the generator. Bad input: a new visible frame with
    a non-finite true pose or prediction is refused (``ValidationError`` naming the field); a frame not newer
    than the last, or not visible, is not tracked (the last sample is held); a rejected frame gives a sample
    with ``p_tip_world`` None.
    """

    Inputs = ToolTrackerBlockInputs
    Outputs = VisionTipSample
    on_nan = {"*": "raise", "view.t_capture_s": "hold"}
    on_stale = "hold"

    def __init__(
        self,
        kind: str,
        duration_s: float,
        seed: int,
        rng: np.random.Generator,
        *,
        rate_hz: float | None = None,
        **kwargs,
    ):
        self._args = (kind, duration_s, seed)
        self._kwargs = dict(kwargs)
        self.rng = rng
        self._rng0 = GeneratorSnapshot(rng)
        self.tracker = RenderedToolTracker(kind, duration_s, seed, rng, **kwargs)
        self.rate_hz = check_rate(self.tracker.fps if rate_hz is None else rate_hz)
        self._last = self.initial_output()

    def reset(self) -> None:
        self._rng0.restore()
        self.tracker = RenderedToolTracker(*self._args, self.rng, **self._kwargs)
        self._last = self.initial_output()

    def initial_output(self) -> VisionTipSample:
        return VisionTipSample(-math.inf, None, None)

    def step(self, t: float, inputs: ToolTrackerBlockInputs) -> VisionTipSample:
        v = inputs.view
        if v.visible and v.t_capture_s > self._last.t_capture_s:
            check_finite(v, "p_tip_true_world", "p_tip_end_true_world", "tip_direction_true_world")
            check_finite(inputs, "p_tip_predicted_world")
            z = self.tracker.measure(
                v.t_capture_s, v.p_tip_end_true_world, v.tip_direction_true_world, inputs.p_tip_predicted_world
            )
            self._last = VisionTipSample(v.t_capture_s, z, None if z is None else self.tracker.R_world)
        return self._last


# ---------------------------------------------------------------------------------------------- demo
def bench_tip_path(
    t_s,
    geo: BenchGeometry | None = None,
    surface: BreathingSurface | None = None,
    *,
    radius_m: float = 0.016,
    speed_m_s: float = 0.02,
    depth_amp_m: float = 0.004,
    depth_mean_m: float = 0.003,
):
    """A tip path like the bench subjects': a Lissajous inside the 40 mm circle at about ``speed_m_s``, its depth
    beneath the (moving) surface oscillating around ``depth_mean_m``; the rod straight through the port.

    Returns ``(p_tip_world (N, 3), tangent_world (N, 3))`` (tangent toward the tip).
    """
    geo = geo or BenchGeometry.from_config(BenchConfig())
    t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
    w = speed_m_s / radius_m / 1.2
    y = radius_m * np.sin(w * t)
    z = radius_m * np.sin(1.37 * w * t + 0.6)
    depth = depth_mean_m + depth_amp_m * np.sin(0.9 * w * t + 1.1)
    h = np.zeros_like(t) if surface is None else np.array([surface.height(tt, yy, zz) for tt, yy, zz in zip(t, y, z)])
    P = (
        geo.surface_center
        + y[:, None] * geo.e_lateral
        + z[:, None] * geo.e_vertical
        + (h - depth)[:, None] * geo.normal_out
    )
    T = P - geo.p_port
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    return P, T


def run_path(tracker: RenderedToolTracker, t_s, P, T, *, use_prediction: bool = True) -> np.ndarray:
    """Measure every frame of a path; (N, 3) estimates (NaN where rejected). The prediction is the true tip
    of the previous frame (a stand-in for the fused tip) when ``use_prediction``."""
    out = np.full((len(t_s), 3), np.nan)
    for i, t in enumerate(t_s):
        pred = P[i - 1] if (use_prediction and i > 0) else None
        z = tracker.measure(float(t), P[i], T[i], pred)
        if z is not None:
            out[i] = z
    return out


def visibility_over_circle(
    tracker: RenderedToolTracker, radius_m: float = 0.020, depths_m=(0.0, 0.004, 0.008), n: int = 21
):
    """Visible rod length (m) for straight-rod tips over the circle (through the port): ``(min, mean, max, share_out)``
    where ``share_out`` is the share of grid tips outside either image."""
    geo = BenchGeometry.from_config(BenchConfig())
    g = np.linspace(-radius_m, radius_m, n)
    L = []
    for y in g:
        for z in g:
            if y * y + z * z > radius_m**2:
                continue
            for d in depths_m:
                p = geo.surface_center + y * geo.e_lateral + z * geo.e_vertical - d * geo.normal_out
                a = (geo.p_port - p) / np.linalg.norm(geo.p_port - p)
                L.append(visible_rod_length(tracker.camera, tracker.pose.to_camera(p), a @ tracker.pose.R_world_cam))
    L = np.array(L)
    return float(L.min()), float(L.mean()), float(L.max()), float(np.mean(L == 0.0))


def _main(argv=None):  # pragma: no cover - prints the docs' table
    import argparse

    ap = argparse.ArgumentParser(
        description="Accuracy and rejections of the rendered tool tracker (per-frame cost: "
        "benchmarks/bench_image_guided_vision.py)"
    )
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--refractive-index", type=float, default=1.0)
    ap.add_argument(
        "--factor", type=int, default=4, help="resolution factor of the tool images over the 160 x 120 frames"
    )
    ap.add_argument("--no-prediction", action="store_true", help="predict from the tracker's last estimate only")
    args = ap.parse_args(argv)
    geo = BenchGeometry.from_config(BenchConfig())
    print(
        f"resolution factor {args.factor}, refractive index {args.refractive_index:g}, "
        f"prediction {'last estimate' if args.no_prediction else 'previous true tip'}, {args.duration:g} s per run"
    )
    print(
        "| surface | seed | frames | rejected % | 3-D rms mm | along-normal rms mm (mean) | lateral rms mm | reasons |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    pix = []
    tr = None
    for kind in SURFACE_KINDS:
        allE, nrej, nfr = [], 0, 0
        for seed in range(args.seeds):
            tr = RenderedToolTracker(
                kind,
                args.duration + 0.1,
                seed,
                np.random.default_rng(100 + seed),
                refractive_index=args.refractive_index,
                resolution_factor=args.factor,
            )
            ts = tr.seq.t_s[tr.seq.t_s <= args.duration]
            P, T = bench_tip_path(ts + 0.37 * seed, geo, tr.surface)
            Z = run_path(tr, ts, P, T, use_prediction=not args.no_prediction)
            ok = np.all(np.isfinite(Z), axis=1)
            E = Z[ok] - P[ok]
            allE.append(E)
            nrej += tr.n_rejected
            nfr += tr.n_frames
            en = E @ geo.normal_out
            lat = np.sqrt(np.maximum(np.sum(E**2, axis=1) - en**2, 0.0))
            print(
                f"| {kind} | {seed} | {len(ts)} | {100 * tr.rejected_share:.1f} | "
                f"{1e3 * math.sqrt(np.mean(np.sum(E**2, 1))):.3f} | "
                f"{1e3 * math.sqrt(np.mean(en**2)):.3f} ({1e3 * np.mean(en):+.3f}) | "
                f"{1e3 * math.sqrt(np.mean(lat**2)):.3f} | {dict(tr.reasons)} |"
            )
        E = np.concatenate(allE)
        en = E @ geo.normal_out
        lat = np.sqrt(np.maximum(np.sum(E**2, axis=1) - en**2, 0.0))
        print(
            f"| **{kind}, all** | | {nfr} | {100 * nrej / nfr:.1f} | {1e3 * math.sqrt(np.mean(np.sum(E**2, 1))):.3f} | "
            f"{1e3 * math.sqrt(np.mean(en**2)):.3f} ({1e3 * np.mean(en):+.3f}) | "
            f"{1e3 * math.sqrt(np.mean(lat**2)):.3f} | |"
        )
        pix.append(E @ tr.pose.R_world_cam)
    Ec = np.concatenate(pix)
    z = 0.1
    f = tr.camera.f_px
    sd = np.sqrt(np.mean(Ec**2, axis=0))
    print(
        f"per camera axis rms mm (x, y, z): {', '.join(f'{1e3 * v:.3f}' for v in sd)}; as pixels at 100 mm: "
        f"sigma_uv ~ {sd[:2].mean() * f / z:.2f} px, sigma_d ~ {sd[2] * f * tr.camera.baseline_m / z**2:.2f} px "
        f"(covariance in use: sigma_uv {tr.tracker.sigma_uv_px:g}, sigma_d {tr.tracker.sigma_d_px:g})"
    )
    mn, mean, mx, out = visibility_over_circle(tr)
    print(
        f"visible rod over the 40 mm circle (depth 0-8 mm, straight rod through the port): min {1e3 * mn:.1f} mm, "
        f"mean {1e3 * mean:.1f} mm, max {1e3 * mx:.1f} mm; tips outside an image: {100 * out:.1f} %; "
        f"sleeve {1e3 * tr.sleeve_length_m:.0f} mm"
    )


if __name__ == "__main__":  # pragma: no cover
    _main()
