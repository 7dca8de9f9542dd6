"""Tool tracking fused with kinematics (Hager et al., sec. IV-C and V-A/V-B, Fig. 9-13, 17).

``trocar reproduce vision-tool [--quick] --out DIR``

Trials: sequence x repeat.  Sequences (:mod:`trocar.sim.render.tool_sequences`): ``retina`` -- the
green cylinder over the retina phantom, tracked by the colour tracker (IV-C.1); ``tissue`` --
the metallic tool with jaws and highlights over tissue, tracked by the multi-template SSD
tracker (IV-C.2).  Each sequence has a fast segment (``fast_factor`` = 2.5x the typical speed,
the paper's stress test), a tissue flap occluding the tip, and (tissue) two specular dropouts;
the kinematic stream (100 Hz) carries a constant 5 mm offset along +y (Fig. 17) and noise.

Pipeline per trial (:func:`track_sequence`, on :func:`trocar.perception.tool_pipeline.track_tool_sequence`): the
kinematics update a :class:`~trocar.perception.kalman.ToolKalmanFilter` at their own timestamps; at each video frame the
filter's prediction (and the kinematic axis angles) place the tracker's warped window in both images; if the match
passes (colour: fill and jump tests; template: ratio ``>= epsilon``; both: the stereo row check) the triangulated tip
updates the filter, unless the Mahalanobis gate rejects it; otherwise the filter coasts on the kinematics.  The first
frame is the user's selection (the exact tool mask and tip) that initialises the colour models and gives the first
visual fix.  The template tracker's ``epsilon`` comes from a calibration phase on a separate clean sequence (mean - 3
std of the matched ratio).

Errors per video frame against the exact ground truth: pixels -- distance of the estimate's
projection into the left image from the true tip pixel; millimetres -- 3-D distance.
Sources: ``vision`` (the tracker's triangulated tip on the frames where its match passed),
``kinematics`` (latest kinematic report, offset included), ``fused`` (the filter after the
frame's update).  ``rejected_frame_pct``: frames whose visual measurement was not used
(tracker failure, stereo check or gate).
"""

from __future__ import annotations

import math

import numpy as np

from trocar.perception.tool_color import StereoColourTracker
from trocar.perception.tool_pipeline import axis_from_angles, foreshortening, predicted_image_pose, track_tool_sequence
from trocar.perception.tool_template import StereoTemplateTracker, estimate_epsilon
from trocar.sim.render.tool_render import render_templates
from trocar.sim.render.tool_sequences import retina_tool_sequence, tissue_tool_sequence

SEQUENCES = ("retina", "tissue")


SOURCES = ("vision", "kinematics", "fused")


#: Why a frame's visual measurement was or was not used (tracker, stereo check, filter gate).
REASONS = (
    "ok",
    "jump",
    "low_fill",
    "no_edge",
    "outside",
    "ratio",
    "stereo_check",
    "disparity",
    "gated",
    "stale",
    "future",
    "non_finite",
    "singular",
)


OPTIONS = {
    "duration_s": 10.0,
    "quick_duration_s": 4.0,
    "repeats": 3,
    "fast_factor": 2.5,
    "offset_mm": 5.0,
    "kinematics_rate_hz": 100.0,
    "kinematics_noise_mm": 0.2,
    "alpha": 0.9,
    "gate_probability": 0.999,
    "q_acc": 0.05,
    "q_bias": 1e-9,
}


PAPER = {
    "tool_tracking_error_px": "about 1",
    "offset_mm": 5.0,
    "video_rate_fps": 30.0,
    "fast_motion": "2-3x faster than typical",
    "failures": "two regions of incorrect data (specularity), reported and replaced by corrected kinematics",
    "calibration_error_mm": 2.5,
}


# ----------------------------------------------------------------------------- sequences and pipeline
def make_sequence(
    name: str,
    rng: np.random.Generator,
    *,
    duration_s: float,
    fast_factor: float = 2.5,
    offset_mm: float = 5.0,
    kinematics_rate_hz: float = 100.0,
    kinematics_noise_mm: float = 0.2,
    events: bool = True,
):
    """A study sequence with its events scaled to the duration: fast segment at 40-60 %,
    occlusion at 70-76 %, specular dropouts (tissue) at 20-25 % and 85-90 %."""
    D = float(duration_s)
    kw = dict(
        duration_s=D,
        kinematics_rate_hz=kinematics_rate_hz,
        offset_m=(0.0, offset_mm * 1e-3, 0.0),
        kinematics_noise_m=kinematics_noise_mm * 1e-3,
        fast_factor=fast_factor if events else 1.0,
        fast_window_s=(0.4 * D, 0.6 * D),
        occlusions_s=((0.7 * D, 0.76 * D),) if events else (),
    )
    if name == "retina":
        return retina_tool_sequence(rng, **kw)
    if name == "tissue":
        spec = ((0.2 * D, 0.25 * D), (0.85 * D, 0.9 * D)) if events else ()
        return tissue_tool_sequence(rng, specular_s=spec, **kw)
    raise ValueError(f"Expected sequence in {SEQUENCES}, got {name!r}")


