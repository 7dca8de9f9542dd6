"""The integrated image-guided study: flexion-corrected control with a vision-defined, moving forbidden region.

Grid: surface (static, breathing) x fixture source (true surface, tracked surface) x controller (the four of
Beasley & Howe, ``flex_fused`` = Flex-Track on the Kalman-fused tip, ``flex_oracle`` = Flex-Track on the
exact tip: the model-error floor) x subjects (3 x 20 s; ``--quick``: 1 x 5 s). Bench, scene, sources:
:mod:`trocar.sim.image_guided.bench`. Metrics as the flexion study (:func:`trocar.studies.flexion.trial_metrics`,
true tip against the true moving wall), plus an exact per-sample decomposition of the incursion at its
deepest sample::

    depth beyond the true wall = wall error (wall in use deeper than the true wall at the tip)
                               + tip error (true tip deeper than the tip the controller used, along the normal)
                               + control residual (the controller's own tip beyond its own wall: Jacobian/model,
                                 dynamics, tissue)

and a configuration-level one for the Flex family: model = Flex-oracle on the true surface, tip = Flex-fused
minus Flex-oracle (true surface), surface tracking = Flex-fused tracked minus true.

``summary.json``: one key per configuration ``"<surface>/<fixture>/<controller>"`` with
``max_depth_mm_mean``, ``time_in_region_pct`` (and sds, areas, error rms); ``decomposition``; ``goal``.
"""

from __future__ import annotations

import math

import numpy as np

from trocar.runner import Trace, TrialOutput
from trocar.sim.flexion.plant import BenchConfig, BenchGeometry
from trocar.sim.image_guided.bench import FIXTURE_SOURCES, IG_CONTROLLERS, ImageGuidedConfig, run_image_guided_trial
from trocar.sim.image_guided.scene import SURFACE_KINDS, BreathingSurface, track_surface_sequence
from trocar.sim.image_guided.tips import TipSourceConfig
from trocar.studies.flexion import LABELS as FLEXION_LABELS
from trocar.studies.flexion import subject_traits, synthetic_subject, trial_metrics

#: The controllers' names: the flexion study's four, then the two of this study.
LABELS = {**FLEXION_LABELS, "flex_fused": "Flex-Fused", "flex_oracle": "Flex-oracle (exact tip)"}


SHORT = {
    "straight_calculate": "SC",
    "straight_track": "ST",
    "flex_calculate": "FC",
    "flex_track": "FT",
    "flex_fused": "FF",
    "flex_oracle": "FO",
}


OPTIONS = {
    "subjects": 3,
    "population_seed": 0,
    "surface_prediction": "linear",
    "surface_dropout": "none",
    "em": True,
    "vision": True,
    "kinematics": True,
    "respiration_amp_mm": 2.0,
    "camera_width": 160,
    "guidance_depth_mm": None,
    "fixture_lead_ms": "auto",
    "fixture_lead_mode": "rising",
    "vision_model": "rendered",
}


DROPOUTS = {"none": (), "smoke": ((3.0, 3.5), (12.0, 12.3))}


PAPER = {
    "flex_track_max_depth_mm": "1.0 +- 0.5 (Beasley & Howe, static plane)",
    "straight_calculate_max_depth_mm": "6.0 +- 0.5",
    "goal": "fused tip + tracked breathing surface within 1.5x of Flex-Track on the static plane with perfect "
    "knowledge (our goal)",
}


def config_key(surface: str, fixture: str, controller: str) -> str:
    return f"{surface}/{fixture}/{controller}"


def _bool(v) -> bool:
    if isinstance(v, str):
        return v.strip().lower() in ("1", "true", "yes", "on")
    return bool(v)


def grid(quick: bool, **options) -> dict:
    """Surface x fixture x controller x subject (1 subject x 5 s when ``quick``, else ``subjects`` x 20 s)."""
    n = 1 if quick else int(options.get("subjects", OPTIONS["subjects"]))
    if n < 1:
        raise ValueError(f"Expected subjects >= 1, got {n}")
    return {
        "surface": list(SURFACE_KINDS),
        "fixture": list(FIXTURE_SOURCES),
        "controller": list(IG_CONTROLLERS),
        "subject": list(range(n)),
        "trial_s": [5.0 if quick else 20.0],
    }


def check_options(options: dict) -> None:
    """Every option value checked before any trial runs (``Study.check_options``; raises ValueError)."""
    _scene({**OPTIONS, **options, "surface": SURFACE_KINDS[0], "fixture": FIXTURE_SOURCES[0], "subject": 0})


