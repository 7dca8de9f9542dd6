"""The summary of the vision-tool study: aggregates of the stored trial records (Tool tracking fused with kinematics
(Hager et al., sec. IV-C and V-A/V-B, Fig. 9-13, 17))."""

from __future__ import annotations

import math

import numpy as np

from trocar.studies.vision_tool.trial import SEQUENCES, SOURCES


def _pool(rows, name):
    med = [r[f"{name}_px_median"] for r in rows if np.isfinite(r.get(f"{name}_px_median", math.nan))]
    ms = [r[f"{name}_mm_ms"] for r in rows if np.isfinite(r.get(f"{name}_mm_ms", math.nan))]
    return {
        "tip_error_px_median": float(np.median(med)) if med else None,
        "tip_error_mm_rms": float(math.sqrt(np.mean(ms))) if ms else None,
    }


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
