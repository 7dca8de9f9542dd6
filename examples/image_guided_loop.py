"""The image-guided loop as a block diagram: Beasley & Howe's Fig. 2-3 (subject, forbidden region, Jacobian tip
controller, the robot's wrist loop, the flexible rod with its EM tracker) with the vision blocks of Hager et al.
added (an endoscope tracking the breathing silicone's surface, a stereo tool tracker, Kalman fusion of EM + vision +
kinematics). Run: ``python examples/image_guided_loop.py`` (headless, 3-13 s). The study: ``trocar reproduce image-guided``."""

import numpy as np

from trocar.control import SafetyMonitor, TrackedSurfaceSystem
from trocar.control.flexion import controller_for_variant
from trocar.instruments import RigidShaft
from trocar.sim import WristPDPlant
from trocar.sim.flexion.bench import initial_wrist
from trocar.sim.flexion.plant import BenchConfig, BenchGeometry
from trocar.sim.flexion.operator import SyntheticSubject, sample_traits
from trocar.sim.flexion.rod_sensors import RodAndSensors
from trocar.sim.image_guided.bench import loop_lag_s
from trocar.sim.image_guided.scene import (BreathingSilicone, BreathingSurface, EndoscopeCapture, SurfaceFramesSystem,
                                          track_surface_sequence)
from trocar.sim.image_guided.tips import KinematicsSystem, TipFusion, TipFusionSystem, TipSourceConfig, kinematic_tip
from trocar.sim.image_guided.vision import RenderedToolTrackerSystem
from trocar.sim.tip_chain import TipChainSources, add_tip_chain
from trocar.system import DiagramBuilder, Recorder, SimulatedClock

DURATION_S, EM_HZ = 4.0, 144.0
em_rng, vision_rng, kinematics_rng, subject_rng = np.random.default_rng(0).spawn(4)
cfg = BenchConfig()  # the bench of Beasley & Howe II-F: 600 mm rod, port at 460 mm, silicone at 740 mm
geo = BenchGeometry.from_config(cfg)
surface = BreathingSurface.for_bench(geo, "breathing")  # 2 mm at 75/min + heartbeat
frames = track_surface_sequence("breathing", DURATION_S + 0.1, seed=0)  # the endoscope's surface tracking (30 Hz)
p_wrist0 = initial_wrist(cfg, geo)
shaft = RigidShaft(cfg.rod_length_m)
sources = TipSourceConfig(em=True, vision=True, kinematics=True)
subject = SyntheticSubject(sample_traits(subject_rng), subject_rng, surface_center=geo.surface_center, normal_out=geo.normal_out,
                           e_lateral=geo.e_lateral, e_vertical=geo.e_vertical)
wall = TrackedSurfaceSystem(geo.surface_center, geo.normal_out, depth_m=cfg.wall_depth_m, prediction="linear", lead_s=loop_lag_s(cfg),
                            rate_hz=EM_HZ)  # 6 mm beneath the tracked surface

