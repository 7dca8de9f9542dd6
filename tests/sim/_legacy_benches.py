"""Frozen copies of the two bench loops before they became diagrams (the legacy ``MultiRateLoop`` with closure
components fed the whole bus), over today's components: the reference of ``test_bench_diagrams_equal_legacy.py``.
Not part of the package; loaded by file path. Only the wiring is frozen (the components are the package's)."""

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np

from trocar.control.flexion import FlexionControlInputs, controller_for_variant
from trocar.control.forbidden_region import ForbiddenRegionFixture
from trocar.control.safety import SafetyMonitor
from trocar.control.tracked_surface import TrackedDepthGuidance, TrackedSurfaceFixture
from trocar.errors import ValidationError
from trocar.geometry import check_positive
from trocar.instruments import RigidShaft
from trocar.sim._wrist import WristInputs, WristPDPlant
from trocar.sim.flexion.bench import (
    BenchConfig,
    BenchGeometry,
    EMSample,
    RodAndSensors,
    SiliconeTarget,
    TrialLog,
    supervised_wrist_command,
)
from trocar.sim.image_guided.bench import IG_CONTROLLERS, ImageGuidedConfig, ImageGuidedLog, loop_lag_s
from trocar.sim.image_guided.scene import BreathingSilicone, BreathingSurface, track_surface_sequence
from trocar.sim.image_guided.tips import TipFusion, VisionToolModel, kinematic_tip
from trocar.sim.image_guided.vision import RenderedToolTracker

_spec = importlib.util.spec_from_file_location(
    "trocar_legacy_loop", Path(__file__).resolve().with_name("_legacy_loop.py")
)
_legacy = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = _legacy
_spec.loader.exec_module(_legacy)
MultiRateLoop = _legacy.MultiRateLoop


