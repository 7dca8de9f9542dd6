"""The scheduling of the legacy MultiRateLoop kept as the speed reference of ``benchmarks/bench_system.py``
(``benchmarks/_reference_loop.py``: the benchmark's comparison is fair only if it steps as the diagram does),
the wrist inner loop and the demo scenario."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from trocar.sim import WristInputs, WristPDPlant
from trocar.sim.demo import DemoConfig, run_demo

_spec = importlib.util.spec_from_file_location(
    "trocar_reference_loop", Path(__file__).resolve().parents[2] / "benchmarks" / "_reference_loop.py"
)
_reference = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = _reference  # its dataclasses look their module up
_spec.loader.exec_module(_reference)
MultiRateLoop = _reference.MultiRateLoop
Recorder = _reference.Recorder


class Counter:
    def __init__(self):
        self.times = []

    def step(self, t, inputs):
        self.times.append(t)
        return len(self.times)


def test_components_step_at_their_own_rates():
    loop = MultiRateLoop(1000.0)
    fast, em, cam = Counter(), Counter(), Counter()
    loop.add("servo", fast, 1000.0, lambda t, bus: None)
    loop.add("em", em, 144.0, lambda t, bus: None)
    loop.add("camera", cam, 30.0, lambda t, bus: None)
    loop.run(1.0)
    assert len(fast.times) == 1000
    assert len(em.times) == 144
    assert len(cam.times) == 30
    # each EM sample happens at the first tick at or after k/144 s (sample delay < 1 ms)
    delays = np.array(em.times) - np.arange(144) / 144.0
    assert np.all(delays >= -1e-12) and np.all(delays < 1e-3)


def test_order_of_addition_is_the_order_within_a_tick_and_sample_and_hold():
    loop = MultiRateLoop(100.0)
    seen = []
    loop.add("sensor", Counter(), 10.0, lambda t, bus: None, initial=0)
    loop.add("reader", Counter(), 100.0, lambda t, bus: seen.append(bus["sensor"]))
    loop.run(0.2)
    assert seen[:11] == [1] * 10 + [2]  # held for 10 ticks, updated before the reader at t = 0.1
    assert loop.steps_of("sensor") == 2


def test_loop_rejects_bad_components():
    loop = MultiRateLoop(100.0)
    with pytest.raises(ValueError, match="rate_hz <= base_rate_hz"):
        loop.add("x", Counter(), 200.0, lambda t, b: None)
    loop.add("x", Counter(), 50.0, lambda t, b: None)
    with pytest.raises(ValueError, match="new component name"):
        loop.add("x", Counter(), 50.0, lambda t, b: None)
    with pytest.raises(ValueError, match="step"):
        loop.add("y", object(), 50.0, lambda t, b: None)


def test_wrist_plant_settles_on_its_setpoint_without_overshoot():
    plant = WristPDPlant([0.0, 0.0, 0.0], rate_hz=1000.0)
    target = np.array([0.01, -0.005, 0.002])
    xs = [plant.step(k / 1000, WristInputs(target)).p_wrist_world for k in range(1000)]
    xs = np.array(xs)
    assert np.linalg.norm(xs[-1] - target) < 1e-6
    assert np.all(xs[:, 0] <= target[0] + 1e-9)  # critically damped: no overshoot


def test_recorder_columns():
    rec = Recorder()
    rec.step(0.0, {"a": 1})
    rec.step(0.1, {"a": 2})
    assert rec.columns() == {"t_s": [0.0, 0.1], "a": [1, 2]} and len(rec) == 2


def test_demo_converges_within_0_1_mm_and_is_reproducible():
    r1 = run_demo(np.random.default_rng(7))
    r2 = run_demo(np.random.default_rng(7))
    assert r1.max_tip_error_m < 1e-4
    assert np.all(np.isfinite(r1.settle_time_s))
    assert np.array_equal(r1.trajectory["tip_error_m"], r2.trajectory["tip_error_m"])
    r3 = run_demo(np.random.default_rng(8))
    assert not np.array_equal(r1.trajectory["tip_error_m"], r3.trajectory["tip_error_m"])


def test_demo_config_validation():
    with pytest.raises(ValueError, match="final_window_s < dwell_s"):
        DemoConfig(dwell_s=0.1, final_window_s=0.2)
    with pytest.raises(ValueError, match="gain > 0"):
        DemoConfig(gain=0.0)
