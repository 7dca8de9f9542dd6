"""The report of the vision-surface study, built from the stored records and the summary alone."""

from __future__ import annotations

import json

import numpy as np

from trocar.perception import (
    EYE_TESTBED_OPTICS,
    TABLE_I_OPTICS,
)
from trocar.perception.rates import estimate_rates
from trocar.runner import ReportContent, ReportFigure, ReportTable
from trocar.studies._common import fmt as common_fmt
from trocar.studies._common import pyplot
from trocar.studies.vision_surface.trial import METHODS


def report(rows, summary):
    """Tables (ours beside the paper's and OpenCV's), figures of the deforming sequence."""
    content = ReportContent()
    content.tables.append(_disparity_table(summary))
    content.tables.append(_rates_table(rows))
    content.tables.append(_depth_resolution_table(summary))
    try:
        plt = pyplot()

        for r in rows:
            if r["scene"] != "deforming" or "centre_depth_m_frames" not in r:
                continue
            content.figures.append(_tracked_point_figure(plt, r))
            content.figures.append(_rmse_frames_figure(plt, r))
    except ImportError:  # pragma: no cover - matplotlib is a core dependency
        content.notes.append("matplotlib unavailable: no figures")
    content.notes.extend(_NOTES)
    return content


def _fmt(v, p=4):
    return common_fmt(v, p)


def _disparity_table(summary) -> ReportTable:
    """Disparity RMSE per scene of ours, StereoSGBM and StereoBM on the same frames, and the 3-D surface error."""
    scenes = sorted(summary["rmse_px"]["trocar"])
    return ReportTable(
        title="Disparity RMSE (px) per scene, same frames for every method",
        columns=["scene", "trocar (ours)", "StereoSGBM", "StereoBM", "3-D error ours (mm)", "3-D error SGBM (mm)"],
        rows=[
            [
                s,
                _fmt(summary["rmse_px"]["trocar"].get(s)),
                _fmt(summary["rmse_px"]["sgbm"].get(s)),
                _fmt(summary["rmse_px"]["bm"].get(s)),
                _fmt(summary["surface_error_mm"]["trocar"].get(s), 3),
                _fmt(summary["surface_error_mm"]["sgbm"].get(s), 3),
            ]
            for s in scenes
        ],
        note="OpenCV disparities converted to the paper's convention (d = -d_cv / 16); their invalid pixels are "
        "excluded (coverage in records.parquet). Goal: <= 0.1 px on clean smooth scenes.",
    )


def _rates_table(rows) -> ReportTable:
    """Respiration and heart rates recovered from the deforming scene's tracked point, beside the true ones."""
    rrows = [
        [
            r["condition"],
            _fmt(r.get("respiration_bpm"), 2),
            _fmt(r.get("respiration_bpm_true"), 1),
            _fmt(r.get("heart_bpm"), 2),
            _fmt(r.get("heart_bpm_true"), 1),
        ]
        for r in rows
        if r["scene"] == "deforming"
    ]
    return ReportTable(
        title="Rates recovered from a tracked surface point (Savitzky-Golay separation)",
        columns=["condition", "respiration (1/min)", "true", "heart (1/min)", "true"],
        rows=rrows,
        note="Paper (sec. V-A): rat respiration 75 breaths/min recovered from a fixed point of the tracked surface; "
        "pig heartbeat and respiration separated by Savitzky-Golay filtering (no rate printed).",
    )


def _depth_resolution_table(summary) -> ReportTable:
    """Depth per pixel of disparity, ``Z^2 / (f B)``, for the documented optics of Table I."""
    return ReportTable(
        title="Depth resolution per pixel of disparity, Z^2 / (f B) (Table I with documented optics)",
        columns=["setup", "f (px)", "B (mm)", "Z (mm)", "ours (mm/px)", "paper"],
        rows=[
            [
                o.name,
                f"{o.f_px:.0f}",
                f"{o.baseline_m * 1e3:.1f}",
                f"{o.working_distance_m * 1e3:.0f}",
                f"{o.depth_resolution_m * 1e3:.3f}",
                "~3 mm/pix" if o is EYE_TESTBED_OPTICS else "(Table I lost in extraction)",
            ]
            for o in TABLE_I_OPTICS
        ],
        note=f"With the eye testbed's optics one pixel is worth 3 mm at Z = "
        f"{summary['eye_testbed_depth_for_3mm_per_px_m']:.2f} m (the text gives 0.6 m camera-to-robot).",
    )


