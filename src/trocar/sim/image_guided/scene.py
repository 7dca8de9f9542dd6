"""The image-guided bench's tissue and endoscope: a breathing silicone surface seen by a stereo pair.

World frame as :mod:`trocar.sim.flexion.bench` (``x`` toward the port and the silicone, ``z`` up; the
silicone's outward normal is ``-x``). The silicone surface moves along its outward normal by

    h(t, y, z) = A(t) exp(-(y^2 + z^2) / (2 sigma^2)),
    A(t) = a_r sin(2 pi f_r t) + a_h (sin(2 pi f_h t) + 0.3 sin(4 pi f_h t + 0.5))

(``y, z`` measured from the surface centre; the respiration model of ``trocar.sim.render.stereo_scenes``'s
deforming scene: 75 breaths/min, 2 mm; heartbeat 120/min, 0.5 mm; Gaussian bulge sigma 30 mm), so the
wall 6 mm beneath it moves too. ``h = 0`` everywhere is the static bench.

Pieces:

- :class:`BreathingSurface`: the analytic surface (height, local tangent plane, depth of a point).
- :class:`BreathingSilicone`: the bench's :class:`~trocar.sim.flexion.plant.SiliconeTarget` with the
  moving surface (the embedded anchor moves with the material).
- :class:`BreathingSiliconeScene`: the same surface as a :class:`~trocar.sim.render.stereo_scenes.StereoScene`
  (ray cast, band-limited random texture), seen frontally by a rectified pair ``working_distance_m``
  in front of the surface centre. The rod is not rendered into these frames (it would occlude part of the
  ROI); :class:`trocar.sim.image_guided.vision.RenderedToolTracker` composites it onto copies of them for the
  stereo tool tracker.
- :class:`EndoscopeCapture`: the endoscope's shutter as a block of the image-guided diagram: at each frame
  instant the rod as it stands (:class:`EndoscopeView`, the scene the stereo tool tracker of
  :mod:`trocar.sim.image_guided.vision` sees).
- :func:`track_surface_sequence`: renders the pair at 30 Hz, runs
  :class:`trocar.perception.SurfaceTracker` on the ROI and stores, per frame, its control points,
  confidence and ``lost_`` flag (cached per process: the surface does not depend on the controller, so the
  trials of one subject share one sequence; the rendered uint8 frames are kept too, 23 MB per 20 s, for the
  tool tracker). :class:`TrackedSurfaceSequence` evaluates the tracked surface near a world point
  (triangulated points, world frame).
- :class:`SurfaceFramesSystem`: the tracked sequence as a block of the image-guided diagram: each frame,
  usable ``latency_s`` after its capture, becomes a :class:`~trocar.control.SurfacePatch` of the tracked
  points near the subject's command.

Camera (assumption, documented in ``docs/image-guided.md``): ``default_stereo_camera(160, 120)``
(f = 200 px, B = 12 mm) at 100 mm: 0.5 mm per pixel laterally, disparity about -24 px, one pixel of
disparity = 4.2 mm of depth. Reduced resolution keeps the study fast; the tracker is sub-pixel.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from trocar._contract import NAN3
from trocar._validation import check_positive
from trocar.control import SurfacePatch
from trocar.errors import ValidationError
from trocar.perception import StereoCamera, SurfaceTracker, bspline_basis
from trocar.sim.flexion.plant import BenchConfig, BenchGeometry, SiliconeTarget
from trocar.sim.render.stereo_scenes import StereoScene, default_stereo_camera, random_texture
from trocar.system import LeafSystem, Record, check_finite, check_rate

__all__ = [
    "RodView",
    "EndoscopeView",
    "EndoscopeCapture",
    "SurfaceFramesInputs",
    "SurfaceFramesSystem",
    "BreathingSurface",
    "BreathingSilicone",
    "BreathingSiliconeScene",
    "CameraPose",
    "TrackedSurfaceSequence",
    "track_surface_sequence",
    "tracking_roi",
    "SURFACE_KINDS",
]

SURFACE_KINDS = ("static", "breathing")


@dataclass(frozen=True)
class BreathingSurface:
    """The silicone surface of the bench, displaced along its outward normal by ``h(t, y, z)`` (m).

    Attributes
    ----------
    center, normal_out, e_lateral, e_vertical : ndarray, shape (3,)
        Surface centre and axes (from :class:`~trocar.sim.flexion.plant.BenchGeometry`).
    respiration_bpm, respiration_amp_m, heart_bpm, heart_amp_m, bump_sigma_m : float
        Motion model (the deforming stereo scene, Hager et al. V-A: 75/min, 2 mm; 120/min, 0.5 mm; sigma 30 mm).
        Amplitudes 0: static.
    """

    center: np.ndarray
    normal_out: np.ndarray
    e_lateral: np.ndarray
    e_vertical: np.ndarray
    respiration_bpm: float = 75.0
    respiration_amp_m: float = 2e-3
    heart_bpm: float = 120.0
    heart_amp_m: float = 0.5e-3
    bump_sigma_m: float = 0.030

    @classmethod
    def for_bench(cls, geo: BenchGeometry, kind: str = "breathing", **kw) -> BreathingSurface:
        """The bench's surface, ``kind`` in ``("static", "breathing")``."""
        if kind not in SURFACE_KINDS:
            raise ValidationError(f"Expected kind in {SURFACE_KINDS}, got {kind!r}")
        if kind == "static":
            kw = {**kw, "respiration_amp_m": 0.0, "heart_amp_m": 0.0}
        return cls(geo.surface_center.copy(), geo.normal_out.copy(), geo.e_lateral.copy(), geo.e_vertical.copy(), **kw)

    @property
    def moving(self) -> bool:
        return self.respiration_amp_m != 0.0 or self.heart_amp_m != 0.0

    def amplitude(self, t_s) -> np.ndarray | float:
        """``A(t)``: displacement of the bulge's centre along the outward normal, m."""
        t = np.asarray(t_s, dtype=np.float64)
        ph = 2 * np.pi * self.heart_bpm / 60.0 * t
        a = self.respiration_amp_m * np.sin(2 * np.pi * self.respiration_bpm / 60.0 * t) + self.heart_amp_m * (
            np.sin(ph) + 0.3 * np.sin(2 * ph + 0.5)
        )
        return float(a) if np.ndim(a) == 0 else a

    def height(self, t_s: float, y_m, z_m):
        """``h(t, y, z)`` at in-surface coordinates from the centre (m), outward positive."""
        g = np.exp(-(np.asarray(y_m) ** 2 + np.asarray(z_m) ** 2) / (2 * self.bump_sigma_m**2))
        return self.amplitude(t_s) * g

    def _lat(self, p):
        d = np.asarray(p, dtype=np.float64) - self.center
        return float(d @ self.e_lateral), float(d @ self.e_vertical), float(-(d @ self.normal_out))

    def depth(self, t_s: float, p) -> float:
        """Depth (m) of ``p`` beneath the moving surface, measured along the fixed normal (negative outside)."""
        y, z, d0 = self._lat(p)
        return d0 + float(self.height(t_s, y, z))

    def tangent_plane(self, t_s: float, p) -> tuple[np.ndarray, np.ndarray]:
        """The surface point above ``p`` and the unit outward normal there (the local tangent plane)."""
        y, z, _ = self._lat(p)
        h = float(self.height(t_s, y, z))
        s2 = self.bump_sigma_m**2
        dh_dy, dh_dz = -h * y / s2, -h * z / s2
        q = self.center + y * self.e_lateral + z * self.e_vertical + h * self.normal_out
        n = self.normal_out - dh_dy * self.e_lateral - dh_dz * self.e_vertical
        return q, n / np.linalg.norm(n)


