"""Tracked-surface forbidden region: tangent-plane fit, tracking mode, conservative mode (lost / stale / low confidence)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trocar.control.forbidden_region import ForbiddenRegionFixture
from trocar.control.tracked_surface import TrackedSurfaceFixture, fit_tangent_plane
from trocar.errors import ValidationError

N_OUT = np.array([-1.0, 0.0, 0.0])
C = np.array([0.74, 0.0, -0.16])


def patch(offset_m=0.0, tilt=0.0, n=5, half=0.005):
    """Points of a plane through C + offset * N_OUT, tilted about z by ``tilt`` rad."""
    y, z = np.meshgrid(np.linspace(-half, half, n), np.linspace(-half, half, n))
    y, z = y.ravel(), z.ravel()
    x = C[0] - offset_m + math.tan(tilt) * y
    return np.column_stack([x, y, C[2] + z])


def make(**kw):
    return TrackedSurfaceFixture(C, N_OUT, depth_m=0.006, conservative_margin_m=0.005, max_age_s=0.1, **kw)


def test_fit_tangent_plane_recovers_plane_and_orients_normal():
    c, n, flat = fit_tangent_plane(patch(0.002, 0.1), N_OUT)
    expected = np.array([-1.0, math.tan(0.1), 0.0]) / math.hypot(1.0, math.tan(0.1))
    assert np.allclose(n, expected, atol=1e-12)
    assert flat < 1e-9
    assert fit_tangent_plane(patch()[:2], N_OUT) is None  # too few points
    line = np.column_stack([np.linspace(0, 1, 5), np.zeros(5), np.zeros(5)])
    assert fit_tangent_plane(line, N_OUT) is None  # collinear


def test_tracking_mode_puts_wall_depth_below_tracked_surface():
    f = make()
    assert f.mode == "conservative" and f.reason == "no_surface_yet"
    assert f.update_surface(0.0, patch(0.002), confidence=0.99)
    out = f.wall_at(0.01).apply(C + 0.010 * -N_OUT)  # 10 mm into the tissue (surface moved 2 mm out)
    assert f.mode == "tracking"
    # wall at 6 mm below the moved surface: x = 0.74 - 0.002 + 0.006
    assert out.projected
    assert out.p_tip_adjusted_world[0] == pytest.approx(0.744, abs=1e-12)


def test_same_interface_as_fixed_plane_fixture():
    f = make()
    f.update_surface(0.0, patch(0.0), confidence=1.0)
    ref = ForbiddenRegionFixture.below_surface(C, N_OUT, 0.006)
    p = C + np.array([0.009, 0.003, -0.002])
    a, b = f.wall_at(0.0).apply(p), ref.apply(p)
    assert np.allclose(a.p_tip_adjusted_world, b.p_tip_adjusted_world, atol=1e-12)
    assert a.excess_depth_m == pytest.approx(b.excess_depth_m, abs=1e-12)


@pytest.mark.parametrize(
    "bad", [dict(lost=True), dict(confidence=0.2), dict(points=np.full((25, 3), np.nan)), dict(points="tilted")]
)
def test_bad_frame_keeps_last_good_surface_with_widened_margin(bad):
    f = make()
    f.update_surface(0.0, patch(0.002), confidence=1.0)
    pts = bad.pop("points", patch(0.004))
    if isinstance(pts, str):
        pts = patch(0.0, tilt=math.radians(60))
    assert not f.update_surface(0.033, pts, **{"confidence": 1.0, **bad})
    assert f.mode == "conservative" and f.reason in ("lost", "low_confidence", "too_few_points", "tilted")
    out = f.wall_at(0.04).apply(C + 0.010 * -N_OUT)
    # last good surface at 2 mm out; widened margin: wall only 6 - 5 = 1 mm below it
    assert out.p_tip_adjusted_world[0] == pytest.approx(0.74 - 0.002 + 0.001, abs=1e-12)
    assert f.n_bad_frames == 1 and f.n_conservative_steps == 1
    # a good frame ends the conservative mode
    assert f.update_surface(0.066, patch(0.001), confidence=1.0)
    f.wall_at(0.07).apply(C)
    assert f.mode == "tracking"


def test_stale_surface_goes_conservative_then_recovers():
    f = make()
    f.update_surface(0.0, patch(0.0), confidence=1.0)
    f.wall_at(0.05).apply(C)
    assert f.mode == "tracking"
    f.wall_at(0.2).apply(C)  # 0.2 s since the last good frame > max_age_s
    assert f.mode == "conservative" and f.reason == "stale"
    assert f.wall.offset == pytest.approx(float(N_OUT @ (C - 0.001 * N_OUT)), abs=1e-12)


def test_prior_surface_before_first_frame_is_conservative():
    f = make()
    out = f.wall_at(0.0).apply(C + 0.003 * -N_OUT)  # 3 mm deep: beyond the conservative wall at 1 mm
    assert f.mode == "conservative"
    assert out.projected and out.p_tip_adjusted_world[0] == pytest.approx(0.741, abs=1e-12)


def test_linear_prediction_extrapolates_the_moving_surface():
    f = make(prediction="linear")
    f.update_surface(0.0, patch(0.000), confidence=1.0)
    f.update_surface(0.1 / 3, patch(0.001), confidence=1.0)  # 30 mm/s outward
    f.wall_at(0.1 / 3 + 0.02).apply(C)
    # predicted surface 0.001 + 0.03 * 0.02 = 1.6 mm out; wall 6 mm below
    assert f.wall.offset == pytest.approx(float(N_OUT @ (C + 0.0016 * N_OUT - 0.006 * N_OUT)), abs=1e-9)


@pytest.mark.parametrize("mode", ["rising", "both"])
@pytest.mark.parametrize("v_m_s", [0.03, -0.03])
def test_lead_anticipates_a_rising_surface_only(v_m_s, mode):
    """With lead 40 ms, a surface rising at 30 mm/s moves the wall 1.2 mm further out than plain
    extrapolation; a receding one does not move it early (the wall never relaxes ahead of time) unless
    ``lead_mode="both"`` (then 1.2 mm deeper)."""
    dt = 0.1 / 3
    walls = {}
    for lead in (0.0, 0.04):
        f = make(prediction="linear", lead_s=lead, lead_mode=mode)
        f.update_surface(0.0, patch(0.0), confidence=1.0)
        f.update_surface(dt, patch(v_m_s * dt), confidence=1.0)
        f.wall_at(dt + 0.02).apply(C)
        walls[lead] = float(f.wall.offset)
    extra = walls[0.04] - walls[0.0]  # offset along the outward normal: larger = shallower wall
    assert extra == pytest.approx(0.0012 if v_m_s > 0 else (0.0 if mode == "rising" else -0.0012), abs=1e-9)
    with pytest.raises(ValidationError, match=r"lead_s in \[0, 0.5\] s, got 1.0"):
        make(prediction="linear", lead_s=1.0)
    with pytest.raises(ValidationError, match=r"lead_mode in \('rising', 'both'\), got 'always'"):
        make(prediction="linear", lead_mode="always")


def test_validation_errors_name_the_argument():
    with pytest.raises(ValidationError, match="conservative_margin_m"):
        TrackedSurfaceFixture(C, N_OUT, depth_m=0.006, conservative_margin_m=0.007)
    with pytest.raises(ValidationError, match="prediction"):
        TrackedSurfaceFixture(C, N_OUT, prediction="cubic")
    with pytest.raises(ValidationError, match="min_confidence"):
        TrackedSurfaceFixture(C, N_OUT, min_confidence=2.0)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    st.lists(st.tuples(st.booleans(), st.floats(-1, 1), st.floats(-0.003, 0.003)), min_size=1, max_size=12),
    st.floats(-0.02, 0.02),
    st.floats(-0.02, 0.02),
    st.floats(-0.02, 0.02),
)
def test_fixture_never_disappears_and_output_never_beyond_conservative_bound(frames, dx, dy, dz):
    """Whatever frames arrive, the adjusted tip is never deeper than the deepest wall the fixture may use."""
    f = make()
    t = 0.0
    for lost, conf, off in frames:
        f.update_surface(t, patch(off), confidence=conf, lost=lost)
        p = C + np.array([dx, dy, dz])
        q = f.wall_at(t + 0.01).apply(p).p_tip_adjusted_world
        assert f.fixture is not None
        # deepest possible wall: the deepest good surface seen (<= 3 mm inward) + 6 mm
        assert q[0] <= C[0] + 0.003 + 0.006 + 1e-12
        if f.mode == "conservative":
            assert f.depth_beyond(q) <= 1e-15
        t += 1 / 30


def test_depth_guidance_holds_the_command_at_depth_below_the_tracked_surface():
    from trocar.control.tracked_surface import TrackedDepthGuidance

    f = make()
    g = TrackedDepthGuidance(f, 0.004)
    f.update_surface(0.0, patch(0.002), confidence=1.0)
    f.wall_at(0.01).apply(C)
    q = g.apply(C + np.array([0.0, 0.003, -0.001]))  # the command at the old surface
    assert q[0] == pytest.approx(0.74 - 0.002 + 0.004, abs=1e-12)  # 4 mm below the moved surface
    assert q[1] == pytest.approx(0.003) and q[2] == pytest.approx(C[2] - 0.001)
    f.update_surface(0.033, patch(0.0), lost=True)
    f.wall_at(0.04).apply(C)
    q = g.apply(C + 0.01 * -N_OUT)  # conservative: guided depth 4 - 5 mm -> 0, at the last good surface
    assert q[0] == pytest.approx(0.74 - 0.002, abs=1e-12)
    with pytest.raises(ValidationError, match="tracked"):
        TrackedDepthGuidance(object(), 0.004)