def _scene(params: dict) -> ImageGuidedConfig:
    drop = str(params.get("surface_dropout", "none"))
    if drop not in DROPOUTS:
        raise ValueError(f"Expected surface_dropout in {tuple(DROPOUTS)}, got {drop!r}")
    src = TipSourceConfig(
        em=_bool(params.get("em", True)),
        vision=_bool(params.get("vision", True)),
        kinematics=_bool(params.get("kinematics", True)),
    )
    return ImageGuidedConfig(
        surface=params["surface"],
        fixture_source=params["fixture"],
        sources=src,
        respiration_amp_m=1e-3 * float(params.get("respiration_amp_mm", 2.0)),
        surface_seed=1000 * int(params.get("population_seed", 0)) + int(params["subject"]),
        camera_width=int(params.get("camera_width", 160)),
        surface_dropouts=DROPOUTS[drop],
        surface_prediction=str(params.get("surface_prediction", "linear")),
        guidance_depth_m=None if params.get("guidance_depth_mm") is None else 1e-3 * float(params["guidance_depth_mm"]),
        fixture_lead_s=_lead_s(params.get("fixture_lead_ms", "auto")),
        fixture_lead_mode=str(params.get("fixture_lead_mode", "rising")),
        vision_model=str(params.get("vision_model", "rendered")),
    )


def _lead_s(value) -> float | None:
    """``"auto"`` (the loop's lag, :func:`trocar.sim.image_guided.bench.loop_lag_s`) or a lead in ms."""
    if value is None or str(value).strip().lower() == "auto":
        return None
    try:
        ms = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"Expected fixture_lead_ms 'auto' or a number of ms in [0, 500], got {value!r}") from None
    if not (0.0 <= ms <= 500.0):
        raise ValueError(f"Expected fixture_lead_ms 'auto' or a number of ms in [0, 500], got {value!r}")
    return 1e-3 * ms


def run_trial_log(params: dict, rng: np.random.Generator):
    """The bench log and geometry of one trial: the flexion study's subject
    (:func:`trocar.studies.flexion.synthetic_subject`) on the image-guided bench of the trial's scene."""
    cfg = BenchConfig()
    geo = BenchGeometry.from_config(cfg)
    traits = subject_traits(params["subject"], params.get("population_seed", 0))
    op_rng, sensor_rng = rng.spawn(2)
    op = synthetic_subject(traits, op_rng, geo, cfg)
    log = run_image_guided_trial(
        params["controller"], op, sensor_rng, duration_s=float(params["trial_s"]), cfg=cfg, scene=_scene(params)
    )
    return log, geo


def _stats(x: np.ndarray, prefix: str) -> dict:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {f"{prefix}_rms_mm": math.nan, f"{prefix}_max_mm": math.nan, f"{prefix}_mean_mm": math.nan}
    return {
        f"{prefix}_rms_mm": 1e3 * float(np.sqrt(np.mean(x**2))),
        f"{prefix}_max_mm": 1e3 * float(x.max()),
        f"{prefix}_mean_mm": 1e3 * float(x.mean()),
    }


#: the per-tick trace of an image-guided trial (one row per 144 Hz EM update; SI units, world frame); a column
#: the bench's log does not carry (an older log) is left out
TRACE_COLUMNS = {
    "t_s": "simulation time of the EM update (s)",
    "p_tip_true_world_x/_y/_z": "true tip of the flexing rod (m)",
    "p_tip_used_world_x/_y/_z": "the tip the controller used: EM, fused or exact (m; NaN on hold)",
    "p_tip_desired_world_x/_y/_z": "the command after the fixture (m)",
    "p_master_world_x/_y/_z": "the subject's command before the fixture (m)",
    "p_wrist_world_x/_y/_z": "the true wrist, where the rod was solved (m)",
    "p_wrist_measured_world_x/_y/_z": "the wrist the controller used (m)",
    "p_wrist_setpoint_world_x/_y/_z": "the setpoint the safety monitor sent to the wrist's PD loop (m)",
    "p_wall_world_x/_y/_z": "the true (moving) wall under the true tip: the surface's tangent-plane point minus 6 mm "
    "along its normal (m)",
    "n_wall_world_x/_y/_z": "the true surface's unit normal there, out of the tissue",
    "depth_beyond_wall_m": "true tip beyond the true moving wall (m; > 0 inside)",
    "wall_error_m": "how much deeper the wall in use is than the true wall at the true tip (m; > 0 unsafe)",
    "tip_error_normal_m": "how much deeper the true tip is than the tip in use (m; > 0 unsafe)",
    "conservative": "the tracked-surface fixture is in conservative mode (bool)",
    "fallback": "the controller's fallback at that update ('' none)",
    "safety_state": "the safety monitor's state after that update (ENABLED, HOLD, FAULT)",
    "safety_event": "the safety monitor's event at that update ('' none)",
    "hold": "the controller held its previous setpoint (bool)",
    "fixture_mode": "the fixture's mode at that update",
}


