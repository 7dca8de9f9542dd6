"""Multi-template SSD tracker (Hager et al. IV-C.2): accuracy, template switching, ratio test, speculars."""

import math

import numpy as np
import pytest
from scipy import ndimage

from trocar.errors import ValidationError
from trocar.perception import StereoCamera
from trocar.perception.tool_pipeline import axis_from_angles, foreshortening
from trocar.perception.tool_template import StereoTemplateTracker, TemplateToolTracker, ToolTemplate, estimate_epsilon
from trocar.sim.render.tool_render import DAVINCI_TOOL, render_templates, render_tool

CAM = StereoCamera(f_px=800.0, cx_px=319.5, cy_px=239.5, baseline_m=0.012, width=640, height=480)


@pytest.fixture(scope="module")
def templates():
    return render_templates(CAM, DAVINCI_TOOL)


@pytest.fixture(scope="module")
def background():
    rng = np.random.default_rng(0)
    tex = ndimage.gaussian_filter(rng.standard_normal((480, 680)), 2.0)
    return 40 + 140 * (tex - tex.min()) / np.ptp(tex)


def _view(bg, P, axis, roll, right=False, spread=1.0, rng=None):
    img, _ = render_tool(CAM, bg, P, axis, roll, DAVINCI_TOOL, right=right, specular_spread=spread)
    rng = rng or np.random.default_rng(1)
    return np.clip(np.rint(img + rng.normal(0, 2.0, img.shape)), 0, 255).astype(np.uint8)


def _truth(P, axis, right=False):
    ox = CAM.baseline_m if right else 0.0
    uv = np.array([(P[0] - ox) * 800 / P[2] + 319.5, P[1] * 800 / P[2] + 239.5])
    Q = P + 0.01 * axis
    d = np.array([(Q[0] - ox) * 800 / Q[2] + 319.5, Q[1] * 800 / Q[2] + 239.5]) - uv
    return uv, math.atan2(d[1], d[0])


def test_recovers_tip_from_offset_prediction(templates, background):
    tr = TemplateToolTracker(templates, epsilon=0.9)
    rng = np.random.default_rng(2)
    errs, ratios = [], []
    for _ in range(20):
        P = np.array([rng.uniform(-6e-3, 6e-3), rng.uniform(-5e-3, 5e-3), rng.uniform(0.09, 0.1)])
        elev, roll = np.radians(rng.uniform(22, 38)), np.radians(rng.uniform(0, 90))
        a = axis_from_angles(np.radians(rng.uniform(-100, -60)), elev)
        img = _view(background[:, :640], P, a, roll, rng=rng)
        uv, ang = _truth(P, a)
        m = tr.match(img, uv + rng.uniform(-4, 4, 2), ang, P[2], elev, roll, foreshortening=foreshortening(P, a))
        assert m.estimate.ok
        errs.append(np.hypot(*(m.estimate.tip_uv - uv)))
        ratios.append(m.ratio)
    assert np.median(errs) < 0.6 and max(errs) < 1.5
    assert min(ratios) > 0.9


def test_template_switching_by_predicted_orientation(templates):
    tr = TemplateToolTracker(templates)
    assert tr.select(np.radians(20), np.radians(10)) == 0
    assert tr.select(np.radians(30), np.radians(45)) == 4
    assert tr.select(np.radians(40), np.radians(80)) == 8
    assert tr.select(np.radians(80), np.radians(200)) == 8  # outside every range: nearest


def test_wrong_template_or_specular_dropout_fails_ratio(templates, background):
    tr = TemplateToolTracker(templates, epsilon=0.9)
    P = np.array([0.0, 0.0, 0.095])
    elev, roll = np.radians(30), np.radians(10)
    a = axis_from_angles(np.radians(-80), elev)
    uv, ang = _truth(P, a)
    fs = foreshortening(P, a)
    good = tr.match(_view(background[:, :640], P, a, roll), uv, ang, P[2], elev, roll, foreshortening=fs)
    flood = tr.match(_view(background[:, :640], P, a, roll, spread=6.0), uv, ang, P[2], elev, roll, foreshortening=fs)
    assert good.estimate.ok and good.ratio > 0.95
    assert not flood.estimate.ok and flood.estimate.reason == "ratio" and flood.ratio < 0.6


