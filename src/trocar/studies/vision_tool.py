"""Tool tracking fused with kinematics (Hager et al., sec. IV-C and V-A/V-B, Fig. 9-13, 17).

``trocar reproduce vision-tool [--quick] --out DIR``

Trials: sequence x repeat.  Sequences (:mod:`trocar.sim.render.tool_sequences`): ``retina`` -- the
green cylinder over the retina phantom, tracked by the colour tracker (IV-C.1); ``tissue`` --
the metallic tool with jaws and highlights over tissue, tracked by the multi-template SSD
tracker (IV-C.2).  Each sequence has a fast segment (``fast_factor`` = 2.5x the typical speed,
the paper's stress test), a tissue flap occluding the tip, and (tissue) two specular dropouts;
the kinematic stream (100 Hz) carries a constant 5 mm offset along +y (Fig. 17) and noise.

Pipeline per trial (:func:`track_sequence`): the kinematics update a
:class:`~trocar.perception.kalman.ToolKalmanFilter` at their own timestamps; at each video
frame the filter's prediction (and the kinematic axis angles) place the tracker's warped
window in both images; if the match passes (colour: fill and jump tests; template: ratio
``>= epsilon``; both: the stereo row check) the triangulated tip updates the filter, unless
the Mahalanobis gate rejects it; otherwise the filter coasts on the kinematics.  The first
frame is the user's selection (the exact tool mask and tip) that initialises the colour models
and gives the first visual fix.  The template tracker's ``epsilon`` comes from a calibration
phase on a separate clean sequence (mean - 3 std of the matched ratio).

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

from trocar.perception import StereoPair, ToolPrediction, ToolTrackerSystem, TrackerInputs
from trocar.perception.kalman import ToolKalmanFilter
from trocar.perception.tool_color import StereoColourTracker
from trocar.perception.tool_template import StereoTemplateTracker, estimate_epsilon
from trocar.runner import ReportContent, ReportFigure, ReportTable, Study
from trocar.sim.render.tool_sequences import (
    axis_from_angles,
    foreshortening,
    render_templates,
    retina_tool_sequence,
    tissue_tool_sequence,
)

__all__ = ["STUDY", "OPTIONS", "grid", "trial", "summarize", "report", "make_sequence", "track_sequence",
           "write_overlay_sequence"]

SEQUENCES = ("retina", "tissue")
SOURCES = ("vision", "kinematics", "fused")
#: Why a frame's visual measurement was or was not used (tracker, stereo check, filter gate).
REASONS = ("ok", "jump", "low_fill", "no_edge", "outside", "ratio", "stereo_check", "disparity", "gated", "stale", "future",
           "non_finite", "singular")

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


# ----------------------------------------------------------------------------- sequences and pipeline
def make_sequence(name: str, rng: np.random.Generator, *, duration_s: float, fast_factor: float = 2.5,
                  offset_mm: float = 5.0, kinematics_rate_hz: float = 100.0, kinematics_noise_mm: float = 0.2,
                  events: bool = True):
    """A study sequence with its events scaled to the duration: fast segment at 40-60 %,
    occlusion at 70-76 %, specular dropouts (tissue) at 20-25 % and 85-90 %."""
    D = float(duration_s)
    kw = dict(duration_s=D, kinematics_rate_hz=kinematics_rate_hz, offset_m=(0.0, offset_mm * 1e-3, 0.0),
              kinematics_noise_m=kinematics_noise_mm * 1e-3, fast_factor=fast_factor if events else 1.0,
              fast_window_s=(0.4 * D, 0.6 * D), occlusions_s=((0.7 * D, 0.76 * D),) if events else ())
    if name == "retina":
        return retina_tool_sequence(rng, **kw)
    if name == "tissue":
        spec = ((0.2 * D, 0.25 * D), (0.85 * D, 0.9 * D)) if events else ()
        return tissue_tool_sequence(rng, specular_s=spec, **kw)
    raise ValueError(f"Expected sequence in {SEQUENCES}, got {name!r}")


def _project(cam, p, right=False):
    ox = cam.baseline_m if right else 0.0
    cx = cam.cx_right_px if (right and cam.cx_right_px is not None) else cam.cx_px
    return np.array([(p[0] - ox) * cam.f_px / p[2] + cx, p[1] * cam.f_px / p[2] + cam.cy_px])


def _pred_image_pose(cam, p, axis, right):
    uv = _project(cam, p, right)
    d = _project(cam, p + 0.01 * axis, right) - uv
    return uv, math.atan2(d[1], d[0])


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
        _, al = _pred_image_pose(cam, p, axis, False)
        _, ar = _pred_image_pose(cam, p, axis, True)
        left, right = cal.frame(k)
        fl = (foreshortening(p, axis), foreshortening(p, axis, True, cam.baseline_m))
        _, ml, mr = tr.track(left, right, cal.uv_left[k], al, cal.uv_right[k], ar, p[2], elev, roll, foreshortening=fl)
        ratios += [ml.ratio, mr.ratio]
    return estimate_epsilon(ratios), ratios


def track_sequence(seq, rng: np.random.Generator, *, alpha=0.9, gate_probability=0.999, q_acc=0.05, q_bias=1e-9,
                   kinematics_noise_mm=0.2, keep_frames: tuple = ()):
    """Run vision + kinematics + Kalman fusion over a sequence; per-frame arrays (see module doc).

    Returns a dict with ``p_vision`` (NaN where no accepted match), ``p_kin``, ``p_fused``
    (n, 3) m, ``uv_*`` (n, 2) px of the three estimates projected in the left image,
    ``vision_used`` (bool), ``reason`` (list of str), ``offset_m`` (final estimate),
    ``epsilon`` (template tracker), ``frames`` {k: (left, right, marks)} for ``keep_frames``.
    """
    cam = seq.camera
    n = len(seq)
    kf = ToolKalmanFilter(seq.p_kin_m[0], t0_s=float(seq.t_kin_s[0]), sigma_p0_m=0.01, sigma_v0_m_s=0.05,
                          sigma_b0_m=0.01, q_acc=q_acc, q_bias=q_bias, r_kinematics=kinematics_noise_mm * 1e-3,
                          gate_probability=gate_probability)
    epsilon = math.nan
    if seq.colour:
        tracker = StereoColourTracker(cam, alpha=alpha)
    else:
        templates = render_templates(cam, seq.model)
        epsilon, _ = _calibrate_epsilon(cam, templates, rng)
        tracker = StereoTemplateTracker(cam, templates, templates, epsilon=epsilon)
    p_vis = np.full((n, 3), np.nan)
    p_kin = np.zeros((n, 3))
    p_fus = np.zeros((n, 3))
    used = np.zeros(n, bool)
    reasons = []
    frames = {}
    block = None
    ik = 0
    m = len(seq.t_kin_s)
    for k in range(n):
        t = float(seq.t_s[k])
        while ik < m and seq.t_kin_s[ik] <= t:
            kf.update_kinematics(float(seq.t_kin_s[ik]), seq.p_kin_m[ik])
            ik += 1
        kf.predict(t)
        jk = max(ik - 1, 0)
        phi, elev, roll = seq.angles_kin_rad[jk]
        axis = axis_from_angles(phi, elev)
        left, right = seq.frame(k)
        if k == 0:  # the user's selection on the first frame
            tl, al, trr, ar = seq.uv_left[0], seq.angle_left[0], seq.uv_right[0], seq.angle_right[0]
        else:
            p_pred = kf.p_m
            tl, al = _pred_image_pose(cam, p_pred, axis, False)
            trr, ar = _pred_image_pose(cam, p_pred, axis, True)
        tl, trr = np.asarray(tl, dtype=np.float64), np.asarray(trr, dtype=np.float64)
        if seq.colour:
            if k == 0:
                sl, sr = seq.tool_masks(0)
                tracker.init(left, right, sl, sr, tl, al, trr, ar)
            pred = ToolPrediction(tl, float(al), trr, float(ar))
        else:
            p_ref = seq.p_tip_m[0] if k == 0 else kf.p_m
            sig_px = math.sqrt(float(np.max(np.diag(kf.position_covariance())))) * cam.f_px / p_ref[2]
            S = 16 if k == 0 else int(np.clip(math.ceil(3 * sig_px) + 2, 4, 16))
            fs = (foreshortening(p_ref, axis), foreshortening(p_ref, axis, True, cam.baseline_m))
            pred = ToolPrediction(tl, float(al), trr, float(ar), float(p_ref[2]), float(elev), float(roll), search_px=S,
                                  foreshortening_left=fs[0], foreshortening_right=fs[1])  # fmt: skip
        if block is None:  # the tracker as a block (one signature for both trackers), ready after the colour init
            block = ToolTrackerSystem(tracker)
        est = block.step(t, TrackerInputs(StereoPair(t, left, right), pred))
        reason = est.reason
        if est.ok:
            res = kf.update_vision(t, est.p_tip_camera, est.R_camera_m2)
            p_vis[k] = est.p_tip_camera
            used[k] = res.accepted
            if not res.accepted:
                reason = res.reason
        reasons.append(reason)
        p_kin[k] = seq.p_kin_m[jk]
        p_fus[k] = kf.p_m
        if k in keep_frames:
            frames[k] = (left, right, dict(vision=est.tip_left_uv_px if est.ok else None, kin=_project(cam, p_kin[k]),
                                           fused=_project(cam, p_fus[k]), angle=est.angle_left_rad))
    uv = {}
    for name, P in (("vision", p_vis), ("kinematics", p_kin), ("fused", p_fus)):
        with np.errstate(invalid="ignore", divide="ignore"):
            uv[name] = np.stack([P[:, 0] * cam.f_px / P[:, 2] + cam.cx_px, P[:, 1] * cam.f_px / P[:, 2] + cam.cy_px], -1)
    return dict(p_vision=p_vis, p_kin=p_kin, p_fused=p_fus, uv=uv, vision_used=used, reason=reasons, offset_m=kf.b_m,
                epsilon=epsilon, frames=frames)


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
    seq = make_sequence(o["sequence"], np.random.default_rng(seq_seed), duration_s=float(o["length_s"]),
                        fast_factor=float(o["fast_factor"]), offset_mm=float(o["offset_mm"]),
                        kinematics_rate_hz=float(o["kinematics_rate_hz"]), kinematics_noise_mm=float(o["kinematics_noise_mm"]))
    out = track_sequence(seq, rng, alpha=float(o["alpha"]), gate_probability=float(o["gate_probability"]),
                         q_acc=float(o["q_acc"]), q_bias=float(o["q_bias"]), kinematics_noise_mm=float(o["kinematics_noise_mm"]))
    gt_uv = seq.uv_left
    gt_p = seq.p_tip_m
    rec = {"sequence_seed": seq_seed, "frames": len(seq), "tracker": "colour" if seq.colour else "template",
           "epsilon": float(out["epsilon"])}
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
    rec["rejected_in_dropout_pct"] = float(100.0 * (1.0 - out["vision_used"][dropout].mean())) if dropout.any() else math.nan
    rec["rejected_outside_dropout_pct"] = float(100.0 * (1.0 - out["vision_used"][~dropout].mean()))
    rec["dropout_frames"] = int(dropout.sum())
    b = out["offset_m"] * 1e3
    rec.update(offset_x_mm=float(b[0]), offset_y_mm=float(b[1]), offset_z_mm=float(b[2]), offset_norm_mm=float(np.linalg.norm(b)),
               offset_true_mm=float(o["offset_mm"]))
    reasons = out["reason"]
    for r in REASONS:
        rec[f"reason_{r}"] = int(sum(1 for x in reasons if x == r))
    rec["reason_other"] = int(sum(1 for x in reasons if x not in REASONS))
    rec["truth_trace_y_mm"] = _trace(gt_p[:, 1] * 1e3, 3)
    rec["dropout_trace"] = "".join("1" if d else "0" for d in dropout)
    rec["used_trace"] = "".join("1" if u else "0" for u in out["vision_used"])
    return rec


def _pool(rows, name):
    med = [r[f"{name}_px_median"] for r in rows if np.isfinite(r.get(f"{name}_px_median", math.nan))]
    ms = [r[f"{name}_mm_ms"] for r in rows if np.isfinite(r.get(f"{name}_mm_ms", math.nan))]
    return {"tip_error_px_median": float(np.median(med)) if med else None,
            "tip_error_mm_rms": float(math.sqrt(np.mean(ms))) if ms else None}


def summarize(rows):
    out = {name: _pool(rows, name) for name in SOURCES}
    out["rejected_frame_pct"] = float(np.mean([r["rejected_frame_pct"] for r in rows]))
    out["offset_estimate_mm"] = float(np.mean([r["offset_norm_mm"] for r in rows]))
    out["offset_estimate_y_mm"] = float(np.mean([r["offset_y_mm"] for r in rows]))
    out["fused_max_error_in_dropouts_mm"] = float(np.nanmax([r["fused_max_mm_dropout"] for r in rows]))
    by = {}
    for s in SEQUENCES:
        rs = [r for r in rows if r["sequence"] == s]
        if not rs:
            continue
        by[s] = {name: _pool(rs, name) for name in SOURCES}
        by[s]["rejected_frame_pct"] = float(np.mean([r["rejected_frame_pct"] for r in rs]))
        by[s]["offset_estimate_mm"] = float(np.mean([r["offset_norm_mm"] for r in rs]))
        by[s]["fused_max_error_in_dropouts_mm"] = float(np.nanmax([r["fused_max_mm_dropout"] for r in rs]))
        by[s]["fused_fast_px_median"] = float(np.median([r["fused_fast_px_median"] for r in rs]))
        by[s]["n"] = len(rs)
    out["by_sequence"] = by
    return out


def _floats(s):
    return np.array([float(x) for x in s.split(",")])


def report(rows, summary):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def f(x, nd=2):
        return "—" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{nd}f}"

    t_rows = []
    for s, d in summary.get("by_sequence", {}).items():
        for name in SOURCES:
            t_rows.append([s, name, f(d[name]["tip_error_px_median"]), f(d[name]["tip_error_mm_rms"]),
                           f(d["rejected_frame_pct"], 1) if name == "fused" else "",
                           f(d["offset_estimate_mm"]) if name == "fused" else ""])
    tables = [ReportTable(
        title="Tip error by source (ours; median over trials of the per-trial median, pooled RMS)",
        columns=["sequence", "source", "tip error px (median)", "tip error mm (RMS)", "rejected frames %", "offset estimate mm"],
        rows=t_rows,
        note="vision: the tracker's accepted, triangulated tip; kinematics: robot report with its 5 mm offset; fused: Kalman filter.")]
    paper = STUDY.paper
    tables.append(ReportTable(
        title="Beside the paper (sec. V)",
        columns=["quantity", "paper", "ours"],
        rows=[["tool tracking error, offset accounted for", paper["tool_tracking_error_px"] + " px",
               f(summary["fused"]["tip_error_px_median"]) + " px (fused median)"],
              ["constant calibration offset (Fig. 17, Y)", f"{paper['offset_mm']:.0f} mm", f(summary["offset_estimate_y_mm"]) + " mm recovered"],
              ["video rate", f"{paper['video_rate_fps']:.0f} fps", "30 fps sequences; tracker speed in benchmarks/bench_tool_tracking.py"],
              ["fast motion", paper["fast_motion"], f"{rows[0].get('fast_factor', OPTIONS['fast_factor']) if rows else OPTIONS['fast_factor']}x typical speed during 20 % of each sequence"],
              ["tracking failures", paper["failures"], f(summary["rejected_frame_pct"], 1) + " % frames rejected (coasted on kinematics)"],
              ["max fused error during occlusion / specular dropout", "—", f(summary["fused_max_error_in_dropouts_mm"]) + " mm"]]))
    figs = []
    for s in SEQUENCES:
        rs = [r for r in rows if r["sequence"] == s]
        if not rs:
            continue
        r = rs[0]
        t = np.arange(r["frames"]) / 30.0
        fig, ax = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
        ax[0].plot(t, _floats(r["truth_trace_y_mm"]), "k-", lw=1.5, label="truth")
        ax[0].plot(t, _floats(r["kinematics_trace_y_mm"]), "r-", lw=0.8, label="kinematics")
        ax[0].plot(t, _floats(r["vision_trace_y_mm"]), "c.", ms=3, label="vision (accepted)")
        ax[0].plot(t, _floats(r["fused_trace_y_mm"]), "y--", lw=1.2, label="fused")
        ax[0].set_ylabel("tip Y (mm)")
        ax[0].legend(fontsize=8, ncol=4)
        for name, c in (("kinematics", "r"), ("vision", "c"), ("fused", "y")):
            ax[1].semilogy(t, np.maximum(_floats(r[f"{name}_trace_mm"]), 1e-3), c, lw=0.8, label=name)
        drop = np.array([ch == "1" for ch in r["dropout_trace"]])
        unused = np.array([ch == "0" for ch in r["used_trace"]])
        for mask, col in ((drop, "0.8"), (unused & ~drop, "#fdd")):
            for k in np.nonzero(mask)[0]:
                ax[1].axvspan(t[k] - 1 / 60, t[k] + 1 / 60, color=col, lw=0)
        ax[1].set_ylabel("3-D tip error (mm)")
        ax[1].set_xlabel("time (s)")
        ax[1].legend(fontsize=8)
        fig.suptitle(f"{s}: tip Y (cf. Fig. 17) and error; grey = occlusion/specular dropout")
        fig.tight_layout()
        figs.append(ReportFigure(f"tool_{s}_trace", f"{s} sequence ({r['tracker']} tracker), repeat {r['repeat']}", fig))
    notes = [
        "Backgrounds are a fixed phantom per sequence kind (the stereo-scene renderer, rendered once per process, static during a "
        "sequence); the tool is ray-cast per frame.",
        "Vision-only errors count only the frames whose match passed; the tracker's window was placed by the fused "
        "prediction (the paper's data flow, Fig. 10), so vision-only is not a stand-alone tracker.",
        "The kinematic stream reports the axis orientation with 1 deg noise and no orientation offset (the paper's Fig. 13 "
        "also shows a rotational error; not modelled).",
    ]
    return ReportContent(tables=tables, figures=figs, notes=notes)


def write_overlay_sequence(out_dir, sequence: str = "tissue", seed: int = 0, *, duration_s: float = 4.0, every: int = 2,
                           fps: float = 15.0) -> list:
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
        marks = [OverlayMark("truth", seq.uv_left[k], seq.angle_left[k]), OverlayMark("kinematics", mk["kin"]),
                 OverlayMark("fused", mk["fused"])]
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


STUDY = Study(
    name="vision-tool",
    description="Tool tracking (colour / multi-template SSD) fused with biased kinematics by a Kalman filter; 5 mm offset recovery",
    grid=grid,
    requires=("cv2",),
    trial=trial,
    summarize=summarize,
    report=report,
    options=OPTIONS,
    paper={
        "tool_tracking_error_px": "about 1",
        "offset_mm": 5.0,
        "video_rate_fps": 30.0,
        "fast_motion": "2-3x faster than typical",
        "failures": "two regions of incorrect data (specularity), reported and replaced by corrected kinematics",
        "calibration_error_mm": 2.5,
    },
    trial_timeout_s=600.0,
)
