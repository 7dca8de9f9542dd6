"""Synthetic stereo sequences of a surgical tool over tissue, with exact ground truth (Hager et al. IV-C, V-A).

Two sequences, as in the paper:

- :func:`retina_tool_sequence`: the eye-surgery case (IV-C.1) -- a mono-coloured cylinder
  (1 mm radius, green: an assumption, the paper does not give the colour) over the retina
  phantom (the :func:`~trocar.sim.render.stereo_scenes.spherical_cap_scene`, textured with
  ``skimage.data.retina()``, tinted to fundus colours), RGB frames.
- :func:`tissue_tool_sequence`: the da Vinci case (IV-C.2) -- a grey metallic tool (2.5 mm
  radius) with a dark wrist ring and two jaws whose gap depends on the roll angle, a Phong
  specular stripe (and specular *dropouts*, when the highlight spreads over most of the tool:
  the failure of Fig. 13), over the deforming tissue texture of :mod:`trocar.sim.render.stereo_scenes`, grey frames.

Both use the :mod:`trocar.sim.render.stereo_scenes` renderer for the background (a fixed phantom texture per kind,
rendered once per process and static during a sequence: an assumption) and the
:class:`~trocar.perception.StereoCamera` (640 x 480, f = 800 px, B = 12 mm).  The tool is rendered per frame by
exact ray casting of its axis (:func:`~trocar.sim.render.tool_render.render_tool`): a pixel's ray is tested against
the tool axis segment (closest approach distance vs the radius, axial coordinate of the closest point in
``[0, L]``), with a one-pixel linear
antialiasing ramp across both edges; shading is Lambertian with the light at the camera
(endoscope), plus a Phong-like highlight for the metal.

Motion: a smooth Lissajous path of the tip (about 8 mm/s) whose phase runs ``fast_factor``
(default 2.5, the paper's "2-3 times faster than the typical tool motion") times faster during
``fast_window_s``; the image-plane angle, elevation and roll vary slowly.  Occlusions: a tissue
flap (a disc of displaced background texture in front of the tool) sweeps across the tip during
``occlusions_s``.  Kinematics at ``kinematics_rate_hz`` report the tip plus a constant offset
(default 5 mm along +y, Fig. 17) plus Gaussian noise, and the axis angles with noise.

Ground truth per frame: the 3-D tip and axis (left camera frame, m), the tip pixel in both
images (exact projection of the centre of the tool's end face), the image axis angles, and
flags for occlusion and specular dropout.  All randomness comes from the ``Generator`` passed in.

The tool model, its ray caster and the templates are defined in :mod:`trocar.sim.render.tool_render`
(:class:`~trocar.sim.render.tool_render.ToolModel`, :data:`~trocar.sim.render.tool_render.RETINA_TOOL`,
:data:`~trocar.sim.render.tool_render.DAVINCI_TOOL`, :func:`~trocar.sim.render.tool_render.render_tool`,
:func:`~trocar.sim.render.tool_render.render_templates`), the axis helpers in :mod:`trocar.perception.tool_pipeline`
(:func:`~trocar.perception.tool_pipeline.axis_from_angles`, :func:`~trocar.perception.tool_pipeline.foreshortening`);
import them from there.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from trocar.errors import ValidationError
from trocar.perception import StereoCamera
from trocar.perception.tool_pipeline import axis_from_angles
from trocar.sim.render.stereo_scenes import default_stereo_camera, deforming_surface_scene, spherical_cap_scene
from trocar.sim.render.tool_render import (
    DAVINCI_TOOL,
    RETINA_TOOL,
    ToolModel,
    render_tool,
)

__all__ = [
    "ToolSequence",
    "retina_tool_sequence",
    "tissue_tool_sequence",
    "save_png",
    "save_gif",
]


@dataclass
class ToolSequence:
    """A rendered-on-demand stereo sequence with exact ground truth (see module docstring).

    Attributes (per video frame ``k``, arrays of length ``n``)
    ----------
    t_s : frame times, s
    p_tip_m : (n, 3) tip in the left camera frame, m
    axis : (n, 3) unit axis (tip -> shaft)
    phi_rad, elevation_rad, roll_rad : the axis angles
    uv_left, uv_right : (n, 2) exact tip pixels
    angle_left, angle_right : (n,) image angle of the axis (tip -> shaft), rad, ``atan2(dv, du)``
    occluded, specular_dropout, fast : (n,) bool flags
    speed_factor : (n,) rate of the path phase (1 typical, ``fast_factor`` in the fast segment)
    t_kin_s, p_kin_m : kinematic stream (times and biased, noisy tip reports)
    angles_kin_rad : (m, 3) kinematic (phi, elevation, roll) with noise
    """

    name: str
    camera: StereoCamera
    model: ToolModel
    colour: bool
    t_s: np.ndarray
    p_tip_m: np.ndarray
    axis: np.ndarray
    phi_rad: np.ndarray
    elevation_rad: np.ndarray
    roll_rad: np.ndarray
    uv_left: np.ndarray
    uv_right: np.ndarray
    angle_left: np.ndarray
    angle_right: np.ndarray
    occluded: np.ndarray
    specular_dropout: np.ndarray
    fast: np.ndarray
    speed_factor: np.ndarray
    t_kin_s: np.ndarray
    p_kin_m: np.ndarray
    angles_kin_rad: np.ndarray
    offset_m: np.ndarray
    noise_sigma: float
    background_left: np.ndarray = field(repr=False)
    background_right: np.ndarray = field(repr=False)
    _occluder: list = field(default_factory=list, repr=False)
    _noise_seeds: np.ndarray = field(default=None, repr=False)

    def __len__(self) -> int:
        return len(self.t_s)

    def frame(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The rectified pair of frame ``k`` as uint8 ((H, W, 3) RGB or (H, W) grey)."""
        if not 0 <= k < len(self):
            raise ValidationError(f"Expected a frame index in [0, {len(self) - 1}], got {k}")
        spread = 6.0 if self.specular_dropout[k] else 1.0
        imgs = []
        rng = np.random.default_rng(self._noise_seeds[k])
        for right, bg in ((False, self.background_left), (True, self.background_right)):
            img, _ = render_tool(
                self.camera,
                bg,
                self.p_tip_m[k],
                self.axis[k],
                self.roll_rad[k],
                self.model,
                right=right,
                specular_spread=spread,
            )
            occ = self._occluder[k]
            if occ is not None:
                img = _draw_occluder(self.camera, img, bg, occ, right)
            img = img.astype(np.float32)
            if self.noise_sigma > 0:
                img += np.float32(self.noise_sigma) * rng.standard_normal(img.shape, dtype=np.float32)
            np.rint(img, out=img)
            np.clip(img, 0, 255, out=img)
            imgs.append(img.astype(np.uint8))
        return imgs[0], imgs[1]

    def tool_masks(self, k: int, threshold: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
        """Exact tool masks (coverage > ``threshold``) of frame ``k``: the first-frame selection."""
        masks = []
        for right, bg in ((False, self.background_left), (True, self.background_right)):
            _, cov = render_tool(
                self.camera,
                bg[..., 0] if bg.ndim == 3 else bg,
                self.p_tip_m[k],
                self.axis[k],
                self.roll_rad[k],
                self.model,
                right=right,
            )
            masks.append(cov > threshold)
        return masks[0], masks[1]

    def kinematics_at(self, t_s: float) -> np.ndarray:
        """Kinematic report nearest before ``t_s`` (zero-order hold), m."""
        i = int(np.searchsorted(self.t_kin_s, t_s, side="right")) - 1
        return self.p_kin_m[max(i, 0)]


def _draw_occluder(camera, img, bg, occ, right):
    """A tissue flap: a disc (3-D centre, radius) filled with background texture shifted by 60 px."""
    centre, radius_m = occ
    z = centre[2]
    uc, vc = camera.pixels(centre, right)
    rp = radius_m * camera.f_px / z
    H, W = img.shape[:2]
    u0, u1 = int(max(0, uc - rp - 2)), int(min(W, uc + rp + 3))
    v0, v1 = int(max(0, vc - rp - 2)), int(min(H, vc + rp + 3))
    if u1 <= u0 or v1 <= v0:
        return img
    vv, uu = np.mgrid[v0:v1, u0:u1].astype(np.float64)
    cov = np.clip(rp - np.hypot(uu - uc, vv - vc) + 0.5, 0.0, 1.0)
    src = np.roll(bg, 60, axis=1)[v0:v1, u0:u1] * 0.9
    out = img.copy()
    if img.ndim == 3:
        cov = cov[..., None]
    out[v0:v1, u0:u1] = img[v0:v1, u0:u1] * (1 - cov) + src * cov
    return out


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _phase(t, fast_factor, fast_window):
    """Path phase tau(t) = integral of a speed factor: 1, ramping to ``fast_factor`` in the window."""
    t0, t1 = fast_window
    ramp = 0.3
    tt = np.linspace(0.0, float(np.max(t)) + 1e-9, 4001)
    k = 1.0 + (fast_factor - 1.0) * _smoothstep((tt - t0) / ramp) * (1 - _smoothstep((tt - (t1 - ramp)) / ramp))
    tau = np.concatenate([[0.0], np.cumsum(0.5 * (k[1:] + k[:-1]) * np.diff(tt))])
    return np.interp(t, tt, tau), np.interp(t, tt, k)


@functools.lru_cache(maxsize=4)
def _background(kind: str, width: int, height: int, seed: int):
    cam = default_stereo_camera(width, height)
    if kind == "retina":
        fr = spherical_cap_scene(cam).render(0.0)
        l, r = fr.left, fr.right
        tint = np.array([1.0, 0.55, 0.28])  # fundus colours (assumption)
        return (
            cam,
            np.clip(l[..., None] * tint * 1.35 + np.array([10.0, 4.0, 2.0]), 0, 255),
            np.clip(r[..., None] * tint * 1.35 + np.array([10.0, 4.0, 2.0]), 0, 255),
        )
    fr = deforming_surface_scene(np.random.default_rng(seed), cam).render(0.0)
    return cam, fr.left * 0.85 + 10.0, fr.right * 0.85 + 10.0


def _build(
    name,
    kind,
    rng,
    model,
    colour,
    *,
    duration_s,
    fps,
    kinematics_rate_hz,
    offset_m,
    kinematics_noise_m,
    angle_noise_rad,
    fast_factor,
    fast_window_s,
    occlusions_s,
    specular_s,
    depth_m,
    amplitude_m,
    phi0,
    noise_sigma,
    width=640,
    height=480,
):
    """The sequence of one kind: the tool's path and its image-plane truth at the video rate, the occlusion and
    specular-dropout flags, the biased noisy kinematic stream, and one noise seed per frame (drawn from ``rng``
    in this order: path phases, kinematic tip noise, angle noise, frame seeds)."""
    _check_build_args(rng, duration_s, fps, kinematics_rate_hz, fast_factor)
    # The background is a fixed phantom (like the paper's printed retina): the same texture for
    # every sequence of a kind, rendered once per process; trials differ in motion and noise.
    cam, bgl, bgr = _background(kind, width, height, 0)
    n = int(round(duration_s * fps))
    t = np.arange(n) / fps
    m = int(round(duration_s * kinematics_rate_hz))
    t_kin = np.arange(m) / kinematics_rate_hz
    path = functools.partial(
        _tool_path,
        ph=rng.uniform(0, 2 * np.pi, 3),
        amplitude_m=amplitude_m,
        depth_m=depth_m,
        phi0=phi0,
        fast_factor=fast_factor,
        fast_window_s=fast_window_s,
    )
    p, phi, elev, roll, _ = path(t)
    _, k_speed = _phase(t, fast_factor, fast_window_s)
    axis = np.stack([axis_from_angles(a_, e_) for a_, e_ in zip(phi, elev)])
    uvl, uvr, angle_left, angle_right = _image_truth(cam, p, axis)
    occluded, occ = _occlusions(t, p, axis, occlusions_s, kind, model)
    pk, phik, elk, rok, _ = path(t_kin)
    p_kin = pk + np.asarray(offset_m) + rng.normal(0.0, kinematics_noise_m, pk.shape)
    ang_kin = np.stack([phik, elk, rok], -1) + rng.normal(0.0, angle_noise_rad, (m, 3))
    return ToolSequence(
        name=name,
        camera=cam,
        model=model,
        colour=colour,
        t_s=t,
        p_tip_m=p,
        axis=axis,
        phi_rad=phi,
        elevation_rad=elev,
        roll_rad=roll,
        uv_left=uvl,
        uv_right=uvr,
        angle_left=angle_left,
        angle_right=angle_right,
        occluded=occluded,
        specular_dropout=_specular_flags(t, model, specular_s),
        fast=k_speed > 1.5,
        speed_factor=k_speed,
        t_kin_s=t_kin,
        p_kin_m=p_kin,
        angles_kin_rad=ang_kin,
        offset_m=np.asarray(offset_m, dtype=np.float64),
        noise_sigma=noise_sigma,
        background_left=bgl,
        background_right=bgr,
        _occluder=occ,
        _noise_seeds=rng.integers(0, 2**63, n),
    )


def _check_build_args(rng, duration_s, fps, kinematics_rate_hz, fast_factor) -> None:
    """Refuse a non-Generator ``rng``, non-positive durations or rates, and a fast factor outside [1, 5]."""
    if not isinstance(rng, np.random.Generator):
        raise ValidationError(f"Expected rng to be a numpy.random.Generator, got {type(rng).__name__}")
    if duration_s <= 0 or fps <= 0 or kinematics_rate_hz <= 0:
        raise ValidationError(
            f"Expected positive duration_s, fps and kinematics_rate_hz, got {duration_s}, {fps}, {kinematics_rate_hz}"
        )
    if not 1.0 <= fast_factor <= 5.0:
        raise ValidationError(f"Expected fast_factor in [1, 5], got {fast_factor}")


def _tool_path(tt, *, ph, amplitude_m, depth_m, phi0, fast_factor, fast_window_s):
    """The tool's Lissajous path at times ``tt``: ``(p_tip_m (n, 3), phi, elevation, roll, tau)``, the tip in
    the left camera frame and the axis angles (rad) as functions of the path phase ``tau`` (:func:`_phase`);
    ``ph`` the three random phases."""
    ax, ay, az = amplitude_m
    tau, _ = _phase(tt, fast_factor, fast_window_s)
    p = np.stack(
        [
            ax * np.sin(2 * np.pi * 0.11 * tau + ph[0]),
            ay * np.sin(2 * np.pi * 0.17 * tau + ph[1]),
            depth_m + az * np.sin(2 * np.pi * 0.07 * tau + ph[2]),
        ],
        -1,
    )
    phi = phi0 + np.radians(12.0) * np.sin(2 * np.pi * 0.05 * tau + ph[1])
    elev = np.radians(30.0) + np.radians(10.0) * np.sin(2 * np.pi * 0.06 * tau + ph[2])
    roll = np.radians(45.0) + np.radians(45.0) * np.sin(2 * np.pi * 0.08 * tau + ph[0])
    return p, phi, elev, roll, tau


def _image_truth(cam, p, axis):
    """Exact tip pixels and image axis angles (tip -> shaft, ``atan2(dv, du)``) in both cameras:
    ``(uv_left, uv_right, angle_left, angle_right)``."""
    uvl = cam.pixels(p, False)
    uvr = cam.pixels(p, True)
    shaft = p + 0.01 * axis
    dl = cam.pixels(shaft, False) - uvl
    dr = cam.pixels(shaft, True) - uvr
    return uvl, uvr, np.arctan2(dl[:, 1], dl[:, 0]), np.arctan2(dr[:, 1], dr[:, 0])


def _occlusions(t, p, axis, occlusions_s, kind, model):
    """The tissue flap per frame during ``occlusions_s``: ``(occluded (n,) bool, occluder per frame)``, the
    occluder a ``(centre, radius_m)`` disc or None. The flap sweeps across the tip, 3 mm in front of it,
    perpendicular to the axis; a frame is occluded while the flap covers the tip."""
    n = len(t)
    occluded = np.zeros(n, bool)
    occ = [None] * n
    for o0, o1 in occlusions_s:
        idx = np.nonzero((t >= o0) & (t < o1))[0]
        for i in idx:
            frac = (t[i] - o0) / max(o1 - o0, 1e-9)
            # the flap sweeps across the tip, 3 mm in front of it, perpendicular to the axis
            perp = np.array([-axis[i][1], axis[i][0], 0.0])
            perp /= np.linalg.norm(perp) + 1e-12
            c = p[i] + (frac - 0.5) * 0.012 * perp + np.array([0.0, 0.0, -3e-3])
            occ[i] = (c, 2.2e-3 if kind == "retina" else 4e-3)
            occluded[i] = abs(frac - 0.5) * 12e-3 < (2.2e-3 if kind == "retina" else 4e-3) + model.radius_m
    return occluded, occ


def _specular_flags(t, model, specular_s):
    """Frames inside ``specular_s`` (specular dropouts; a matte tool has none)."""
    spec = np.zeros(len(t), bool)
    if model.specular > 0:
        for s0, s1 in specular_s:
            spec |= (t >= s0) & (t < s1)
    return spec


def retina_tool_sequence(
    rng: np.random.Generator,
    *,
    duration_s: float = 10.0,
    fps: float = 30.0,
    kinematics_rate_hz: float = 100.0,
    offset_m=(0.0, 5e-3, 0.0),
    kinematics_noise_m: float = 2e-4,
    fast_factor: float = 2.5,
    fast_window_s=(4.0, 6.0),
    occlusions_s=((7.0, 7.6),),
    noise_sigma: float = 2.0,
) -> ToolSequence:
    """Green cylinder over the retina phantom (RGB); tip 85-95 mm from the cameras."""
    return _build(
        "retina",
        "retina",
        rng,
        RETINA_TOOL,
        True,
        duration_s=duration_s,
        fps=fps,
        kinematics_rate_hz=kinematics_rate_hz,
        offset_m=offset_m,
        kinematics_noise_m=kinematics_noise_m,
        angle_noise_rad=np.radians(1.0),
        fast_factor=fast_factor,
        fast_window_s=fast_window_s,
        occlusions_s=occlusions_s,
        specular_s=(),
        depth_m=0.09,
        amplitude_m=(8e-3, 6e-3, 3e-3),
        phi0=np.radians(-100.0),
        noise_sigma=noise_sigma,
    )


def tissue_tool_sequence(
    rng: np.random.Generator,
    *,
    duration_s: float = 10.0,
    fps: float = 30.0,
    kinematics_rate_hz: float = 100.0,
    offset_m=(0.0, 5e-3, 0.0),
    kinematics_noise_m: float = 2e-4,
    fast_factor: float = 2.5,
    fast_window_s=(4.0, 6.0),
    occlusions_s=((7.0, 7.6),),
    specular_s=((2.0, 2.5), (8.5, 9.0)),
    noise_sigma: float = 2.0,
) -> ToolSequence:
    """Grey metallic tool with jaws, wrist ring and highlights over tissue (grey); tip ~95 mm away."""
    return _build(
        "tissue",
        "tissue",
        rng,
        DAVINCI_TOOL,
        False,
        duration_s=duration_s,
        fps=fps,
        kinematics_rate_hz=kinematics_rate_hz,
        offset_m=offset_m,
        kinematics_noise_m=kinematics_noise_m,
        angle_noise_rad=np.radians(1.0),
        fast_factor=fast_factor,
        fast_window_s=fast_window_s,
        occlusions_s=occlusions_s,
        specular_s=specular_s,
        depth_m=0.095,
        amplitude_m=(8e-3, 5e-3, 3e-3),
        phi0=np.radians(-80.0),
        noise_sigma=noise_sigma,
    )


# ----------------------------------------------------------------------------- I/O (sim layer)
def save_png(path, image) -> None:
    """Write a uint8 image (grey or RGB) as PNG (Pillow, shipped with matplotlib)."""
    from PIL import Image

    Image.fromarray(np.asarray(image, dtype=np.uint8)).save(str(path))


def save_gif(path, frames, fps: float = 10.0) -> None:
    """Write a list of uint8 frames as an animated GIF."""
    from PIL import Image

    ims = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    if not ims:
        raise ValidationError("Expected at least one frame for the GIF, got none")
    ims[0].save(str(path), save_all=True, append_images=ims[1:], duration=int(1000 / fps), loop=0)
