"""Breathing silicone surface, its rendered stereo scene, and the tracked surface sequence."""

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.sim.flexion.plant import BenchConfig, BenchGeometry
from trocar.sim.image_guided.scene import (
    BreathingSilicone,
    BreathingSiliconeScene,
    BreathingSurface,
    CameraPose,
    track_surface_sequence,
)
from trocar.sim.render.stereo_scenes import default_stereo_camera

CFG = BenchConfig()
GEO = BenchGeometry.from_config(CFG)


def test_surface_height_depth_and_tangent_plane():
    s = BreathingSurface.for_bench(GEO, "breathing")
    t = 0.2  # respiration phase 0.25 of a 0.8 s breath: A = 2 mm + heartbeat
    a = s.amplitude(t)
    assert a == pytest.approx(
        2e-3 * np.sin(2 * np.pi * 1.25 * t)
        + 0.5e-3 * (np.sin(2 * np.pi * 2 * t) + 0.3 * np.sin(4 * np.pi * 2 * t + 0.5))
    )
    assert s.depth(t, GEO.surface_center) == pytest.approx(a)  # the surface moved out by A over the centre
    p = GEO.surface_center + 0.01 * GEO.e_lateral
    q, n = s.tangent_plane(t, p)
    assert s.depth(t, q) == pytest.approx(0.0, abs=1e-15)
    # the normal is perpendicular to the surface: a finite-difference tangent along y
    q2, _ = s.tangent_plane(t, p + 1e-6 * GEO.e_lateral)
    assert abs(float((q2 - q) @ n)) < 1e-9
    st = BreathingSurface.for_bench(GEO, "static")
    assert not st.moving and st.depth(1.0, GEO.surface_center) == 0.0
    with pytest.raises(ValidationError, match="kind"):
        BreathingSurface.for_bench(GEO, "beating")


def test_silicone_anchor_moves_with_the_tissue():
    s = BreathingSurface.for_bench(GEO, "breathing")
    sil = BreathingSilicone(CFG, GEO, s)
    sil.set_time(0.0)
    p_tip = GEO.surface_center - 0.003 * GEO.normal_out
    sil.update(p_tip)
    assert sil.depth_m == pytest.approx(0.003 + s.amplitude(0.0))  # heartbeat harmonic: A(0) = 0.15 sin(0.5) mm
    a0 = sil.anchor.copy()
    sil.set_time(0.2)
    dh = s.height(0.2, 0.0, 0.0) - s.height(0.0, 0.0, 0.0)
    assert np.allclose(sil.anchor - a0, dh * GEO.normal_out, atol=1e-15)


def test_rendered_scene_depth_matches_the_surface():
    s = BreathingSurface.for_bench(GEO, "breathing")
    cam = default_stereo_camera(160, 120)
    pose = CameraPose.facing(s, 0.1)
    scene = BreathingSiliconeScene(cam, np.random.default_rng(0).random((64, 64)), 1e-3, s, 0.1)
    fr = scene.render(0.2)
    v, u = 60, 100
    pc = np.array([(u - cam.cx_px) / cam.f_px, (v - cam.cy_px) / cam.f_px, 1.0]) * fr.depth_m[v, u]
    assert s.depth(0.2, pose.to_world(pc)) == pytest.approx(0.0, abs=1e-9)
    assert np.allclose(pose.to_world(pose.to_camera(GEO.p_port)), GEO.p_port)


def test_tracked_sequence_accuracy_and_dropout_is_lost():
    seq = track_surface_sequence("breathing", 1.0, 7, dropouts=((0.5, 0.6),))
    assert len(seq.t_s) == 31
    lost = seq.lost.astype(bool)
    assert lost[15:18].all() and not lost[:15].any()
    assert seq.disparity_rmse_px < 0.1
    s = BreathingSurface.for_bench(GEO, "breathing")
    for k in (3, 12, 25):
        pts = seq.points_near(k, GEO.surface_center + 0.01 * GEO.e_vertical)
        err = np.array([s.depth(seq.t_s[k], q) for q in pts])
        assert pts.shape == (25, 3)
        assert np.max(np.abs(err)) < 0.5e-3  # tracked points within 0.5 mm of the true surface
