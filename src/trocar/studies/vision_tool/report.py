"""The report of the vision-tool study, built from the stored records and the summary alone."""

from __future__ import annotations

import numpy as np

from trocar.runner import ReportContent, ReportFigure, ReportTable
from trocar.studies._common import fmt, pyplot
from trocar.studies.vision_tool.trial import OPTIONS, PAPER, SEQUENCES, SOURCES


def _floats(s):
    return np.array([float(x) for x in s.split(",")])


def report(rows, summary):
    """The study's report: the tip error by source, the comparison with the paper (tables), one trace figure per
    sequence (tip Y and error, cf. Fig. 17) and the notes on the rendering and the data flow."""
    plt = pyplot()
    tables = [_tip_error_table(summary), _paper_table(rows, summary)]
    figs = []
    for s in SEQUENCES:
        rs = [r for r in rows if r["sequence"] == s]
        if rs:
            figs.append(_trace_figure(plt, s, rs[0]))
    return ReportContent(tables=tables, figures=figs, notes=list(_NOTES))


def _f(x, nd=2):
    return fmt(x, nd, missing="—")


def _tip_error_table(summary) -> ReportTable:
    """Per sequence and source (vision, kinematics, fused): median pixel and RMS 3-D tip error; the fused row
    also gives the rejected frames and the estimated offset."""
    t_rows = []
    for s, d in summary.get("by_sequence", {}).items():
        for name in SOURCES:
            t_rows.append(
                [
                    s,
                    name,
                    _f(d[name]["tip_error_px_median"]),
                    _f(d[name]["tip_error_mm_rms"]),
                    _f(d["rejected_frame_pct"], 1) if name == "fused" else "",
                    _f(d["offset_estimate_mm"]) if name == "fused" else "",
                ]
            )
    return ReportTable(
        title="Tip error by source (ours; median over trials of the per-trial median, pooled RMS)",
        columns=[
            "sequence",
            "source",
            "tip error px (median)",
            "tip error mm (RMS)",
            "rejected frames %",
            "offset estimate mm",
        ],
        rows=t_rows,
        note="vision: the tracker's accepted, triangulated tip; kinematics: robot report with its 5 mm offset; fused: "
        "Kalman filter.",
    )


def _paper_table(rows, summary) -> ReportTable:
    """Our numbers beside the paper's (sec. V): tracking error, recovered offset, video rate, fast motion,
    failures, and the max fused error in dropouts."""
    paper = PAPER
    return ReportTable(
        title="Beside the paper (sec. V)",
        columns=["quantity", "paper", "ours"],
        rows=[
            [
                "tool tracking error, offset accounted for",
                paper["tool_tracking_error_px"] + " px",
                _f(summary["fused"]["tip_error_px_median"]) + " px (fused median)",
            ],
            [
                "constant calibration offset (Fig. 17, Y)",
                f"{paper['offset_mm']:.0f} mm",
                _f(summary["offset_estimate_y_mm"]) + " mm recovered",
            ],
            [
                "video rate",
                f"{paper['video_rate_fps']:.0f} fps",
                "30 fps sequences; tracker speed in benchmarks/bench_tool_tracking.py",
            ],
            [
                "fast motion",
                paper["fast_motion"],
                f"{rows[0].get('fast_factor', OPTIONS['fast_factor']) if rows else OPTIONS['fast_factor']}x typical "
                "speed during 20 % of each sequence",
            ],
            [
                "tracking failures",
                paper["failures"],
                _f(summary["rejected_frame_pct"], 1) + " % frames rejected (coasted on kinematics)",
            ],
            [
                "max fused error during occlusion / specular dropout",
                "—",
                _f(summary["fused_max_error_in_dropouts_mm"]) + " mm",
            ],
        ],
    )


def _trace_figure(plt, s: str, r: dict) -> ReportFigure:
    """The first record of sequence ``s``: tip Y of truth, kinematics, vision and fused (top), the 3-D tip error
    per source with the dropout and unused frames shaded (bottom)."""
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
    return ReportFigure(f"tool_{s}_trace", f"{s} sequence ({r['tracker']} tracker), repeat {r['repeat']}", fig)


#: The report's notes: what the sequences render, what vision-only means, what the kinematics do not model.
_NOTES = (
    "Backgrounds are a fixed phantom per sequence kind (the stereo-scene renderer, rendered once per process, static "
    "during a sequence); the tool is ray-cast per frame.",
    "Vision-only errors count only the frames whose match passed; the tracker's window was placed by the fused "
    "prediction (the paper's data flow, Fig. 10), so vision-only is not a stand-alone tracker.",
    "The kinematic stream reports the axis orientation with 1 deg noise and no orientation offset (the paper's Fig. 13 "
    "also shows a rotational error; not modelled).",
)


def headline(summary: dict, paper) -> list[tuple]:
    """``index.html``'s numbers (``Study.headline``): the fused tip error beside the paper's ~1 px, the recovered
    calibration offset beside its 5 mm, and the fused error through the dropouts."""
    out = []
    if "fused" in summary:
        out.append(
            (
                "tool tracking error, fused median (px)",
                summary["fused"]["tip_error_px_median"],
                f"{paper['tool_tracking_error_px']}",
            )
        )
        out.append(("tip error, fused RMS (mm)", summary["fused"]["tip_error_mm_rms"], None))
    if "offset_estimate_y_mm" in summary:
        out.append(("calibration offset recovered, Y (mm)", summary["offset_estimate_y_mm"], paper.get("offset_mm")))
    if "fused_max_error_in_dropouts_mm" in summary:
        out.append(
            ("fused, max error during the vision dropouts (mm)", summary["fused_max_error_in_dropouts_mm"], None)
        )
    if "rejected_frame_pct" in summary:
        out.append(("frames rejected by the tracker (%)", summary["rejected_frame_pct"], None))
    return out
