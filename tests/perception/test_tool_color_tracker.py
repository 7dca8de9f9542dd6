"""Colour tool tracker (Hager et al. IV-C.1): models, localisation accuracy, failure detection, stereo."""

import math

import numpy as np
import pytest
from scipy import ndimage

from trocar.errors import ValidationError
from trocar.perception import StereoCamera
from trocar.perception.tool_color import (
    ColourToolTracker,
    GaussianColourModel,
    StereoColourTracker,
    axis_from_image_lines,
    triangulate_tip,
    triangulation_covariance,
    warp_window,
)
from trocar.perception.tool_pipeline import axis_from_angles
from trocar.sim.render.tool_render import RETINA_TOOL, render_tool

CAM = StereoCamera(f_px=800.0, cx_px=319.5, cy_px=239.5, baseline_m=0.012, width=640, height=480)


@pytest.fixture(scope="module")
def backgrounds():
    rng = np.random.default_rng(0)
    tex = ndimage.gaussian_filter(rng.standard_normal((480, 700)), 3.0)
    tex = (tex - tex.min()) / np.ptp(tex)
    rgb = np.stack([60 + 150 * tex, 30 + 80 * tex, 10 + 40 * tex], -1)
    return rgb[:, :640], rgb[:, 40:680]  # right: a shifted view of the same texture


def _view(bg, P, axis, right=False, noise=2.0, rng=None, colour_gain=1.0):
    tool = (
        RETINA_TOOL
        if colour_gain == 1.0
        else RETINA_TOOL.__class__(
            **{**RETINA_TOOL.__dict__, "colour": tuple(c * colour_gain for c in RETINA_TOOL.colour)}
        )
    )
    img, cov = render_tool(CAM, bg, P, axis, 0.0, tool, right=right)
    rng = rng or np.random.default_rng(1)
    img = np.clip(np.rint(img + rng.normal(0, noise, img.shape)), 0, 255).astype(np.uint8)
    return img, cov


def _truth(P, axis, right=False):
    ox = CAM.baseline_m if right else 0.0
    uv = np.array([(P[0] - ox) * 800 / P[2] + 319.5, P[1] * 800 / P[2] + 239.5])
    Q = P + 0.01 * axis
    d = np.array([(Q[0] - ox) * 800 / Q[2] + 319.5, Q[1] * 800 / Q[2] + 239.5]) - uv
    return uv, math.atan2(d[1], d[0])


def test_colour_model_fit_and_mahalanobis():
    rng = np.random.default_rng(2)
    px = rng.multivariate_normal([50, 180, 90], np.diag([16.0, 25.0, 9.0]), 5000)
    m = GaussianColourModel.fit(px, ridge=0.0)
    np.testing.assert_allclose(m.mean, [50, 180, 90], atol=0.3)
    assert m.mahalanobis([54, 180, 90]) == pytest.approx(1.0, rel=0.05)
    assert m.log_likelihood([50, 180, 90]) > m.log_likelihood([60, 180, 90])
    with pytest.raises(ValidationError, match="non-empty selection"):
        GaussianColourModel.fit(np.empty((0, 3)), "selection")


@pytest.fixture(scope="module")
def tracker_and_scene(backgrounds):
    bgl, _ = backgrounds
    P0 = np.array([0.002, 0.001, 0.09])
    a0 = axis_from_angles(np.radians(-100), np.radians(30))
    img, cov = _view(bgl, P0, a0)
    uv, ang = _truth(P0, a0)
    tr = ColourToolTracker().init(img, cov > 0.5, uv, ang)
    return tr, P0, a0


def test_localises_tip_and_axis_from_a_perturbed_prediction(tracker_and_scene, backgrounds):
    tr, P0, a0 = tracker_and_scene
    rng = np.random.default_rng(3)
    errs, angs = [], []
    for _ in range(25):
        P = P0 + rng.uniform(-3e-3, 3e-3, 3) * [1, 1, 0.3]
        a = axis_from_angles(np.radians(-100 + rng.uniform(-15, 15)), np.radians(30 + rng.uniform(-5, 5)))
        img, _ = _view(backgrounds[0], P, a, rng=rng)
        uv, ang = _truth(P, a)
        est = tr.track(img, uv + rng.uniform(-3, 3, 2), ang + np.radians(rng.uniform(-3, 3)))
        assert est.ok, est.reason
        errs.append(np.hypot(*(est.tip_uv - uv)))
        angs.append(abs(np.degrees(est.angle_rad - ang)))
    assert np.median(errs) < 0.5 and max(errs) < 1.2
    assert np.median(angs) < 0.5


def test_occluded_tip_is_reported_poor(tracker_and_scene, backgrounds):
    tr, P0, a0 = tracker_and_scene
    img, _ = _view(backgrounds[0], P0, a0)
    uv, ang = _truth(P0, a0)
    occ = img.copy()
    v, u = np.mgrid[0:480, 0:640]
    disc = np.hypot(u - uv[0] - 6 * np.cos(ang), v - uv[1] - 6 * np.sin(ang)) < 20  # a flap over the tip
    occ[disc] = backgrounds[0][disc].astype(np.uint8)
    est = tr.track(occ, uv, ang)
    assert not est.ok and est.reason in ("jump", "low_fill", "no_edge")
    blank = backgrounds[0].astype(np.uint8)  # tool gone altogether
    est = tr.track(blank, uv, ang)
    assert not est.ok and est.fill < 0.1


