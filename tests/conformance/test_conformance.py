"""The component contract, checked over every registered component (``registry.py``).

For each component: it declares typed records and a valid rate; seeded runs are identical;
inputs are never mutated; ``reset()`` equals a fresh instance; outputs are frozen records with
read-only arrays, finite (or NaN where documented); NaN inputs get the documented behaviour;
stale and out-of-order samples get the documented behaviour; and it runs in a diagram under
the simulated clock at its declared rate.
"""

import copy
import dataclasses
import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from trocar.system import ConstantSource, DiagramBuilder, LeafSystem, SimulatedClock, is_record_type, records_equal

_spec = importlib.util.spec_from_file_location("trocar_conformance_registry", Path(__file__).with_name("registry.py"))
R = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = R  # dataclasses defined in the registry look their module up
_spec.loader.exec_module(R)

ENTRIES = {e.name: e for e in R.REGISTRY}
NAMES = list(ENTRIES)
STEPS = 25


def _times(system):
    rate = system.rate_hz or 100.0
    return [k / rate for k in range(STEPS)]


def _stepper(entry, system):
    """``f(t, inputs) -> outputs``: the system's step, or for an external source a sample injected
    into a diagram holding it and read back (``entry.inputs`` then makes the samples)."""
    if not entry.steps_by_injection:
        return system.step
    b = DiagramBuilder()
    b.add("source", system)
    d = b.build()

    def inject(t, sample):
        d.inject("source", t, sample)
        return d.output("source")

    return inject


def _run(entry, seed=0, input_seed=99, system=None):
    system = system if system is not None else entry.make(np.random.default_rng(seed))
    rng_in = np.random.default_rng(input_seed)
    step = _stepper(entry, system)
    return [step(t, entry.inputs(rng_in, t)) for t in _times(system)], system


