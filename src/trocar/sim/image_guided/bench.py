"""The integrated image-guided bench: flexion-corrected tip control with a vision-defined forbidden region.

Beasley & Howe's flexion bench (:mod:`trocar.sim.flexion.bench`: rod through a port into silicone, EM
sensors, wrist PD plant, :class:`~trocar.control.flexion.FlexionTipController`,
:class:`~trocar.control.safety.SafetyMonitor`, synthetic subject) with

- a silicone surface that breathes (:class:`~trocar.sim.image_guided.scene.BreathingSurface`, the
  respiration + heartbeat model of the stereo scenes, Hager et al. V-A) or stays static;
- a stereo endoscope rendering it at 30 Hz and a :class:`~trocar.perception.SurfaceTracker`
  (:func:`~trocar.sim.image_guided.scene.track_surface_sequence`);
- the forbidden region 6 mm beneath either the *true* surface (its exact local tangent plane under the
  subject's command, every tick) or the *tracked* surface
  (:class:`~trocar.control.TrackedSurfaceSystem`: tangent plane fitted to the tracked points
  near the command at each new frame, available ``surface_latency_s`` after capture; conservative mode when
  lost/stale);
- tip sources (:mod:`trocar.sim.image_guided.tips`): EM 144 Hz, stereo tool tracker 30 Hz
  (:mod:`trocar.sim.image_guided.vision`: the colour tracker on the rod rendered into the endoscope frames,
  :class:`~trocar.sim.image_guided.vision.RenderedToolTracker`; or the measurement model
  :class:`~trocar.sim.image_guided.vision.VisionToolModel`), kinematics 1 kHz, fused by a Kalman filter (vision
  one frame late, fused at its capture time).

Controllers (``controller`` of :func:`run_image_guided_trial`):

==================  ===========================================================================
``straight_*``,     the four of Beasley & Howe, as on the flexion bench (EM tip and tangents)
``flex_*``
``flex_fused``      Flex-Track whose tip ``p_t`` is the fused estimate (EM tangents for the flexion fit);
                    with EM switched off there is no tip tangent, so the flexion model cannot be fitted
                    ("vision may localise the tip but not fit the model"): Straight-Track on the fused tip
``flex_oracle``     Flex-Track fed the exact tip and tangent (no sensor error): what is left is the
                    controller's model error (diagnostic, for the error decomposition)
==================  ===========================================================================

Metrics use the true tip against the true moving wall.

The loop is a :mod:`trocar.system` diagram (:func:`build_image_guided_diagram`): Beasley & Howe's Fig. 3
(:mod:`trocar.sim.flexion.bench`) with the vision blocks added, stepped in this order within one instant::

    camera (30 Hz: EndoscopeCapture, the rod as it stands) --> tool_tracker
    rod (144 Hz: RodAndSensors over the breathing silicone) --EM sample--> fusion, controller
    fusion (1 kHz: TipFusionSystem: queued vision, kinematics, EM) --predicted tip--> tool_tracker
    tool_tracker (30 Hz: rendered colour tracker or the measurement model) --vision tip--> fusion (next tick)
    subject (SyntheticSubject: sees the true tip) --p_master_world--> surface (SurfaceFramesSystem), fixture
    surface (the tracked surface near the command) --SurfacePatch--> fixture
    fixture (TrackedSurfaceSystem, with the depth guidance if asked, or TrueSurfaceFixture) --> controller
    controller (TipController) --> request (SetpointRequest) --> safety (SafetyMonitor) --> plant (WristPDPlant, 1 kHz)
    plant --p_wrist_world--> rod, kinematics (1 kHz: KinematicsSystem) --> fusion (next tick)
    record (Recorder, 144 Hz)

The camera, the outer chain, the plant and the kinematics step in the legacy loop's order, and the
estimator is called in the order its numbers depend on (:class:`~trocar.sim.image_guided.tips.TipFusionSystem`).

One concept, the bench, in one module: the scenario's parameters (the controllers, fixture sources and vision
models, :class:`ImageGuidedConfig`, the loop's lag the fixture anticipates, :func:`loop_lag_s`), the true-surface
fixture (:class:`TrueSurfaceFixture`), the diagram and the trial, and the trial's per-sample log
(:class:`ImageGuidedLog`, built from the diagram's recorder after the run by :func:`log_from_diagram`: the true
tip against the true moving wall, the errors of the wall and the tip in use, the counters of the fixture, the
fusion and the tool tracker).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from trocar._validation import check_positive
from trocar.control import (
    ForbiddenRegionSystem,
    RegionInputs,
    RegionOutputs,
    SafetyState,
    TrackedSurfaceSystem,
)
from trocar.control.flexion import controller_for_variant
from trocar.control.forbidden_region import ForbiddenRegionFixture
from trocar.control.safety import SafetyMonitor
from trocar.control.tracked_surface import LEAD_MODES
from trocar.errors import ValidationError
from trocar.instruments import RigidShaft
from trocar.sim._wrist import WristPDPlant
from trocar.sim.flexion.bench import _first_seen_counts, initial_wrist
from trocar.sim.flexion.operator import check_subject
from trocar.sim.flexion.plant import BenchConfig, BenchGeometry
from trocar.sim.flexion.rod_sensors import RodAndSensors
from trocar.sim.image_guided.scene import (
    SURFACE_KINDS,
    BreathingSilicone,
    BreathingSurface,
    EndoscopeCapture,
    SurfaceFramesSystem,
    track_surface_sequence,
)
from trocar.sim.image_guided.tips import (
    KinematicsSystem,
    TipFusion,
    TipFusionSystem,
    TipSourceConfig,
    kinematic_tip,
)
from trocar.sim.image_guided.vision import RenderedToolTrackerSystem, VisionModelSystem
from trocar.sim.tip_chain import TipChainSources, add_tip_chain
from trocar.system import Diagram, DiagramBuilder, LeafSystem, Recorder, SimulatedClock, check_finite, check_rate

__all__ = [
    "IG_CONTROLLERS",
    "FIXTURE_SOURCES",
    "VISION_MODELS",
    "ImageGuidedConfig",
    "loop_lag_s",
    "TrueSurfaceFixture",
    "build_image_guided_diagram",
    "run_image_guided_trial",
    "ImageGuidedLog",
    "log_from_diagram",
]

# ---------------------------------------------------------------------------------------------- the scenario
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
        (true or tracked) surface (``TrackedSurfaceSystem(guidance_depth_m=...)``,
        :func:`~trocar.control.tracked_surface.guided_tip`), before the wall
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


# ---------------------------------------------------------------------------------------------- the bench


class TrueSurfaceFixture(LeafSystem):
    """The forbidden region beneath the *true* surface, as a block: the exact local tangent plane under the
    command at each step (a moving surface; anticipated by ``lead_s``: the shallower of the plane now and
    ``lead_s`` ahead, ``lead_mode="rising"``, or the plane ahead, ``"both"``), or the fixed wall beneath the
    static surface; with ``guidance_depth_m`` the command is first put that deep beneath the plane.

    Stateless (``reset()`` does nothing). A non-finite command is refused (``ValidationError`` naming
    ``p_tip_desired_world``). Never conservative.
    """

    Inputs = RegionInputs
    Outputs = RegionOutputs
    on_nan = "raise"  # a non-finite command: ValidationError naming p_tip_desired_world

    def __init__(
        self,
        surface: BreathingSurface,
        geometry: BenchGeometry,
        wall_depth_m: float,
        *,
        lead_s: float = 0.0,
        lead_mode: str = "rising",
        guidance_depth_m: float | None = None,
        rate_hz: float | None = None,
    ):
        if lead_mode not in LEAD_MODES:
            raise ValidationError(f"Expected lead_mode in {LEAD_MODES}, got {lead_mode!r}")
        self.surface, self.geo = surface, geometry
        self.wall_depth_m = check_positive(wall_depth_m, "wall_depth_m", allow_zero=True)
        self.lead_s = check_positive(lead_s, "lead_s", allow_zero=True)
        self.lead_mode = lead_mode
        self.guidance_depth_m = (
            None if guidance_depth_m is None else check_positive(guidance_depth_m, "guidance_depth_m", allow_zero=True)
        )
        self.fixed = ForbiddenRegionFixture.below_surface(
            geometry.surface_center, geometry.normal_out, self.wall_depth_m
        )
        self.rate_hz = check_rate(rate_hz)

    @property
    def mode(self) -> str:
        """``"moving"`` (the tangent plane follows the surface) or ``"fixed"``."""
        return "moving" if self.surface.moving else "fixed"

    def reset(self) -> None:
        pass

    def initial_output(self) -> RegionOutputs:
        return ForbiddenRegionSystem(self.fixed).initial_output()

    def step(self, t: float, inputs: RegionInputs) -> RegionOutputs:
        check_finite(inputs, "p_tip_desired_world")
        p_master = inputs.p_tip_desired_world
        surf = self.surface
        if surf.moving:
            q, n = surf.tangent_plane(t, p_master)
            if self.lead_s > 0.0:  # anticipate the surface's motion ("rising": only toward the tip, never relax early)
                q_l, n_l = surf.tangent_plane(t + self.lead_s, p_master)
                if self.lead_mode == "both" or float((q_l - q) @ n) > 0.0:
                    q, n = q_l, n_l
            used = ForbiddenRegionFixture.below_surface(q, n, self.wall_depth_m)
        else:
            q, n = self.geo.surface_center, self.geo.normal_out
            used = self.fixed
        g = self.guidance_depth_m
        p_cmd = p_master if g is None else p_master - (float((p_master - q) @ n) + g) * n
        out = used.apply(p_cmd)
        return RegionOutputs(
            out.p_tip_adjusted_world,
            bool(out.projected),
            float(out.excess_depth_m),
            used.plane.normal,
            float(used.plane.offset),
            False,
        )


#: What the image-guided recorder logs at each EM update: ``{port: (source, type)}`` (None: the controller's wrist).
_IG_RECORD = {
    "p_tip_true_world": ("rod.p_tip_true_world", np.ndarray),
    "p_tip_used_world": ("controller.p_tip_world", np.ndarray),
    "p_master_world": ("subject.p_master_world", np.ndarray),
    "p_tip_desired_world": ("fixture.p_tip_adjusted_world", np.ndarray),
    "wall_normal_world": ("fixture.wall_normal_world", np.ndarray),
    "wall_offset_m": ("fixture.wall_offset_m", float),
    "conservative": ("fixture.conservative", bool),
    "tip_force_n": ("rod.tip_force_n", float),
    "rod_converged": ("rod.rod_converged", bool),
    "p_wrist_world": ("rod.p_wrist_true_world", np.ndarray),
    "p_wrist_measured_world": (None, np.ndarray),
    "p_wrist_setpoint_world": ("safety.p_wrist_setpoint_world", np.ndarray),
    "fallback": ("controller.fallback", str),
    "hold": ("controller.hold", bool),
    "safety_state": ("safety.state", SafetyState),
    "safety_event": ("safety.event", str),
}


def _variant(controller: str, scene: ImageGuidedConfig) -> str:
    """The Beasley & Howe controller a trial's ``controller`` runs (Flex-Fused: Flex-Track, or Straight-Track with
    EM off; Flex-oracle: Flex-Track)."""
    return {"flex_fused": "flex_track" if scene.sources.em else "straight_track", "flex_oracle": "flex_track"}.get(
        controller, controller
    )


@dataclass(frozen=True)
class _Parts:
    """What the blocks of one image-guided diagram are built from (:func:`_parts`): the bench, the scene, the
    true surface, the three generators, the fixture's lead, the controller's arguments and the initial wrist."""

    controller: str
    cfg: BenchConfig
    scene: ImageGuidedConfig
    duration_s: float
    geo: BenchGeometry
    surf: BreathingSurface
    em_rng: np.random.Generator
    vis_rng: np.random.Generator
    kin_rng: np.random.Generator
    lead_s: float
    controller_kw: dict
    p_w0: np.ndarray
    scene_kw: dict

    @property
    def fused(self) -> bool:
        return self.controller == "flex_fused"

    @property
    def oracle(self) -> bool:
        return self.controller == "flex_oracle"

    @property
    def rate_hz(self) -> float:
        """The outer loop's rate (the EM sensor's)."""
        return self.cfg.sensor_rate_hz


def _parts(controller, rng, duration_s, cfg, scene, controller_kwargs) -> _Parts:
    """The bench geometry and true surface of ``cfg`` and ``scene``; ``rng`` split into the EM, vision and
    kinematics generators (``rng.spawn(3)``); the fixture's lead (:func:`loop_lag_s` unless given); the
    controller's arguments from ``cfg`` updated by ``controller_kwargs``; the endoscope scene's arguments."""
    geo = BenchGeometry.from_config(cfg)
    surf = BreathingSurface.for_bench(
        geo, scene.surface, respiration_amp_m=scene.respiration_amp_m, heart_amp_m=scene.heart_amp_m
    )
    em_rng, vis_rng, kin_rng = rng.spawn(3)
    lead = loop_lag_s(cfg) if scene.fixture_lead_s is None else float(scene.fixture_lead_s)
    kw = dict(
        gain=cfg.controller_gain,
        max_wrist_step_m=cfg.max_wrist_step_m,
        straight_tolerance_rad=cfg.straight_tolerance_rad,
        method=cfg.method,
    )
    if controller_kwargs:
        kw.update(controller_kwargs)
    scene_kw = dict(
        dropouts=scene.surface_dropouts,
        width=scene.camera_width,
        working_distance_m=scene.working_distance_m,
        noise_sigma=scene.camera_noise_sigma,
        respiration_amp_m=scene.respiration_amp_m,
        heart_amp_m=scene.heart_amp_m,
    )
    p_w0 = initial_wrist(cfg, geo)
    return _Parts(controller, cfg, scene, duration_s, geo, surf, em_rng, vis_rng, kin_rng, lead, kw, p_w0, scene_kw)


def build_image_guided_diagram(
    controller: str,
    operator,
    rng: np.random.Generator,
    *,
    duration_s: float = 20.0,
    cfg: BenchConfig = BenchConfig(),
    scene: ImageGuidedConfig = ImageGuidedConfig(),
    controller_kwargs: dict | None = None,
) -> Diagram:
    """The image-guided bench of :func:`run_image_guided_trial` as a diagram (the module docstring draws it).

    ``rng`` is split into the EM, vision and kinematics generators (``rng.spawn(3)``, in that order), each
    kept by its block. ``duration_s`` sizes the endoscope's sequence (``duration_s + 0.1`` s).

    The blocks are added in their stepping order -- the sensing blocks (camera, rod, fusion, tool tracker),
    the subject, the forbidden region (surface, fixture), Fig. 3's chain (controller, request, safety, plant),
    the kinematics and the recorder -- then wired: the tip sources into the filter, then Fig. 3.
    """
    if controller not in IG_CONTROLLERS:
        raise ValidationError(f"Expected controller in {IG_CONTROLLERS}, got {controller!r}")
    check_positive(duration_s, "duration_s")
    p = _parts(controller, rng, duration_s, cfg, scene, controller_kwargs)
    b = DiagramBuilder()
    _add_sensing(b, p)
    b.add("subject", check_subject(operator, p.rate_hz))
    _add_chain(b, p, _add_forbidden_region(b, p))
    if p.fused:
        _connect_tip_sources(b, p)
    _connect_fig3(b, p)
    return b.build()


def _add_sensing(b: DiagramBuilder, p: _Parts) -> None:
    """The endoscope camera (Flex-Fused with vision), the rod with its EM sensors over the breathing silicone,
    and for Flex-Fused the tip fusion and the tool tracker (the rendered colour tracker or the measurement
    model)."""
    cfg, geo, src = p.cfg, p.geo, p.scene.sources
    if p.fused and src.vision:
        b.add("camera", EndoscopeCapture(rate_hz=src.vision_rate_hz))
    b.add("rod", RodAndSensors(cfg, geo, BreathingSilicone(cfg, geo, p.surf), p.em_rng))
    if p.fused:
        shaft = RigidShaft(cfg.rod_length_m)
        b.add(
            "fusion",
            TipFusionSystem(TipFusion(src, kinematic_tip(shaft, p.p_w0, geo.p_port)), rate_hz=cfg.servo_rate_hz),
        )
        if src.vision:
            b.add("tool_tracker", _tool_tracker(p))


def _tool_tracker(p: _Parts) -> LeafSystem:
    """The vision tip source: the colour tracker on the rod rendered into the endoscope frames, or the
    measurement model (``scene.vision_model``)."""
    scene, src = p.scene, p.scene.sources
    if scene.vision_model == "rendered":
        return RenderedToolTrackerSystem(
            scene.surface,
            p.duration_s + 0.1,
            scene.surface_seed,
            p.vis_rng,
            rate_hz=src.vision_rate_hz,
            **p.scene_kw,
        )
    return VisionModelSystem(src, p.vis_rng)


def _add_forbidden_region(b: DiagramBuilder, p: _Parts) -> LeafSystem:
    """The wall 6 mm beneath the surface: from the tracked surface (its frames near the command, then the
    tracked fixture, with the depth guidance if asked) or the exact tangent plane of the true surface. Adds the
    surface's frames (tracked); returns the fixture block (the tip-control chain adds it)."""
    scene, rate, wall = p.scene, p.rate_hz, p.cfg.wall_depth_m
    if scene.fixture_source == "tracked":
        seq = track_surface_sequence(scene.surface, p.duration_s + 0.1, scene.surface_seed, **p.scene_kw)
        b.add(
            "surface",
            SurfaceFramesSystem(
                seq, latency_s=scene.surface_latency_s, half_width_m=scene.patch_half_width_m, rate_hz=rate
            ),
        )
        return TrackedSurfaceSystem(
            p.geo.surface_center,
            p.geo.normal_out,
            depth_m=wall,
            conservative_margin_m=scene.conservative_margin_m,
            max_age_s=scene.max_surface_age_s,
            prediction=scene.surface_prediction,
            lead_s=p.lead_s if scene.surface_prediction == "linear" else 0.0,
            lead_mode=scene.fixture_lead_mode,
            guidance_depth_m=scene.guidance_depth_m,
            rate_hz=rate,
        )
    return TrueSurfaceFixture(
        p.surf,
        p.geo,
        wall,
        lead_s=p.lead_s,
        lead_mode=scene.fixture_lead_mode,
        guidance_depth_m=scene.guidance_depth_m,
        rate_hz=rate,
    )


