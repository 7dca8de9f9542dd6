"""B-spline disparity surface tracker (Hager et al. IV-B, eq. (15)-(20))."""

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from trocar.errors import ValidationError
from trocar.perception import SurfaceTracker, bspline_basis, tensor_basis_matrix
from trocar.perception._surface_tracker import _GRADIENTS, _warp_terms
from trocar.sim.render.stereo_scenes import (
    deforming_surface_scene,
    slanted_plane_scene,
    spherical_cap_scene,
)

ROI = (60, 20, 240, 200)


def _roi(a, roi=ROI):
    x0, y0, w, h = roi
    return a[y0 : y0 + h, x0 : x0 + w]


def _rmse(est, frame, roi=ROI):
    err = (est - _roi(frame.disparity, roi))[_roi(frame.valid, roi)]
    return float(np.sqrt(np.mean(err**2)))


# ---------------------------------------------------------------- basis, eq. (19)-(20)
def test_basis_partition_of_unity_and_cubic_reproduction():
    x = np.linspace(0, 99, 100)
    B = bspline_basis(x, 99.0, 8, 3)
    np.testing.assert_allclose(B.sum(axis=1), 1.0, atol=1e-12)
    cubic = 0.3 - 0.02 * x + 1e-4 * x**2 - 3e-7 * x**3
    p = np.linalg.lstsq(B, cubic, rcond=None)[0]
    assert np.max(np.abs(B @ p - cubic)) < 1e-10


def test_sparse_tensor_basis_matches_separable_form_and_normal_equations():
    rng = np.random.default_rng(3)
    h, w, m, n = 30, 40, 6, 5
    Bu = bspline_basis(np.arange(w), w - 1, m, 3)
    Bv = bspline_basis(np.arange(h), h - 1, n, 3)
    B = tensor_basis_matrix(Bv, Bu)
    assert sp.issparse(B) and B.shape == (h * w, m * n)
    assert B.nnz <= h * w * 16  # cubic: at most 4 x 4 non-zeros per pixel
    P = rng.normal(size=(n, m))
    np.testing.assert_allclose((B @ P.ravel()).reshape(h, w), Bv @ P @ Bu.T, atol=1e-12)
    c = rng.uniform(0, 2, (h, w))
    e = rng.normal(size=(h, w))
    H_sparse = (B.T @ sp.diags(c.ravel()) @ B).toarray()
    Bu2 = (Bu[:, :, None] * Bu[:, None, :]).reshape(w, m * m)
    Bv2 = (Bv[:, :, None] * Bv[:, None, :]).reshape(h, n * n)
    H_sep = (Bv2.T @ (c @ Bu2)).reshape(n, n, m, m).transpose(0, 2, 1, 3).reshape(n * m, n * m)
    np.testing.assert_allclose(H_sep, H_sparse, atol=1e-10)
    np.testing.assert_allclose((Bv.T @ (c * e) @ Bu).ravel(), B.T @ (c * e).ravel(), atol=1e-10)


def test_too_few_control_points_for_degree():
    with pytest.raises(ValidationError, match="degree \\+ 1 = 4"):
        SurfaceTracker(ROI, knots=(3, 6), degree=3, disparity_range=(-60, -20))
    SurfaceTracker(ROI, knots=(2, 2), degree=1, disparity_range=(-60, -20))  # linear needs only 2


# ---------------------------------------------------------------- eq. (15)-(18) against a derivation
def test_normal_equation_rhs_is_minus_half_objective_gradient():
    """With the exact (right) derivative, J^T W E = -1/2 dO/dp (eq. (15), (16), (18))."""
    rng = np.random.default_rng(5)
    scene = slanted_plane_scene(rng)
    fr = scene.render(0.0)
    tr = SurfaceTracker(ROI, knots=(5, 4), disparity_range=(-60, -20), gradient="right")
    tr.update(fr.left, fr.right)
    lev = tr._levels[0]
    pl, pr, gx = tr._pyramids(np.asarray(fr.left), np.asarray(fr.right), 1)
    P = tr.control_points + rng.normal(0, 0.3, tr.control_points.shape)

    def objective(Q):
        return _warp_terms(pr[0], pl[0], gx[0], lev.rows, lev.cols, lev.disparity(Q), lev.wts, 1, lev.c, lev.b)[0]

    objective(P)
    _, rhs = lev.normal_equations()
    h = 1e-4
    num = np.zeros(P.size)
    for k in range(P.size):
        dP = np.zeros(P.size)
        dP[k] = h
        num[k] = (objective(P + dP.reshape(P.shape)) - objective(P - dP.reshape(P.shape))) / (2 * h)
    np.testing.assert_allclose(rhs, -0.5 * num, rtol=2e-4, atol=1e-3 * np.max(np.abs(num)))