class BreathingSilicone(SiliconeTarget):
    """:class:`~trocar.sim.flexion.plant.SiliconeTarget` under a moving surface.

    Call :meth:`set_time` before each rod solve: the embedded anchor (a material point) moves with the
    tissue by the change of ``h`` along the outward normal; the depth used by the stiffness law and the
    entry point are taken beneath the moving surface. With a static surface this is the bench's silicone.
    """

    def __init__(self, cfg: BenchConfig, geometry: BenchGeometry, surface: BreathingSurface):
        super().__init__(cfg, geometry)
        self.surface = surface
        self.t_s = 0.0

    def set_time(self, t_s: float) -> None:
        if self.anchor is not None and self.surface.moving:
            y, z, _ = self.surface._lat(self.anchor)
            dh = float(self.surface.height(t_s, y, z) - self.surface.height(self.t_s, y, z))
            self.anchor = self.anchor + dh * self.surface.normal_out
        self.t_s = float(t_s)

    def update(self, p_tip: np.ndarray) -> None:
        d = self.surface.depth(self.t_s, p_tip)
        self.depth_m = d
        if d <= 0.0:
            self.anchor = None
            return
        if self.anchor is None:
            self.anchor = p_tip + d * self.geo.normal_out
            return
        r = p_tip - self.anchor
        n = math.sqrt(float(r @ r))
        lim = 2.0 * self.cfg.tear_distance_m
        if n > lim:
            self.anchor = p_tip - r * (lim / n)