def _add_chain(b: DiagramBuilder, p: _Parts, fixture: LeafSystem) -> None:
    """Fig. 3 from the fixture on: the tip-control chain (:func:`~trocar.sim.tip_chain.add_tip_chain`: the
    fixture, the tip controller, the setpoint request, the safety monitor) and the wrist's PD plant (1 kHz);
    then the kinematic tip source (Flex-Fused) and the recorder."""
    cfg, rate, src = p.cfg, p.rate_hz, p.scene.sources
    controller = controller_for_variant(
        _variant(p.controller, p.scene), cfg.rod_length_m, cfg.EI, rate_hz=rate, **p.controller_kw
    )
    safety = SafetyMonitor(p.p_w0, max_speed_m_s=cfg.max_wrist_step_m * cfg.sensor_rate_hz * 1.5, rate_hz=rate)
    add_tip_chain(
        b, fixture=fixture, controller=controller, safety=safety, p_port_world=p.geo.p_port, sources=_chain_sources(p)
    )
    b.add(
        "plant",
        WristPDPlant(
            p.p_w0,
            natural_frequency_hz=cfg.wrist_natural_frequency_hz,
            damping_ratio=cfg.wrist_damping_ratio,
            max_speed_m_s=cfg.wrist_max_speed_m_s,
            rate_hz=cfg.servo_rate_hz,
        ),
    )
    if p.fused:
        b.add(
            "kinematics",
            KinematicsSystem(
                RigidShaft(cfg.rod_length_m),
                p.geo.p_port,
                src.kinematics_noise_m,
                p.kin_rng,
                rate_hz=src.kinematics_rate_hz,
            ),
        )
    b.add("record", Recorder({k: tp for k, (_, tp) in _IG_RECORD.items()}, rate_hz=rate))