# ---------------------------------------------------------------- accuracy on synthetic scenes
@pytest.mark.parametrize("gradient", ["mean", "left", "right"])
def test_slanted_plane_noiseless_subpixel(gradient):
    fr = slanted_plane_scene(np.random.default_rng(1)).render(0.0)
    tr = SurfaceTracker(ROI, knots=(8, 6), disparity_range=(-60, -20), gradient=gradient, iterations=30)
    est = tr.update(fr.left, fr.right)
    assert est.shape == (200, 240)
    assert _rmse(est, fr) < 0.02
    assert not tr.lost_ and tr.initialised_ and tr.confidence_ > 0.99


def test_spherical_cap_retina_noiseless_within_goal():
    fr = spherical_cap_scene().render(0.0)
    tr = SurfaceTracker(ROI, knots=(8, 6), disparity_range=(-60, -20))
    est = tr.update(fr.left, fr.right)
    assert _rmse(est, fr) < 0.1


def test_tracks_deforming_surface_with_noise_and_brightness_change():
    rng = np.random.default_rng(7)
    scene = deforming_surface_scene(rng)
    tr = SurfaceTracker(ROI, knots=(8, 6), disparity_range=(-60, -20))
    errs, inits = [], []
    for k in range(12):
        gain = 1.0 + 0.2 * (k >= 6)  # 20 % brighter right image from frame 6 on
        fr = scene.render(k / 30.0, rng, noise_sigma=2.0, right_gain=gain, quantize=True)
        est = tr.update(fr.left, fr.right)
        errs.append(_rmse(est, fr))
        inits.append(tr.initialised_)
        assert not tr.lost_
    assert inits == [True] + [False] * 11  # tracked from frame 1 on
    assert max(errs) < 0.1


def test_lost_surface_is_reported_and_next_frame_reinitialises():
    rng = np.random.default_rng(11)
    scene = slanted_plane_scene(rng)
    fr = scene.render(0.0)
    tr = SurfaceTracker(ROI, knots=(8, 6), disparity_range=(-60, -20))
    tr.update(fr.left, fr.right)
    assert not tr.lost_
    occluded = rng.uniform(0, 255, fr.right.shape)  # something unrelated in front of the right camera
    tr.update(fr.left, occluded)
    assert tr.lost_ and tr.confidence_ < 0.5
    est = tr.update(fr.left, fr.right)
    assert tr.initialised_ and not tr.lost_ and _rmse(est, fr) < 0.02
    flat = np.full(fr.left.shape, 128.0)  # texture-less
    tr.update(flat, flat)
    assert tr.lost_


def test_surface_points_match_ground_truth_geometry():
    rng = np.random.default_rng(2)
    scene = slanted_plane_scene(rng)
    fr = scene.render(0.0)
    tr = SurfaceTracker(ROI, knots=(8, 6), disparity_range=(-60, -20))
    with pytest.raises(ValidationError, match="update"):
        tr.surface_points(scene.camera)
    tr.update(fr.left, fr.right)
    pts = tr.surface_points(scene.camera)
    assert pts.shape == (200, 240, 3)
    z_true = scene.surface_depth(pts[..., 0], pts[..., 1])
    ok = _roi(fr.valid)
    assert np.sqrt(np.mean((pts[..., 2] - z_true)[ok] ** 2)) < 5e-5  # m: < 0.05 mm at 0.12 m
    assert tr.control_points.shape == (6, 8)


def test_weights_zero_half_still_fits_other_half():
    fr = slanted_plane_scene(np.random.default_rng(1)).render(0.0)
    w = np.ones((200, 240))
    w[:, :60] = 0.0
    tr = SurfaceTracker(ROI, knots=(8, 6), disparity_range=(-60, -20), weights=w)
    est = tr.update(fr.left, fr.right)
    err = (est - _roi(fr.disparity))[:, 80:][_roi(fr.valid)[:, 80:]]
    assert np.sqrt(np.mean(err**2)) < 0.03