@dataclass(frozen=True)
class CameraPose:
    """Left camera of the endoscope in the world: centre and ``R_world_cam`` (columns = camera axes)."""

    center_world: np.ndarray
    R_world_cam: np.ndarray

    @classmethod
    def facing(cls, surface: BreathingSurface, working_distance_m: float) -> CameraPose:
        """Looking along the inward normal at the surface centre; image x = -lateral, image y = -vertical."""
        z_c = -surface.normal_out
        y_c = -surface.e_vertical
        x_c = np.cross(y_c, z_c)
        return cls(surface.center + working_distance_m * surface.normal_out, np.column_stack([x_c, y_c, z_c]))

    def to_camera(self, p_world) -> np.ndarray:
        return (np.asarray(p_world, dtype=np.float64) - self.center_world) @ self.R_world_cam

    def to_world(self, p_cam) -> np.ndarray:
        return np.asarray(p_cam, dtype=np.float64) @ self.R_world_cam.T + self.center_world


class BreathingSiliconeScene(StereoScene):
    """:class:`BreathingSurface` as a rendered scene: camera frame height field ``Z = Z0 - h(t, -X, -Y)``.

    Matches :meth:`CameraPose.facing` (``lateral = -X``, ``vertical = -Y``, outward = ``-Z``).
    """

    def __init__(
        self, camera: StereoCamera, texture, texel_m: float, surface: BreathingSurface, working_distance_m: float
    ):
        super().__init__(camera, texture, texel_m, "breathing_silicone")
        self.surface = surface
        self.z0 = float(working_distance_m)

    def surface_depth(self, x_m, y_m, t_s: float = 0.0):
        return self.z0 - self.surface.height(t_s, -np.asarray(x_m), -np.asarray(y_m))

    def _intersect(self, ox: float, t_s: float):
        a = float(self.surface.amplitude(t_s))
        s2 = self.surface.bump_sigma_m**2
        z = np.full(self._rx.shape, self.z0)
        if a == 0.0:
            return z, np.ones(z.shape, dtype=bool)
        for _ in range(6):  # Newton on z - Z0 + A exp(-(x^2 + y^2) / 2 s^2) = 0 along the ray
            x = ox + z * self._rx
            y = z * self._ry
            e = np.exp(-(x * x + y * y) / (2 * s2))
            g = z - self.z0 + a * e
            dg = 1.0 - a * e * (x * self._rx + y * self._ry) / s2
            z = z - g / dg
        return z, np.isfinite(z) & (z > 0)


# ------------------------------------------------------------------------------------------ the endoscope's shutter
@dataclass(frozen=True)
class RodView(Record):
    """The rod as the camera would see it: the true tip (the solve's, and as ``point_at(L)`` gives it), the
    tangent there (m, world; unit) and whether the rod has been solved yet."""

    solved: bool
    p_tip_true_world: np.ndarray
    p_tip_end_true_world: np.ndarray
    tip_direction_true_world: np.ndarray


