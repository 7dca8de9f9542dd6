"""Overlay drawing of tool estimates."""

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.perception.overlay import DEFAULT_COLOURS, OverlayMark, draw_tool_overlay, ellipse_from_covariance


def test_marks_drawn_in_their_colours_and_input_untouched():
    img = np.zeros((120, 160), np.uint8)
    out = draw_tool_overlay(
        img,
        [
            OverlayMark("fused", (40, 60), angle_rad=0.0),
            OverlayMark("kinematics", (120, 30)),
            OverlayMark("vision", (np.nan, 5.0)),
        ],
        label=False,
    )
    assert out.shape == (120, 160, 3) and img.max() == 0

    def near(px, name):  # antialiased lines: within a few grey levels of the colour
        c = np.asarray(DEFAULT_COLOURS[name], float)
        return np.abs(px / max(px.max(), 1) * c.max() - c).max() <= 4 and px.max() > 150  # same hue, drawn

    assert near(out[60, 40], "fused")
    assert near(out[30, 120], "kinematics")
    assert near(out[60, 75], "fused")  # the axis segment, 40 px along +u
    assert not near(out[60, 100], "fused")
    assert not np.any(np.all(out == DEFAULT_COLOURS["vision"], axis=-1))  # non-finite: not drawn


def test_ellipse_from_covariance():
    (a, b), ang = ellipse_from_covariance(np.diag([9.0, 1.0]))
    assert (a, b) == pytest.approx((6.0, 2.0))
    assert abs(ang) % 180 == pytest.approx(0.0, abs=1e-9)
    out = draw_tool_overlay(
        np.zeros((100, 100, 3), np.uint8), [OverlayMark("truth", (50, 50), cov_uv=np.diag([100.0, 100.0]))], label=False
    )
    assert out[50, 70].max() > 0 and out[50, 80].max() == 0  # 2-sigma circle of radius 20 px
    with pytest.raises(ValidationError, match="uint8"):
        draw_tool_overlay(np.zeros((10, 10), np.float64), [])
    with pytest.raises(ValidationError, match=r"\(2, 2\)"):
        ellipse_from_covariance(np.eye(3))
