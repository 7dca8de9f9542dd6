"""The tracked-surface forbidden region (:class:`~trocar.control.TrackedSurfaceSystem`) and its pure maths:
tangent-plane fit, tracking mode, conservative mode (lost / stale / low confidence), latency prediction and
anticipation, the optional depth guidance, reset."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trocar.control import ForbiddenRegionFixture, SurfacePatch, TrackedRegionInputs, TrackedSurfaceSystem
from trocar.control.tracked_surface import (
    fit_tangent_plane,
    frame_rejection,
    guided_tip,
    predicted_shift_m,
    surface_speed_m_s,
)
from trocar.errors import ValidationError
from trocar.geometry import Plane

N_OUT = np.array([-1.0, 0.0, 0.0])
C = np.array([0.74, 0.0, -0.16])


def patch(offset_m=0.0, tilt=0.0, n=5, half=0.005):
    """Points of a plane through C + offset * N_OUT, tilted about z by ``tilt`` rad."""
    y, z = np.meshgrid(np.linspace(-half, half, n), np.linspace(-half, half, n))
    y, z = y.ravel(), z.ravel()
    x = C[0] - offset_m + math.tan(tilt) * y
    return np.column_stack([x, y, C[2] + z])


def frame(t_capture_s, points, confidence=1.0, lost=False):
    return SurfacePatch(t_capture_s, points, confidence, lost)


def make(**kw):
    return TrackedSurfaceSystem(C, N_OUT, depth_m=0.006, conservative_margin_m=0.005, max_age_s=0.1, **kw)


def step(block, t, p, surface=None):
    return block.step(t, TrackedRegionInputs(np.asarray(p, dtype=float), surface))


def test_fit_tangent_plane_recovers_plane_and_orients_normal():
    c, n, flat = fit_tangent_plane(patch(0.002, 0.1), N_OUT)
    expected = np.array([-1.0, math.tan(0.1), 0.0]) / math.hypot(1.0, math.tan(0.1))
    assert np.allclose(n, expected, atol=1e-12)
    assert flat < 1e-9
    assert fit_tangent_plane(patch()[:2], N_OUT) is None  # too few points
    line = np.column_stack([np.linspace(0, 1, 5), np.zeros(5), np.zeros(5)])
    assert fit_tangent_plane(line, N_OUT) is None  # collinear


def test_frame_rejection_names_each_reason():
    lim = dict(min_confidence=0.7, min_points=6, max_flatness=0.3, cos_max_tilt=math.cos(math.radians(30)))
    assert frame_rejection(patch(), 1.0, True, N_OUT, **lim) == ("lost", None)
    assert frame_rejection(patch(), 0.5, False, N_OUT, **lim) == ("low_confidence", None)
    assert frame_rejection(patch(), math.nan, False, N_OUT, **lim) == ("low_confidence", None)
    pts = patch()
    pts[:21] = np.nan  # 4 finite points < 6
    assert frame_rejection(pts, 1.0, False, N_OUT, **lim) == ("too_few_points", None)
    line = np.column_stack([np.linspace(0.7, 0.8, 8), np.zeros(8), np.zeros(8)])
    assert frame_rejection(line, 1.0, False, N_OUT, **lim) == ("degenerate", None)
    bumpy = patch() + np.column_stack([np.resize([0.0, 0.004], 25), np.zeros(25), np.zeros(25)])
    assert frame_rejection(bumpy, 1.0, False, N_OUT, **lim)[0] == "not_planar"
    assert frame_rejection(patch(0.0, tilt=math.radians(60)), 1.0, False, N_OUT, **lim) == ("tilted", None)
    reason, fit = frame_rejection(patch(0.002), 0.9, False, N_OUT, **lim)
    assert reason == "" and fit[0][0] == pytest.approx(0.738, abs=1e-12) and np.allclose(fit[1], N_OUT)


def test_prediction_speed_is_limited_and_anticipates_only_a_rising_surface():
    assert surface_speed_m_s(C + 0.001 * N_OUT, N_OUT, C, 0.01, 0.05) == pytest.approx(0.05)  # 0.1 m/s limited
    assert surface_speed_m_s(C + 0.0001 * N_OUT, N_OUT, C, 0.01, 0.05) == pytest.approx(0.01)
    # 10 ms old, at most 100 ms extrapolated; 40 ms ahead only when rising
    assert predicted_shift_m(0.02, 0.01, 0.1, 0.04, "rising") == pytest.approx(0.0002 + 0.0008)
    assert predicted_shift_m(-0.02, 0.01, 0.1, 0.04, "rising") == pytest.approx(-0.0002)
    assert predicted_shift_m(-0.02, 0.01, 0.1, 0.04, "both") == pytest.approx(-0.0002 - 0.0008)
    assert predicted_shift_m(0.02, 0.5, 0.1, 0.0, "rising") == pytest.approx(0.002)  # age capped at max_age_s


def test_tracking_mode_puts_wall_depth_below_tracked_surface():
    f = make()
    assert f.mode == "conservative" and f.reason == "no_surface_yet" and f.n_steps == 0
    out = step(f, 0.01, C + 0.010 * -N_OUT, frame(0.0, patch(0.002), 0.99))  # 10 mm into the tissue
    assert f.mode == "tracking" and not out.conservative and f.reason == ""
    # wall at 6 mm below the moved surface (2 mm out): x = 0.74 - 0.002 + 0.006
    assert out.projected
    assert out.p_tip_adjusted_world[0] == pytest.approx(0.744, abs=1e-12)
    assert out.wall_offset_m == pytest.approx(float(f.plane.offset)) and f.n_frames == 1 and f.n_steps == 1


def test_same_wall_as_fixed_plane_fixture():
    f = make()
    ref = ForbiddenRegionFixture.below_surface(C, N_OUT, 0.006)
    p = C + np.array([0.009, 0.003, -0.002])
    a, b = step(f, 0.0, p, frame(0.0, patch(0.0))), ref.apply(p)
    assert np.allclose(a.p_tip_adjusted_world, b.p_tip_adjusted_world, atol=1e-12)
    assert a.excess_depth_m == pytest.approx(b.excess_depth_m, abs=1e-12)


@pytest.mark.parametrize(
    "bad", [dict(lost=True), dict(confidence=0.2), dict(points=np.full((25, 3), np.nan)), dict(points="tilted")]
)
def test_bad_frame_keeps_last_good_surface_with_widened_margin(bad):
    f = make()
    step(f, 0.0, C, frame(0.0, patch(0.002)))
    pts = bad.pop("points", patch(0.004))
    if isinstance(pts, str):
        pts = patch(0.0, tilt=math.radians(60))
    out = step(f, 0.04, C + 0.010 * -N_OUT, frame(0.033, pts, **{"confidence": 1.0, **bad}))
    assert f.mode == "conservative" and out.conservative
    assert f.reason in ("lost", "low_confidence", "too_few_points", "tilted")
    # last good surface at 2 mm out; widened margin: wall only 6 - 5 = 1 mm below it
    assert out.p_tip_adjusted_world[0] == pytest.approx(0.74 - 0.002 + 0.001, abs=1e-12)
    assert f.n_bad_frames == 1 and f.n_frames == 2 and f.n_conservative_steps == 1
    assert f.effective_depth_m == pytest.approx(0.001)
    # a good frame ends the conservative mode
    assert not step(f, 0.07, C, frame(0.066, patch(0.001))).conservative and f.mode == "tracking"


def test_stale_surface_goes_conservative_then_recovers():
    f = make()
    good = frame(0.0, patch(0.0))
    step(f, 0.05, C, good)
    assert f.mode == "tracking"
    assert step(f, 0.2, C, good).conservative  # 0.2 s since the last good frame > max_age_s; not offered again
    assert f.mode == "conservative" and f.reason == "stale" and f.n_frames == 1
    assert f.plane.offset == pytest.approx(float(N_OUT @ (C - 0.001 * N_OUT)), abs=1e-12)
    assert not step(f, 0.25, C, frame(0.24, patch(0.0))).conservative


def test_prior_surface_before_first_frame_is_conservative():
    f = make()
    init = f.initial_output()
    assert init.conservative and init.wall_offset_m == pytest.approx(float(N_OUT @ (C - 0.001 * N_OUT)), abs=1e-12)
    out = step(f, 0.0, C + 0.003 * -N_OUT)  # 3 mm deep: beyond the conservative wall at 1 mm
    assert f.mode == "conservative" and f.reason == "no_surface_yet"
    assert out.projected and out.p_tip_adjusted_world[0] == pytest.approx(0.741, abs=1e-12)


def test_a_nan_stamped_or_older_patch_is_never_offered():
    f = make()
    step(f, 0.01, C, frame(0.0, patch(0.0)))
    step(f, 0.02, C, frame(math.nan, patch(0.001)))
    step(f, 0.03, C, frame(-0.01, patch(0.001)))
    assert f.n_frames == 1 and f.surface[0][0] == pytest.approx(0.74, abs=1e-12)


def test_linear_prediction_extrapolates_the_moving_surface():
    f = make(prediction="linear")
    step(f, 0.0, C, frame(0.0, patch(0.000)))
    step(f, 0.1 / 3 + 0.02, C, frame(0.1 / 3, patch(0.001)))  # 30 mm/s outward
    # predicted surface 0.001 + 0.03 * 0.02 = 1.6 mm out; wall 6 mm below
    assert f.plane.offset == pytest.approx(float(N_OUT @ (C + 0.0016 * N_OUT - 0.006 * N_OUT)), abs=1e-9)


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
        step(f, 0.0, C, frame(0.0, patch(0.0)))
        walls[lead] = step(f, dt + 0.02, C, frame(dt, patch(v_m_s * dt))).wall_offset_m
    extra = walls[0.04] - walls[0.0]  # offset along the outward normal: larger = shallower wall
    assert extra == pytest.approx(0.0012 if v_m_s > 0 else (0.0 if mode == "rising" else -0.0012), abs=1e-9)


def test_validation_errors_name_the_argument():
    with pytest.raises(ValidationError, match="conservative_margin_m"):
        TrackedSurfaceSystem(C, N_OUT, depth_m=0.006, conservative_margin_m=0.007)
    with pytest.raises(ValidationError, match="prediction"):
        TrackedSurfaceSystem(C, N_OUT, prediction="cubic")
    with pytest.raises(ValidationError, match="min_confidence"):
        TrackedSurfaceSystem(C, N_OUT, min_confidence=2.0)
    with pytest.raises(ValidationError, match=r"lead_s in \[0, 0.5\] s, got 1.0"):
        make(prediction="linear", lead_s=1.0)
    with pytest.raises(ValidationError, match=r"lead_mode in \('rising', 'both'\), got 'always'"):
        make(prediction="linear", lead_mode="always")
    with pytest.raises(ValidationError, match=r"guidance_depth_m >= 0 and finite, got -0.001"):
        make(guidance_depth_m=-0.001)
    with pytest.raises(ValidationError, match="prior_outward_normal"):
        TrackedSurfaceSystem(C, np.array([2.0, 0.0, 0.0]))
    with pytest.raises(ValidationError, match="p_tip_desired_world"):
        step(make(guidance_depth_m=0.004), 0.0, np.array([np.nan, 0.0, 0.0]))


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
        p = C + np.array([dx, dy, dz])
        q = step(f, t + 0.01, p, frame(t, patch(off), conf, lost)).p_tip_adjusted_world
        assert f.plane is not None
        # deepest possible wall: the deepest good surface seen (<= 3 mm inward) + 6 mm
        assert q[0] <= C[0] + 0.003 + 0.006 + 1e-12
        if f.mode == "conservative":
            assert ForbiddenRegionFixture(f.plane).depth_beyond(q) <= 1e-15
        t += 1 / 30


def test_depth_guidance_holds_the_command_at_depth_below_the_tracked_surface():
    f, plain = make(guidance_depth_m=0.004), make()
    p = C + np.array([0.0, 0.003, -0.001])  # the command at the old surface
    q = step(f, 0.01, p, frame(0.0, patch(0.002))).p_tip_adjusted_world
    assert q[0] == pytest.approx(0.74 - 0.002 + 0.004, abs=1e-12)  # 4 mm below the moved surface
    assert q[1] == pytest.approx(0.003) and q[2] == pytest.approx(C[2] - 0.001)
    assert np.array_equal(step(plain, 0.01, p, frame(0.0, patch(0.002))).p_tip_adjusted_world, p)  # off: untouched
    lost = frame(0.033, patch(0.0), lost=True)
    q = step(f, 0.04, C + 0.01 * -N_OUT, lost).p_tip_adjusted_world  # conservative: guided depth 4 - 5 mm -> 0
    assert q[0] == pytest.approx(0.74 - 0.002, abs=1e-12)  # at the last good surface
    wall = Plane.from_point_normal(C - 0.006 * N_OUT, N_OUT)
    assert guided_tip(C + 0.01 * N_OUT, wall, 0.006, 0.002)[0] == pytest.approx(0.742, abs=1e-12)


def _drive(block):
    """Good frames, a lost one, a stale gap, a NaN-stamped one, then good again; the outputs and counters."""
    rng = np.random.default_rng(3)
    seen = []
    for k in range(90):
        t = k / 144.0
        j = math.floor(t * 30.0) - 1
        surf = None
        if j >= 0 and not 6 <= j < 10:  # frames 6-9 never arrive: stale
            pts = patch(0.002 * math.sin(j / 3.0)) + 2e-5 * rng.normal(size=(25, 3))
            surf = frame(math.nan if j == 11 else j / 30.0, pts, 0.95, lost=j in (3, 4))
        out = step(block, t, C + 0.008 * -N_OUT + 1e-3 * rng.normal(size=3), surf)
        seen.append({f.name: np.asarray(getattr(out, f.name)).tolist() for f in dataclasses.fields(out)})
    return seen, (
        block.mode,
        block.reason,
        block.n_frames,
        block.n_bad_frames,
        block.n_steps,
        block.n_conservative_steps,
    )


@pytest.mark.parametrize("guidance_depth_m", [None, 0.003])
def test_reset_restores_a_fresh_fixture(guidance_depth_m):
    kw = dict(prediction="linear", lead_s=0.03, guidance_depth_m=guidance_depth_m, rate_hz=144.0)
    block = make(**kw)
    first, counters = _drive(block)
    assert counters[3] == 2 and counters[5] > 0 and any(o["conservative"] for o in first[40:60])  # lost, stale
    block.reset()
    assert block.mode == "conservative" and block.n_frames == block.n_steps == 0
    a, b = block.initial_output(), make(**kw).initial_output()
    assert (a.wall_offset_m, a.conservative) == (b.wall_offset_m, b.conservative) and np.array_equal(
        a.wall_normal_world, b.wall_normal_world
    )
    assert _drive(block) == (first, counters) == _drive(make(**kw))