@dataclass(frozen=True)
class EndoscopeView(Record):
    """The scene at a frame's capture instant ``t_capture_s`` (s): the rod's true tip and tangent (m, world),
    ``visible`` False before the rod's first solve (no frame is taken)."""

    t_capture_s: float
    visible: bool
    p_tip_true_world: np.ndarray
    p_tip_end_true_world: np.ndarray
    tip_direction_true_world: np.ndarray


class EndoscopeCapture(LeafSystem):
    """The endoscope's shutter: at each frame instant (``rate_hz``, 30 Hz) it samples the rod as it stands
    (the last solve; placed before the rod's block, it sees the shape of the previous tracker tick).

    Stateless. NaN: a non-finite rod pose propagates (the tracker downstream rejects or raises on it).
    """

    Inputs = RodView
    Outputs = EndoscopeView

    def __init__(self, rate_hz: float = 30.0):
        self.rate_hz = check_rate(rate_hz)

    def reset(self) -> None:
        pass

    def initial_output(self) -> EndoscopeView:
        return EndoscopeView(-math.inf, False, NAN3, NAN3, NAN3)

    def step(self, t: float, inputs: RodView) -> EndoscopeView:
        return EndoscopeView(
            float(t),
            bool(inputs.solved),
            inputs.p_tip_true_world,
            inputs.p_tip_end_true_world,
            inputs.tip_direction_true_world,
        )


# ------------------------------------------------------------------------------------------ tracking


@dataclass
class TrackedSurfaceSequence:
    """The tracker's output per 30 Hz frame and the means to evaluate the tracked surface in the world.

    Attributes
    ----------
    t_s : ndarray (K,)
        Frame times.
    control_points : ndarray (K, n, m)
        Tracker control points (disparity, px).
    confidence, lost : ndarray (K,)
    roi : (x, y, w, h)
    camera : StereoCamera
    pose : CameraPose
    disparity_rmse_px : float
        RMS disparity error of the tracked ROI over the frames that were not lost (against the renderer's truth).
    frames_left, frames_right : ndarray (K, H, W) uint8, optional
        The rendered frames exactly as the tracker saw them (camera noise, quantisation, dropouts applied):
        the backgrounds of :class:`trocar.sim.image_guided.vision.RenderedToolTracker` (2 x K x H x W bytes,
        23 MB for 20 s at 160 x 120). They do not enter any tracking result.
    dropouts : tuple of (t0, t1)
        The texture-less intervals of the sequence.
    """

    t_s: np.ndarray
    control_points: np.ndarray
    confidence: np.ndarray
    lost: np.ndarray
    roi: tuple
    camera: StereoCamera
    pose: CameraPose
    degree: int
    disparity_rmse_px: float
    frames_left: np.ndarray | None = field(default=None, repr=False)
    frames_right: np.ndarray | None = field(default=None, repr=False)
    dropouts: tuple = ()

    def frame_index(self, t_s: float) -> int:
        """The latest frame at or before ``t_s`` (-1 before the first)."""
        return int(np.searchsorted(self.t_s, t_s + 1e-9, side="right") - 1)

    def points_near(self, k: int, p_world, half_width_m: float = 0.005, count: int = 5) -> np.ndarray:
        """Tracked surface points (world, m), a ``count x count`` grid of pixels around ``p_world``'s image.

        Pixels are spaced to span ``+-half_width_m`` at the working distance and clipped to the ROI; the
        returned array is (N, 3) (N may be smaller after clipping duplicates).
        """
        cam, (x0, y0, w, h) = self.camera, self.roi
        pc = self.pose.to_camera(p_world)
        zc = max(float(pc[2]), 1e-3)
        u0, v0 = cam.pixels(np.array([pc[0], pc[1], zc]))
        du = cam.f_px * half_width_m / zc
        off = np.linspace(-du, du, count)
        us = np.unique(np.clip(u0 + off, x0, x0 + w - 1))
        vs = np.unique(np.clip(v0 + off, y0, y0 + h - 1))
        P = self.control_points[k]
        n, m = P.shape
        Bu = bspline_basis(us - x0, max(w - 1, 1), m, self.degree)
        Bv = bspline_basis(vs - y0, max(h - 1, 1), n, self.degree)
        d = Bv @ P @ Bu.T
        V, U = np.meshgrid(vs, us, indexing="ij")
        pts = cam.points_from_disparity(d, U, V).reshape(-1, 3)
        return self.pose.to_world(pts)


