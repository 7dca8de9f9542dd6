"""The diagram executor's overhead: one cooperative trial under trocar.system vs the legacy loop.

Run: ``.venv/bin/python -m pytest benchmarks/bench_system.py -s`` (the ratio lines print at the end).
Goal (issue 31): every diagram-run trial at least as fast as its hand-wired reference loop (speed-up >= x1.0).

*ours*: :func:`trocar.sim.cooperative.run_cooperative_task` (a diagram under ``SimulatedClock``:
input records built from the wiring, outputs type-checked, arrays frozen). *reference*: the same
blocks, drawn from the same generator, under the legacy ``MultiRateLoop`` (``benchmarks/_reference_loop.py``)
with hand-written input functions (the pre-contract loop), logging the same three values and turned into the
same result (:func:`trocar.sim.cooperative.cooperative_result`: the true task error per sample). Both give the
same trajectory bitwise (checked first), so the ratio is the price of the contract. 2 s of a surface-following
trial (201 ticks, 7 blocks).
"""

import importlib.util
import sys
from pathlib import Path

import numpy as np

from trocar.sim.cooperative import (
    ControllerInputs,
    OperatorView,
    RobotInputs,
    VisionInputs,
    cooperative_result,
    make_cooperative_bench,
    run_cooperative_task,
)

HERE = Path(__file__).resolve().parent


def _load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


_reference_loop = _load("trocar_reference_loop", HERE / "_reference_loop.py")
MultiRateLoop, LoopRecorder = _reference_loop.MultiRateLoop, _reference_loop.Recorder

DURATION_S = 2.0


def reference_trial(seed: int) -> np.ndarray:
    bench = make_cooperative_bench("surface_following", "plane", np.random.default_rng(seed))
    rate = bench.rate_hz
    rec = LoopRecorder()

    def operator_inputs(t, bus):
        r = bus["robot"]
        g = bus["goal"]
        return OperatorView(r.p_tip_world, r.z_tool_world, g.p_goal_world, g.a_goal_world)

    loop = MultiRateLoop(rate)
    loop.add(
        "record",
        rec,
        rate,
        lambda t, bus: {
            "p_tip_world": bus["robot"].p_tip_world,
            "z_tool_world": bus["robot"].z_tool_world,
            "switched": bus["controller"].switched,
        },
    )
    loop.add("goal", bench.goal, rate, lambda t, bus: type(bench.goal).Inputs(bus["robot"].p_tip_world))
    loop.add("operator", bench.operator, rate, operator_inputs)
    loop.add("sensor", bench.sensor, rate, lambda t, bus: bus["operator"])
    loop.add(
        "vision",
        bench.vision,
        rate,
        lambda t, bus: VisionInputs(bus["robot"].p_tip_world, bus["robot"].z_tool_world),
        initial=bench.vision.initial_output(),
    )
    loop.add(
        "controller",
        bench.controller,
        rate,
        lambda t, bus: ControllerInputs(bus["sensor"], bus["vision"], bus["robot"].p_tip_world),
        initial=bench.controller.initial_output(),
    )
    loop.add(
        "robot",
        bench.robot,
        rate,
        lambda t, bus: RobotInputs(bus["controller"].v_world, bus["controller"].omega_world),
        initial=bench.robot.initial_output(),
    )
    n = int(round(DURATION_S * rate)) + 1
    loop.run(n / rate)
    return cooperative_result(bench.scene, rec).p_tip_world


def ours_trial(seed: int) -> np.ndarray:
    return run_cooperative_task(
        "surface_following", "plane", np.random.default_rng(seed), duration_s=DURATION_S
    ).p_tip_world


def test_diagram_and_reference_loop_agree_bitwise():
    assert np.array_equal(ours_trial(3), reference_trial(3))


def test_bench_diagram(benchmark, ratios):
    benchmark(ours_trial, 0)
    ratios.record("cooperative trial, 2 s at 100 Hz", "ours", benchmark, goal=1.0)


def test_bench_reference_loop(benchmark, ratios):
    benchmark(reference_trial, 0)
    ratios.record("cooperative trial, 2 s at 100 Hz", "reference", benchmark, goal=1.0)


# ------------------------------------------------------------------------- the flexion bench (Beasley & Howe Fig. 3)
# *ours*: run_flexion_trial, the diagram of build_flexion_diagram (8 blocks, 144 Hz outer chain, 1 kHz wrist, a
# recorder).
# *reference*: the closure loop it replaced, benchmarks/_reference_flexion_loop.py (the same components on the legacy
# MultiRateLoop). Both give the same log bitwise (checked first). 2 s of a Flex-Track trial.

_reference_flexion = _load("trocar_reference_flexion_loop", HERE / "_reference_flexion_loop.py")

FLEXION_S = 2.0


def _flexion(run, seed: int):
    from trocar.sim.flexion.operator import SyntheticSubject, sample_traits
    from trocar.sim.flexion.plant import BenchConfig, BenchGeometry

    geo = BenchGeometry.from_config(BenchConfig())
    subject = SyntheticSubject(
        sample_traits(np.random.default_rng(seed)),
        np.random.default_rng(seed + 1),
        surface_center=geo.surface_center,
        normal_out=geo.normal_out,
        e_lateral=geo.e_lateral,
        e_vertical=geo.e_vertical,
    )
    return run("flex_track", subject, np.random.default_rng(seed + 2), duration_s=FLEXION_S)


def test_flexion_diagram_and_reference_loop_agree_bitwise():
    from trocar.sim.flexion.bench import run_flexion_trial

    a, b = _flexion(run_flexion_trial, 3), _flexion(_reference_flexion.run_flexion_trial, 3)
    assert np.array_equal(a.p_tip_true, b.p_tip_true) and np.array_equal(a.p_tip_desired, b.p_tip_desired)


def test_bench_flexion_diagram(benchmark, ratios):
    from trocar.sim.flexion.bench import run_flexion_trial

    benchmark.pedantic(_flexion, args=(run_flexion_trial, 0), rounds=5, iterations=1, warmup_rounds=1)
    ratios.record("flexion trial, 2 s (Flex-Track)", "ours", benchmark, goal=1.0)


def test_bench_flexion_reference_loop(benchmark, ratios):
    benchmark.pedantic(
        _flexion, args=(_reference_flexion.run_flexion_trial, 0), rounds=5, iterations=1, warmup_rounds=1
    )
    ratios.record("flexion trial, 2 s (Flex-Track)", "reference", benchmark, goal=1.0)


def test_trial_ratios_interleaved(ratios):
    from trocar.sim.flexion.bench import run_flexion_trial

    line = ratios.interleaved(
        "cooperative trial, 2 s at 100 Hz", lambda: ours_trial(0), lambda: reference_trial(0), 1.0, rounds=5
    )
    print("\n" + line)
    line = ratios.interleaved(
        "flexion trial, 2 s (Flex-Track)",
        lambda: _flexion(run_flexion_trial, 0),
        lambda: _flexion(_reference_flexion.run_flexion_trial, 0),
        1.0,
        rounds=3,
    )
    print(line)