def _connect_tip_sources(b: DiagramBuilder, p: _Parts) -> None:
    """The vision blocks: the frame's scene, the predicted tip for the tracker's window, the three tip sources
    (vision, EM, kinematics) into the filter."""
    if p.scene.sources.vision:
        b.connect("rod", "camera")  # solved, p_tip_true_world, p_tip_end_true_world, tip_direction_true_world
        if p.scene.vision_model == "rendered":
            b.connect("camera", "tool_tracker.view")
            b.connect("fusion.p_tip_predicted_world", "tool_tracker.p_tip_predicted_world")
        else:
            b.connect("camera", "tool_tracker")
        b.connect("tool_tracker.t_capture_s", "fusion.t_vision_capture_s")
        b.connect("tool_tracker.p_tip_world", "fusion.p_vision_world")
        b.connect("tool_tracker.R_world_m2", "fusion.R_vision_m2")
    b.connect("rod.p_tip_world", "fusion.p_em_world")
    b.connect("rod.t_delivered_s", "fusion.t_em_s")
    b.connect("kinematics.p_tip_world", "fusion.p_kinematics_world")
    b.connect("kinematics.t_sample_s", "fusion.t_kinematics_s")
    b.connect("plant.p_wrist_world", "kinematics.p_wrist_world")