def image_guided_trace(log, geo: BenchGeometry, params: dict) -> Trace:
    """The per-tick :class:`~trocar.runner.Trace` of an image-guided bench log (:data:`TRACE_COLUMNS`)."""
    cfg = BenchConfig()
    sc = _scene(params)
    surf = BreathingSurface.for_bench(
        geo, sc.surface, respiration_amp_m=sc.respiration_amp_m, heart_amp_m=sc.heart_amp_m
    )
    k = len(log.t_s)
    p_wall, n_wall = np.empty((k, 3)), np.empty((k, 3))
    for i in range(k):
        q, n = surf.tangent_plane(float(log.t_s[i]), log.p_tip_true[i])
        p_wall[i], n_wall[i] = q - cfg.wall_depth_m * n, n
    scene = {
        "study": "image-guided",
        "controller": str(params.get("controller")),
        "surface": sc.surface,
        "fixture": sc.fixture_source,
        "rate_hz": float(cfg.sensor_rate_hz),
        "p_port_world": geo.p_port.tolist(),
        "surface_center_world": geo.surface_center.tolist(),
        "normal_out_world": geo.normal_out.tolist(),
        "wall_depth_m": float(cfg.wall_depth_m),
        "wall_moving": bool(surf.moving),
        "rod_length_m": float(cfg.rod_length_m),
        "rod_diameter_m": float(cfg.rod_diameter_m),
    }
    frames = _camera_frames(sc, params, float(log.t_s[-1]) if k else 0.0, scene)
    tr = Trace.from_arrays(
        scene,
        {
            "t_s": log.t_s,
            "p_tip_true_world": log.p_tip_true,
            "p_tip_used_world": log.p_tip_used,
            "p_tip_desired_world": getattr(log, "p_tip_desired_world", None),
            "p_master_world": log.p_master,
            "p_wrist_world": getattr(log, "p_wrist_world", None),
            "p_wrist_measured_world": getattr(log, "p_wrist_measured_world", None),
            "p_wrist_setpoint_world": getattr(log, "p_wrist_setpoint_world", None),
            "p_wall_world": p_wall,
            "n_wall_world": n_wall,
            "depth_beyond_wall_m": log.depth_beyond_wall_m,
            "wall_error_m": log.wall_error_m,
            "tip_error_normal_m": log.tip_error_normal_m,
            "conservative": np.asarray(log.conservative, dtype=bool),
            "fallback": getattr(log, "fallback", None),
            "safety_state": getattr(log, "safety_state", None),
            "safety_event": getattr(log, "safety_event", None),
            "hold": getattr(log, "hold", None),
            "fixture_mode": getattr(log, "fixture_mode", None),
        },
    )
    return Trace(tr.columns, tr.scene, frames)


SURFACE_GRID = 9  # tracked-surface mesh: SURFACE_GRID x SURFACE_GRID points over the tracker's ROI