def _tracked_point_figure(plt, r) -> ReportFigure:
    """The tracked centre point's depth with its respiration (Savitzky-Golay) and the heartbeat remainder
    (cf. paper Fig. 15-16), from one deforming-scene record."""
    z = np.asarray(json.loads(r["centre_depth_m_frames"]))
    fs = float(r.get("frame_rate_hz", 30.0))
    _, _, resp, heart = estimate_rates(
        z,
        fs,
        savgol_window_s=float(r.get("savgol_window_s", 0.7)),
        savgol_polyorder=int(r.get("savgol_polyorder", 2)),
    )
    t = np.arange(len(z)) / fs
    fig, ax = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    ax[0].plot(t, z * 1e3, label="tracked point depth")
    ax[0].plot(t, resp * 1e3, "r:", label="respiration (Savitzky-Golay)")
    ax[0].set_ylabel("Z (mm)")
    ax[0].legend(fontsize=8)
    ax[1].plot(t, heart * 1e3, label="heartbeat (remainder)")
    ax[1].set_xlabel("t (s)")
    ax[1].set_ylabel("mm")
    ax[1].legend(fontsize=8)
    return ReportFigure(
        f"tracked_point_{r['condition']}",
        f"Depth of the tracked centre point, {r['condition']} (cf. paper Fig. 15-16)",
        fig,
    )


def _rmse_frames_figure(plt, r) -> ReportFigure:
    """Per-frame disparity RMSE of every method on the deforming surface, from one record (OpenCV's methods are
    evaluated on every ``step``-th frame)."""
    fs = float(r.get("frame_rate_hz", 30.0))
    fig2, ax2 = plt.subplots(figsize=(7, 3))
    for m in METHODS:
        vals = [np.nan if v is None else v for v in json.loads(r[f"rmse_px_frames_{m}"])]
        step = max(1, len(json.loads(r["rmse_px_frames_trocar"])) // max(1, len(vals)))
        ax2.semilogy(np.arange(len(vals)) * (step if m != "trocar" else 1) / fs, vals, ".-", label=m)
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("disparity RMSE (px)")
    ax2.legend(fontsize=8)
    return ReportFigure(
        f"rmse_frames_{r['condition']}",
        f"Per-frame disparity RMSE on the deforming surface, {r['condition']}",
        fig2,
    )


#: The report's notes: the disparity convention, where the frame rates are measured, the assumed heart rate.
_NOTES = (
    "Disparity convention: the paper's (left (u, v) matches right (u + d, v)); negative for our rectified pairs. "
    "OpenCV's StereoBM/StereoSGBM give left x matching right x - d_cv, so d = -d_cv.",
    "Frame rates are not part of the study (a trial reads no clock): benchmarks/bench_vision_surface.py times the "
    "three methods on the study's 320x240 frames, benchmarks/bench_stereo.py the 320x240 and 640x480 ROIs.",
    "Heart rate 120 beats/min is an assumption (typical anaesthetised 20 kg pig); the rat's respiration "
    "(75/min) is from the paper. Table I's numbers did not survive the text extraction; our optics are documented "
    "in trocar.perception.TABLE_I_OPTICS.",
)


def headline(summary: dict, paper) -> list[tuple]:
    """``index.html``'s numbers (``Study.headline``): the eye testbed's depth resolution beside the paper's ~3 mm/px,
    the tracker's worst clean disparity error, its standing against SGBM and the recovered rates."""
    out = []
    res = summary.get("depth_resolution_mm_per_px", {})
    if EYE_TESTBED_OPTICS.name in res:
        out.append(
            (
                "depth resolution, eye testbed (mm per px of disparity)",
                res[EYE_TESTBED_OPTICS.name],
                paper.get("eye_testbed_depth_resolution_mm_per_px"),
            )
        )
    if "eye_testbed_depth_for_3mm_per_px_m" in summary:
        out.append(
            ("eye testbed: working distance for 3 mm/px (m)", summary["eye_testbed_depth_for_3mm_per_px_m"], None)
        )
    if "trocar_max_clean_rmse_px" in summary:
        out.append(("trocar: worst disparity RMSE, clean scenes (px)", summary["trocar_max_clean_rmse_px"], None))
    if "trocar_better_than_sgbm_on_every_scene" in summary:
        out.append(
            (
                "trocar better than OpenCV SGBM on every scene",
                str(summary["trocar_better_than_sgbm_on_every_scene"]),
                None,
            )
        )
    if "respiration_bpm_error_pct" in summary:
        out.append(
            (
                f"respiration rate recovered, error (%; {paper.get('rat_respiration_bpm', 75):g} breaths/min)",
                summary["respiration_bpm_error_pct"],
                None,
            )
        )
    return out
