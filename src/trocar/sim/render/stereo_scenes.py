"""Synthetic rectified stereo scenes with exact ground-truth disparity (numpy ray casting).

A smooth textured surface is seen by a rectified pair (:class:`trocar.perception.StereoCamera`,
right camera at ``+B`` along the left x axis).  Each image is rendered by casting the ray of
every pixel from its own camera centre onto the surface and sampling a band-limited texture
attached to the surface point (cubic spline interpolation of the texture).  The left pixel
``(u, v)`` sees the surface point at depth ``Z`` and the right camera sees the same point at
column ``u + d`` with ``d = -f B / Z`` (paper's convention), so the ground-truth disparity is
exact (no occlusion: the surfaces are smooth and seen frontally).

Scenes (surface parameters are assumptions chosen to resemble the paper's setups at a scale our
320 x 240 camera images well; all lengths in m):

- :func:`slanted_plane_scene`: the eye testbed's slanted plane (random texture).
- :func:`spherical_cap_scene`: the eye phantom, a concave spherical cap textured with a real
  retina image (``skimage.data.retina()``).
- :func:`deforming_surface_scene`: a chest/heart-like surface whose central bulge moves with
  respiration (75 breaths/min, the rat of sec. V-A) plus a heartbeat (pig), random texture.

Randomness (textures, noise) comes only from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from trocar._optional import require
from trocar.errors import ValidationError
from trocar.perception import StereoCamera

__all__ = [
    "StereoFrame",
    "StereoScene",
    "default_stereo_camera",
    "random_texture",
    "retina_texture",
    "slanted_plane_scene",
    "spherical_cap_scene",
    "deforming_surface_scene",
]


def default_stereo_camera(width: int = 320, height: int = 240) -> StereoCamera:
    """Our synthetic pair: f = 1.25 * width px (~53 deg horizontal FOV), B = 12 mm.

    At 0.12 m the disparity is about -40 px for the 320 px image (an endoscope-like
    geometry scaled to keep disparities inside OpenCV's default search).
    """
    f = 1.25 * width
    return StereoCamera(
        f_px=f,
        cx_px=(width - 1) / 2.0,
        cy_px=(height - 1) / 2.0,
        baseline_m=0.012,
        width=int(width),
        height=int(height),
    )


def random_texture(
    rng: np.random.Generator, shape=(512, 512), sigma_texels: float = 1.2, octaves: int = 4
) -> np.ndarray:
    """Band-limited random texture in [0, 1]: Gaussian-filtered white noise summed over octaves."""
    if not isinstance(rng, np.random.Generator):
        raise ValidationError(f"Expected rng to be a numpy.random.Generator, got {type(rng).__name__}")
    tex = np.zeros(shape)
    for k in range(octaves):
        s = sigma_texels * 2.0**k
        layer = ndimage.gaussian_filter(rng.standard_normal(shape), s, mode="wrap")
        tex += layer / (layer.std() + 1e-12) * 0.75**k
    tex -= tex.min()
    return tex / tex.max()


def retina_texture(size: int = 640, sigma_texels: float = 1.0) -> np.ndarray:
    """The central part of ``skimage.data.retina()`` in [0, 1], grey, ``size x size`` texels."""
    data = require("skimage.data", "the retina texture")
    resize = require("skimage.transform", "the retina texture").resize

    img = data.retina().astype(np.float64).mean(axis=2)
    n = img.shape[0]
    c = n // 2
    half = int(0.30 * n)  # inside the fundus circle (no black border)
    crop = img[c - half : c + half, c - half : c + half]
    tex = resize(crop, (size, size), anti_aliasing=True, order=3)
    tex = ndimage.gaussian_filter(tex, sigma_texels)
    # Flatten the slow illumination gradient of the fundus photograph, keep vessels and grain.
    tex = tex - ndimage.gaussian_filter(tex, size / 8.0) * 0.7
    tex -= tex.min()
    return tex / tex.max()


@dataclass
class StereoFrame:
    """A rendered rectified pair with its ground truth.

    Attributes
    ----------
    left, right : ndarray, shape (H, W), float64 grey levels (uint8 if quantised)
    disparity : ndarray, shape (H, W)
        Exact disparity of each left pixel, paper's convention (right column ``u + d``), px.
    depth_m : ndarray, shape (H, W)
        Depth of the surface point seen by each left pixel, m.
    valid : ndarray of bool, shape (H, W)
        Left pixels whose ray hits the surface and whose match lies inside the right image.
    t_s : float
    """

    left: np.ndarray
    right: np.ndarray
    disparity: np.ndarray
    depth_m: np.ndarray
    valid: np.ndarray
    t_s: float


class StereoScene(ABC):
    """A textured surface seen by a rectified pair; subclasses define the ray intersection."""

    def __init__(self, camera: StereoCamera, texture: np.ndarray, texel_m: float, name: str):
        self.camera = camera
        self.texture = np.asarray(texture, dtype=np.float64)
        self._coeffs = ndimage.spline_filter(self.texture, order=3, mode="mirror")
        self.texel_m = float(texel_m)
        self.name = name
        v, u = np.mgrid[0 : camera.height, 0 : camera.width].astype(np.float64)
        self._rx = (u - camera.cx_px) / camera.f_px
        self._ry = (v - camera.cy_px) / camera.f_px

    @abstractmethod
    def _intersect(self, ox: float, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Depth ``Z`` along each pixel's ray (with ``r_z = 1``) from a camera at ``x = ox``, and a hit mask."""

    @abstractmethod
    def surface_depth(self, x_m, y_m, t_s: float = 0.0) -> np.ndarray:
        """Depth of the surface above ``(X, Y)`` (for the height-field scenes), m."""

    def _shade(self, X, Y, hit):
        n0, n1 = self.texture.shape
        rows = Y / self.texel_m + (n0 - 1) / 2.0
        cols = X / self.texel_m + (n1 - 1) / 2.0
        val = ndimage.map_coordinates(
            self._coeffs, [rows.ravel(), cols.ravel()], order=3, mode="mirror", prefilter=False
        ).reshape(X.shape)
        return np.where(hit, 30.0 + 190.0 * val, 0.0)

    def render(
        self,
        t_s: float = 0.0,
        rng: np.random.Generator | None = None,
        *,
        noise_sigma: float = 0.0,
        left_gain: float = 1.0,
        right_gain: float = 1.0,
        right_offset: float = 0.0,
        quantize: bool = False,
    ) -> StereoFrame:
        """Render the pair at time ``t_s``.

        Parameters
        ----------
        rng : Generator, optional
            Needed when ``noise_sigma > 0`` (i.i.d. Gaussian camera noise, grey levels).
        left_gain, right_gain, right_offset : float
            Brightness changes (e.g. ``right_gain=1.2`` for a 20 % brighter right image).
        quantize : bool
            Round and clip to uint8 like a real camera.
        """
        cam = self.camera
        zl, hit_l = self._intersect(0.0, t_s)
        zr, hit_r = self._intersect(cam.baseline_m, t_s)
        left = self._shade(self._rx * zl, self._ry * zl, hit_l)
        right = self._shade(cam.baseline_m + self._rx * zr, self._ry * zr, hit_r)
        left = left * left_gain
        right = right * right_gain + right_offset
        if noise_sigma > 0:
            if not isinstance(rng, np.random.Generator):
                raise ValidationError("Expected rng (numpy.random.Generator) when noise_sigma > 0")
            left = left + rng.normal(0.0, noise_sigma, left.shape)
            right = right + rng.normal(0.0, noise_sigma, right.shape)
        if quantize:
            left = np.clip(np.rint(left), 0, 255).astype(np.uint8)
            right = np.clip(np.rint(right), 0, 255).astype(np.uint8)
        d = cam.disparity_from_depth(np.where(hit_l, zl, np.inf))
        u = np.arange(cam.width)[None, :]
        valid = hit_l & (u + d >= 0) & (u + d <= cam.width - 1)
        return StereoFrame(left, right, np.where(hit_l, d, np.nan), np.where(hit_l, zl, np.nan), valid, float(t_s))


class _PlaneScene(StereoScene):
    def __init__(self, camera, texture, texel_m, point_m, normal):
        super().__init__(camera, texture, texel_m, "slanted_plane")
        self.point = np.asarray(point_m, dtype=np.float64)
        self.normal = np.asarray(normal, dtype=np.float64) / np.linalg.norm(normal)

    def _intersect(self, ox, t_s):
        n = self.normal
        denom = n[0] * self._rx + n[1] * self._ry + n[2]
        z = (n @ self.point - n[0] * ox) / denom
        return z, (denom != 0) & (z > 0)

    def surface_depth(self, x_m, y_m, t_s=0.0):
        n = self.normal
        return (n @ self.point - n[0] * np.asarray(x_m) - n[1] * np.asarray(y_m)) / n[2]


class _CapScene(StereoScene):
    def __init__(self, camera, texture, texel_m, center_m, radius_m):
        super().__init__(camera, texture, texel_m, "spherical_cap")
        self.center = np.asarray(center_m, dtype=np.float64)
        self.radius = float(radius_m)

    def _intersect(self, ox, t_s):
        # |o + t r - c|^2 = rho^2 with r = (rx, ry, 1): far root (the concave back wall).
        oc = np.array([ox, 0.0, 0.0]) - self.center
        a = self._rx**2 + self._ry**2 + 1.0
        bh = oc[0] * self._rx + oc[1] * self._ry + oc[2]
        c = oc @ oc - self.radius**2
        disc = bh**2 - a * c
        hit = disc >= 0
        z = (-bh + np.sqrt(np.where(hit, disc, 0.0))) / a
        hit &= z > self.center[2]
        return z, hit

    def surface_depth(self, x_m, y_m, t_s=0.0):
        dx = np.asarray(x_m) - self.center[0]
        dy = np.asarray(y_m) - self.center[1]
        return self.center[2] + np.sqrt(np.maximum(self.radius**2 - dx**2 - dy**2, 0.0))


class _DeformingScene(StereoScene):
    """Height field ``Z = Z0 + sx X + sy Y - A(t) exp(-(X^2 + Y^2) / (2 s^2))``."""

    def __init__(
        self,
        camera,
        texture,
        texel_m,
        z0_m,
        slope,
        bump_sigma_m,
        respiration_bpm,
        respiration_amp_m,
        heart_bpm,
        heart_amp_m,
    ):
        super().__init__(camera, texture, texel_m, "deforming")
        self.z0 = float(z0_m)
        self.slope = tuple(float(s) for s in slope)
        self.bump_sigma = float(bump_sigma_m)
        self.respiration_bpm = float(respiration_bpm)
        self.respiration_amp = float(respiration_amp_m)
        self.heart_bpm = float(heart_bpm)
        self.heart_amp = float(heart_amp_m)

    def amplitude(self, t_s):
        """Bulge height ``A(t)`` toward the camera, m: respiration plus heartbeat."""
        t = np.asarray(t_s, dtype=np.float64)
        resp = self.respiration_amp * np.sin(2 * np.pi * self.respiration_bpm / 60.0 * t)
        # A heartbeat is not a pure sine: fundamental plus a weaker second harmonic.
        ph = 2 * np.pi * self.heart_bpm / 60.0 * t
        heart = self.heart_amp * (np.sin(ph) + 0.3 * np.sin(2 * ph + 0.5))
        return resp + heart

    def surface_depth(self, x_m, y_m, t_s=0.0):
        x = np.asarray(x_m)
        y = np.asarray(y_m)
        g = np.exp(-(x**2 + y**2) / (2 * self.bump_sigma**2))
        return self.z0 + self.slope[0] * x + self.slope[1] * y - self.amplitude(t_s) * g

    def _intersect(self, ox, t_s):
        a = float(self.amplitude(t_s))
        s2 = self.bump_sigma**2
        z = np.full(self._rx.shape, self.z0)
        for _ in range(8):  # Newton on g(z) = z - h(ox + z rx, z ry)
            x = ox + z * self._rx
            y = z * self._ry
            e = np.exp(-(x**2 + y**2) / (2 * s2))
            h = self.z0 + self.slope[0] * x + self.slope[1] * y - a * e
            hx = self.slope[0] + a * e * x / s2
            hy = self.slope[1] + a * e * y / s2
            z = z - (z - h) / (1.0 - hx * self._rx - hy * self._ry)
        return z, np.isfinite(z) & (z > 0)


def _check_rng(rng):
    if not isinstance(rng, np.random.Generator):
        raise ValidationError(f"Expected rng to be a numpy.random.Generator, got {type(rng).__name__}")


def slanted_plane_scene(
    rng: np.random.Generator,
    camera: StereoCamera | None = None,
    *,
    depth_m: float = 0.12,
    tilt_deg: tuple[float, float] = (25.0, 10.0),
) -> StereoScene:
    """A plane through ``(0, 0, depth_m)`` tilted about y and x by ``tilt_deg``, random texture."""
    _check_rng(rng)
    cam = camera or default_stereo_camera()
    ay, ax = np.radians(tilt_deg)
    normal = np.array([np.sin(ay), -np.sin(ax) * np.cos(ay), np.cos(ax) * np.cos(ay)])
    texel = depth_m / cam.f_px / 1.3
    span = 2.6 * depth_m * max(cam.width, cam.height) / cam.f_px
    n = int(span / texel) + 16
    return _PlaneScene(cam, random_texture(rng, (n, n)), texel, (0.0, 0.0, depth_m), normal)


def spherical_cap_scene(
    camera: StereoCamera | None = None, *, radius_m: float = 0.075, far_depth_m: float = 0.12
) -> StereoScene:
    """The eye phantom: concave cap of a sphere (radius 75 mm: the 15 cm phantom, deepest point at 0.12 m), retina
    texture."""
    cam = camera or default_stereo_camera()
    center = (0.0, 0.0, far_depth_m - radius_m)
    span = 2.2 * far_depth_m * cam.width / cam.f_px
    size = 900
    return _CapScene(cam, retina_texture(size), span / size, center, radius_m)


def deforming_surface_scene(
    rng: np.random.Generator,
    camera: StereoCamera | None = None,
    *,
    depth_m: float = 0.12,
    respiration_bpm: float = 75.0,
    respiration_amp_m: float = 2e-3,
    heart_bpm: float = 120.0,
    heart_amp_m: float = 0.5e-3,
    bump_sigma_m: float = 0.03,
) -> StereoScene:
    """Chest-like surface: a slightly tilted plane whose central bulge breathes and beats.

    Respiration 75 breaths/min (the rat of sec. V-A) with 2 mm amplitude; heartbeat 120
    beats/min (assumption: typical anaesthetised 20 kg pig, the paper's value is not in the
    text) with 0.5 mm amplitude; random ("fur") texture.
    """
    _check_rng(rng)
    cam = camera or default_stereo_camera()
    texel = depth_m / cam.f_px / 1.3
    span = 2.6 * depth_m * max(cam.width, cam.height) / cam.f_px
    n = int(span / texel) + 16
    return _DeformingScene(
        cam,
        random_texture(rng, (n, n)),
        texel,
        depth_m,
        (0.15, -0.1),
        bump_sigma_m,
        respiration_bpm,
        respiration_amp_m,
        heart_bpm,
        heart_amp_m,
    )