def tracking_roi(camera: StereoCamera, working_distance_m: float, half_span_m: float = 0.026) -> tuple:
    """The surface tracker's region of interest: a square covering ``+-half_span_m`` around the image centre at
    ``working_distance_m``, kept inside the image's matchable part.

    Hager et al., section IV-B: the disparity map is defined on a given region of pixel locations in the left
    image; this is the region the image-guided bench tracks, and ``trocar live --wall tracked`` with it.

    Parameters
    ----------
    camera : StereoCamera
        The rectified pair (``f_px``, ``cx_px``, ``cy_px``, ``baseline_m``, ``width``, ``height``).
    working_distance_m : float
        The nominal distance to the surface (m).
    half_span_m : float
        Half the side of the square at that distance (m; 26 mm).

    Returns
    -------
    tuple of int
        ``(x0, y0, w, h)`` in pixels of the left image: ``x0`` at least the nominal disparity plus 6 px from the
        left edge (the right image's match must exist), 2 px margins elsewhere.
    """
    half = int(math.ceil(camera.f_px * half_span_m / working_distance_m))
    d = int(math.ceil(camera.f_px * camera.baseline_m / working_distance_m)) + 6
    x0 = max(int(round(camera.cx_px)) - half, d)
    y0 = max(int(round(camera.cy_px)) - half, 2)
    w = min(2 * half, camera.width - 2 - x0)
    h = min(2 * half, camera.height - 2 - y0)
    return (x0, y0, w, h)


@functools.lru_cache(maxsize=8)
def _cached_sequence(
    kind, duration_s, seed, dropouts, width, working_distance_m, noise_sigma, respiration_amp_m, heart_amp_m, fps
):
    cfg = BenchConfig()
    geo = BenchGeometry.from_config(cfg)
    surf = BreathingSurface.for_bench(geo, kind, respiration_amp_m=respiration_amp_m, heart_amp_m=heart_amp_m)
    return _track(surf, duration_s, np.random.default_rng(seed), dropouts, width, working_distance_m, noise_sigma, fps)


def _track(surf, duration_s, rng, dropouts, width, working_distance_m, noise_sigma, fps):
    cam = default_stereo_camera(width, int(round(width * 3 / 4)))
    pose = CameraPose.facing(surf, working_distance_m)
    texel = working_distance_m / cam.f_px / 1.3
    span = 2.6 * working_distance_m * max(cam.width, cam.height) / cam.f_px
    tex_rng, noise_rng = rng.spawn(2)
    scene = BreathingSiliconeScene(
        cam, random_texture(tex_rng, (int(span / texel) + 16,) * 2), texel, surf, working_distance_m
    )
    roi = tracking_roi(cam, working_distance_m)
    d_nom = -cam.f_px * cam.baseline_m / working_distance_m
    tracker = SurfaceTracker(roi, knots=(6, 6), disparity_range=(d_nom - 8.0, d_nom + 8.0), levels=2)
    K = int(math.floor(duration_s * fps)) + 1
    ts = np.arange(K) / fps
    cps, conf, lost = [], np.zeros(K), np.zeros(K, dtype=bool)
    frames_l = np.empty((K, cam.height, cam.width), dtype=np.uint8)
    frames_r = np.empty_like(frames_l)
    se, cnt = 0.0, 0
    x0, y0, w, h = roi
    for k, t in enumerate(ts):
        fr = scene.render(float(t), noise_rng, noise_sigma=noise_sigma, quantize=True)
        left, right = fr.left, fr.right
        if any(a <= t < b for a, b in dropouts):  # smoke / washout: a texture-less frame
            left = np.full_like(left, 128)
            right = np.full_like(right, 128)
        frames_l[k], frames_r[k] = left, right
        d = tracker.update(left, right)
        cps.append(tracker.control_points)
        conf[k], lost[k] = tracker.confidence_, tracker.lost_
        if not tracker.lost_:
            err = d - fr.disparity[y0 : y0 + h, x0 : x0 + w]
            se += float(np.nanmean(err**2))
            cnt += 1
    return TrackedSurfaceSequence(
        ts,
        np.array(cps),
        conf,
        lost,
        roi,
        cam,
        pose,
        3,
        math.sqrt(se / cnt) if cnt else math.nan,
        frames_l,
        frames_r,
        tuple(dropouts),
    )


