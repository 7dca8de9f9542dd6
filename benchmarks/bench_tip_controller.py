"""Cost of the tip controller over the instrument-model protocol, beside the two classes it replaced.

The reference is the frozen copy of the previous ``FlexionTipController`` (``benchmarks/_reference_tip_controllers.py``,
the same arithmetic, plain dataclasses, a string branch per shaft model). Both run the Flex-Track tick of
``benchmarks/bench_flexion.py`` (fit + Jacobian + damped solve + step bound); the inputs are built
from writeable arrays each tick, as the flexion bench builds them (the new input record copies and freezes
them: the contract's read-only arrays).

Run: ``.venv/bin/python -m pytest benchmarks/bench_tip_controller.py``. Reported, not asserted.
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
TARGET = M.p_tip + np.array([0.001, 0.0, -0.001])


def _tick(ctrl, Inputs):
    ctrl.reset()
    return ctrl.step(
        0.0,
        Inputs(
            TARGET + 0.0,
            M.p_wrist + 0.0,
            M.wrist_direction + 0.0,
            M.p_port + 0.0,
            M.p_tip + 0.0,
            M.tip_direction + 0.0,
            0.0,
            0.0,
        ),
    )


def test_tip_controller_tick_ours(benchmark):
    ctrl = controller_for_variant("flex_track", L, EI, max_wrist_step_m=5e-3)
    out = benchmark.pedantic(_tick, args=(ctrl, FlexionControlInputs), rounds=3000, iterations=1, warmup_rounds=100)
    assert not out.hold and out.fallback == ""


def test_tip_controller_tick_reference_legacy_class(benchmark):
    ctrl = LEGACY.controller_for_variant("flex_track", L, EI, max_wrist_step_m=5e-3)
    out = benchmark.pedantic(
        _tick, args=(ctrl, LEGACY.FlexionControlInputs), rounds=3000, iterations=1, warmup_rounds=100
    )
    assert not out.hold and out.fallback == ""