b = DiagramBuilder()  # blocks step in this order within one instant
b.add("endoscope", EndoscopeCapture(rate_hz=30.0))  # the rod in view at each frame
b.add("instrument", RodAndSensors(cfg, geo, BreathingSilicone(cfg, geo, surface), em_rng))  # rod + EM tracker, 144 Hz
b.add("tip_fusion", TipFusionSystem(TipFusion(sources, kinematic_tip(shaft, p_wrist0, geo.p_port))))  # Kalman filter, 1 kHz
b.add("tool_tracker", RenderedToolTrackerSystem("breathing", DURATION_S + 0.1, 0, vision_rng))  # stereo colour tracker, 30 Hz
b.add("subject", subject)  # the surgeon at the master, watching the tip
b.add("surface_tracker", SurfaceFramesSystem(frames, latency_s=1 / 30, rate_hz=EM_HZ))  # tracked points near the command
# Fig. 3's chain (fixture, tip controller, setpoint request, safety monitor), wired in one place for every loop
add_tip_chain(
    b,
    fixture=wall,
    controller=controller_for_variant("flex_track", cfg.rod_length_m, cfg.EI, max_wrist_step_m=cfg.max_wrist_step_m,
                                      straight_tolerance_rad=cfg.straight_tolerance_rad, rate_hz=EM_HZ),
    safety=SafetyMonitor(p_wrist0, max_speed_m_s=cfg.max_wrist_step_m * EM_HZ * 1.5, rate_hz=EM_HZ),
    p_port_world=geo.p_port,
    sources=TipChainSources(
        p_tip_desired_world="subject.p_master_world", p_wrist_world="instrument.p_wrist_world",
        wrist_direction_world="instrument.wrist_direction_world", t_wrist_sample_s="instrument.t_wrist_s",
        p_tip_measured_world="tip_fusion.p_tip_world",  # Track: p_t of eq. (2) is the fused tip
        tip_direction_world="instrument.tip_direction_world", t_tip_sample_s="tip_fusion.t_s",
        p_wrist_measured_world="instrument.p_wrist_servo_world", sample_times_s="instrument.sample_times_s",
    ),
)
b.add("wrist_loop", WristPDPlant(p_wrist0))  # the robot's inner loop, 1 kHz
b.add("kinematics", KinematicsSystem(shaft, geo.p_port, sources.kinematics_noise_m, kinematics_rng))  # straight-rod tip, 1 kHz
b.add("record", Recorder({"t_tip_s": float, "p_tip_true_world": np.ndarray, "conservative": bool}, rate_hz=EM_HZ))

b.connect("instrument", "endoscope")  # the rod's true tip and tangent
b.connect("endoscope", "tool_tracker.view")
b.connect("tip_fusion.p_tip_predicted_world", "tool_tracker.p_tip_predicted_world")  # the tracker's window
b.connect("tool_tracker.t_capture_s", "tip_fusion.t_vision_capture_s")
b.connect("tool_tracker.p_tip_world", "tip_fusion.p_vision_world")
b.connect("tool_tracker.R_world_m2", "tip_fusion.R_vision_m2")
b.connect("instrument.p_tip_world", "tip_fusion.p_em_world")
b.connect("instrument.t_delivered_s", "tip_fusion.t_em_s")
b.connect("kinematics.p_tip_world", "tip_fusion.p_kinematics_world")
b.connect("kinematics.t_sample_s", "tip_fusion.t_kinematics_s")
b.connect("instrument.p_tip_true_world", "subject.p_tip_seen_world")
b.connect("subject.p_master_world", "surface_tracker.p_master_world")
b.connect("surface_tracker", "fixture.surface")
b.connect("safety.p_wrist_setpoint_world", "wrist_loop.p_wrist_setpoint_world")
b.connect("wrist_loop.p_wrist_world", "instrument.p_wrist_servo_world")
b.connect("wrist_loop.p_wrist_world", "kinematics.p_wrist_world")
b.connect("instrument.t_delivered_s", "record.t_tip_s")
b.connect("instrument.p_tip_true_world", "record.p_tip_true_world")
b.connect("fixture.conservative", "record.conservative")
diagram = b.build()  # every connection checked here (names, types, frames and units)

SimulatedClock(diagram, 1000.0).run(DURATION_S)
log = diagram.system("record").arrays()
depth = np.array([surface.depth(t, p) for t, p in zip(log["t_s"], log["p_tip_true_world"])]) - cfg.wall_depth_m
print(f"surface tracked: {len(frames.t_s)} frames, {frames.disparity_rmse_px:.3f} px rms; recorded {len(depth)} EM updates")
print(f"{DURATION_S:g} s: max depth beyond the moving wall {1e3 * max(depth.max(), 0):.2f} mm, "
      f"time in region {100 * np.mean(depth > 0):.0f} %, fixture conservative for {int(log['conservative'].sum())} of "
      f"{len(depth)} updates, fused-tip updates {diagram.system('tip_fusion').fusion.accepted}")