def _calibrate_epsilon(cam, templates, rng, duration_s=3.0):
    """The per-tool test phase: match on a clean sequence (no occlusion, no dropout) at the true
    tip but with the *kinematic* (noisy) orientation, as in tracking; epsilon = mean - 3 std."""
    cal = make_sequence("tissue", rng, duration_s=duration_s, events=False)
    tr = StereoTemplateTracker(cam, templates, templates, epsilon=0.0)
    ratios = []
    for k in range(0, len(cal), 3):
        jk = max(int(np.searchsorted(cal.t_kin_s, cal.t_s[k], side="right")) - 1, 0)
        phi, elev, roll = cal.angles_kin_rad[jk]
        axis = axis_from_angles(phi, elev)
        p = cal.p_tip_m[k]
        _, al = predicted_image_pose(cam, p, axis, False)
        _, ar = predicted_image_pose(cam, p, axis, True)
        left, right = cal.frame(k)
        fl = (foreshortening(p, axis), foreshortening(p, axis, True, cam.baseline_m))
        _, ml, mr = tr.track(left, right, cal.uv_left[k], al, cal.uv_right[k], ar, p[2], elev, roll, foreshortening=fl)
        ratios += [ml.ratio, mr.ratio]
    return estimate_epsilon(ratios), ratios


def track_sequence(
    seq,
    rng: np.random.Generator,
    *,
    alpha=0.9,
    gate_probability=0.999,
    q_acc=0.05,
    q_bias=1e-9,
    kinematics_noise_mm=0.2,
    keep_frames: tuple = (),
):
    """The study's tracker on a sequence, run through :func:`trocar.perception.tool_pipeline.track_tool_sequence`.

    Colour sequences: a :class:`~trocar.perception.tool_color.StereoColourTracker` (``alpha``); template
    sequences: the templates rendered for the sequence's tool and ``epsilon`` from a calibration phase on a
    separate clean sequence drawn from ``rng`` (:func:`_calibrate_epsilon`). Returns the pipeline's dict
    plus ``epsilon`` (NaN for the colour tracker).
    """
    cam = seq.camera
    epsilon = math.nan
    if seq.colour:
        tracker = StereoColourTracker(cam, alpha=alpha)
    else:
        templates = render_templates(cam, seq.model)
        epsilon, _ = _calibrate_epsilon(cam, templates, rng)
        tracker = StereoTemplateTracker(cam, templates, templates, epsilon=epsilon)
    out = track_tool_sequence(
        seq,
        tracker,
        gate_probability=gate_probability,
        q_acc=q_acc,
        q_bias=q_bias,
        kinematics_noise_mm=kinematics_noise_mm,
        keep_frames=keep_frames,
    )
    out["epsilon"] = epsilon
    return out


# ----------------------------------------------------------------------------- study contract
def grid(quick: bool, **options):
    o = {**OPTIONS, **options}
    return {
        "sequence": list(SEQUENCES),
        "length_s": [float(o["quick_duration_s"])] if quick else [float(o["duration_s"])],
        "repeat": [0] if quick else list(range(int(o["repeats"]))),
    }


def _trace(x, nd=3):
    return ",".join("nan" if not np.isfinite(v) else f"{v:.{nd}f}" for v in x)


