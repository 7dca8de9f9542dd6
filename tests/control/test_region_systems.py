"""The forbidden-region blocks return what the fixtures return when driven the way the image-guided
loop drives them (a new patch offered, then the step at the servo time)."""

import math

import numpy as np
import pytest

from trocar.control import (
    ForbiddenRegionFixture,
    ForbiddenRegionSystem,
    RegionInputs,
    SurfacePatch,
    TrackedRegionInputs,
    TrackedSurfaceSystem,
)
from trocar.control.tracked_surface import TrackedSurfaceFixture


def _patch_points(rng, z):
    g = np.stack(np.meshgrid(np.linspace(-0.005, 0.005, 5), np.linspace(-0.005, 0.005, 5)), -1).reshape(-1, 2)
    return np.column_stack([g, np.full(len(g), z)]) + 2e-5 * rng.normal(size=(len(g), 3))


@pytest.mark.parametrize("prediction", ["none", "linear"])
def test_tracked_surface_system_equals_the_fixture_driven_by_hand(prediction):
    kw = dict(prediction=prediction, lead_s=0.02 if prediction == "linear" else 0.0)
    ref = TrackedSurfaceFixture(np.zeros(3), np.array([0.0, 0.0, 1.0]), **kw)
    block = TrackedSurfaceSystem(TrackedSurfaceFixture(np.zeros(3), np.array([0.0, 0.0, 1.0]), **kw))
    rng = np.random.default_rng(0)
    last = -1
    for k in range(600):  # 1 s at 600 Hz, 30 Hz frames delivered 1/30 s late, a dropout at 0.4-0.5 s
        t = k / 600.0
        j = math.floor(t * 30 + 1e-9) - 1
        patch = None
        if j >= 0:
            lost = 0.4 <= j / 30.0 < 0.5
            pts = _patch_points(np.random.default_rng(j), 0.002 * math.sin(2 * math.pi * j / 30.0))
            patch = SurfacePatch(j / 30.0, pts, 0.95, lost)
        p = np.array([0.0, 0.0, -0.004]) + 2e-3 * rng.normal(size=3)
        if patch is not None and j > last:
            last = j
            ref.update_surface(patch.t_capture_s, patch.points_world, confidence=patch.confidence, lost=patch.lost)
        a = ref.wall_at(t).apply(p)
        b = block.step(t, TrackedRegionInputs(p, patch))
        assert np.array_equal(a.p_tip_adjusted_world, b.p_tip_adjusted_world) and a.projected == b.projected
        assert b.conservative == (ref.mode == "conservative")
    assert ref.n_conservative_steps > 0 and block.tracked.n_frames == ref.n_frames == 29


def test_forbidden_region_system_is_the_fixture():
    fx = ForbiddenRegionFixture.below_surface(np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.006)
    block = ForbiddenRegionSystem(fx, rate_hz=1000.0)
    for p in (np.array([0.0, 0.0, -0.01]), np.array([0.001, 0.0, 0.0])):
        a, b = fx.apply(p), block.step(0.0, RegionInputs(p))
        assert np.array_equal(a.p_tip_adjusted_world, b.p_tip_adjusted_world) and a.projected == b.projected
        assert b.wall_offset_m == pytest.approx(-0.006) and np.array_equal(b.wall_normal_world, [0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="p_tip_desired_world"):
        block.step(0.0, RegionInputs(np.array([np.nan, 0.0, 0.0])))