# ---------------------------------------------------------------- bad input
def test_bad_input_errors():
    img = np.zeros((240, 320))
    tr = SurfaceTracker(ROI, knots=(8, 6), disparity_range=(-60, -20))
    with pytest.raises(ValidationError, match="same shape"):
        tr.update(img, img[:, :300])
    bad = img.copy()
    bad[3, 4] = np.nan
    with pytest.raises(ValidationError, match="finite"):
        tr.update(bad, img)
    with pytest.raises(ValidationError, match="inside the image"):
        SurfaceTracker((200, 20, 240, 200), knots=(8, 6), disparity_range=(-60, -20)).update(img, img)
    with pytest.raises(ValidationError, match="grayscale"):
        tr.update(np.zeros((240, 320, 3)), np.zeros((240, 320, 3)))
    with pytest.raises(ValidationError, match="dmin < dmax"):
        SurfaceTracker(ROI, disparity_range=(-20, -60))
    with pytest.raises(ValidationError, match="roi"):
        SurfaceTracker((1, 2, 3), disparity_range=(-60, -20))
    with pytest.raises(ValidationError, match="weights"):
        SurfaceTracker(ROI, disparity_range=(-60, -20), weights=np.ones((10, 10)))
    with pytest.raises(ValidationError, match="backend"):
        SurfaceTracker(ROI, disparity_range=(-60, -20), backend="gpu")
    with pytest.raises(ValidationError, match="gradient"):
        SurfaceTracker(ROI, disparity_range=(-60, -20), gradient="both")
    assert set(_GRADIENTS) == {"left", "right", "mean"}


def test_numba_normal_equations_equal_dense_blas_reference():
    rng = np.random.default_rng(8)
    fr = deforming_surface_scene(rng).render(0.2)
    for mode_name in ("left", "right", "mean"):
        tr = SurfaceTracker(ROI, knots=(8, 6), disparity_range=(-60, -20), gradient=mode_name)
        tr.update(fr.left, fr.right)
        pl, pr, gx = tr._pyramids(np.asarray(fr.left), np.asarray(fr.right), 2)
        for lv in (0, 1):
            lev = tr._levels[lv]
            P = tr.control_points + rng.normal(0, 0.5, (6, 8))
            mode = _GRADIENTS[mode_name]
            H, g, nv = lev.accumulate(P, pr[lv], pl[lv], gx[lv], mode)
            sums = _warp_terms(
                pr[lv], pl[lv], gx[lv], lev.rows, lev.cols, lev.disparity(P), lev.wts, mode, lev.c, lev.b
            )
            H_ref, g_ref = lev.normal_equations()
            assert nv == sums[4]
            np.testing.assert_allclose(H, H_ref, rtol=1e-9, atol=1e-9 * np.abs(H_ref).max())
            np.testing.assert_allclose(g, g_ref, rtol=1e-9, atol=1e-9 * np.abs(g_ref).max())
    tr_ref = SurfaceTracker(ROI, knots=(8, 6), disparity_range=(-60, -20), backend="blas")
    tr_fast = SurfaceTracker(ROI, knots=(8, 6), disparity_range=(-60, -20))
    np.testing.assert_allclose(tr_fast.update(fr.left, fr.right), tr_ref.update(fr.left, fr.right), atol=1e-8)


@settings(max_examples=8, deadline=None, derandomize=True)
@given(shift=st.floats(-40.0, -20.0), slope=st.floats(-0.02, 0.02))
def test_property_recovers_affine_disparity_of_a_warped_texture(shift, slope):
    """Right image built from the left by an affine disparity: the spline recovers it."""
    rng = np.random.default_rng(0)
    base = ndimage.gaussian_filter(rng.standard_normal((200, 400)), 1.5)
    base = 128 + 60 * base / base.std()
    h, w = 120, 160
    v, u = np.mgrid[0:h, 0:w].astype(float)
    x_tex = u + 100.0
    left = ndimage.map_coordinates(base, [v + 40, x_tex], order=3)
    d_true = shift + slope * (u - 80)
    # right(u + d(u), v) = left(u, v): invert the 1-D map x = u + d(u) = (1 + slope) u + shift - 80 slope
    u_of_x = (u - shift + 80 * slope) / (1 + slope)
    right = ndimage.map_coordinates(base, [v + 40, u_of_x + 100.0], order=3)
    roi = (50, 10, 100, 100)
    tr = SurfaceTracker(roi, knots=(4, 4), disparity_range=(-45, -15), iterations=20)
    est = tr.update(left, right)
    x0, y0, ww, hh = roi
    err = est - d_true[y0 : y0 + hh, x0 : x0 + ww]
    assert np.sqrt(np.mean(err**2)) < 0.02


def test_a_texture_less_pair_has_zero_confidence_and_is_lost():
    from trocar.perception import SurfaceTracker

    blank = np.full((120, 160), 128.0)
    tr = SurfaceTracker(roi=(20, 20, 120, 80), knots=(4, 4), disparity_range=(-12.0, -2.0))
    tr.update(blank, blank)
    assert tr.lost_ and tr.confidence_ == 0.0