def _leaves(value, path=""):
    """(path, value) of every non-record leaf of a record (nested records flattened)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        for f in dataclasses.fields(value):
            yield from _leaves(getattr(value, f.name), f"{path}.{f.name}" if path else f.name)
    else:
        yield path, value


def _assert_frozen_and_finite(entry, out, system, allow_nan=frozenset()):
    assert isinstance(out, system.output_type()), (
        f"{entry.name}: output {type(out).__name__}, declared {system.output_type().__name__}"
    )
    fields = dataclasses.fields(out)
    if fields:
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(out, fields[0].name, None)
    for path, v in _leaves(out):
        if isinstance(v, np.ndarray):
            assert not v.flags.writeable, f"{entry.name}: output {path} is a writeable array"
            if v.dtype.kind == "f" and path.split(".")[0] not in allow_nan:
                assert np.all(np.isfinite(v)) or np.all(np.isneginf(v)), f"{entry.name}: output {path} not finite: {v}"
        elif isinstance(v, float) and path.split(".")[0] not in allow_nan:
            assert math.isfinite(v) or v == -math.inf, f"{entry.name}: output {path} = {v}"


@pytest.fixture(params=NAMES)
def entry(request):
    return ENTRIES[request.param]


def test_declares_the_contract(entry):
    system = entry.make(np.random.default_rng(0))
    assert isinstance(system, LeafSystem)
    assert is_record_type(system.output_type())
    assert system.input_type() is None or is_record_type(system.input_type())
    assert system.rate_hz is None or (system.rate_hz > 0 and math.isfinite(system.rate_hz))
    init = system.initial_output()
    _assert_frozen_and_finite(entry, init, system, allow_nan=entry.nan_outputs)


def test_seeded_runs_are_identical(entry):
    a, _ = _run(entry, seed=7)
    b, _ = _run(entry, seed=7)
    assert all(records_equal(x, y) for x, y in zip(a, b))


def test_inputs_are_never_mutated(entry):
    system = entry.make(np.random.default_rng(0))
    step = _stepper(entry, system)
    rng_in = np.random.default_rng(5)
    for t in _times(system):
        inputs = entry.inputs(rng_in, t)
        before = copy.deepcopy(inputs)
        step(t, inputs)
        assert records_equal(inputs, before), f"{entry.name} changed its inputs at t={t}"


def test_reset_equals_a_fresh_instance(entry):
    first, system = _run(entry, seed=3)
    system.reset()
    assert records_equal(system.initial_output(), entry.make(np.random.default_rng(3)).initial_output())
    again, _ = _run(entry, system=system)
    fresh, _ = _run(entry, seed=3)
    assert all(records_equal(x, y) for x, y in zip(again, fresh))
    assert all(records_equal(x, y) for x, y in zip(first, fresh))


def test_outputs_are_frozen_records_and_finite(entry):
    outs, system = _run(entry)
    for out in outs:
        _assert_frozen_and_finite(entry, out, system)


def _with_nan(record, path):
    """A copy of ``record`` with the first element of the float array at ``path`` set to NaN."""
    head, _, rest = path.partition(".")
    v = getattr(record, head)
    if rest:
        new = _with_nan(v, rest)
    else:
        new = np.array(v, dtype=float)
        new[0] = np.nan
    return dataclasses.replace(record, **{head: new})


def _float_array_paths(record):
    return [p for p, v in _leaves(record) if isinstance(v, np.ndarray) and v.dtype.kind == "f"]


def test_nan_inputs_get_the_documented_behaviour(entry):
    inputs = entry.inputs(np.random.default_rng(1), 0.0)
    if entry.on_nan == "none":
        assert entry.steps_by_injection or inputs is None or not _float_array_paths(inputs)
        return
    paths = _float_array_paths(inputs)
    assert paths, f"{entry.name}: on_nan={entry.on_nan!r} but no float inputs"
    for path in paths:
        system = entry.make(np.random.default_rng(0))
        bad = _with_nan(inputs, path)
        if entry.on_nan == "error":
            with pytest.raises(ValueError, match=path.split(".")[-1]):
                system.step(0.0, bad)
        elif entry.on_nan == "finite":
            _assert_frozen_and_finite(entry, system.step(0.0, bad), system)
        else:
            assert entry.on_nan == "propagate", entry.on_nan
            assert isinstance(system.step(0.0, bad), system.output_type())


@pytest.mark.parametrize(
    "name, scenario", [(e.name, s) for e in R.REGISTRY for s in e.scenarios], ids=lambda v: getattr(v, "__name__", v)
)
def test_documented_stale_and_out_of_order_behaviour(name, scenario):
    scenario(np.random.default_rng(2))


def test_runs_in_a_diagram_at_its_declared_rate(entry):
    system = entry.make(np.random.default_rng(0))
    b = DiagramBuilder()
    src_rate = 50.0 if system.rate_hz is None else system.rate_hz
    if system.input_type() is not None:
        b.add("inputs", ConstantSource(entry.inputs(np.random.default_rng(4), 0.0), rate_hz=src_rate))
    b.add("system", system)
    if system.input_type() is not None:
        b.connect("inputs", "system")
    d = b.build()
    base = max(src_rate, 100.0)
    SimulatedClock(d, base).run(1.0)
    expected = 0 if system.rate_hz is None and system.input_type() is None else math.ceil(src_rate * 1.0 - 1e-9)
    assert d.steps_of("system") == expected
    _assert_frozen_and_finite(
        entry, d.output("system"), system, allow_nan=entry.nan_outputs if expected == 0 else frozenset()
    )


def test_every_migrated_component_class_is_registered():
    from trocar.control.fixtures import GuidanceFixtureSystem
    from trocar.sim import cooperative as C
    from trocar.sim import demo as D
    from trocar.system import ConstantSource, ExternalSource, FunctionSource, Recorder

    classes = {
        C.TaskGoal,
        C.SyntheticOperator,
        C.HandleSensor,
        C.VisionSystem,
        C.FixtureController,
        C.AdmittanceRobot,
        D.WristPlantSystem,
        D.WristSensorSystem,
        D.TipControllerSystem,
        D.DemoProbe,
        GuidanceFixtureSystem,
        Recorder,
        ConstantSource,
        FunctionSource,
        ExternalSource,
    }
    registered = {type(e.make(np.random.default_rng(0))) for e in R.REGISTRY}
    assert classes <= registered, classes - registered
    for module in (C, D):
        for value in vars(module).values():
            if isinstance(value, type) and issubclass(value, LeafSystem) and value.__module__ == module.__name__:
                assert value in registered, f"{value.__name__} is a LeafSystem but not in tests/conformance/registry.py"
