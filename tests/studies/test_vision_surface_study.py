"""The vision-surface study: quick grid end to end (grid -> trial -> summarize -> report)."""

import itertools
import json

import numpy as np
import pytest

from trocar.perception.rates import estimate_rates
from trocar.runner import ReportContent
from trocar.studies import vision_surface as vs


@pytest.fixture(scope="module")
def quick_run():
    axes = vs.grid(True, **vs.STUDY.options)
    names = list(axes)
    rows = []
    for coords in itertools.product(*[range(len(axes[n])) for n in names]):
        params = {n: axes[n][c] for n, c in zip(names, coords)}
        params.update(vs.STUDY.options)
        rng = np.random.default_rng(np.random.SeedSequence(0, spawn_key=coords))
        rows.append({**params, **vs.STUDY.trial(params, rng)})
    return rows, vs.summarize(rows)


def test_summary_shape_and_methods(quick_run):
    rows, s = quick_run
    assert set(s["rmse_px"]) == {"trocar", "sgbm", "bm"}
    assert "fps" not in s and not any(
        k.startswith(("time_s_", "init_time_s", "timed_frames_")) for r in rows for k in r
    )  # no clock in a trial
    scenes = {"slanted_plane", "spherical_cap", "deforming", "motorcycle"}
    assert scenes | {f"{k}_noisy" for k in scenes} == set(s["rmse_px"]["trocar"])
    json.dumps(s)  # JSON-serialisable
    for r in rows:
        json.dumps({k: v for k, v in r.items()})
        assert all(isinstance(v, (int, float, str, bool, type(None))) for v in r.values())


def test_accuracy_goals(quick_run):
    _, s = quick_run
    ours, sgbm = s["rmse_px"]["trocar"], s["rmse_px"]["sgbm"]
    for scene in ("slanted_plane", "spherical_cap", "deforming"):
        assert ours[scene] <= 0.1
    for scene, value in ours.items():
        assert value < sgbm[scene], scene  # better than StereoSGBM on every smooth scene
    assert ours["deforming_noisy"] <= 0.1 and ours["slanted_plane_noisy"] <= 0.1
    assert s["trocar_better_than_sgbm_on_every_scene"] is True


def test_tracking_never_lost_and_rates_recovered(quick_run):
    rows, s = quick_run
    for r in rows:
        if r["scene"] != "motorcycle":
            assert r["lost_frames"] == 0, (r["scene"], r["condition"])
    assert abs(s["respiration_bpm_error_pct"]) < 2.0
    assert abs(s["heart_bpm_error_pct"]) < 3.0


def test_report_tables(quick_run):
    rows, s = quick_run
    content = vs.STUDY.report(rows, s)
    assert isinstance(content, ReportContent)
    assert (
        len(content.tables) == 3 and len(content.figures) == 4
    )  # the fps table moved to benchmarks/bench_vision_surface.py
    res = content.tables[2]
    assert res.rows[0][-1] == "~3 mm/pix" and float(res.rows[0][4]) == pytest.approx(1.042, abs=1e-3)


def test_rate_estimator_on_known_signal():
    fs = 30.0
    t = np.arange(300) / fs
    z = 2 * np.sin(2 * np.pi * 75 / 60 * t) + 0.5 * np.sin(2 * np.pi * 120 / 60 * t)
    r, h, resp, heart = estimate_rates(z, fs)
    assert r == pytest.approx(75.0, rel=0.005)
    assert h == pytest.approx(120.0, rel=0.005)
    assert resp.shape == heart.shape == z.shape


def test_study_declaration():
    assert vs.STUDY.name == "vision-surface"
    assert vs.STUDY.paper["eye_testbed_depth_resolution_mm_per_px"] == 3.0
    assert set(vs.grid(False)) == {"scene", "condition", "static_frames", "duration_s"}
