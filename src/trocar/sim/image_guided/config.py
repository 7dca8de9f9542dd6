"""The image-guided scenario's parameters: the controllers, fixture sources and vision models, the scenario around
the flexion bench (:class:`ImageGuidedConfig`) and the loop's lag the fixture anticipates (:func:`loop_lag_s`).

The bench they configure is :mod:`trocar.sim.image_guided.bench` (re-exported there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from trocar._validation import check_positive
from trocar.control.tracked_surface import LEAD_MODES
from trocar.errors import ValidationError
from trocar.sim.flexion.bench import BenchConfig
from trocar.sim.image_guided.scene import SURFACE_KINDS
from trocar.sim.image_guided.tips import TipSourceConfig

__all__ = ["IG_CONTROLLERS", "FIXTURE_SOURCES", "VISION_MODELS", "ImageGuidedConfig", "loop_lag_s"]

IG_CONTROLLERS = ("straight_calculate", "straight_track", "flex_calculate", "flex_track", "flex_fused", "flex_oracle")
FIXTURE_SOURCES = ("true", "tracked")
VISION_MODELS = ("rendered", "model")


@dataclass(frozen=True)
class ImageGuidedConfig:
    """The scenario around the bench (SI; assumptions unless noted).

    Attributes
    ----------
    surface : {"static", "breathing"}
    fixture_source : {"true", "tracked"}
    sources : TipSourceConfig
        Tip sources of ``flex_fused``.
    respiration_amp_m, heart_amp_m : 2 mm, 0.5 mm (the stereo scenes' deforming-surface model)
    surface_seed : int
        Texture and camera noise of the endoscope sequence (shared by all controllers of a subject).
    camera_width : 160 px (reduced resolution for speed), working_distance_m : 0.10
    camera_noise_sigma : 2 grey levels (the vision study's noisy condition)
    surface_latency_s : 1/30 (a frame is usable one frame period after capture: tracking time)
    surface_dropouts : tuple of (t0, t1)
        Texture-less frames (smoke): the tracker loses the surface, the fixture goes conservative.
    patch_half_width_m : 5 mm (tracked points within +-5 mm of the command for the tangent plane)
    conservative_margin_m : 5 mm (the breathing model's peak-to-peak motion), max_surface_age_s : 0.1
    surface_prediction : "linear" (latency compensation of the tracked wall) or "none"
    vision_model : "rendered" (the stereo colour tracker on rendered frames, default) or "model" (true tip + the
        vision-tool study's measured noise and rejection rate)
    guidance_depth_m : None (off) or a depth: the optional guidance fixture holds the command that deep beneath the
        (true or tracked) surface (``TrackedSurfaceSystem(guidance_depth_m=...)``, :func:`~trocar.control.tracked_surface.guided_tip`), before the wall
    fixture_lead_s : None (auto) or a time: the fixture anticipates a surface rising toward the tip by this much
        (the shallower of the wall now and ``fixture_lead_s`` ahead; ``TrackedSurfaceSystem(lead_s=...)`` for the
        tracked surface, the true surface's own motion for the true one). ``None``: the loop's lag,
        :func:`loop_lag_s` (the wrist PD loop's ramp-following lag ``2 zeta / omega_n`` plus half an outer period:
        40 + 3.5 ms on the bench). 0 disables it.
    fixture_lead_mode : "rising" (anticipate only a surface moving toward the tip; default) or "both" (unbiased
        delay compensation), as ``TrackedSurfaceSystem(lead_mode=...)``
    """

    surface: str = "breathing"
    fixture_source: str = "tracked"
    sources: TipSourceConfig = TipSourceConfig()
    respiration_amp_m: float = 2e-3
    heart_amp_m: float = 0.5e-3
    surface_seed: int = 0
    camera_width: int = 160
    working_distance_m: float = 0.10
    camera_noise_sigma: float = 2.0
    surface_latency_s: float = 1.0 / 30.0
    surface_dropouts: tuple = ()
    patch_half_width_m: float = 0.005
    conservative_margin_m: float = 0.005
    max_surface_age_s: float = 0.1
    surface_prediction: str = "linear"
    guidance_depth_m: float | None = None
    fixture_lead_s: float | None = None
    fixture_lead_mode: str = "rising"
    vision_model: str = "rendered"

    def __post_init__(self):
        if self.surface not in SURFACE_KINDS:
            raise ValidationError(f"Expected surface in {SURFACE_KINDS}, got {self.surface!r}")
        if self.fixture_source not in FIXTURE_SOURCES:
            raise ValidationError(f"Expected fixture_source in {FIXTURE_SOURCES}, got {self.fixture_source!r}")
        check_positive(self.surface_latency_s, "surface_latency_s", allow_zero=True)
        if self.guidance_depth_m is not None:
            check_positive(self.guidance_depth_m, "guidance_depth_m", allow_zero=True)
        if self.fixture_lead_mode not in LEAD_MODES:
            raise ValidationError(f"Expected fixture_lead_mode in {LEAD_MODES}, got {self.fixture_lead_mode!r}")
        if self.vision_model not in VISION_MODELS:
            raise ValidationError(f"Expected vision_model in {VISION_MODELS}, got {self.vision_model!r}")
        if self.fixture_lead_s is not None and not (0.0 <= float(self.fixture_lead_s) <= 0.5):
            raise ValidationError(f"Expected fixture_lead_s None or in [0, 0.5] s, got {self.fixture_lead_s!r}")


def loop_lag_s(cfg: BenchConfig) -> float:
    """Lag of the tip behind a target moving at constant speed: the critically damped wrist PD loop's
    ramp-following error ``2 zeta / omega_n`` divided by the speed (40 ms at 8 Hz, zeta 1), plus half a period
    of the outer loop's sample-and-hold (3.5 ms at 144 Hz). The tip follows the wrist through the rod."""
    omega = 2.0 * math.pi * cfg.wrist_natural_frequency_hz
    return 2.0 * cfg.wrist_damping_ratio / omega + 0.5 / cfg.sensor_rate_hz