def _chain_sources(p: _Parts) -> TipChainSources:
    """What feeds the tip-control chain: the subject's hand, the EM wrist, and the EM, fused or true tip.
    Flex-oracle's controller sees the true wrist and tip; Flex-Fused's sees the fused tip (no tangent with EM
    off); the safety monitor checks the true wrist."""
    oracle, fused = p.oracle, p.fused
    tip_direction = "rod.tip_direction_true_world" if oracle else "rod.tip_direction_world"
    return TipChainSources(
        p_tip_desired_world="subject.p_master_world",
        p_wrist_world=_wrist_port(p),
        wrist_direction_world="rod.wrist_direction_true_world" if oracle else "rod.wrist_direction_world",
        t_wrist_sample_s="rod.t_wrist_s",
        p_tip_measured_world="fusion.p_tip_world"
        if fused
        else ("rod.p_tip_end_true_world" if oracle else "rod.p_tip_world"),
        tip_direction_world=None if fused and not p.scene.sources.em else tip_direction,
        t_tip_sample_s="fusion.t_s" if fused else "rod.t_tip_s",
        p_wrist_measured_world="rod.p_wrist_true_world",
        sample_times_s="rod.sample_times_s",
    )


def _wrist_port(p: _Parts) -> str:
    """The wrist the controller uses (and the recorder logs): the true wrist for Flex-oracle, else the EM one."""
    return "rod.p_wrist_true_world" if p.oracle else "rod.p_wrist_world"


