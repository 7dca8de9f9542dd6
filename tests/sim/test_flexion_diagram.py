"""The flexion bench as a diagram: the same trials as its recorded reference trace
(``tests/data/reference_traces/benches.npz``: made by ``record.py`` there and checked bitwise equal to the
legacy closure loop the diagram replaced); its wiring; and every LeafSystem of the bench modules is in the
conformance registry."""

import importlib
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from trocar.sim import WristPDPlant
from trocar.sim.flexion import bench as FB
from trocar.sim.flexion import plant as FP
from trocar.sim.flexion.operator import SyntheticSubject, sample_traits
from trocar.system import DiagramBuilder, LeafSystem, SimulatedClock, WiringError

HERE = Path(__file__).resolve().parent


def _load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


T = _load("trocar_reference_traces", HERE.parent / "data" / "reference_traces" / "traces.py")
TRACE = T.load("benches")
#: Closed-loop trials: recorded on one CPU, replayed on another they differ by rounding (BLAS and libm kernels
#: are picked per CPU at run time), amplified by the loop: up to 1.7e-9 (m, N) when replayed here under the
#: Nehalem / Sandybridge kernels without AVX or FMA. Floats within 1e-7 absolute (SI) + 1e-7 relative;
#: times, counts, flags, labels and the per-sample shapes exactly.
RTOL_LOOP, ATOL_LOOP = 1e-7, 1e-7


def _subject(seed=1, cfg=FP.BenchConfig()):
    geo = FP.BenchGeometry.from_config(cfg)
    return SyntheticSubject(
        sample_traits(np.random.default_rng(seed)),
        np.random.default_rng(seed + 100),
        surface_center=geo.surface_center,
        normal_out=geo.normal_out,
        e_lateral=geo.e_lateral,
        e_vertical=geo.e_vertical,
    )


def assert_log_matches_trace(group: str, case: str, log, fields) -> None:
    """``log``'s recorded fields equal the trace's (floats within the loop tolerance, the rest exactly)."""
    got = T.log_arrays(log, fields)
    for name in fields:
        recorded = TRACE[f"{group}/{case}/{name}"]
        if recorded.dtype.kind == "f" and name != "t_s":
            T.assert_close(recorded, got[name], rtol=RTOL_LOOP, atol=ATOL_LOOP, what=f"{case}: {name}")
        else:
            T.assert_close(recorded, got[name], rtol=0, atol=0, what=f"{case}: {name}")


@pytest.mark.parametrize("case", list(T.FLEXION_CASES))
def test_diagram_replays_the_recorded_trials(case):
    assert T.from_json(TRACE[f"flexion/{case}/case"]) == json.loads(json.dumps(T.FLEXION_CASES[case]))
    log = T.run_flexion_case(FB.run_flexion_trial, case)
    assert len(log.t_s) == round(T.FLEXION_CASES[case][3] * 144)
    assert_log_matches_trace("flexion", case, log, T.FLEXION_FIELDS)


def test_per_tick_traces_agree_with_the_summaries():
    cfg = FP.BenchConfig(tracker_latency_s=2 / 144)
    faults = (FP.SensorFault("nan", 0.5, 0.7), FP.SensorFault("wrist_spike", 1.0, 1.05))
    log = FB.run_flexion_trial(
        "flex_track", _subject(cfg=cfg), np.random.default_rng(3), duration_s=1.5, cfg=cfg, faults=faults
    )
    K = len(log.t_s)
    for name in ("p_wrist_world", "p_wrist_measured_world", "p_wrist_setpoint_world"):
        assert getattr(log, name).shape == (K, 3) and np.isfinite(getattr(log, name)).all(), name
    assert log.fallback.shape == log.safety_state.shape == log.safety_event.shape == log.hold.shape == (K,)
    counted = {v: int(np.sum(log.fallback == v)) for v in set(log.fallback.tolist()) - {""}}
    assert counted == log.fallbacks and log.fallbacks.get("tip_invalid", 0) > 0
    assert log.safety_state[-1] == log.safety_state_final and set(log.safety_state.tolist()) <= {
        "ENABLED",
        "HOLD",
        "FAULT",
    }
    assert log.hold[(log.fallback == "wrist_spike")].all() and not log.hold[log.fallback == ""].any()
    # the setpoint follows the wrist: the PD loop tracks it within the step bound plus the loop's lag
    assert np.max(np.linalg.norm(log.p_wrist_setpoint_world - log.p_wrist_world, axis=1)) < 0.02


def test_diagram_blocks_and_wiring():
    cfg = FP.BenchConfig(wrist_position_source="robot")
    d = FB.build_flexion_diagram("flex_calculate", _subject(), np.random.default_rng(0), cfg=cfg)
    assert d.names == ("rod", "subject", "fixture", "controller", "request", "safety", "plant", "record")
    assert [d.rate_hz(n) for n in d.names] == [144.0] * 6 + [1000.0, 144.0]
    # the encoders, not the EM wrist sensor, feed the controller
    SimulatedClock(d, 1000.0).run(0.01)
    rod = d.output("rod")
    assert np.array_equal(d.inputs_of("controller").p_wrist_world, rod.p_wrist_servo_world)
    assert not np.array_equal(rod.p_wrist_world, rod.p_wrist_servo_world)  # the EM sample is noisy
    with pytest.raises(ValueError, match="variant"):
        FB.build_flexion_diagram("flex_nothing", _subject(), np.random.default_rng(0))


def test_reset_diagram_repeats_the_trial():
    d = FB.build_flexion_diagram(
        "flex_track", _subject(), np.random.default_rng(5), cfg=FP.BenchConfig(sensor_misalignment_rad=0.01)
    )
    clock = SimulatedClock(d, 1000.0)
    clock.run(0.5)
    first = d.system("record").arrays()
    clock.reset()
    clock.run(0.5)
    again = d.system("record").arrays()
    for k in first:
        if first[k].dtype.kind in "fb":
            assert np.array_equal(first[k], again[k], equal_nan=True), k


BENCH_MODULES = (
    "trocar.sim._wrist",
    "trocar.sim.flexion.bench",
    "trocar.sim.flexion.operator",
    "trocar.sim.image_guided.bench",
    "trocar.sim.image_guided.scene",
    "trocar.sim.image_guided.tips",
    "trocar.sim.image_guided.vision",
)


def test_every_leaf_system_of_the_bench_modules_is_registered():
    R = _load("trocar_conformance_registry_benches", HERE.parent / "conformance" / "registry.py")
    registered = {type(e.make(np.random.default_rng(0))) for e in R.REGISTRY}
    missing = [
        f"{name}.{v.__name__}"
        for name in BENCH_MODULES
        for v in vars(importlib.import_module(name)).values()
        if isinstance(v, type) and issubclass(v, LeafSystem) and v.__module__ == name and v not in registered
    ]
    assert not missing, f"LeafSystems not in tests/conformance/registry.py: {missing}"


def test_no_closure_components_or_whole_bus_lambdas_in_src_or_examples():
    root = HERE.parents[1]
    hits = [
        str(p.relative_to(root))
        for top in ("src", "examples")
        for p in (root / top).rglob("*.py")
        if "lambda t, bus" in p.read_text()
    ]
    assert not hits, hits
    assert not (root / "src" / "trocar" / "sim" / "_loop.py").exists()
    b = DiagramBuilder()  # a bench block's wiring is checked when built: the plant has no input named like this
    b.add("plant", WristPDPlant(np.full(3, 0.1)))
    b.fix_input("plant.p_wrist_world", np.zeros(3))
    with pytest.raises(WiringError, match="plant"):
        b.build()
