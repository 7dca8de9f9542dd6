"""Tip sources and their fusion: switching each off, and a short closed-loop trial on the image-guided bench."""

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.sim.flexion.operator import SyntheticSubject, sample_traits
from trocar.sim.flexion.plant import BenchConfig, BenchGeometry
from trocar.sim.image_guided.bench import ImageGuidedConfig, run_image_guided_trial
from trocar.sim.image_guided.tips import TipFusion, TipSourceConfig
from trocar.sim.image_guided.vision import VisionToolModel


def _feed(cfg, seconds=2.0, bias=np.array([0.0, 0.004, -0.002])):
    """Truth moves at 10 mm/s; EM 144 Hz, vision 30 Hz, kinematics (biased) 1 kHz."""
    rng = np.random.default_rng(1)
    fus = TipFusion(cfg, np.zeros(3) + bias)
    vis = VisionToolModel(cfg, rng)
    errs = []
    for i in range(1, int(seconds * 1000) + 1):
        t = i / 1000
        p = np.array([0.01 * t, 0.0, 0.0])
        if i % 33 == 0:
            fus.vision(t, vis.measure(p))
        if i % 7 == 0:
            fus.em(t, p + rng.normal(0, 0.075e-3, 3))
        fus.kinematics(t, p + bias + rng.normal(0, 5e-5, 3))
        if t > seconds - 0.5:
            errs.append(np.linalg.norm(fus.estimate(t) - p))
    return fus, float(np.sqrt(np.mean(np.square(errs))))


def test_all_sources_fuse_and_unbiased_sources_remove_the_kinematic_offset():
    fus, rms = _feed(TipSourceConfig())
    assert rms < 0.2e-3
    assert fus.accepted["em"] > 250 and fus.accepted["vision"] > 40 and fus.accepted["kinematics"] == 2000


@pytest.mark.parametrize("off", ["em", "vision", "kinematics"])
def test_switching_a_source_off_ignores_it(off):
    fus, rms = _feed(TipSourceConfig(**{off: False}))
    assert fus.accepted[off] == 0 and fus.ignored[off] > 0
    assert rms < 0.5e-3  # one unbiased source is left in every case


def test_kinematics_alone_keeps_its_offset():
    fus, rms = _feed(TipSourceConfig(em=False, vision=False))
    assert rms > 3e-3  # the 4.5 mm offset is unobservable without an unbiased source


@pytest.mark.parametrize("latency", [0.0, 1 / 30, 0.1])
def test_late_vision_is_fused_at_its_capture_time(latency):
    """Vision + biased 1 kHz kinematics (no EM): every passed frame reaches the filter ``latency`` after
    capture and is fused out of sequence (none stale); the offset is still removed."""
    fus, rms = _feed(TipSourceConfig(em=False, vision_latency_s=latency))
    assert fus.rejected["vision"] == 0 and fus.accepted["vision"] > 40
    assert fus.kf.n_out_of_sequence == (0 if latency == 0.0 else fus.accepted["vision"])
    assert rms < 0.5e-3
    assert fus.vision_in_flight <= int(latency * 30) + 1  # frames still in processing at the end


def test_no_source_is_an_error():
    with pytest.raises(ValidationError, match="at least one tip source"):
        TipSourceConfig(em=False, vision=False, kinematics=False)
    with pytest.raises(ValidationError, match="vision_dropout"):
        TipSourceConfig(vision_dropout=1.0)
    with pytest.raises(ValidationError, match=r"vision_latency_s in \[0, 0.5\] s, got 2.0"):
        TipSourceConfig(vision_latency_s=2.0)


def _trial(controller, scene, seconds=1.5):
    cfg = BenchConfig()
    geo = BenchGeometry.from_config(cfg)
    op = SyntheticSubject(
        sample_traits(np.random.default_rng(4)),
        np.random.default_rng(5),
        surface_center=geo.surface_center,
        normal_out=geo.normal_out,
        e_lateral=geo.e_lateral,
        e_vertical=geo.e_vertical,
    )
    return run_image_guided_trial(controller, op, np.random.default_rng(6), duration_s=seconds, cfg=cfg, scene=scene)


def test_trial_fused_tracked_breathing_with_smoke_goes_conservative():
    log = _trial("flex_fused", ImageGuidedConfig(surface_dropouts=((0.5, 0.8),)))
    assert log.variant_used == "flex_track"
    # 1.5 s of 1 kHz kinematics: every sample fused but the last instant's (taken after the last step of the estimator)
    assert (
        log.fusion_counts["em_accepted"] > 150
        and log.fusion_counts["vision_accepted"] > 20
        and log.fusion_counts["kinematics_accepted"] == 1499
    )
    assert log.surface_bad_frames >= 9  # 0.3 s of texture-less frames
    cons = log.conservative
    t = log.t_s
    assert cons[(t > 0.6 + 1 / 30) & (t < 0.8)].all()  # lost surface -> conservative, the fixture stays
    assert not cons[(t > 1.2)].any()  # tracking resumes
    assert np.isfinite(log.wall_error_m).all()


def test_trial_without_em_uses_straight_track_on_the_fused_tip():
    log = _trial(
        "flex_fused",
        ImageGuidedConfig(surface="static", fixture_source="true", sources=TipSourceConfig(em=False)),
        seconds=1.0,
    )
    assert log.variant_used == "straight_track"
    assert log.fusion_counts["em_accepted"] == 0 and log.fusion_counts["vision_accepted"] > 10
    assert np.nanmax(np.abs(log.wall_error_m)) < 1e-12  # true static plane: the wall in use is the true wall


@pytest.mark.parametrize("fixture", ["true", "tracked"])
def test_optional_depth_guidance_holds_the_tip_at_depth(fixture):
    log = _trial("flex_track", ImageGuidedConfig(fixture_source=fixture, guidance_depth_m=0.003), seconds=2.0)
    late = log.t_s > 1.0
    depth_below_surface_mm = 1e3 * (log.depth_beyond_wall_m[late] + 0.006)
    assert 2.0 < float(np.median(depth_below_surface_mm)) < 4.0


def test_fixture_lead_is_the_loop_lag_and_is_validated():
    from trocar.sim.image_guided.bench import loop_lag_s

    assert loop_lag_s(BenchConfig()) == pytest.approx(2.0 / (2 * np.pi * 8.0) + 0.5 / 144.0, rel=1e-12)  # 43.3 ms
    with pytest.raises(ValidationError, match=r"fixture_lead_s None or in \[0, 0.5\] s, got 1.0"):
        ImageGuidedConfig(fixture_lead_s=1.0)