def _connect_fig3(b: DiagramBuilder, p: _Parts) -> None:
    """Fig. 3 around the chain: the subject watches the true tip, the tracked surface near its hand, the wrist's
    PD plant moves the rod, and the recorder."""
    wrist = _wrist_port(p)
    b.connect("rod.p_tip_true_world", "subject.p_tip_seen_world")
    if p.scene.fixture_source == "tracked":
        b.connect("subject.p_master_world", "surface.p_master_world")
        b.connect("surface", "fixture.surface")
    b.connect("safety.p_wrist_setpoint_world", "plant.p_wrist_setpoint_world")
    b.connect("plant.p_wrist_world", "rod.p_wrist_servo_world")
    for port, (source, _) in _IG_RECORD.items():
        b.connect(wrist if source is None else source, f"record.{port}")


def run_image_guided_trial(
    controller: str,
    operator,
    rng: np.random.Generator,
    *,
    duration_s: float = 20.0,
    cfg: BenchConfig = BenchConfig(),
    scene: ImageGuidedConfig = ImageGuidedConfig(),
    controller_kwargs: dict | None = None,
) -> ImageGuidedLog:
    """One subject with one controller on the image-guided bench; the per-sample log.

    The bench is the diagram of :func:`build_image_guided_diagram`, run under
    :class:`~trocar.system.SimulatedClock` at the servo rate; the log is built from its recorder
    (:func:`~trocar.sim.image_guided.bench.log_from_diagram`).

    Parameters
    ----------
    controller : one of :data:`IG_CONTROLLERS`
    operator : SyntheticSubject
        The subject (:class:`trocar.sim.flexion.operator.SyntheticSubject`, built for the EM rate).
    rng : Generator
        EM and vision-model noise.
    duration_s : float
    cfg : BenchConfig
    scene : ImageGuidedConfig
    controller_kwargs : dict, optional
        Extra :class:`~trocar.control.flexion.FlexionTipController` arguments.
    """
    diagram = build_image_guided_diagram(
        controller, operator, rng, duration_s=duration_s, cfg=cfg, scene=scene, controller_kwargs=controller_kwargs
    )
    SimulatedClock(diagram, cfg.servo_rate_hz).run(duration_s)
    return log_from_diagram(diagram, controller, _variant(controller, scene), cfg, scene)