def trial(params, rng):
    o = {**OPTIONS, **params}
    seq_seed = int(rng.integers(0, 2**31))
    seq = make_sequence(
        o["sequence"],
        np.random.default_rng(seq_seed),
        duration_s=float(o["length_s"]),
        fast_factor=float(o["fast_factor"]),
        offset_mm=float(o["offset_mm"]),
        kinematics_rate_hz=float(o["kinematics_rate_hz"]),
        kinematics_noise_mm=float(o["kinematics_noise_mm"]),
    )
    out = track_sequence(
        seq,
        rng,
        alpha=float(o["alpha"]),
        gate_probability=float(o["gate_probability"]),
        q_acc=float(o["q_acc"]),
        q_bias=float(o["q_bias"]),
        kinematics_noise_mm=float(o["kinematics_noise_mm"]),
    )
    gt_uv = seq.uv_left
    gt_p = seq.p_tip_m
    rec = {
        "sequence_seed": seq_seed,
        "frames": len(seq),
        "tracker": "colour" if seq.colour else "template",
        "epsilon": float(out["epsilon"]),
    }
    dropout = seq.occluded | seq.specular_dropout
    for name, P in (("vision", out["p_vision"]), ("kinematics", out["p_kin"]), ("fused", out["p_fused"])):
        e_px = np.hypot(*(out["uv"][name] - gt_uv).T)
        e_mm = np.linalg.norm(P - gt_p, axis=1) * 1e3
        ok = np.isfinite(e_mm)
        rec[f"{name}_frames"] = int(ok.sum())
        rec[f"{name}_px_median"] = float(np.median(e_px[ok])) if ok.any() else math.nan
        rec[f"{name}_mm_ms"] = float(np.mean(e_mm[ok] ** 2)) if ok.any() else math.nan
        rec[f"{name}_mm_rms"] = math.sqrt(rec[f"{name}_mm_ms"]) if ok.any() else math.nan
        fast = ok & seq.fast
        rec[f"{name}_fast_px_median"] = float(np.median(e_px[fast])) if fast.any() else math.nan
        rec[f"{name}_trace_mm"] = _trace(e_mm, 3)
        rec[f"{name}_trace_y_mm"] = _trace(P[:, 1] * 1e3, 3)
    e_f = np.linalg.norm(out["p_fused"] - gt_p, axis=1) * 1e3
    rec["fused_max_mm_dropout"] = float(e_f[dropout].max()) if dropout.any() else math.nan
    rec["fused_max_mm"] = float(e_f.max())
    rec["fused_max_mm_after_1s"] = float(e_f[seq.t_s >= 1.0].max()) if np.any(seq.t_s >= 1.0) else math.nan
    rec["rejected_frame_pct"] = float(100.0 * (1.0 - out["vision_used"].mean()))
    rec["rejected_in_dropout_pct"] = (
        float(100.0 * (1.0 - out["vision_used"][dropout].mean())) if dropout.any() else math.nan
    )
    rec["rejected_outside_dropout_pct"] = float(100.0 * (1.0 - out["vision_used"][~dropout].mean()))
    rec["dropout_frames"] = int(dropout.sum())
    b = out["offset_m"] * 1e3
    rec.update(
        offset_x_mm=float(b[0]),
        offset_y_mm=float(b[1]),
        offset_z_mm=float(b[2]),
        offset_norm_mm=float(np.linalg.norm(b)),
        offset_true_mm=float(o["offset_mm"]),
    )
    reasons = out["reason"]
    for r in REASONS:
        rec[f"reason_{r}"] = int(sum(1 for x in reasons if x == r))
    rec["reason_other"] = int(sum(1 for x in reasons if x not in REASONS))
    rec["truth_trace_y_mm"] = _trace(gt_p[:, 1] * 1e3, 3)
    rec["dropout_trace"] = "".join("1" if d else "0" for d in dropout)
    rec["used_trace"] = "".join("1" if u else "0" for u in out["vision_used"])
    return rec


def write_overlay_sequence(
    out_dir, sequence: str = "tissue", seed: int = 0, *, duration_s: float = 4.0, every: int = 2, fps: float = 15.0
) -> list:
    """Run the pipeline on one sequence and write overlay PNG frames and ``overlay.gif`` to ``out_dir``.

    Marks: truth (white), vision (cyan, when accepted), kinematics (red), fused (yellow).
    Returns the list of written paths.
    """
    from pathlib import Path

    from trocar.perception.overlay import OverlayMark, draw_tool_overlay
    from trocar.sim.render.tool_sequences import save_gif, save_png

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    seq = make_sequence(sequence, np.random.default_rng(seed), duration_s=duration_s)
    keep = tuple(range(0, len(seq), every))
    res = track_sequence(seq, np.random.default_rng(seed + 1), keep_frames=keep)
    paths, frames = [], []
    for k in keep:
        left, _, mk = res["frames"][k]
        marks = [
            OverlayMark("truth", seq.uv_left[k], seq.angle_left[k]),
            OverlayMark("kinematics", mk["kin"]),
            OverlayMark("fused", mk["fused"]),
        ]
        if mk["vision"] is not None:
            marks.insert(1, OverlayMark("vision", mk["vision"], mk["angle"]))
        img = draw_tool_overlay(left, marks)
        p = out / f"overlay_{sequence}_{k:04d}.png"
        save_png(p, img)
        paths.append(p)
        frames.append(img[::2, ::2])
    g = out / f"overlay_{sequence}.gif"
    save_gif(g, frames, fps=fps)
    paths.append(g)
    return paths