def run_flexion_trial(
    variant: str,
    operator,
    rng: np.random.Generator,
    *,
    duration_s: float = 60.0,
    cfg: BenchConfig = BenchConfig(),
    faults: tuple = (),
    controller_kwargs: dict | None = None,
) -> TrialLog:
    """Run one subject (``operator``) with one controller on the bench; return the per-sample log.

    Parameters
    ----------
    variant : {"straight_calculate", "straight_track", "flex_calculate", "flex_track"}
    operator : object with ``step(t, p_tip_seen_world) -> p_master_world`` (see
        :mod:`trocar.sim.flexion.operator`); it sees the true tip (the monitor's camera view).
    rng : numpy.random.Generator
        Sensor noise.
    duration_s : float
    cfg : BenchConfig
    faults : tuple of SensorFault
    controller_kwargs : dict, optional
        Extra :class:`~trocar.control.flexion.FlexionTipController` arguments.
    """
    check_positive(duration_s, "duration_s")
    geo = BenchGeometry.from_config(cfg)
    silicone = SiliconeTarget(cfg, geo)
    sensors = RodAndSensors(cfg, geo, silicone, rng, faults)
    fixture = ForbiddenRegionFixture.below_surface(geo.surface_center, geo.normal_out, cfg.wall_depth_m)
    kw = dict(
        gain=cfg.controller_gain,
        max_wrist_step_m=cfg.max_wrist_step_m,
        straight_tolerance_rad=cfg.straight_tolerance_rad,
        method=cfg.method,
    )
    if controller_kwargs:
        kw.update(controller_kwargs)
    ctrl = controller_for_variant(variant, cfg.rod_length_m, cfg.EI, **kw)
    # start with the tip 5 mm in front of the surface centre (straight rod)
    p_w0 = geo.p_wrist_nominal - 0.005 * np.array(
        [math.cos(math.radians(cfg.rod_inclination_deg)), 0.0, -math.sin(math.radians(cfg.rod_inclination_deg))]
    )
    plant = WristPDPlant(
        p_w0, natural_frequency_hz=cfg.wrist_natural_frequency_hz, damping_ratio=cfg.wrist_damping_ratio,
        max_speed_m_s=cfg.wrist_max_speed_m_s, rate_hz=cfg.servo_rate_hz,
    )  # fmt: skip
    monitor = SafetyMonitor(p_w0, max_speed_m_s=cfg.max_wrist_step_m * cfg.sensor_rate_hz * 1.5)

    n_max = int(duration_s * cfg.sensor_rate_hz) + 2
    log_t = np.empty(n_max)
    log_true = np.empty((n_max, 3))
    log_des = np.empty((n_max, 3))
    log_master = np.empty((n_max, 3))
    log_meas = np.empty((n_max, 3))
    log_defl = np.zeros(n_max)
    log_stick = np.zeros(n_max, dtype=bool)
    log_normal = np.zeros(n_max)
    counter = {"k": 0}
    fallbacks: dict[str, int] = {}
    events: dict[str, int] = {}
    stats = {"force": 0.0, "flex": 0.0}

    straight = RigidShaft(cfg.rod_length_m)

    class _Outer:
        """EM sample -> operator -> fixture -> controller -> safety monitor (one 144 Hz component)."""

        def step(self, t, bus):
            em: EMSample = sensors.step(t, bus["plant"].p_wrist_world)
            p_master = np.asarray(operator.step(t, em.p_tip_true), dtype=float)
            p_des = fixture.apply(p_master).p_tip_adjusted_world
            p_w_ctrl = (
                em.p_wrist if cfg.wrist_position_source == "em" else em.p_wrist_servo
            )  # EM sensor or robot encoders
            inputs = FlexionControlInputs(
                p_des, p_w_ctrl, em.wrist_direction, geo.p_port, em.p_tip, em.tip_direction, em.t_wrist_s, em.t_tip_s
            )
            out, so = supervised_wrist_command(
                t, ctrl, monitor, inputs, em.p_wrist_servo, em.t_wrist_s, fallbacks, events
            )
            k = counter["k"]
            if k < n_max:
                log_t[k] = t
                log_true[k] = em.p_tip_true
                log_des[k] = p_des
                log_master[k] = p_master
                log_meas[k] = em.p_tip
                if sensors.friction is not None:
                    log_defl[k] = sensors.friction.delta_m
                    log_stick[k] = em.port_sticking
                    log_normal[k] = sensors.friction.normal_force_n
                counter["k"] = k + 1
            stats["force"] = max(stats["force"], em.tip_force_n)
            straight_tip = straight.tip_position(
                em.p_wrist_true, geo.p_port
            )  # eq. (4): where a rigid rod's tip would be
            stats["flex"] = max(stats["flex"], float(np.linalg.norm(em.p_tip_true - straight_tip)))
            return so.p_wrist_setpoint_world

    loop = MultiRateLoop(cfg.servo_rate_hz)
    loop.add("outer", _Outer(), cfg.sensor_rate_hz, lambda t, bus: bus, initial=p_w0.copy())
    loop.add("plant", plant, cfg.servo_rate_hz, lambda t, bus: WristInputs(bus["outer"]), initial=plant.outputs())
    loop.run(duration_s)

    k = counter["k"]
    static_tip = np.zeros(3)
    if sensors.errors is not None:
        u = (geo.p_tip_nominal - geo.p_port) / np.linalg.norm(geo.p_tip_nominal - geo.p_port)
        static_tip = sensors.errors.static_tip_error(
            geo.p_tip_nominal - cfg.tip_sensor_offset_m * u, u, cfg.tip_sensor_offset_m
        )
    wall_d = np.array([geo.depth(p) for p in log_true[:k]]) - cfg.wall_depth_m
    return TrialLog(
        t_s=log_t[:k].copy(),
        p_tip_true=log_true[:k].copy(),
        p_tip_desired=log_des[:k].copy(),
        p_master=log_master[:k].copy(),
        p_tip_measured=log_meas[:k].copy(),
        depth_beyond_wall_m=wall_d,
        fallbacks=fallbacks,
        safety_events=events,
        safety_state_final=monitor.state.value,
        rod_not_converged=sensors.not_converged,
        max_tip_force_n=stats["force"],
        max_flexion_m=stats["flex"],
        registration_fre_m=sensors.errors.fre_m if sensors.errors is not None else math.nan,
        static_tip_error_m=static_tip,
        wrist_deflection_m=log_defl[:k].copy(),
        port_sticking=log_stick[:k].copy(),
        port_normal_force_n=log_normal[:k].copy(),
    )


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

    Parameters
    ----------
    controller : one of :data:`IG_CONTROLLERS`
    operator : ``step(t, p_tip_seen_world) -> p_master_world`` (:class:`trocar.sim.flexion.operator.SyntheticSubject`)
    rng : Generator
        EM and vision-model noise.
    duration_s : float
    cfg : BenchConfig
    scene : ImageGuidedConfig
    controller_kwargs : dict, optional
        Extra :class:`~trocar.control.flexion.FlexionTipController` arguments.
    """
    if controller not in IG_CONTROLLERS:
        raise ValidationError(f"Expected controller in {IG_CONTROLLERS}, got {controller!r}")
    check_positive(duration_s, "duration_s")
    geo = BenchGeometry.from_config(cfg)
    surf = BreathingSurface.for_bench(
        geo, scene.surface, respiration_amp_m=scene.respiration_amp_m, heart_amp_m=scene.heart_amp_m
    )
    silicone = BreathingSilicone(cfg, geo, surf)
    em_rng, vis_rng, kin_rng = rng.spawn(3)
    sensors = RodAndSensors(cfg, geo, silicone, em_rng)
    wall = cfg.wall_depth_m
    lead = loop_lag_s(cfg) if scene.fixture_lead_s is None else float(scene.fixture_lead_s)
    fixed_fixture = ForbiddenRegionFixture.below_surface(geo.surface_center, geo.normal_out, wall)
    seq = tracked = None
    if scene.fixture_source == "tracked":
        seq = track_surface_sequence(scene.surface, duration_s + 0.1, scene.surface_seed, dropouts=scene.surface_dropouts,
                                     width=scene.camera_width, working_distance_m=scene.working_distance_m,
                                     noise_sigma=scene.camera_noise_sigma, respiration_amp_m=scene.respiration_amp_m,
                                     heart_amp_m=scene.heart_amp_m)  # fmt: skip
        tracked = TrackedSurfaceFixture(
            geo.surface_center,
            geo.normal_out,
            depth_m=wall,
            conservative_margin_m=scene.conservative_margin_m,
            max_age_s=scene.max_surface_age_s,
            prediction=scene.surface_prediction,
            lead_s=lead if scene.surface_prediction == "linear" else 0.0,
            lead_mode=scene.fixture_lead_mode,
        )
    guidance = (
        None
        if (tracked is None or scene.guidance_depth_m is None)
        else TrackedDepthGuidance(tracked, scene.guidance_depth_m)
    )
    g_depth = scene.guidance_depth_m
    variant = {"flex_fused": "flex_track" if scene.sources.em else "straight_track", "flex_oracle": "flex_track"}.get(
        controller, controller
    )
    kw = dict(
        gain=cfg.controller_gain,
        max_wrist_step_m=cfg.max_wrist_step_m,
        straight_tolerance_rad=cfg.straight_tolerance_rad,
        method=cfg.method,
    )
    if controller_kwargs:
        kw.update(controller_kwargs)
    ctrl = controller_for_variant(variant, cfg.rod_length_m, cfg.EI, **kw)
    psi = math.radians(cfg.rod_inclination_deg)
    p_w0 = geo.p_wrist_nominal - 0.005 * np.array([math.cos(psi), 0.0, -math.sin(psi)])
    plant = WristPDPlant(
        p_w0,
        natural_frequency_hz=cfg.wrist_natural_frequency_hz,
        damping_ratio=cfg.wrist_damping_ratio,
        max_speed_m_s=cfg.wrist_max_speed_m_s,
        rate_hz=cfg.servo_rate_hz,
    )
    monitor = SafetyMonitor(p_w0, max_speed_m_s=cfg.max_wrist_step_m * cfg.sensor_rate_hz * 1.5)
    shaft = RigidShaft(cfg.rod_length_m)
    fusion = vision = None
    if controller == "flex_fused":
        fusion = TipFusion(scene.sources, kinematic_tip(shaft, p_w0, geo.p_port))
        if scene.vision_model == "rendered" and scene.sources.vision:
            vision = RenderedToolTracker(scene.surface, duration_s + 0.1, scene.surface_seed, vis_rng, dropouts=scene.surface_dropouts,
                                         width=scene.camera_width, working_distance_m=scene.working_distance_m,
                                         noise_sigma=scene.camera_noise_sigma, respiration_amp_m=scene.respiration_amp_m,
                                         heart_amp_m=scene.heart_amp_m)  # fmt: skip
        else:
            vision = VisionToolModel(scene.sources, vis_rng)
    sig_kin = scene.sources.kinematics_noise_m

    n_max = int(duration_s * cfg.sensor_rate_hz) + 2
    L = {k: np.full((n_max, 3), np.nan) for k in ("true", "used", "master")}
    S = {k: np.full(n_max, np.nan) for k in ("t", "depth", "wall_err", "tip_err")}
    cons = np.zeros(n_max, dtype=bool)
    st = {"k": 0, "force": 0.0, "flex": 0.0, "last_frame": -1, "p_master": geo.surface_center.copy()}
    fallbacks: dict[str, int] = {}
    events: dict[str, int] = {}
    n_in = -geo.normal_out  # into the tissue

    class _Camera:
        """30 Hz: a frame captured at ``t``; the stereo tool tracker's tip reaches the filter one latency later."""

        def step(self, t, bus):
            if fusion is None or sensors.solution is None or not scene.sources.vision:
                return
            if isinstance(vision, RenderedToolTracker):
                p_true, d_true = sensors.rod.point_at(sensors.solution, cfg.rod_length_m)
                z = vision.measure(t, p_true, d_true, fusion.estimate(t))  # window placed at the fused prediction
                fusion.vision(t, z, None if z is None else vision.R_world)
            else:
                fusion.vision(t, vision.measure(sensors.solution.tip))

    class _Kinematics:
        """1 kHz: the robot's straight-rod tip from its encoder wrist into the filter."""

        def step(self, t, bus):
            p = kinematic_tip(shaft, bus["plant"].p_wrist_world, geo.p_port) + kin_rng.normal(0.0, sig_kin, 3)
            fusion.kinematics(t, p)

    class _Outer:
        def step(self, t, bus):
            silicone.set_time(t)
            em: EMSample = sensors.step(t, bus["plant"].p_wrist_world)
            p_master = np.asarray(operator.step(t, em.p_tip_true), dtype=float)
            # ------------------------------------------------ forbidden region
            if tracked is not None:
                k = seq.frame_index(t - scene.surface_latency_s)
                if k > st["last_frame"]:
                    st["last_frame"] = k
                    pts = seq.points_near(k, p_master, scene.patch_half_width_m)
                    tracked.update_surface(seq.t_s[k], pts, confidence=float(seq.confidence[k]), lost=bool(seq.lost[k]))
                out_f = tracked.step(t, p_master)
                if guidance is not None:
                    out_f = tracked.apply(guidance.apply(p_master))
                used_fixture = tracked.fixture
            else:
                if surf.moving:
                    q, n = surf.tangent_plane(t, p_master)
                    if lead > 0.0:  # anticipate the surface's motion ("rising": only toward the tip, never relax early)
                        q_l, n_l = surf.tangent_plane(t + lead, p_master)
                        if scene.fixture_lead_mode == "both" or float((q_l - q) @ n) > 0.0:
                            q, n = q_l, n_l
                    used_fixture = ForbiddenRegionFixture.below_surface(q, n, wall)
                else:
                    q, n = geo.surface_center, geo.normal_out
                    used_fixture = fixed_fixture
                p_cmd = p_master if g_depth is None else p_master - (float((p_master - q) @ n) + g_depth) * n
                out_f = used_fixture.apply(p_cmd)
            p_des = out_f.p_tip_adjusted_world
            # ------------------------------------------------ tip
            p_tip, d_tip, t_tip = em.p_tip, em.tip_direction, em.t_tip_s
            if controller == "flex_oracle":
                p_tip, d_tip = sensors.rod.point_at(sensors.solution, cfg.rod_length_m)
                d_wrist, p_wrist = sensors.rod.wrist_tangent(sensors.solution), em.p_wrist_true
            else:
                d_wrist, p_wrist = em.wrist_direction, em.p_wrist
            if fusion is not None:
                fusion.em(t, em.p_tip)
                p_tip, t_tip = fusion.estimate(t), t
                if not scene.sources.em:
                    d_tip = None
            inputs = FlexionControlInputs(p_des, p_wrist, d_wrist, geo.p_port, p_tip, d_tip, em.t_wrist_s, t_tip)
            out, so = supervised_wrist_command(
                t, ctrl, monitor, inputs, em.p_wrist_true, em.t_wrist_s, fallbacks, events
            )
            k = st["k"]
            if k < n_max:
                true_beyond = surf.depth(t, em.p_tip_true) - wall
                S["t"][k] = t
                S["depth"][k] = true_beyond
                S["wall_err"][k] = true_beyond - used_fixture.depth_beyond(em.p_tip_true)
                S["tip_err"][k] = float((em.p_tip_true - out.p_tip_world) @ n_in)
                L["true"][k], L["used"][k], L["master"][k] = em.p_tip_true, out.p_tip_world, p_master
                cons[k] = tracked is not None and tracked.mode == "conservative"
                st["k"] = k + 1
            st["force"] = max(st["force"], em.tip_force_n)
            straight_tip = shaft.tip_position(em.p_wrist_true, geo.p_port)  # eq. (4): where a rigid rod's tip would be
            st["flex"] = max(st["flex"], float(np.linalg.norm(em.p_tip_true - straight_tip)))
            return so.p_wrist_setpoint_world

    loop = MultiRateLoop(cfg.servo_rate_hz)
    if fusion is not None:
        loop.add("camera", _Camera(), scene.sources.vision_rate_hz, lambda t, bus: None)
    loop.add("outer", _Outer(), cfg.sensor_rate_hz, lambda t, bus: bus, initial=p_w0.copy())
    loop.add("plant", plant, cfg.servo_rate_hz, lambda t, bus: WristInputs(bus["outer"]), initial=plant.outputs())
    if fusion is not None:
        loop.add("kin", _Kinematics(), scene.sources.kinematics_rate_hz, lambda t, bus: bus)
    loop.run(duration_s)

    k = st["k"]
    counts = {}
    if fusion is not None:
        for name in ("em", "vision", "kinematics"):
            counts[f"{name}_accepted"] = fusion.accepted[name]
            counts[f"{name}_rejected"] = fusion.rejected[name]
        counts["vision_frames_dropped"] = vision.n_rejected
    return ImageGuidedLog(
        t_s=S["t"][:k].copy(), p_tip_true=L["true"][:k].copy(), p_tip_used=L["used"][:k].copy(), p_master=L["master"][:k].copy(),
        depth_beyond_wall_m=S["depth"][:k].copy(), wall_error_m=S["wall_err"][:k].copy(), tip_error_normal_m=S["tip_err"][:k].copy(),
        conservative=cons[:k].copy(), fallbacks=fallbacks, safety_events=events, safety_state_final=monitor.state.value,
        rod_not_converged=sensors.not_converged, max_tip_force_n=st["force"], max_flexion_m=st["flex"],
        surface_bad_frames=0 if tracked is None else tracked.n_bad_frames, surface_frames=0 if tracked is None else tracked.n_frames,
        surface_rmse_px=math.nan if seq is None else seq.disparity_rmse_px,
        fusion_counts=counts, variant_used=variant,
    )  # fmt: skip