def track_surface_sequence(
    kind: str,
    duration_s: float,
    seed: int,
    *,
    dropouts: tuple = (),
    width: int = 160,
    working_distance_m: float = 0.10,
    noise_sigma: float = 2.0,
    respiration_amp_m: float = 2e-3,
    heart_amp_m: float = 0.5e-3,
    fps: float = 30.0,
) -> TrackedSurfaceSequence:
    """Render the bench's silicone at ``fps`` and track it; cached per process on all arguments.

    Parameters
    ----------
    kind : {"static", "breathing"}
    duration_s : float
    seed : int
        Texture and camera noise (the sequence is a deterministic function of its arguments).
    dropouts : tuple of (t_start_s, t_end_s)
        Intervals of texture-less frames (smoke, washout): the tracker loses the surface.
    width : int
        Image width (px); height = 3/4 of it.
    """
    if kind not in SURFACE_KINDS:
        raise ValidationError(f"Expected kind in {SURFACE_KINDS}, got {kind!r}")
    check_positive(duration_s, "duration_s")
    drops = tuple((float(a), float(b)) for a, b in dropouts)
    return _cached_sequence(
        kind,
        float(duration_s),
        int(seed),
        drops,
        int(width),
        float(working_distance_m),
        float(noise_sigma),
        float(respiration_amp_m),
        float(heart_amp_m),
        float(fps),
    )


@dataclass(frozen=True)
class SurfaceFramesInputs(Record):
    """Where the tracked points are wanted: the subject's command (m, world)."""

    p_master_world: np.ndarray


class SurfaceFramesSystem(LeafSystem):
    """The surface tracker's frames as they become usable: at ``t``, the latest frame captured at or before
    ``t - latency_s`` (the tracking time); when it is newer than the last one given, its tracked points
    within ``+-half_width_m`` of the command (:meth:`TrackedSurfaceSequence.points_near`) as a
    :class:`~trocar.control.SurfacePatch` stamped with its capture time, with the tracker's confidence and
    lost flag; else the last patch, held. Before the first usable frame: an empty patch at ``-inf``.

    ``reset()`` forgets the last frame given. NaN: a non-finite command is refused (``ValidationError``
    naming ``p_master_world``).
    """

    Inputs = SurfaceFramesInputs
    Outputs = SurfacePatch
    on_nan = "raise"

    def __init__(
        self,
        sequence: TrackedSurfaceSequence,
        *,
        latency_s: float,
        half_width_m: float = 0.005,
        rate_hz: float | None = 144.0,
    ):
        self.seq = sequence
        self.latency_s = check_positive(latency_s, "latency_s", allow_zero=True)
        self.half_width_m = check_positive(half_width_m, "half_width_m")
        self.rate_hz = check_rate(rate_hz)
        self.reset()

    def reset(self) -> None:
        self._last_frame = -1
        self._last = self.initial_output()

    def initial_output(self):
        empty = np.zeros((0, 3))
        empty.flags.writeable = False
        return SurfacePatch(-math.inf, empty, 0.0, True)

    def step(self, t: float, inputs: SurfaceFramesInputs):
        check_finite(inputs, "p_master_world")
        seq = self.seq
        k = seq.frame_index(t - self.latency_s)
        if k > self._last_frame:
            self._last_frame = k
            pts = seq.points_near(k, inputs.p_master_world, self.half_width_m)
            self._last = SurfacePatch(float(seq.t_s[k]), pts, float(seq.confidence[k]), bool(seq.lost[k]))
        return self._last