def test_adaptive_mean_eq21(backgrounds):
    P = np.array([0.0, 0.0, 0.09])
    a = axis_from_angles(np.radians(-90), np.radians(30))
    img, cov = _view(backgrounds[0], P, a)
    uv, ang = _truth(P, a)
    tr = ColourToolTracker(alpha=0.8).init(img, cov > 0.5, uv, ang)
    mu0 = tr.tool_mean_
    img2, cov2 = _view(backgrounds[0], P, a, colour_gain=1.05)  # the tool gets 5 % brighter
    est = tr.track(img2, uv, ang)
    assert est.ok
    mu_obs = img2[cov2 > 0.99].reshape(-1, 3).mean(axis=0)
    # mu_1 = a mu_0 + (1 - a) mu over the passing pixels (close to the observed tool mean)
    np.testing.assert_allclose(tr.tool_mean_, 0.8 * mu0 + 0.2 * mu_obs, atol=1.5)
    assert np.all(np.abs(tr.tool_mean_ - mu0) > 0.1 * np.abs(mu_obs - mu0))
    frozen = ColourToolTracker(alpha=1.0).init(img, cov > 0.5, uv, ang)
    frozen.track(img2, uv, ang)
    np.testing.assert_array_equal(frozen.tool_mean_, frozen.tool_.mean)


def test_stereo_tracker_triangulates_tip_and_axis(backgrounds):
    bgl, bgr = backgrounds
    P = np.array([0.003, -0.002, 0.09])
    a = axis_from_angles(np.radians(-110), np.radians(25))
    il, cl = _view(bgl, P, a)
    ir, cr = _view(bgr, P, a, right=True)
    ul, al = _truth(P, a)
    ur, ar = _truth(P, a, True)
    st = StereoColourTracker(CAM).init(il, ir, cl > 0.5, cr > 0.5, ul, al, ur, ar)
    est = st.track(il, ir, ul + [2, -1], al, ur + [2, -1], ar)
    assert est.ok and abs(est.dv_px) < 1.0
    assert np.linalg.norm(est.p_tip_m - P) < 1e-3
    assert np.degrees(np.arccos(np.clip(est.axis @ a, -1, 1))) < 5.0
    assert np.all(np.linalg.eigvalsh(est.R_m2) > 0)
    # stereo check: a right estimate on another row fails
    st2 = StereoColourTracker(CAM, max_dv_px=0.5).init(il, ir, cl > 0.5, cr > 0.5, ul, al, ur, ar)
    ir_shift = np.roll(ir, 3, axis=0)
    est2 = st2.track(il, ir_shift, ul, al, ur + [0, 3], ar)
    assert not est2.ok and est2.reason == "stereo_check"


def test_geometry_helpers_exact():
    P = np.array([0.01, -0.005, 0.1])
    a = axis_from_angles(0.7, 0.4)
    ul, al = _truth(P, a)
    ur, ar = _truth(P, a, True)
    np.testing.assert_allclose(triangulate_tip(CAM, ul, ur), P, atol=1e-12)
    np.testing.assert_allclose(axis_from_image_lines(CAM, ul, al, ur, ar), a, atol=1e-9)
    horiz = axis_from_angles(0.0, 0.0)  # in the epipolar plane: undetermined
    u1, a1 = _truth(P * [1, 0, 1], horiz)
    u2, a2 = _truth(P * [1, 0, 1], horiz, True)
    assert np.all(np.isnan(axis_from_image_lines(CAM, u1, a1, u2, a2)))
    # covariance: J from central differences of triangulation
    su, sd = 0.5, 0.7
    Rm = triangulation_covariance(CAM, P, su, sd)
    d0 = ur[0] - ul[0]

    def tri(u, v, d):
        return CAM.points_from_disparity(np.array([d]), np.array([u]), np.array([v]))[0]

    h = 1e-4
    J = np.stack(
        [
            (tri(ul[0] + h, ul[1], d0) - tri(ul[0] - h, ul[1], d0)) / (2 * h),
            (tri(ul[0], ul[1] + h, d0) - tri(ul[0], ul[1] - h, d0)) / (2 * h),
            (tri(ul[0], ul[1], d0 + h) - tri(ul[0], ul[1], d0 - h)) / (2 * h),
        ],
        axis=1,
    )
    np.testing.assert_allclose(Rm, J @ np.diag([su**2, su**2, sd**2]) @ J.T, rtol=1e-6)


def test_window_warp_puts_the_tip_at_tip_row(backgrounds):
    P = np.array([0.0, 0.0, 0.09])
    a = axis_from_angles(np.radians(-60), np.radians(20))
    img, cov = _view(backgrounds[0], P, a, noise=0.0)
    uv, ang = _truth(P, a)
    w = warp_window(cov.astype(np.float32), uv, ang, (96, 48), 24)
    assert w[30, 23:25].min() > 0.99 and w[18, :].max() < 0.01


def test_bad_input(tracker_and_scene):
    tr, *_ = tracker_and_scene
    grey = np.zeros((480, 640), np.uint8)
    with pytest.raises(ValidationError, match=r"\(H, W, 3\) RGB"):
        tr.track(grey, (10, 10), 0.0)
    with pytest.raises(ValidationError, match="dtype uint8 or float32"):
        tr.track(np.zeros((480, 640, 3), np.int64), (10, 10), 0.0)
    with pytest.raises(ValidationError, match="finite predicted pose"):
        tr.track(np.zeros((480, 640, 3), np.uint8), (np.nan, 10), 0.0)
    img = np.zeros((480, 640, 3), np.uint8)
    with pytest.raises(ValidationError, match="non-empty selection"):
        ColourToolTracker().init(img, np.zeros((480, 640), bool), (10, 10), 0.0)
    with pytest.raises(ValidationError, match="init\\(\\) before track"):
        ColourToolTracker().track(img, (10, 10), 0.0)
    assert tr.track(img, (-5.0, 10.0), 0.0).reason == "outside"
