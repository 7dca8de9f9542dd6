"""The summary of the vision-surface study: aggregates of the stored trial records (Stereo surface tracking study (Hager
et al., sec. IV-B and V-A): ours against OpenCV)."""

from __future__ import annotations

import numpy as np

from trocar.perception import (
    EYE_TESTBED_OPTICS,
    TABLE_I_OPTICS,
)
from trocar.studies.vision_surface.trial import METHODS


def _scene_key(row):
    return row["scene"] if row["condition"] == "clean" else f"{row['scene']}_noisy"


def summarize(rows):
    """``rmse_px[method][scene]``, rate errors, Table I resolutions (frame rates:
    ``benchmarks/bench_vision_surface.py``)."""
    rmse = {m: {} for m in METHODS}
    surf = {m: {} for m in METHODS}
    for row in rows:
        key = _scene_key(row)
        for m in METHODS:
            v = row.get(f"rmse_px_{m}")
            rmse[m][key] = None if v is None or not np.isfinite(v) else float(v)
            s = row.get(f"surface_error_mm_{m}")
            if s is not None and np.isfinite(s):
                surf[m][key] = float(s)
    resp = [r["respiration_bpm_error_pct"] for r in rows if r.get("respiration_bpm_error_pct") is not None]
    heart = [r["heart_bpm_error_pct"] for r in rows if r.get("heart_bpm_error_pct") is not None]
    worst = lambda xs: float(max(xs, key=abs)) if xs else None  # noqa: E731
    smooth = [k for k in rmse["trocar"] if not k.startswith("motorcycle")]
    better = all(
        rmse["trocar"].get(k) is not None and rmse["sgbm"].get(k) is not None and rmse["trocar"][k] < rmse["sgbm"][k]
        for k in smooth
    )
    every = all(
        rmse["trocar"].get(k) is not None and rmse["sgbm"].get(k) is not None and rmse["trocar"][k] < rmse["sgbm"][k]
        for k in rmse["trocar"]
    )
    clean = [
        rmse["trocar"][k] for k in ("slanted_plane", "spherical_cap", "deforming") if rmse["trocar"].get(k) is not None
    ]
    return {
        "rmse_px": rmse,
        "respiration_bpm_error_pct": worst(resp),
        "heart_bpm_error_pct": worst(heart),
        "surface_error_mm": surf,
        "trocar_max_clean_rmse_px": max(clean) if clean else None,
        "trocar_better_than_sgbm_on_every_synthetic_scene": bool(better),
        "trocar_better_than_sgbm_on_every_scene": bool(every),
        "depth_resolution_mm_per_px": {o.name: o.depth_resolution_m * 1e3 for o in TABLE_I_OPTICS},
        "eye_testbed_depth_for_3mm_per_px_m": EYE_TESTBED_OPTICS.depth_for_resolution(3e-3),
    }
