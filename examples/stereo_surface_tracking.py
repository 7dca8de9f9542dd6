"""Stereo surface tracking of Hager et al. (section IV-B, eqs. (15)-(20)) as a block diagram.

A synthetic chest-like surface breathes and beats (a tilted plane at 0.12 m with a Gaussian bulge:
respiration 75/min, 2 mm, the rat of section V-A; heartbeat 120/min, 0.5 mm, an assumption). A
rectified camera pair renders it at 30 frames/s (uint8, noise-free: the scene is a pure function of
time); the surface tracker fits a cubic B-spline disparity surface (8 x 6 control points) to each
frame by Gauss-Newton on the zero-mean SSD, starting from the previous frame's fit. A recorder logs
the tracked disparity; afterwards each frame is compared with the scene's exact disparity.

Run: python examples/stereo_surface_tracking.py
"""

import numpy as np

from trocar.perception import StereoPair, SurfaceTracker, SurfaceTrackerSystem
from trocar.sim.render.stereo_scenes import deforming_surface_scene
from trocar.system import DiagramBuilder, FunctionSource, Recorder, SimulatedClock

FPS = 30.0  # video rate (section V-A)
DURATION_S = 1.0  # a little over one breath (0.8 s) and two heartbeats
ROI = (60, 20, 240, 200)  # (x, y, width, height) px in the 320 x 240 frames
DISPARITY_RANGE_PX = (-64.0, -16.0)  # paper's sign convention: right column = u + d < u

scene = deforming_surface_scene(np.random.default_rng(0))  # the rng draws the random texture only
cam = scene.camera


def camera(t: float) -> StereoPair:
    frame = scene.render(t, quantize=True)
    return StereoPair(t, frame.left, frame.right)


b = DiagramBuilder()
b.add("camera", FunctionSource(camera, StereoPair, rate_hz=FPS))
b.add("tracker", SurfaceTrackerSystem(SurfaceTracker(ROI, knots=(8, 6), disparity_range=DISPARITY_RANGE_PX)))
b.add("log", Recorder({"t_capture_s": float, "disparity_px": np.ndarray, "confidence": float, "lost": bool}))
b.connect("camera", "tracker.frame")  # event-driven: one fit per new frame
b.fix_input("tracker.prediction", None)  # (a tool tracker's input; the surface tracker needs none)
b.connect("tracker", "log")
diagram = b.build()
SimulatedClock(diagram, FPS).run(DURATION_S - 0.5 / FPS)

log = diagram.system("log").arrays()
x0, y0, w, h = ROI
print(f"Deforming surface, {cam.width} x {cam.height} px, f = {cam.f_px:.0f} px, B = {cam.baseline_m * 1e3:.0f} mm; ROI {w} x {h} px")
print("| frame | t [s] | bulge A(t) [mm] | RMS disparity error [px] | max [px] | centre depth error [mm] | ZNCC | frame 0's fit held [px] |")
print("|---|---|---|---|---|---|---|---|")
rms_all, rms_held, lost = [], [], 0
for k, t in enumerate(log["t_capture_s"]):
    truth = scene.render(t)  # the exact disparity of every left pixel
    gt = truth.disparity[y0 : y0 + h, x0 : x0 + w]
    ok = truth.valid[y0 : y0 + h, x0 : x0 + w] & np.isfinite(log["disparity_px"][k])
    err = log["disparity_px"][k][ok] - gt[ok]
    rms_all.append(np.sqrt(np.mean(err**2)))
    rms_held.append(np.sqrt(np.nanmean((log["disparity_px"][0][ok] - gt[ok]) ** 2)))  # a tracker that stopped
    z_est = cam.depth_from_disparity(log["disparity_px"][k][h // 2, w // 2])
    z_true = truth.depth_m[y0 + h // 2, x0 + w // 2]
    lost += bool(log["lost"][k])
    print(f"| {k} | {t:.3f} | {scene.amplitude(t) * 1e3:+.3f} | {rms_all[-1]:.4f} | {np.abs(err).max():.4f} | "
          f"{(z_est - z_true) * 1e3:+.4f} | {log['confidence'][k]:.3f} | {rms_held[-1]:.4f} |")
print(f"frames {len(rms_all)}, lost {lost}; RMS disparity error: first frame {rms_all[0]:.4f} px, "
      f"worst frame {max(rms_all):.4f} px, over all frames {np.sqrt(np.mean(np.square(rms_all))):.4f} px")
print(f"holding the first frame's fit instead would give up to {max(rms_held):.4f} px (the motion the tracker follows)")
