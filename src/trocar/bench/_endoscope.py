"""The simulated bench's endoscope: the rectified stereo pair over the breathing surface (``trocar bench-sim
--surface breathing``), as the image-guided bench renders it (:mod:`trocar.sim.image_guided.scene`).

:class:`EndoscopeSystem` (a diagram block at 30 Hz) and its output record :class:`StereoFrameSample`; the motion's
period (:func:`motion_period_s`), over which the noise-free pairs are rendered once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from trocar.errors import ValidationError
from trocar.geometry import check_positive
from trocar.system import LeafSystem, Record


@dataclass(frozen=True)
class StereoFrameSample(Record):
    """One rendered endoscope pair (uint8 grey, rows x columns) and its capture time (s)."""

    left_image: np.ndarray
    right_image: np.ndarray
    t_capture_s: float
    frame: int


def motion_period_s(surface, limit_s: float = 60.0) -> float:
    """The period (s) of the breathing model's motion: the least common multiple of the respiration and the
    heartbeat periods (0.8 s and 0.5 s: 4 s), found on a 1 ms grid up to ``limit_s``."""
    periods = [60.0 / surface.respiration_bpm, 60.0 / surface.heart_bpm]
    k = 1
    while k * periods[0] <= limit_s + 1e-9:
        T = k * periods[0]
        if abs(T / periods[1] - round(T / periods[1])) < 1e-6:
            return T
        k += 1
    raise ValidationError(
        f"Expected the breathing model's respiration and heart periods {periods} to repeat within {limit_s:g} s"
    )


class EndoscopeSystem(LeafSystem):
    """The endoscope's stereo pair over the breathing surface at ``rate_hz`` (30 Hz).

    The surface's motion does not depend on the robot (the rod is not rendered into these frames, as in the
    image-guided bench: :mod:`trocar.sim.image_guided.scene`), and it repeats with the model's period (4 s),
    so the noise-free pairs of one period are rendered once, when the bench is built (a 160 x 120 pair takes
    about 7 ms, longer than a tracker period); each step then adds fresh camera noise (``noise_sigma`` grey
    levels, from ``rng``) and quantises to uint8, about 1 ms.

    Camera (as the image-guided bench, ``docs/image-guided.md``): ``default_stereo_camera(160, 120)``
    (f = 200 px, B = 12 mm) 100 mm in front of the surface centre, looking along its inward normal.
    """

    Outputs = StereoFrameSample

    on_nan = "none"

    def __init__(
        self,
        surface,
        rng: np.random.Generator,
        *,
        rate_hz: float = 30.0,
        width: int = 160,
        working_distance_m: float = 0.10,
        noise_sigma: float = 2.0,
    ):
        from trocar.sim.image_guided.scene import BreathingSiliconeScene, CameraPose
        from trocar.sim.render.stereo_scenes import default_stereo_camera, random_texture

        self.rate_hz = check_positive(rate_hz, "rate_hz")
        self.noise_sigma = check_positive(noise_sigma, "noise_sigma", allow_zero=True)
        self.camera = default_stereo_camera(width, int(round(width * 3 / 4)))
        self.working_distance_m = float(working_distance_m)
        self.pose = CameraPose.facing(surface, self.working_distance_m)
        cam = self.camera
        texel = self.working_distance_m / cam.f_px / 1.3  # the image-guided bench's texture scale
        span = 2.6 * self.working_distance_m * max(cam.width, cam.height) / cam.f_px
        tex_rng, self.rng = rng.spawn(2)
        scene = BreathingSiliconeScene(
            cam, random_texture(tex_rng, (int(span / texel) + 16,) * 2), texel, surface, self.working_distance_m
        )
        period = motion_period_s(surface) if surface.moving else 1.0 / self.rate_hz
        n = int(round(period * self.rate_hz))
        if abs(n - period * self.rate_hz) > 1e-6:
            raise ValidationError(
                f"Expected the motion period {period:g} s to hold a whole number of frames at {self.rate_hz:g} Hz"
            )
        base = [scene.render(k / self.rate_hz) for k in range(n)]
        self.left = np.stack([f.left for f in base]).astype(np.float32)
        self.right = np.stack([f.right for f in base]).astype(np.float32)
        self._rng_state = self.rng.bit_generator.state
        self.k = 0

    def calibration(self) -> dict[str, Any]:
        """The pair's calibration and pose (mm, tracker = world frame), sent to every client at connect."""
        c = self.camera
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.pose.R_world_cam, 1e3 * self.pose.center_world
        return {
            "f_px": c.f_px,
            "cx_px": c.cx_px,
            "cy_px": c.cy_px,
            "cx_right_px": c.cx_right_px,
            "baseline_mm": 1e3 * c.baseline_m,
            "width": c.width,
            "height": c.height,
            "working_distance_mm": 1e3 * self.working_distance_m,
            "T_tracker_left_camera_mm": T.round(9).tolist(),
            "rate_hz": self.rate_hz,
            "rectified": True,
            "convention": "right camera at +baseline along the left camera's x; disparity = right column - left column",
        }

    def image_to_tracker_mm(self) -> np.ndarray:
        """IMAGE ``ijk_to_world`` (mm): pixel (i, j) on the plane at the working distance in front of the left
        camera."""
        c, Z = self.camera, 1e3 * self.working_distance_m
        s = Z / c.f_px
        K = np.array(
            [[s, 0.0, 0.0, -c.cx_px * s], [0.0, s, 0.0, -c.cy_px * s], [0.0, 0.0, 1.0, Z], [0.0, 0.0, 0.0, 1.0]]
        )
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.pose.R_world_cam, 1e3 * self.pose.center_world
        return T @ K

    def initial_output(self) -> StereoFrameSample:
        z = np.zeros((self.camera.height, self.camera.width), dtype=np.uint8)
        return StereoFrameSample(z, z, -math.inf, -1)

    def reset(self) -> None:
        self.rng.bit_generator.state = self._rng_state
        self.k = 0

    def step(self, t: float, inputs) -> StereoFrameSample:
        k = int(math.floor(t * self.rate_hz + 1e-6))  # the frame of this instant (a skipped instant is a dropped frame)
        i = k % len(self.left)
        left, right = self.left[i], self.right[i]
        if self.noise_sigma > 0:
            left = left + self.rng.normal(0.0, self.noise_sigma, left.shape).astype(np.float32)
            right = right + self.rng.normal(0.0, self.noise_sigma, right.shape).astype(np.float32)
        q = lambda a: np.clip(np.rint(a), 0, 255).astype(np.uint8)
        self.k += 1
        return StereoFrameSample(q(left), q(right), k / self.rate_hz, k)