# ---------------------------------------------------------------------------------------------- the log
@dataclass
class ImageGuidedLog:
    """Per-sample record at the EM rate (m, s) plus counters.

    Per-tick traces (one row per EM update): ``t_s`` to ``conservative`` and ``p_tip_desired_world`` to
    ``fixture_mode``; the other fields are summaries of the trial.
    """

    t_s: np.ndarray
    p_tip_true: np.ndarray
    p_tip_used: np.ndarray  # the tip the controller used (NaN on hold)
    p_master: np.ndarray
    depth_beyond_wall_m: np.ndarray  # true tip beyond the true moving wall
    wall_error_m: np.ndarray  # how much deeper the wall in use is than the true wall at the true tip (> 0 unsafe)
    tip_error_normal_m: np.ndarray  # how much deeper the true tip is than the tip in use (> 0 unsafe)
    conservative: np.ndarray  # bool, fixture in conservative mode
    fallbacks: dict = field(default_factory=dict)
    safety_events: dict = field(default_factory=dict)
    safety_state_final: str = "ENABLED"
    rod_not_converged: int = 0
    max_tip_force_n: float = 0.0
    max_flexion_m: float = 0.0
    surface_bad_frames: int = 0
    surface_frames: int = 0
    surface_rmse_px: float = math.nan
    fusion_counts: dict = field(default_factory=dict)
    variant_used: str = ""
    p_tip_desired_world: np.ndarray | None = None  # (K, 3) the command after the fixture, m, world
    p_wrist_world: np.ndarray | None = None  # (K, 3) the true wrist (where the rod was solved), m, world
    p_wrist_measured_world: np.ndarray | None = None  # (K, 3) the wrist the controller used, m, world
    # (K, 3) the setpoint the safety monitor sent to the wrist's PD loop, m, world
    p_wrist_setpoint_world: np.ndarray | None = None
    fallback: np.ndarray | None = None  # (K,) str: the controller's fallback at that update ("" none)
    safety_state: np.ndarray | None = None  # (K,) str: the safety monitor's state after that update
    safety_event: np.ndarray | None = None  # (K,) str: the monitor's event at that update ("" none)
    hold: np.ndarray | None = None  # (K,) bool: the controller held its previous setpoint
    # (K,) str: "tracking" / "conservative" (tracked surface), "moving" / "fixed" (true surface)
    fixture_mode: np.ndarray | None = None


