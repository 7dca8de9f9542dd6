"""1 kHz virtual wall rendered through J^T by the haptic interface."""

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.sim.haptic.wall import (
    WallConfig,
    colgate_bound,
    largest_stable_stiffness,
    simulate_wall,
)


def test_wall_at_1_n_per_mm_is_stable_and_passive():
    res = simulate_wall(WallConfig(stiffness_n_per_m=1000.0))
    assert res.stable and res.passive
    assert res.saturation_fraction == 0.0
    hold = (res.t_s >= 2.0) & (res.t_s < 3.0)
    # hand (200 N/m) pulled 10 mm beyond the surface against a 1000 N/m wall: 1.67 mm without
    # friction; friction (~0.5 N at the tip) and backlash widen it
    assert 1.0e-3 < res.penetration_m[hold].mean() < 3.0e-3
    assert res.min_work_j >= -1e-4


def test_no_wall_lets_the_hand_through():
    res = simulate_wall(WallConfig(stiffness_n_per_m=0.0))
    assert res.force_n.max() == 0.0
    assert res.max_penetration_m == pytest.approx(0.010, abs=0.5e-3)


def test_stiffer_wall_penetrates_less_and_scan_finds_a_limit():
    best, rows = largest_stable_stiffness(stiffnesses_n_per_m=[1000.0, 8000.0, 512000.0])
    pens = [r["max_penetration_mm"] for r in rows]
    assert pens[0] > pens[1] > pens[2]
    assert rows[0]["stable"] and not rows[2]["stable"]  # 512 N/mm buzzes (force ripple)
    assert rows[2]["hold_force_ripple"] > 1.0
    assert best == 8000.0


def test_saturation_is_reported():
    res = simulate_wall(WallConfig(torque_limits_nm=(0.05, 0.05, 0.05, 0.005)))
    assert res.saturation_fraction > 0.3
    assert res.force_n.max() < 0.5  # capped by 0.05 N m at l = 150 mm (0.33 N)


def test_colgate_bound_value():
    # normal along -x at the home pose: only yaw moves the tip, b_tip = (0.02 + 0.01) / l^2
    assert colgate_bound(WallConfig()) == pytest.approx(2 * 0.03 / 0.150**2 * 1000.0, rel=1e-9)


def test_bad_config():
    with pytest.raises(ValidationError, match="wall_normal"):
        WallConfig(wall_normal=(1.0, 1.0, 0.0))
    with pytest.raises(ValidationError, match="phases_s"):
        WallConfig(phases_s=(1.0, 2.0))


@pytest.mark.parametrize(
    "k_n_per_mm, changes", [(1.0, {}), (64.0, {}), (8.0, {"torque_limits_nm": (0.5, 0.5, 0.05, 0.34)})]
)
def test_the_diagram_equals_the_single_kernel(k_n_per_mm, changes):
    """The demo as blocks (hand reference, renderer, plant with the hand, recorders) against the single
    numba kernel it replaced: every logged series bitwise, the verdicts equal (the last case saturates)."""
    from dataclasses import replace

    from trocar.sim.haptic.wall import WallConfig, simulate_wall, simulate_wall_kernel

    cfg = replace(WallConfig(), stiffness_n_per_m=k_n_per_mm * 1e3, **changes)
    a, b = simulate_wall_kernel(cfg), simulate_wall(cfg)
    for name in ("t_s", "penetration_m", "force_n", "work_j", "saturated", "wall_energy_out_j"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert (a.stable, a.passive, a.hold_oscillation_m, a.hold_force_ripple) == (
        b.stable,
        b.passive,
        b.hold_oscillation_m,
        b.hold_force_ripple,
    )
    if changes:
        assert b.saturation_fraction > 0


def test_renderer_gives_zero_torque_on_a_bad_reading():
    from trocar.sim.haptic.wall import RendererInputs, make_wall_bench

    bench = make_wall_bench()
    out = bench.renderer.step(0.0, RendererInputs(np.array([np.nan, 0.0, 1.0])))
    assert np.array_equal(out.tau_nm, np.zeros(3)) and out.force_n == 0.0 and not out.saturated