def _camera_frames(sc: ImageGuidedConfig, params: dict, t_end_s: float, scene: dict) -> dict | None:
    """The endoscope frames of a trial that rendered them (tracked fixture, or Flex-Fused with the rendered tool
    tracker): the sequence the bench tracked (the same cached call, so no second rendering), cut at the trial's
    end: left / right images as the surface tracker saw them (without the rod: the tool tracker's renders of
    the rod are not kept) and the tracked B-spline surface on a grid over the ROI in the world (NaN when lost).
    Adds the camera's intrinsics and pose to ``scene["camera"]``."""
    rendered_tool = params.get("controller") == "flex_fused" and sc.vision_model == "rendered" and sc.sources.vision
    if sc.fixture_source != "tracked" and not rendered_tool:
        return None
    from trocar.perception import bspline_basis

    seq = track_surface_sequence(
        sc.surface,
        float(params["trial_s"]) + 0.1,
        sc.surface_seed,
        dropouts=sc.surface_dropouts,
        width=sc.camera_width,
        working_distance_m=sc.working_distance_m,
        noise_sigma=sc.camera_noise_sigma,
        respiration_amp_m=sc.respiration_amp_m,
        heart_amp_m=sc.heart_amp_m,
    )
    if seq.frames_left is None:
        return None
    keep = seq.t_s <= t_end_s + 1e-9
    cam, (x0, y0, w, h) = seq.camera, seq.roi
    us = np.linspace(x0, x0 + w - 1, SURFACE_GRID)
    vs = np.linspace(y0, y0 + h - 1, SURFACE_GRID)
    n, m = seq.control_points.shape[1:]
    Bu = bspline_basis(us - x0, max(w - 1, 1), m, seq.degree)
    Bv = bspline_basis(vs - y0, max(h - 1, 1), n, seq.degree)
    V, U = np.meshgrid(vs, us, indexing="ij")
    grids = np.full((int(keep.sum()), SURFACE_GRID, SURFACE_GRID, 3), np.nan)
    for i in np.nonzero(keep)[0]:
        if not seq.lost[i]:
            pts = cam.points_from_disparity(Bv @ seq.control_points[i] @ Bu.T, U, V).reshape(-1, 3)
            grids[i] = seq.pose.to_world(pts).reshape(SURFACE_GRID, SURFACE_GRID, 3)
    scene["camera"] = {
        "f_px": float(cam.f_px),
        "cx_px": float(cam.cx_px),
        "cy_px": float(cam.cy_px),
        "cx_right_px": None if cam.cx_right_px is None else float(cam.cx_right_px),
        "baseline_m": float(cam.baseline_m),
        "width": int(cam.width),
        "height": int(cam.height),
        "center_world": seq.pose.center_world.tolist(),
        "R_world_cam": seq.pose.R_world_cam.tolist(),
        "rate_hz": 30.0,
        "frame_stamp": "capture time",
    }
    return {
        "t_s": seq.t_s[keep],
        "left": seq.frames_left[keep],
        "right": seq.frames_right[keep],
        "surface_world": grids,
    }


def trial(params: dict, rng: np.random.Generator, trace: bool = False):
    """One configuration x one subject: flat scalars (with ``trace``: a :class:`~trocar.runner.TrialOutput` of
    the same record and the per-tick :func:`image_guided_trace`)."""
    log, geo = run_trial_log(params, rng)
    rec = trial_metrics(log.t_s, log.p_tip_true, log.depth_beyond_wall_m, geo)
    d = log.depth_beyond_wall_m
    i = int(np.nanargmax(d)) if d.size else 0
    we = float(log.wall_error_m[i]) if np.isfinite(log.wall_error_m[i]) else 0.0
    te = float(log.tip_error_normal_m[i]) if np.isfinite(log.tip_error_normal_m[i]) else 0.0
    rec.update(
        at_max_wall_error_mm=1e3 * we,
        at_max_tip_error_mm=1e3 * te,
        at_max_control_mm=1e3 * (float(d[i]) - we - te),
        at_max_t_s=float(log.t_s[i]) if d.size else 0.0,
        **_stats(np.where(log.conservative, np.nan, log.wall_error_m), "wall_error"),
        **_stats(log.tip_error_normal_m, "tip_error"),
        conservative_pct=100.0 * float(np.mean(log.conservative)) if log.conservative.size else 0.0,
        surface_bad_frames=int(log.surface_bad_frames),
        surface_frames=int(log.surface_frames),
        surface_rmse_px=float(log.surface_rmse_px),
        fallback_tip_invalid=int(log.fallbacks.get("tip_invalid", 0)),
        fallback_fit_failed=int(log.fallbacks.get("fit_failed", 0)),
        controller_holds=int(sum(v for k, v in log.fallbacks.items() if k not in ("tip_invalid", "fit_failed"))),
        safety_faults=int(log.safety_events.get("fault", 0)),
        safety_state_final=log.safety_state_final,
        rod_not_converged=int(log.rod_not_converged),
        max_flexion_mm=1e3 * log.max_flexion_m,
        max_tip_force_n=log.max_tip_force_n,
        variant_used=log.variant_used,
        samples=int(len(log.t_s)),
    )
    for k in ("em_accepted", "vision_accepted", "kinematics_accepted", "vision_frames_dropped"):
        rec[f"fusion_{k}"] = int(log.fusion_counts.get(k, 0))
    rec.update({k: params.get(k, v) for k, v in OPTIONS.items() if k != "subjects"})
    if trace:
        return TrialOutput(rec, image_guided_trace(log, geo, params))
    return rec
