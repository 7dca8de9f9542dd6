"""The summary of the image-guided study: aggregates of the stored trial records (The integrated image-guided study:
flexion-corrected control with a vision-defined, moving forbidden region)."""

from __future__ import annotations

from trocar.sim.image_guided.bench import IG_CONTROLLERS
from trocar.sim.image_guided.scene import SURFACE_KINDS
from trocar.studies._common import mean_or_none as _mean
from trocar.studies._common import sd_or_zero as _sd
from trocar.studies.image_guided.trial import config_key

# ------------------------------------------------------------------------------------------------ summary


def summarize(rows: list[dict]) -> dict:
    """Per-configuration means; error decomposition; the goal ratio (fused, tracked bench over the ideal static one)."""
    out: dict = {}
    groups: dict = {}
    for r in rows:
        groups.setdefault(config_key(r["surface"], r["fixture"], r["controller"]), []).append(r)
    for key, rs in groups.items():
        out[key] = {
            "max_depth_mm_mean": _mean(rs, "max_depth_mm"),
            "max_depth_mm_sd": _sd(rs, "max_depth_mm"),
            "time_in_region_pct": _mean(rs, "time_in_region_pct"),
            "time_in_region_pct_sd": _sd(rs, "time_in_region_pct"),
            "area_trapezoid_mm2": _mean(rs, "area_trapezoid_mm2"),
            "area_projection_mm2": _mean(rs, "area_projection_mm2"),
            "wall_error_rms_mm": _mean(rs, "wall_error_rms_mm"),
            "wall_error_mean_mm": _mean(rs, "wall_error_mean_mm"),
            "tip_error_rms_mm": _mean(rs, "tip_error_rms_mm"),
            "at_max_wall_error_mm": _mean(rs, "at_max_wall_error_mm"),
            "at_max_tip_error_mm": _mean(rs, "at_max_tip_error_mm"),
            "at_max_control_mm": _mean(rs, "at_max_control_mm"),
            "conservative_pct": _mean(rs, "conservative_pct"),
            "surface_bad_frames": int(sum(int(r["surface_bad_frames"]) for r in rs)),
            "fallbacks": int(sum(int(r["fallback_tip_invalid"]) + int(r["fallback_fit_failed"]) for r in rs)),
            "safety_faults": int(sum(int(r["safety_faults"]) for r in rs)),
            "subjects": len(rs),
        }

    def md(s, f, c):
        v = out.get(config_key(s, f, c))
        return None if v is None else v["max_depth_mm_mean"]

    dec = {}
    for s in SURFACE_KINDS:
        oracle, fused_true, fused_tr = (
            md(s, "true", "flex_oracle"),
            md(s, "true", "flex_fused"),
            md(s, "tracked", "flex_fused"),
        )
        if None not in (oracle, fused_true, fused_tr):
            dec[s] = {
                "model_mm": oracle,
                "tip_mm": fused_true - oracle,
                "surface_tracking_mm": fused_tr - fused_true,
                "total_mm": fused_tr,
            }
        for c in IG_CONTROLLERS:
            a, b = md(s, "true", c), md(s, "tracked", c)
            if a is not None and b is not None:
                dec.setdefault(f"{s}_surface_tracking_by_controller_mm", {})[c] = b - a
    out["decomposition"] = dec
    ref, got = md("static", "true", "flex_track"), md("breathing", "tracked", "flex_fused")
    out["goal"] = {
        "reference_static_true_flex_track_mm": ref,
        "breathing_tracked_flex_fused_mm": got,
        "ratio": (got / ref) if (ref and got is not None) else None,
        "target_ratio": 1.5,
        "met": bool(ref and got is not None and got <= 1.5 * ref),
    }
    return out
