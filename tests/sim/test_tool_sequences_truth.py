"""Synthetic tool sequences: exact ground truth, offset, fast segment, occlusion, dropouts, I/O."""

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.perception.tool_pipeline import axis_from_angles, foreshortening
from trocar.sim.render.tool_render import DAVINCI_TOOL, RETINA_TOOL, render_templates, render_tool
from trocar.sim.render.tool_sequences import retina_tool_sequence, save_gif, save_png, tissue_tool_sequence


@pytest.fixture(scope="module")
def retina():
    return retina_tool_sequence(
        np.random.default_rng(4), duration_s=2.0, fast_window_s=(0.8, 1.4), occlusions_s=((1.5, 1.8),)
    )


@pytest.fixture(scope="module")
def tissue():
    return tissue_tool_sequence(np.random.default_rng(5), duration_s=1.0, occlusions_s=(), specular_s=((0.5, 0.7),))


def test_ground_truth_tip_is_the_end_of_the_rendered_tool(retina):
    cam = retina.camera
    for k in (0, 30, 59):
        _, cov = render_tool(cam, retina.background_left[..., 0], retina.p_tip_m[k], retina.axis[k], 0.0, RETINA_TOOL)
        u, v = retina.uv_left[k]
        a = np.array([np.cos(retina.angle_left[k]), np.sin(retina.angle_left[k])])
        inside = np.round([u, v] + 4 * a).astype(int)
        outside = np.round([u, v] - 4 * a).astype(int)
        assert cov[inside[1], inside[0]] == pytest.approx(1.0)
        assert cov[outside[1], outside[0]] == 0.0


def test_stereo_truth_is_rectified_and_triangulates(retina):
    np.testing.assert_allclose(retina.uv_left[:, 1], retina.uv_right[:, 1], atol=1e-9)
    d = retina.uv_right[:, 0] - retina.uv_left[:, 0]
    P = retina.camera.points_from_disparity(d, retina.uv_left[:, 0], retina.uv_left[:, 1])
    np.testing.assert_allclose(P, retina.p_tip_m, atol=1e-12)


def test_kinematics_carry_the_offset_and_noise(retina):
    truth = retina_tool_sequence(
        np.random.default_rng(4),
        duration_s=2.0,
        fast_window_s=(0.8, 1.4),
        occlusions_s=((1.5, 1.8),),
        kinematics_noise_m=0.0,
    )
    err = retina.p_kin_m - truth.p_kin_m + truth.offset_m
    np.testing.assert_allclose(truth.p_kin_m - retina.offset_m, truth.p_kin_m - [0, 5e-3, 0])
    assert np.abs(err.mean(axis=0) - retina.offset_m).max() < 4 * 2e-4 / np.sqrt(len(err))
    assert err.std(axis=0) == pytest.approx([2e-4] * 3, rel=0.15)
    assert len(retina.t_kin_s) == 200  # 100 Hz for 2 s


def test_fast_segment_runs_the_same_path_2_5_times_faster(retina):
    assert retina.speed_factor.max() == pytest.approx(2.5, abs=1e-3)
    assert np.all(retina.speed_factor[retina.t_s < 0.8] == 1.0)
    assert retina.fast.sum() >= 10
    # the fast sequence at time t sits where the typical-speed one is at tau(t) = int k dt
    slow = retina_tool_sequence(np.random.default_rng(4), duration_s=4.0, fast_factor=1.0, occlusions_s=())
    k = retina.speed_factor
    tau = np.concatenate([[0.0], np.cumsum(0.5 * (k[1:] + k[:-1]) / 30.0)])
    for i in range(3):
        p = np.interp(tau, slow.t_s, slow.p_tip_m[:, i])
        assert np.abs(p - retina.p_tip_m[:, i]).max() < 1e-4
    speed = np.linalg.norm(np.diff(slow.p_tip_m, axis=0), axis=1) * 30.0
    assert 3e-3 < np.median(speed) < 2e-2  # typical: several mm/s


def test_occlusion_hides_the_tip(retina):
    k = int(np.nonzero(retina.occluded)[0][len(np.nonzero(retina.occluded)[0]) // 2])
    left, _ = retina.frame(k)
    u, v = np.round(retina.uv_left[k]).astype(int)
    tool_green = np.array(RETINA_TOOL.colour)
    clean, _ = retina.frame(0)
    u0, v0 = np.round(
        retina.uv_left[0] + 3 * np.array([np.cos(retina.angle_left[0]), np.sin(retina.angle_left[0])])
    ).astype(int)
    # the unoccluded tip is green; the occluded one is not
    assert np.linalg.norm(clean[v0, u0].astype(float) - tool_green) < 60
    assert np.linalg.norm(left[v, u].astype(float) - tool_green) > 100
    assert 0 < retina.occluded.sum() <= 9


def test_specular_dropout_saturates_the_tool(tissue):
    k_clean = 3
    k_spec = int(np.nonzero(tissue.specular_dropout)[0][0])
    sat = []
    for k in (k_clean, k_spec):
        left, _ = tissue.frame(k)
        mask, _ = tissue.tool_masks(k, threshold=0.99)
        sat.append(np.mean(left[mask] >= 250))
    assert sat[0] < 0.2 and sat[1] > 0.5


def test_frames_are_deterministic_and_checked(tissue):
    a = tissue.frame(2)[0]
    b = tissue.frame(2)[0]
    np.testing.assert_array_equal(a, b)
    assert a.dtype == np.uint8 and a.shape == (480, 640)
    with pytest.raises(ValidationError, match="frame index"):
        tissue.frame(len(tissue))
    with pytest.raises(ValidationError, match="Generator"):
        retina_tool_sequence(np.random.RandomState(0))
    with pytest.raises(ValidationError, match="fast_factor"):
        tissue_tool_sequence(np.random.default_rng(0), fast_factor=9.0)


def test_templates_and_foreshortening(tissue):
    tpls = render_templates(tissue.camera, DAVINCI_TOOL)
    assert len(tpls) == 9
    # the jaw gap shows at roll 0 and not at roll 90 deg: templates differ by roll
    assert np.count_nonzero(tpls[0].mask) < np.count_nonzero(tpls[2].mask)
    a = axis_from_angles(-np.pi / 2, np.radians(30))
    assert foreshortening([0, 0, 0.1], a) == pytest.approx(np.cos(np.radians(30)), abs=1e-12)


def test_png_and_gif_written(tmp_path, tissue):
    from PIL import Image

    f = tissue.frame(0)[0]
    save_png(tmp_path / "a.png", f)
    save_gif(tmp_path / "a.gif", [f[::4, ::4], tissue.frame(5)[0][::4, ::4]])
    assert Image.open(tmp_path / "a.png").size == (640, 480)
    g = Image.open(tmp_path / "a.gif")
    assert g.n_frames == 2
    with pytest.raises(ValidationError, match="at least one frame"):
        save_gif(tmp_path / "b.gif", [])
