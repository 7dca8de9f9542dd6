"""The flexion study: grid, per-trial metrics (areas by trapezoid and by projections), summary, report, run."""

import json

import numpy as np
import pytest

from trocar.sim.flexion.plant import BenchConfig, BenchGeometry
from trocar.studies import flexion as fx
from trocar.studies.flexion import report as fx_report

GEO = BenchGeometry.from_config(BenchConfig())


def test_grid_quick_and_full():
    q = fx.grid(True, **fx.OPTIONS)
    assert q == {"subject": [0, 1], "controller": list(fx.CONTROLLERS), "trial_s": [10.0]}
    full = fx.grid(False, **{**fx.OPTIONS, "subjects": 3})
    assert full["subject"] == [0, 1, 2] and full["trial_s"] == [60.0]
    assert fx.STUDY.options["subjects"] == 10 and fx.STUDY.name == "flexion"
    # the paper's numbers live in PAPER only
    assert fx.PAPER["reduction_max_depth_pct"] == {"flex_calculate": 28, "straight_track": 67, "flex_track": 83}


def _path(lat_mm, depth_beyond_mm, vert_mm=0.0):
    """Points on the bench at lateral positions (mm), depth beyond the 6 mm wall (mm)."""
    lat = np.asarray(lat_mm, float) * 1e-3
    d = np.asarray(depth_beyond_mm, float) * 1e-3
    p = (
        GEO.surface_center
        + np.outer(lat, GEO.e_lateral)
        + vert_mm * 1e-3 * GEO.e_vertical
        - np.outer(0.006 + d, GEO.normal_out)
    )
    return p, d


def test_metrics_trapezoid_counts_repeats_projection_does_not():
    u = np.linspace(0.0, 10.0, 101)  # 10 mm lateral at 1 mm beyond the wall
    p, d = _path(u, np.ones_like(u))
    t = np.arange(len(u)) / 144.0
    m = fx.trial_metrics(t, p, d, GEO)
    assert m["time_in_region_pct"] == pytest.approx(100.0)
    assert m["max_depth_mm"] == pytest.approx(1.0)
    assert m["area_trapezoid_mm2"] == pytest.approx(10.0, rel=1e-9)
    # lateral plane: 10 mm x 1 mm (+ one 0.1 mm bin); vertical plane: the path is a point, one 0.1 mm bin
    assert m["area_projection_mm2"] == pytest.approx(10.1 + 0.1, abs=0.11)
    # going back over the same path: trapezoid doubles, projection unchanged
    p2, d2 = _path(np.r_[u, u[::-1]], np.ones(2 * len(u)))
    m2 = fx.trial_metrics(np.arange(2 * len(u)) / 144.0, p2, d2, GEO)
    assert m2["area_trapezoid_mm2"] == pytest.approx(20.0, rel=1e-9)
    assert m2["area_projection_mm2"] == pytest.approx(m["area_projection_mm2"], rel=1e-9)
    # histogram: all the time in the 1.0-1.5 mm bin
    assert m["hist_02_s"] == pytest.approx(len(u) / 144.0)
    assert sum(m[f"hist_{k:02d}_s"] for k in range(fx.HIST_BINS)) == pytest.approx(len(u) / 144.0)


def test_metrics_outside_the_region_are_zero():
    u = np.linspace(0.0, 5.0, 20)
    p, d = _path(u, -np.ones_like(u))
    m = fx.trial_metrics(np.arange(20) / 144.0, p, d, GEO)
    assert m["time_in_region_pct"] == 0.0 and m["max_depth_mm"] == 0.0
    assert m["area_trapezoid_mm2"] == 0.0 and m["area_projection_mm2"] == 0.0


def _rows(n=6, seed=0):
    rng = np.random.default_rng(seed)
    base = {"straight_calculate": 6.0, "straight_track": 2.0, "flex_calculate": 4.0, "flex_track": 1.0}
    rows = []
    for s in range(n):
        for c in fx.CONTROLLERS:
            r = {
                "subject": s,
                "controller": c,
                "trial_s": 60.0,
                "max_depth_mm": base[c] + rng.normal(0, 0.1),
                "time_in_region_pct": 10 * base[c] + rng.normal(0, 1),
            }
            r.update(area_trapezoid_mm2=100 * base[c], area_projection_mm2=10 * base[c], rms_tip_error_mm=1.0)
            r.update(fallback_tip_invalid=0, fallback_fit_failed=1, controller_holds=0, safety_faults=0)
            r.update({f"hist_{k:02d}_s": 0.1 for k in range(fx.HIST_BINS)})
            rows.append(r)
    return rows


def test_summary_reductions_ordering_and_anova():
    rows = _rows()
    s = fx.summarize(rows)
    for c in fx.CONTROLLERS:
        for key in (
            "time_in_region_pct",
            "max_depth_mm_mean",
            "max_depth_mm_sd",
            "area_trapezoid_mm2",
            "area_projection_mm2",
            "reduction_vs_straight_calculate_pct",
        ):
            assert key in s[c], (c, key)
    md = {c: np.mean([r["max_depth_mm"] for r in rows if r["controller"] == c]) for c in fx.CONTROLLERS}
    assert s["flex_track"]["reduction_vs_straight_calculate_pct"] == pytest.approx(
        100 * (1 - md["flex_track"] / md["straight_calculate"])
    )
    assert s["straight_calculate"]["reduction_vs_straight_calculate_pct"] == pytest.approx(0.0)
    assert s["ordering_consistent_subjects"] == 6 and s["subjects_complete"] == 6
    assert s["anova_p"]["max_depth_mm"] < 1e-6
    assert s["straight_track"]["fallback_fit_failed"] == 6
    # a subject missing a controller is excluded from the repeated-measures analysis
    s2 = fx.summarize(rows[:-1])
    assert s2["subjects_complete"] == 5


