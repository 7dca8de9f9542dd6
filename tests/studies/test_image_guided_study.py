"""The image-guided study: grid, a few short trials, summary keys, decomposition, goal and report."""

import numpy as np
import pytest

from trocar.studies import image_guided as ig


def test_grid_sizes():
    g = ig.grid(True)
    assert len(g["surface"]) * len(g["fixture"]) * len(g["controller"]) * len(g["subject"]) == 24
    assert g["trial_s"] == [5.0]
    assert len(ig.grid(False, subjects=3)["subject"]) == 3
    with pytest.raises(ValueError, match="subjects"):
        ig.grid(False, subjects=0)


def _rows():
    rows = []
    for s, f, c in [
        ("static", "true", "flex_track"),
        ("breathing", "true", "flex_oracle"),
        ("breathing", "true", "flex_fused"),
        ("breathing", "tracked", "flex_fused"),
    ]:
        params = {**ig.OPTIONS, "surface": s, "fixture": f, "controller": c, "subject": 0, "trial_s": 2.0}
        rec = ig.STUDY.trial(params, np.random.default_rng(np.random.SeedSequence(0, spawn_key=(1,))))
        rows.append({**params, **rec})
    return rows


def test_trials_summary_and_report():
    rows = _rows()
    for r in rows:
        # the decomposition at the deepest sample is exact
        assert (
            r["at_max_wall_error_mm"] + r["at_max_tip_error_mm"] + r["at_max_control_mm"]
            == pytest.approx(r["max_depth_mm"], abs=1e-9)
            or r["max_depth_mm"] == 0.0
        )
        assert 0.0 <= r["time_in_region_pct"] <= 100.0
    assert rows[0]["wall_error_rms_mm"] < 1e-9  # the true static plane
    assert rows[1]["tip_error_rms_mm"] < 1e-9  # the oracle's tip is exact
    assert 0.0 < rows[3]["wall_error_rms_mm"] < 1.5  # tracked breathing surface: lag + tracking error
    assert rows[3]["fusion_vision_accepted"] > 40 and rows[3]["surface_frames"] >= 59
    summ = ig.summarize(rows)
    key = ig.config_key("breathing", "tracked", "flex_fused")
    assert set(["max_depth_mm_mean", "time_in_region_pct"]) <= set(summ[key])
    dec = summ["decomposition"]["breathing"]
    assert dec["model_mm"] + dec["tip_mm"] + dec["surface_tracking_mm"] == pytest.approx(dec["total_mm"])
    g = summ["goal"]
    assert g["ratio"] == pytest.approx(
        summ[key]["max_depth_mm_mean"] / summ[ig.config_key("static", "true", "flex_track")]["max_depth_mm_mean"]
    )
    assert g["met"] == (g["ratio"] <= 1.5)
    content = ig.STUDY.report(rows, summ)
    assert len(content.tables) == 3 and len(content.figures) == 1
    assert ig.STUDY.name == "image-guided"
