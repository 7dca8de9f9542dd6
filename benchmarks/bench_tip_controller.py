"""Cost of the tip controller over the instrument-model protocol, beside the class it replaced.

The reference is the frozen copy of the previous ``FlexionTipController`` (``benchmarks/_reference_tip_controllers.py``,
the same arithmetic, plain dataclasses, a string branch per shaft model). Both run the Flex-Track tick of
``benchmarks/bench_flexion.py`` (fit + Jacobian + damped solve + step bound) with eq. (9) alone (the old class has no
port prior, so ours is built with ``port_prior_sigma_m=None``: the same fit), from a reset controller; the inputs are
built each tick from read-only arrays, as the diagram hands a producer's frozen arrays on.

Goal: the contract's controller at least as fast as the class it replaced (speed-up >= x1.0).
Run: ``.venv/bin/python -m pytest benchmarks/bench_tip_controller.py -s``.
"""

import importlib.util
import sys
from pathlib import Path

import numpy as np

from trocar.control.flexion import FlexionControlInputs, controller_for_variant
from trocar.instruments import flexural_rigidity
from trocar.instruments.elastica import elastica_measurements, solve_elastica

_spec = importlib.util.spec_from_file_location(
    "trocar_reference_tip_controllers",
    Path(__file__).with_name("_reference_tip_controllers.py"),
)
LEGACY = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = LEGACY
_spec.loader.exec_module(LEGACY)

L = 0.6
EI = flexural_rigidity(193e9, 2.38e-3)
_x = np.array([np.cos(np.radians(30)), 0.0, -np.sin(np.radians(30))])
_y = np.array([np.sin(np.radians(30)), 0.0, np.cos(np.radians(30))])
M = elastica_measurements(
    solve_elastica(L, EI, 0.28, 0.25), np.array([0.22, 0.0, 0.139]), np.column_stack([_x, _y, np.cross(_x, _y)])
)


def _frozen(a):
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


SAMPLE = tuple(
    _frozen(a)
    for a in (
        M.p_tip + np.array([0.001, 0.0, -0.001]),
        M.p_wrist,
        M.wrist_direction,
        M.p_port,
        M.p_tip,
        M.tip_direction,
    )
)
GROUP = "flex-track controller tick (contract controller vs the class it replaced)"


def _tick(ctrl, Inputs):
    ctrl.reset()
    return ctrl.step(0.0, Inputs(*SAMPLE, 0.0, 0.0))


def test_both_give_the_same_setpoint():
    ours = controller_for_variant("flex_track", L, EI, max_wrist_step_m=5e-3, port_prior_sigma_m=None)
    legacy = LEGACY.controller_for_variant("flex_track", L, EI, max_wrist_step_m=5e-3)
    a, b = _tick(ours, FlexionControlInputs), _tick(legacy, LEGACY.FlexionControlInputs)
    assert a.fallback == b.fallback == "" and np.array_equal(a.p_wrist_desired_world, b.p_wrist_desired_world)


def test_tip_controller_tick_ours(benchmark, ratios):
    ctrl = controller_for_variant("flex_track", L, EI, max_wrist_step_m=5e-3, port_prior_sigma_m=None)
    out = benchmark.pedantic(_tick, args=(ctrl, FlexionControlInputs), rounds=3000, iterations=1, warmup_rounds=100)
    assert not out.hold and out.fallback == ""
    ratios.record(GROUP, "ours", benchmark, goal=1.0)


def test_tip_controller_tick_reference_legacy_class(benchmark, ratios):
    ctrl = LEGACY.controller_for_variant("flex_track", L, EI, max_wrist_step_m=5e-3)
    out = benchmark.pedantic(
        _tick, args=(ctrl, LEGACY.FlexionControlInputs), rounds=3000, iterations=1, warmup_rounds=100
    )
    assert not out.hold and out.fallback == ""
    ratios.record(GROUP, "reference", benchmark, goal=1.0)


def test_tip_controller_tick_ratio_interleaved(ratios):
    ours = controller_for_variant("flex_track", L, EI, max_wrist_step_m=5e-3, port_prior_sigma_m=None)
    legacy = LEGACY.controller_for_variant("flex_track", L, EI, max_wrist_step_m=5e-3)
    line = ratios.interleaved(
        GROUP,
        lambda: _tick(ours, FlexionControlInputs),
        lambda: _tick(legacy, LEGACY.FlexionControlInputs),
        1.0,
        rounds=7,
        repeat=500,
    )
    print("\n" + line)