def test_specular_pixels_are_left_out_of_the_ssd(templates, background):
    tr = TemplateToolTracker(templates, epsilon=0.0, search_px=6)
    P = np.array([0.002, 0.001, 0.095])
    elev, roll = np.radians(28), np.radians(50)
    a = axis_from_angles(np.radians(-85), elev)
    uv, ang = _truth(P, a)
    img = _view(background[:, :640], P, a, roll)
    fs = foreshortening(P, a)
    clean = tr.match(img, uv + [2, 1], ang, P[2], elev, roll, foreshortening=fs)
    hot = img.copy()
    rng = np.random.default_rng(4)
    v, u = np.mgrid[0:480, 0:640]
    near = np.hypot(u - uv[0], v - uv[1]) < 40
    spots = near & (rng.random(near.shape) < 0.3)
    hot[spots] = 255  # saturated glints on 30 % of the pixels around the tip
    m = tr.match(hot, uv + [2, 1], ang, P[2], elev, roll, foreshortening=fs)
    assert np.hypot(*(m.estimate.tip_uv - clean.estimate.tip_uv)) < 0.3  # the estimate does not move
    assert clean.ratio - m.ratio == pytest.approx(0.3, abs=0.08)  # glints count as unmatched


def test_stereo_template_tracking(templates, background):
    st = StereoTemplateTracker(CAM, templates, templates, epsilon=0.9)
    P = np.array([0.003, -0.002, 0.095])
    elev, roll = np.radians(32), np.radians(70)
    a = axis_from_angles(np.radians(-75), elev)
    il = _view(background[:, :640], P, a, roll)
    ir = _view(background[:, 40:], P, a, roll, right=True)
    ul, al = _truth(P, a)
    ur, ar = _truth(P, a, True)
    est, ml, mr = st.track(
        il,
        ir,
        ul + [1, 1],
        al,
        ur + [1, 1],
        ar,
        P[2],
        elev,
        roll,
        foreshortening=(foreshortening(P, a), foreshortening(P, a, True, CAM.baseline_m)),
    )
    assert est.ok
    assert np.linalg.norm(est.p_tip_m - P) < 1e-3
    st.epsilon = 0.999
    assert st.left.epsilon == st.right.epsilon == 0.999


def test_estimate_epsilon_and_bad_input(templates):
    r = np.array([0.97, 0.98, 0.99, 0.96, 0.98])
    assert estimate_epsilon(r) == pytest.approx(r.mean() - 3 * r.std(ddof=1))
    assert estimate_epsilon([0.1, 0.5, 0.9]) == 0.2  # clipped to the floor
    with pytest.raises(ValidationError, match="at least 3 calibration ratios"):
        estimate_epsilon([0.9, np.nan])
    tr = TemplateToolTracker(templates)
    with pytest.raises(ValidationError, match="grey"):
        tr.match(np.zeros((480, 640, 3), np.uint8), (100, 100), 0.0, 0.1, 0.5, 0.5)
    with pytest.raises(ValidationError, match="depth > 0"):
        tr.match(np.zeros((480, 640), np.uint8), (100, 100), 0.0, -0.1, 0.5, 0.5)
    with pytest.raises(ValidationError, match="at least one template"):
        TemplateToolTracker([])
    with pytest.raises(ValidationError, match="at least 16 tool pixels"):
        ToolTemplate(np.zeros((8, 8), np.float32), np.zeros((8, 8), bool), (0, 1), (0, 1), 0.1, 2)
    assert tr.match(np.zeros((480, 640), np.uint8), (-3, 100), 0.0, 0.1, 0.5, 0.5).estimate.reason == "outside"
