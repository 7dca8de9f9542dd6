"""Flex-Track controller step per tick (fixture + fit + Jacobian + damped solve + step bound), beside a plain reference.

Target (the 144 Hz outer loop leaves about 7 ms per tick; this budget keeps the controller a small part of it):
median < 25 us, p99 < 60 us per tick.
Run: ``.venv/bin/python -m pytest benchmarks/bench_flexion.py``
"""

import numpy as np

from trocar.control.flexion import FlexionControlInputs, controller_for_variant
from trocar.control.forbidden_region import ForbiddenRegionFixture
from trocar.geometry import clamp_to_half_space
from trocar.instruments import FlexibleShaft, flexural_rigidity
from trocar.instruments.elastica import elastica_measurements, solve_elastica

L = 0.6
EI = flexural_rigidity(193e9, 2.38e-3)
P_WRIST = np.array([0.22, 0.0, 0.139])
_x = np.array([np.cos(np.radians(30)), 0.0, -np.sin(np.radians(30))])
_y = np.array([np.sin(np.radians(30)), 0.0, np.cos(np.radians(30))])
R = np.column_stack([_x, _y, np.cross(_x, _y)])
M = elastica_measurements(solve_elastica(L, EI, 0.28, 0.25), P_WRIST, R)
FIXTURE = ForbiddenRegionFixture.below_surface([0.74, 0.0, -0.1617], [-1.0, 0.0, 0.0], 0.006)
MASTER = M.p_tip + np.array([0.01, 0.002, -0.001])  # beyond the wall: the fixture projects it


def _inputs(p_des):
    return FlexionControlInputs(p_des, M.p_wrist, M.wrist_direction, M.p_port, M.p_tip, M.tip_direction, 0.0, 0.0)


def ours_tick(ctrl):
    p_des = FIXTURE.apply(MASTER).p_tip_adjusted_world
    return ctrl.step(0.0, _inputs(p_des)).p_wrist_desired_world


def reference_tick(shaft, max_step=5e-3):
    """Textbook version: array projection, fit, Jacobian, general linear solve, norm bound (no fault checks)."""
    p_des = clamp_to_half_space(FIXTURE.plane, MASTER)
    st = shaft.fit(M.p_wrist, M.wrist_direction, M.tip_direction, p_tip=M.p_tip)
    J = shaft.jacobian(st)
    dw = np.linalg.solve(J, p_des - M.p_tip)
    n = np.linalg.norm(dw)
    if n > max_step:
        dw = dw * max_step / n
    return M.p_wrist + dw


def test_reference_matches_ours():
    ctrl = controller_for_variant("flex_track", L, EI, max_wrist_step_m=5e-3)
    assert np.allclose(ours_tick(ctrl), reference_tick(FlexibleShaft(L, EI)), atol=1e-12)


def test_ours_flex_track_tick(benchmark, ratios):
    ctrl = controller_for_variant("flex_track", L, EI, max_wrist_step_m=5e-3)
    benchmark(ours_tick, ctrl)
    median, p99 = ratios.record("flex-track tick (fixture + fit + jacobian + solve)", "ours", benchmark)
    print(f"\nflex-track tick: median {median * 1e6:.1f} us, p99 {p99 * 1e6:.1f} us (targets 25 / 60 us)")


def test_reference_flex_track_tick(benchmark, ratios):
    shaft = FlexibleShaft(L, EI)
    benchmark(reference_tick, shaft)
    ratios.record("flex-track tick (fixture + fit + jacobian + solve)", "reference", benchmark)
