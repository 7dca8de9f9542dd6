"""The forbidden-region blocks: the fixed wall is its fixture; the tracked-surface block keeps the component
contract (``trocar.system.testing.check_leaf_system``) over patches that take it through its modes."""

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
from trocar.system.testing import check_leaf_system


def _patch_points(rng, z):
    g = np.stack(np.meshgrid(np.linspace(-0.005, 0.005, 5), np.linspace(-0.005, 0.005, 5)), -1).reshape(-1, 2)
    return np.column_stack([g, np.full(len(g), z)]) + 2e-5 * rng.normal(size=(len(g), 3))


def _inputs(times):
    """30 Hz patches delivered 1/30 s late over a breathing surface: a lost pair, a gap (stale), a NaN-stamped one."""
    rng = np.random.default_rng(0)
    seq = []
    for t in times:
        j = math.floor(t * 30 + 1e-9) - 1
        patch = None
        if j >= 0 and j not in (5, 6, 7, 8):  # frames 5-8 never arrive: the surface goes stale
            pts = _patch_points(np.random.default_rng(j), 0.002 * math.sin(2 * math.pi * j / 30.0))
            patch = SurfacePatch(math.nan if j == 10 else j / 30.0, pts, 0.95, j in (2, 3))
        seq.append(TrackedRegionInputs(np.array([0.0, 0.0, -0.004]) + 2e-3 * rng.normal(size=3), patch))
    return seq


@pytest.mark.parametrize("guidance_depth_m", [None, 0.003])
@pytest.mark.parametrize("prediction", ["none", "linear"])
def test_tracked_surface_system_keeps_the_contract(prediction, guidance_depth_m):
    """The library's checks (declared on_nan / on_stale, reset after lost and stale patches, no clock read, ...)
    over patches that take the fixture through tracking, lost, stale and back."""
    kw = dict(prediction=prediction, lead_s=0.02 if prediction == "linear" else 0.0, guidance_depth_m=guidance_depth_m)
    block = TrackedSurfaceSystem(np.zeros(3), np.array([0.0, 0.0, 1.0]), rate_hz=144.0, **kw)
    times = [k / 144.0 for k in range(72)]
    inputs = _inputs(times)
    reasons = [(block.step(t, x).conservative, block.reason) for t, x in zip(times, inputs)]
    assert [reasons[k] for k in (0, 12, 20, 35, 71)] == [
        (True, "no_surface_yet"),
        (False, ""),
        (True, "lost"),
        (True, "stale"),
        (False, ""),
    ]
    assert (block.n_frames, block.n_bad_frames) == (14 - 4 - 1, 2)  # frames 0-13: 4 never sent, 1 NaN-stamped
    block.reset()
    check_leaf_system(block, inputs=inputs)


def test_forbidden_region_system_is_the_fixture():
    fx = ForbiddenRegionFixture.below_surface(np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.006)
    block = ForbiddenRegionSystem(fx, rate_hz=1000.0)
    for p in (np.array([0.0, 0.0, -0.01]), np.array([0.001, 0.0, 0.0])):
        a, b = fx.apply(p), block.step(0.0, RegionInputs(p))
        assert np.array_equal(a.p_tip_adjusted_world, b.p_tip_adjusted_world) and a.projected == b.projected
        assert b.wall_offset_m == pytest.approx(-0.006) and np.array_equal(b.wall_normal_world, [0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="p_tip_desired_world"):
        block.step(0.0, RegionInputs(np.array([np.nan, 0.0, 0.0])))
