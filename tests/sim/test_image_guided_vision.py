"""The rendered stereo tool tracker of the image-guided bench (trocar.sim.image_guided.vision)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trocar.errors import ValidationError
from trocar.sim.flexion.plant import BenchConfig, BenchGeometry
from trocar.sim.image_guided.vision import RenderedToolTracker, bench_tip_path, run_path, visible_rod_length

GEO = BenchGeometry.from_config(BenchConfig())
DUR = 3.1  # one cached breathing sequence shared by most tests


def _tracker(seed_rng=1, **kw):
    return RenderedToolTracker("breathing", DUR, 0, np.random.default_rng(seed_rng), **kw)


def _errors(Z, P):
    ok = np.all(np.isfinite(Z), axis=1)
    E = Z[ok] - P[ok]
    en = E @ GEO.normal_out
    lat = np.sqrt(np.maximum(np.sum(E**2, axis=1) - en**2, 0.0))
    return ok, E, en, lat


def test_accuracy_on_breathing_sequence_with_bench_like_motion():
    tr = _tracker()
    ts = tr.seq.t_s[tr.seq.t_s <= 3.0]
    P, T = bench_tip_path(ts, GEO, tr.surface)
    Z = run_path(tr, ts, P, T)
    ok, E, en, lat = _errors(Z, P)
    # measured (docs/image-guided-vision.md): 3-D ~0.39 mm rms, along the normal ~0.38 mm, lateral ~0.07 mm, 0 % rejected
    assert ok.mean() >= 0.97
    assert tr.n_frames == len(ts) and tr.n_rejected == int((~ok).sum())
    assert math.sqrt(np.mean(np.sum(E**2, axis=1))) < 0.65e-3
    assert math.sqrt(np.mean(en**2)) < 0.65e-3
    assert math.sqrt(np.mean(lat**2)) < 0.15e-3
    assert abs(np.mean(en)) < 0.3e-3  # no large bias along the normal without refraction
    # the covariance is in the world frame: its largest axis is the optical axis (= the surface normal)
    R = tr.R_world
    assert np.allclose(R, R.T) and np.all(np.linalg.eigvalsh(R) > 0)
    sd_n = math.sqrt(float(GEO.normal_out @ R @ GEO.normal_out))
    assert 0.5 * math.sqrt(np.mean(en**2)) < sd_n < 3.0 * math.sqrt(np.mean(en**2))


def test_a_prediction_off_the_tool_is_retried_at_the_last_estimate_and_a_lost_tool_is_reacquired():
    tr = _tracker()
    ts = tr.seq.t_s[tr.seq.t_s <= 1.0]
    P, T = bench_tip_path(ts, GEO, tr.surface)
    off = 8e-3 * GEO.e_lateral  # the fused prediction 8 mm to the side: the window misses the sleeve
    Z = [tr.measure(t, p, d, None if k < 3 else p + off) for k, (t, p, d) in enumerate(zip(ts, P, T))]
    ok = np.array([z is not None for z in Z])
    assert ok.mean() >= 0.95 and tr.n_retries >= len(ts) - 3 - int((~ok).sum())
    err = np.array([np.linalg.norm(z - p) for z, p in zip(Z, P) if z is not None])
    assert np.sqrt(np.mean(err**2)) < 0.65e-3
    # the tool jumps 15 mm and the prediction does not follow: rejected frames, then re-detection
    tr2 = _tracker()
    jump = 15e-3 * GEO.e_vertical
    Z2 = [tr2.measure(t, p + (jump if k >= 5 else 0.0), d, p) for k, (t, p, d) in enumerate(zip(ts[:12], P, T))]
    assert all(z is not None for z in Z2[:5])
    assert all(z is None for z in Z2[5:8]) and tr2.n_reacquisitions == 1
    assert all(z is not None for z in Z2[8:]) and np.linalg.norm(Z2[-1] - (P[11] + jump)) < 1e-3
    with pytest.raises(ValidationError, match="reacquire_after an integer >= 1, got 0"):
        _tracker(reacquire_after=0)


def test_prediction_from_last_estimate_also_tracks():
    tr = _tracker()
    ts = tr.seq.t_s[tr.seq.t_s <= 2.0]
    P, T = bench_tip_path(ts, GEO, tr.surface)
    Z = run_path(tr, ts, P, T, use_prediction=False)
    ok, E, en, _ = _errors(Z, P)
    assert ok.mean() >= 0.95
    assert math.sqrt(np.mean(np.sum(E**2, axis=1))) < 0.65e-3


def test_rejects_when_the_tip_leaves_the_view():
    tr = _tracker()
    ts = tr.seq.t_s[tr.seq.t_s <= 2.0]
    # the tip slides laterally from the centre to 70 mm (the left image ends at ~40 mm, the right one earlier)
    y = np.linspace(0.0, 0.070, len(ts))
    P = GEO.surface_center + y[:, None] * GEO.e_lateral - 0.002 * GEO.normal_out
    T = P - GEO.p_port
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    Z = run_path(tr, ts, P, T)
    vis = np.array(
        [visible_rod_length(tr.camera, tr.pose.to_camera(p), -t @ tr.pose.R_world_cam) for p, t in zip(P, T)]
    )
    out = vis == 0.0
    assert 10 < out.sum() < len(ts) - 10
    got = np.all(np.isfinite(Z), axis=1)
    assert not np.any(got[out])  # every frame whose tip is outside an image is rejected
    assert got[: np.argmax(out)].mean() > 0.9  # and the frames before it mostly tracked
    assert tr.n_rejected >= out.sum()
    assert sum(tr.reasons.values()) == tr.n_rejected


def test_reproducible_from_the_generator():
    ts = np.arange(20) / 30.0
    P, T = bench_tip_path(ts, GEO, _tracker().surface)
    a = run_path(_tracker(5), ts, P, T)
    b = run_path(_tracker(5), ts, P, T)
    c = run_path(_tracker(6), ts, P, T)
    assert np.array_equal(a, b, equal_nan=True)
    assert not np.array_equal(a, c, equal_nan=True)
    assert np.nanmax(np.abs(a - c)) < 2e-3  # a different noise draw, the same tracker


def test_refraction_option_makes_a_deep_tip_look_shallower():
    ts = np.arange(12) / 30.0
    p = GEO.surface_center - 0.006 * GEO.normal_out  # 6 mm deep at the centre of the static surface
    t = (p - GEO.p_port) / np.linalg.norm(p - GEO.p_port)
    res = {}
    for n in (1.0, 1.41):
        tr = RenderedToolTracker("static", DUR, 0, np.random.default_rng(3), refractive_index=n)
        Z = run_path(tr, ts, np.repeat(p[None], len(ts), 0), np.repeat(t[None], len(ts), 0))
        res[n] = float(np.nanmean((Z - p) @ GEO.normal_out))
    # paraxial apparent depth d / n: 6 mm * (1 - 1 / 1.41) = 1.74 mm toward the camera
    assert abs(res[1.0]) < 0.4e-3
    assert 1.2e-3 < res[1.41] - res[1.0] < 2.3e-3


def test_smoke_frames_hide_the_tool():
    tr = RenderedToolTracker("breathing", 1.6, 0, np.random.default_rng(1), dropouts=((0.5, 0.8),))
    ts = tr.seq.t_s[tr.seq.t_s <= 1.5]
    P, T = bench_tip_path(ts, GEO, tr.surface)
    Z = run_path(tr, ts, P, T)
    smoke = (ts >= 0.5) & (ts < 0.8)
    got = np.all(np.isfinite(Z), axis=1)
    assert not got[smoke].any()
    assert got[~smoke].mean() > 0.9


def test_frames_kept_by_the_surface_sequence():
    tr = _tracker()
    K = len(tr.seq.t_s)
    assert tr.seq.frames_left.shape == (K, 120, 160) and tr.seq.frames_left.dtype == np.uint8
    assert tr.seq.frames_right.shape == (K, 120, 160)
    left, right, ml, mr = tr.render(
        0.0,
        GEO.surface_center,
        (GEO.surface_center - GEO.p_port) / np.linalg.norm(GEO.surface_center - GEO.p_port),
        full=True,
    )
    assert left.shape == (480, 640, 3) and left.dtype == np.uint8
    assert 200 < ml.sum() and 200 < mr.sum()
    g = left[ml].astype(float).mean(axis=0)
    assert g[1] > g[0] + 60 and g[1] > g[2] + 40  # the green sleeve


@pytest.mark.parametrize(
    "kw, words",
    [
        (dict(kind="wobbly"), ["kind", "wobbly"]),
        (dict(rng=42), ["rng", "Generator", "int"]),
        (dict(sleeve_length_m=0.0), ["sleeve_length_m", "0"]),
        (dict(sleeve_length_m=0.5), ["sleeve_length_m", "0.5"]),
        (dict(refractive_index=0.8), ["refractive_index", "0.8"]),
        (dict(resolution_factor=2.5), ["resolution_factor", "2.5"]),
        (dict(resolution_factor=0), ["resolution_factor", "0"]),
        (dict(duration_s=-1.0), ["duration_s", "-1"]),
        (dict(working_distance_m=2.0), ["working_distance_m", "2"]),
    ],
)
def test_constructor_validation(kw, words):
    args = dict(kind="breathing", duration_s=DUR, seed=0, rng=np.random.default_rng(0))
    args.update(kw)
    with pytest.raises(ValidationError) as e:
        RenderedToolTracker(args.pop("kind"), args.pop("duration_s"), args.pop("seed"), args.pop("rng"), **args)
    for w in words:
        assert w in str(e.value)


def test_measure_validation():
    tr = _tracker()
    t = (GEO.surface_center - GEO.p_port) / np.linalg.norm(GEO.surface_center - GEO.p_port)
    with pytest.raises(ValidationError, match=r"t_s in \[0, 3\.1.*got 9\.0"):
        tr.measure(9.0, GEO.surface_center, t)
    with pytest.raises(ValidationError, match="tangent_world"):
        tr.measure(0.0, GEO.surface_center, 2 * t)
    with pytest.raises(ValidationError, match="p_tip_world"):
        tr.measure(0.0, GEO.surface_center[:2], t)
    with pytest.raises(ValidationError, match="p_pred_world"):
        tr.measure(0.0, GEO.surface_center, t, [np.nan, 0, 0])
    assert tr.n_frames == 0


@settings(max_examples=40, deadline=None, derandomize=True)
@given(r=st.floats(0.0, 0.020), phi=st.floats(0.0, 2 * math.pi), depth=st.floats(0.0, 0.008))
def test_tip_stays_in_view_over_the_circle(r, phi, depth):
    tr = _tracker()
    p = (
        GEO.surface_center
        + r * math.cos(phi) * GEO.e_lateral
        + r * math.sin(phi) * GEO.e_vertical
        - depth * GEO.normal_out
    )
    a = (GEO.p_port - p) / np.linalg.norm(GEO.p_port - p)
    L = visible_rod_length(tr.camera, tr.pose.to_camera(p), a @ tr.pose.R_world_cam)
    assert 0.013 <= L <= 0.07  # measured over the disc: 13.5-66.5 mm