def test_a_missing_statsmodels_is_said_in_the_summary_and_the_report(monkeypatch):
    """Without statsmodels the ANOVA is not silently dropped: the summary says why, the report says so."""
    rows = _rows()
    assert "anova_unavailable" not in fx.summarize(rows)
    for name in ("statsmodels", "statsmodels.stats", "statsmodels.stats.anova"):
        monkeypatch.setitem(__import__("sys").modules, name, None)  # import fails as if not installed
    s = fx.summarize(rows)
    assert all(v is None for v in s["anova_p"].values())
    assert "pip install 'trocar[stats]'" in s["anova_unavailable"]
    rep = fx.STUDY.report(rows, s)
    assert any("ANOVA was not computed" in n and "trocar[stats]" in n for n in rep.notes)
    anova = next(t for t in rep.tables if t.title.startswith("Repeated-measures ANOVA"))
    assert anova.rows[0][1] == "not computed (statsmodels missing)"


def test_short_trials_summary_and_report():
    rows = []
    for subject in (0, 1):
        for c in fx.CONTROLLERS:
            params = {**fx.OPTIONS, "subject": subject, "controller": c, "trial_s": 2.0}
            rec = fx.STUDY.trial(params, np.random.default_rng([subject, fx.CONTROLLERS.index(c)]))
            assert all(v is None or isinstance(v, (int, float, str, bool)) for v in rec.values())  # flat scalars
            assert rec["samples"] == pytest.approx(288, abs=2)
            assert rec["rod_not_converged"] == 0
            rows.append({"subject": subject, "controller": c, "trial_s": 2.0, **rec})
    s = fx.summarize(rows)
    assert set(fx.CONTROLLERS) <= set(s)
    content = fx.STUDY.report(rows, s)
    titles = [t.title for t in content.tables]
    assert any("ours vs Beasley" in t for t in titles)
    names = {f.name for f in content.figures}
    assert {
        "fig8_trajectories",
        "fig9_depth_histogram",
        "fig10_max_depth",
        "fig12_time_per_subject",
        "fig13_depth_per_subject",
    } <= names
    ours = (
        f"Flex-Calculate {fx_report._fmt(s['flex_calculate']['reduction_vs_straight_calculate_pct'], None, 0)} % (28 %)"
    )
    assert any(ours in n for n in content.notes)  # our reduction, computed, printed next to the paper's
    tir = f"{fx_report._fmt(s['straight_track']['time_in_region_pct'], None, 0)} % (Straight-Track)"
    assert any(tir in n for n in content.notes)  # the disagreement note quotes our number, not a typed one


def test_reproduce_quick_writes_the_summary_keys(tmp_path):
    from trocar.runner import run_study

    run = run_study("flexion", tmp_path / "d", quick=True, seed=0, executor="pool", workers=2)
    assert run.failed == 0 and run.total == 8
    summary = json.loads((tmp_path / "d" / "summary.json").read_text())
    for c in fx.CONTROLLERS:
        for key in (
            "time_in_region_pct",
            "max_depth_mm_mean",
            "max_depth_mm_sd",
            "area_trapezoid_mm2",
            "area_projection_mm2",
            "reduction_vs_straight_calculate_pct",
        ):
            assert isinstance(summary[c][key], float), (c, key)
    assert isinstance(summary["ordering_consistent_subjects"], int)
    assert (tmp_path / "d" / "report.html").exists()
    assert len(list((tmp_path / "d" / "figures").glob("*.png"))) >= 5


def test_realistic_sensor_model_records_registration_and_the_trackers_metric():
    rows = []
    for subject in (0, 1):
        for c in fx.CONTROLLERS:
            params = {**fx.OPTIONS, "subject": subject, "controller": c, "trial_s": 1.5, "sensor_model": "realistic"}
            rec = fx.STUDY.trial(params, np.random.default_rng([subject, fx.CONTROLLERS.index(c)]))
            assert rec["sensor_model"] == "realistic" and 0.2 < rec["registration_fre_mm"] < 3.0
            assert 0.0 < rec["static_tip_error_mm"] < 5.0
            assert rec["max_depth_tracked_mm"] >= 0.0 and 0.0 <= rec["time_in_region_tracked_pct"] <= 100.0
            rows.append({"subject": subject, "controller": c, "trial_s": 1.5, **rec})
    # the set-up (field, mounting, registration) is the same for every trial
    assert len({r["registration_fre_mm"] for r in rows}) == 1
    s = fx.summarize(rows)
    assert s["registration_fre_mm"] == pytest.approx(rows[0]["registration_fre_mm"])
    assert isinstance(s["ordering_consistent_subjects_tracked"], int)
    content = fx.STUDY.report(rows, s)
    assert any("tip tracker recorded" in t.title for t in content.tables)
    assert any("Sensor model: realistic; p_w of eq. (1) from: robot" in n for n in content.notes)
    # the ideal default: no registration, the tracked tip has no static error
    ideal = fx.STUDY.trial(
        {**fx.OPTIONS, "subject": 0, "controller": "straight_track", "trial_s": 0.5}, np.random.default_rng(0)
    )
    assert ideal["registration_fre_mm"] is None and ideal["static_tip_error_mm"] == 0.0
