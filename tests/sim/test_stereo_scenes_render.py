"""Synthetic stereo scenes: exact ground-truth disparity, geometry, noise, seeds."""

import numpy as np
import pytest
from scipy import ndimage

from trocar.errors import ValidationError
from trocar.sim.render.stereo_scenes import (
    default_stereo_camera,
    deforming_surface_scene,
    slanted_plane_scene,
    spherical_cap_scene,
)


def _photo_consistency(frame):
    """Median |L(u, v) - R(u + d, v)| over valid pixels, and the left image's spread."""
    h, w = frame.left.shape
    v, u = np.mgrid[0:h, 0:w].astype(float)
    ok = frame.valid
    r = ndimage.map_coordinates(frame.right, [v[ok], u[ok] + frame.disparity[ok]], order=3, mode="nearest")
    return float(np.median(np.abs(frame.left[ok] - r))), float(np.std(frame.left[ok]))


@pytest.mark.parametrize(
    "make",
    [
        lambda: slanted_plane_scene(np.random.default_rng(0)),
        lambda: spherical_cap_scene(),
        lambda: deforming_surface_scene(np.random.default_rng(0)),
    ],
)
def test_left_pixel_matches_right_pixel_u_plus_d(make):
    fr = make().render(0.3)
    med, spread = _photo_consistency(fr)
    assert spread > 10.0
    assert med < 0.02 * spread
    # A one-pixel error in the ground truth would be far worse:
    fr.disparity[:] += 1.0
    med_off, _ = _photo_consistency(fr)
    assert med_off > 10 * med
    assert np.all(fr.disparity[fr.valid] < 0)  # paper's convention: right camera at +x


def test_geometry_of_the_hits():
    cap = spherical_cap_scene()
    fr = cap.render(0.0)
    cam = cap.camera
    p = cam.points_from_disparity(np.where(fr.valid, fr.disparity, -40.0))[fr.valid]
    np.testing.assert_allclose(np.linalg.norm(p - cap.center, axis=1), cap.radius, rtol=1e-9)
    assert np.all(p[:, 2] > cap.center[2])  # the concave back wall
    scene = deforming_surface_scene(np.random.default_rng(1))
    fr = scene.render(0.37)
    p = scene.camera.points_from_disparity(fr.disparity)
    np.testing.assert_allclose(p[..., 2], scene.surface_depth(p[..., 0], p[..., 1], 0.37), atol=1e-12)


def test_respiration_and_heart_periods():
    scene = deforming_surface_scene(np.random.default_rng(1), respiration_amp_m=1e-3, heart_amp_m=0.0)
    t = np.linspace(0, 3, 50)
    np.testing.assert_allclose(scene.amplitude(t + 60 / 75), scene.amplitude(t), atol=1e-15)
    scene = deforming_surface_scene(np.random.default_rng(1), respiration_amp_m=0.0, heart_amp_m=1e-3, heart_bpm=120)
    np.testing.assert_allclose(scene.amplitude(t + 0.5), scene.amplitude(t), atol=1e-15)


def test_seeds_noise_and_brightness():
    a = slanted_plane_scene(np.random.default_rng(4)).render(0.0)
    b = slanted_plane_scene(np.random.default_rng(4)).render(0.0)
    c = slanted_plane_scene(np.random.default_rng(5)).render(0.0)
    np.testing.assert_array_equal(a.left, b.left)
    assert np.mean(np.abs(a.left - c.left)) > 5.0
    scene = slanted_plane_scene(np.random.default_rng(4))
    clean = scene.render(0.0)
    noisy = scene.render(0.0, np.random.default_rng(9), noise_sigma=2.0, right_gain=1.2)
    assert np.std(noisy.left - clean.left) == pytest.approx(2.0, rel=0.05)
    assert np.mean(noisy.right) / np.mean(clean.right) == pytest.approx(1.2, rel=0.01)
    q = scene.render(0.0, quantize=True)
    assert q.left.dtype == np.uint8
    with pytest.raises(ValidationError, match="rng"):
        scene.render(0.0, noise_sigma=1.0)
    with pytest.raises(ValidationError, match="Generator"):
        slanted_plane_scene(42)


def test_camera_scales_with_width():
    cam = default_stereo_camera(640, 480)
    assert cam.f_px == pytest.approx(800.0)
    assert cam.disparity_from_depth(0.12) == pytest.approx(-80.0)
