"""The summary of the flexion study: aggregates of the stored trial records (The flexion study of Beasley & Howe
(sections II-F, II-G, III): four controllers x synthetic subjects)."""

from __future__ import annotations

import math

import numpy as np

from trocar._optional import available, missing_extra
from trocar.studies.flexion.trial import CONTROLLERS, ORDER_EXPECTED

# ------------------------------------------------------------------------------------------------ summary


def records_by_subject(rows: list[dict]) -> dict:
    """``{subject: {controller: record}}`` of the subjects whose trials ran every controller (the complete ones)."""
    table: dict = {}
    for r in rows:
        table.setdefault(int(r["subject"]), {})[r["controller"]] = r
    return {s: v for s, v in table.items() if all(c in v for c in CONTROLLERS)}


def _anova_p(rows_by_subject: dict, key: str) -> float | None:
    if len(rows_by_subject) < 2:
        return None
    try:
        import pandas as pd
        from statsmodels.stats.anova import AnovaRM
    except ImportError:  # summarize() records why (anova_unavailable) and the report says so
        return None
    data = [
        {"subject": s, "controller": c, "y": float(v[c][key])} for s, v in rows_by_subject.items() for c in CONTROLLERS
    ]
    df = pd.DataFrame(data)
    if df["y"].std() == 0.0:
        return None
    try:
        res = AnovaRM(df, depvar="y", subject="subject", within=["controller"]).fit()
        p = float(res.anova_table["Pr > F"].iloc[0])
    except (ValueError, np.linalg.LinAlgError, ZeroDivisionError):
        return None
    return p if math.isfinite(p) else None


def summarize(rows: list[dict]) -> dict:
    """Per-controller means (sd over subjects), reductions vs Straight-Calculate, ordering count, ANOVA."""
    by = records_by_subject(rows)
    out: dict = {}
    for c in CONTROLLERS:
        rs = [r for r in rows if r["controller"] == c]
        if rs:
            out[c] = _controller_summary(rs)
    _add_reductions(out)
    out["ordering_consistent_subjects"] = int(_subjects_in_order(by, "max_depth_mm"))
    if by and all("max_depth_tracked_mm" in v[c] for v in by.values() for c in CONTROLLERS):
        out["ordering_consistent_subjects_tracked"] = _subjects_in_order(by, "max_depth_tracked_mm")
    fres = [float(r["registration_fre_mm"]) for r in rows if r.get("registration_fre_mm") is not None]
    if fres:
        out["registration_fre_mm"] = float(np.mean(fres))
        out["static_tip_error_mm"] = float(np.mean([float(r["static_tip_error_mm"]) for r in rows]))
        out["static_tip_error_depth_mm"] = float(np.mean([float(r["static_tip_error_depth_mm"]) for r in rows]))
    out["ordering_consistent_subjects_time"] = int(_subjects_in_order(by, "time_in_region_pct"))
    out["subjects_complete"] = len(by)
    out["anova_p"] = {
        k: _anova_p(by, k) for k in ("time_in_region_pct", "max_depth_mm", "area_trapezoid_mm2", "area_projection_mm2")
    }
    if not (available("statsmodels") and available("pandas")):  # said in the report, never dropped silently
        out["anova_unavailable"] = str(missing_extra("statsmodels", "the repeated-measures ANOVA"))
    return out


def _controller_summary(rs: list[dict]) -> dict:
    """One controller's means (sd over its subjects) of the incursion measures, and its summed event counts."""

    def col(k):
        return np.array([float(r[k]) for r in rs])

    md = col("max_depth_mm")
    return {
        "time_in_region_pct": float(col("time_in_region_pct").mean()),
        "time_in_region_pct_sd": float(col("time_in_region_pct").std(ddof=1)) if len(rs) > 1 else 0.0,
        "max_depth_mm_mean": float(md.mean()),
        "max_depth_mm_sd": float(md.std(ddof=1)) if len(rs) > 1 else 0.0,
        "area_trapezoid_mm2": float(col("area_trapezoid_mm2").mean()),
        "area_trapezoid_mm2_sd": float(col("area_trapezoid_mm2").std(ddof=1)) if len(rs) > 1 else 0.0,
        "area_projection_mm2": float(col("area_projection_mm2").mean()),
        "area_projection_mm2_sd": float(col("area_projection_mm2").std(ddof=1)) if len(rs) > 1 else 0.0,
        "rms_tip_error_mm": float(col("rms_tip_error_mm").mean()),
        **(
            {
                "time_in_region_tracked_pct": float(col("time_in_region_tracked_pct").mean()),
                "max_depth_tracked_mm_mean": float(col("max_depth_tracked_mm").mean()),
                "max_depth_tracked_mm_sd": float(col("max_depth_tracked_mm").std(ddof=1)) if len(rs) > 1 else 0.0,
            }
            if all("max_depth_tracked_mm" in r for r in rs)
            else {}
        ),
        "subjects": len(rs),
        "fallback_tip_invalid": int(col("fallback_tip_invalid").sum()),
        "fallback_fit_failed": int(col("fallback_fit_failed").sum()),
        "controller_holds": int(col("controller_holds").sum()),
        "safety_faults": int(col("safety_faults").sum()),
    }


def _add_reductions(out: dict) -> None:
    """Add to every controller's entry its reductions of max depth and damaged outline (projection area) vs
    Straight-Calculate, in per cent (``None`` without a Straight-Calculate depth to compare with)."""
    base = out.get("straight_calculate")
    for v in out.values():
        if base and base["max_depth_mm_mean"] > 0:
            v["reduction_vs_straight_calculate_pct"] = 100.0 * (
                1.0 - v["max_depth_mm_mean"] / base["max_depth_mm_mean"]
            )
            v["reduction_projection_area_vs_straight_calculate_pct"] = (
                100.0 * (1.0 - v["area_projection_mm2"] / base["area_projection_mm2"])
                if base["area_projection_mm2"] > 0
                else None
            )
        else:
            v["reduction_vs_straight_calculate_pct"] = None
            v["reduction_projection_area_vs_straight_calculate_pct"] = None


def _subjects_in_order(by: dict, key: str) -> int:
    """Subjects whose ``key`` is strictly increasing along the paper's order (FT < ST < FC < SC)."""
    return sum(1 for v in by.values() if all(v[a][key] < v[b][key] for a, b in zip(ORDER_EXPECTED, ORDER_EXPECTED[1:])))