def log_from_diagram(
    diagram: Diagram, controller: str, variant_used: str, cfg: BenchConfig, scene: ImageGuidedConfig
) -> ImageGuidedLog:
    """The log of a run image-guided diagram (:func:`build_image_guided_diagram`),
    from its recorder's columns and its blocks' counters; the true wall is the one of ``scene`` on the bench of
    ``cfg``, ``variant_used`` the Beasley & Howe controller the trial ran."""
    geo = BenchGeometry.from_config(cfg)
    surf = BreathingSurface.for_bench(
        geo, scene.surface, respiration_amp_m=scene.respiration_amp_m, heart_amp_m=scene.heart_amp_m
    )
    wall = cfg.wall_depth_m
    c = diagram.system("record").columns()
    K = len(c["t_s"])

    def vec(name):
        return np.asarray(c[name], dtype=float).reshape(K, 3)

    t_s = np.asarray(c["t_s"], dtype=float)
    p_true, p_used, p_wrist = vec("p_tip_true_world"), vec("p_tip_used_world"), vec("p_wrist_world")
    n_in = -geo.normal_out  # into the tissue
    true_beyond = np.array([surf.depth(t, p) - wall for t, p in zip(c["t_s"], p_true)])
    # the wall in use at the true tip (ForbiddenRegionFixture.depth_beyond of the recorded wall)
    wall_err = np.array(
        [
            tb - float(o - (p @ n))
            for tb, p, n, o in zip(true_beyond, p_true, c["wall_normal_world"], c["wall_offset_m"])
        ]
    )
    tip_err = np.array([float((p_true[k] - p_used[k]) @ n_in) for k in range(K)])
    shaft = RigidShaft(cfg.rod_length_m)
    flex = [
        float(np.linalg.norm(p_true[k] - shaft.tip_position(p_wrist[k], geo.p_port))) for k in range(K)
    ]  # eq. (4): a rigid rod's tip
    conservative = np.asarray(c["conservative"], dtype=bool).reshape(K)
    fixture = diagram.system("fixture")
    tracked = isinstance(fixture, TrackedSurfaceSystem)
    if tracked:
        mode = np.where(conservative, "conservative", "tracking")
    else:
        mode = np.full(K, fixture.mode)
    seq = diagram.system("surface").seq if "surface" in diagram.names else None
    states = [s.value for s in c["safety_state"]]
    return ImageGuidedLog(
        t_s=t_s,
        p_tip_true=p_true,
        p_tip_used=p_used,
        p_master=vec("p_master_world"),
        depth_beyond_wall_m=true_beyond,
        wall_error_m=wall_err,
        tip_error_normal_m=tip_err,
        conservative=conservative,
        fallbacks=_first_seen_counts(c["fallback"]),
        safety_events=_first_seen_counts(c["safety_event"]),
        safety_state_final=states[-1] if states else SafetyState.ENABLED.value,
        rod_not_converged=int(sum(not ok for ok in c["rod_converged"])),
        max_tip_force_n=functools.reduce(max, c["tip_force_n"], 0.0),
        max_flexion_m=functools.reduce(max, flex, 0.0),
        surface_bad_frames=fixture.n_bad_frames if tracked else 0,
        surface_frames=fixture.n_frames if tracked else 0,
        surface_rmse_px=math.nan if seq is None else seq.disparity_rmse_px,
        fusion_counts=_fusion_counts(diagram) if controller == "flex_fused" else {},
        variant_used=variant_used,
        p_tip_desired_world=vec("p_tip_desired_world"),
        p_wrist_world=p_wrist,
        p_wrist_measured_world=vec("p_wrist_measured_world"),
        p_wrist_setpoint_world=vec("p_wrist_setpoint_world"),
        fallback=np.array(c["fallback"], dtype=str),
        safety_state=np.array(states, dtype=str),
        safety_event=np.array(c["safety_event"], dtype=str),
        hold=np.asarray(c["hold"], dtype=bool).reshape(K),
        fixture_mode=mode,
    )


def _fusion_counts(diagram: Diagram) -> dict:
    """Flex-Fused's counters: samples accepted and rejected per tip source, and the tool tracker's dropped
    frames (rendered tracker or measurement model; 0 with vision off)."""
    counts = {}
    fusion = diagram.system("fusion").fusion
    for name in ("em", "vision", "kinematics"):
        counts[f"{name}_accepted"] = fusion.accepted[name]
        counts[f"{name}_rejected"] = fusion.rejected[name]
    tt = diagram.system("tool_tracker") if "tool_tracker" in diagram.names else None
    counts["vision_frames_dropped"] = (
        0 if tt is None else (tt.tracker.n_rejected if hasattr(tt, "tracker") else tt.model.n_rejected)
    )
    return counts
