"""trocar.system: records, wiring checks, the simulated clock's schedule, event-driven systems, reset."""

from dataclasses import FrozenInstanceError, dataclass

import numpy as np
import pytest

from trocar.system import (
    ConstantSource,
    DiagramBuilder,
    ExternalSource,
    FunctionSource,
    GeneratorSnapshot,
    LeafSystem,
    Record,
    Recorder,
    SimulatedClock,
    WiringError,
    records_equal,
    type_fits,
)


@dataclass(frozen=True)
class Pos(Record):
    p_tip_world: np.ndarray
    t_sample_s: float = 0.0


@dataclass(frozen=True)
class PosCamera(Record):
    p_tip_camera: np.ndarray


@dataclass(frozen=True)
class CtrlIn(Record):
    p_tip_world: np.ndarray
    p_goal_world: np.ndarray
    gain: float = 0.5


@dataclass(frozen=True)
class CtrlOut(Record):
    v_world: np.ndarray


@dataclass(frozen=True)
class MaybeIn(Record):
    p_tip_world: np.ndarray | None


@dataclass(frozen=True)
class Count(Record):
    n: int


class Plant(LeafSystem):
    """Integrates a velocity: p += v dt; a noisy position sensor on the side."""

    Inputs = CtrlOut
    Outputs = Pos

    def __init__(self, p0, rng, rate_hz=100.0, noise_m=1e-3):
        self.p0 = np.array(p0, float)
        self.rng = rng
        self.rate_hz = rate_hz
        self.noise_m = noise_m
        self._snap = GeneratorSnapshot(rng)
        self.reset()

    def reset(self):
        self.p = self.p0.copy()
        self._snap.restore()

    def initial_output(self):
        return Pos(self.p0.copy())

    def step(self, t, inputs):
        self.p = self.p + inputs.v_world / self.rate_hz
        return Pos(self.p + self.rng.normal(0.0, self.noise_m, 3), t)


class Controller(LeafSystem):
    Inputs = CtrlIn
    Outputs = CtrlOut

    def __init__(self, rate_hz=100.0):
        self.rate_hz = rate_hz

    def reset(self):
        pass

    def initial_output(self):
        return CtrlOut(np.zeros(3))

    def step(self, t, inputs):
        return CtrlOut(inputs.gain * self.rate_hz * (inputs.p_goal_world - inputs.p_tip_world))


class Counter(LeafSystem):
    """Counts its own steps; event-driven by default."""

    Inputs = Pos
    Outputs = Count

    def __init__(self, rate_hz=None):
        self.rate_hz = rate_hz
        self.reset()

    def reset(self):
        self.n = 0
        self.times = []

    def initial_output(self):
        return Count(0)

    def step(self, t, inputs):
        self.n += 1
        self.times.append(t)
        return Count(self.n)


def _loop_diagram(seed=0):
    b = DiagramBuilder()
    b.add("controller", Controller())
    b.add("plant", Plant([0.0, 0.0, 0.1], np.random.default_rng(seed)))
    b.add("rec", Recorder({"p_tip_world": np.ndarray, "v_world": np.ndarray}, rate_hz=100.0))
    b.connect("plant.p_tip_world", "controller.p_tip_world")
    b.fix_input("controller.p_goal_world", np.zeros(3))
    b.connect("controller", "plant")
    b.connect("plant.p_tip_world", "rec.p_tip_world")
    b.connect("controller.v_world", "rec.v_world")
    return b.build()


# ------------------------------------------------------------------ records


def test_record_arrays_are_read_only_copies_and_records_frozen():
    a = np.array([1.0, 2.0, 3.0])
    r = Pos(a)
    a[0] = 99.0  # the caller's array is not the record's
    assert r.p_tip_world[0] == 1.0
    with pytest.raises(ValueError, match="read-only"):
        r.p_tip_world[0] = 5.0
    with pytest.raises(FrozenInstanceError):
        r.p_tip_world = np.zeros(3)
    again = Pos(r.p_tip_world)
    assert again.p_tip_world is r.p_tip_world  # a frozen copy is passed on without copying
    view = Pos(r.p_tip_world[:2])
    assert view.p_tip_world.base is None  # a view is copied


def test_type_fits_rules():
    assert type_fits(np.ndarray, np.ndarray | None)
    assert not type_fits(np.ndarray | None, np.ndarray)
    assert type_fits(int, float) and not type_fits(float, int)
    assert type_fits(bool, int) and not type_fits(np.ndarray, float)


def test_records_equal_handles_nan_arrays_and_nesting():
    assert records_equal(Pos(np.array([np.nan, 1.0, 2.0])), Pos(np.array([np.nan, 1.0, 2.0])))
    assert not records_equal(Pos(np.zeros(3)), Pos(np.zeros(3), 1.0))
    assert not records_equal(Pos(np.zeros(3)), PosCamera(np.zeros(3)))


# ------------------------------------------------------------------ wiring errors


def _builder():
    b = DiagramBuilder()
    b.add("plant", Plant(np.zeros(3), np.random.default_rng(0)))
    b.add("camera", ConstantSource(PosCamera(np.zeros(3))))
    b.add("controller", Controller())
    return b


@pytest.mark.parametrize(
    "src, dst, message",
    [
        (
            "plant.p_tip_world",
            "ctrl.p_tip_world",
            r"Cannot connect plant.p_tip_world -> ctrl.p_tip_world: no system named 'ctrl' at the destination",
        ),
        ("plnt.p_tip_world", "controller.p_tip_world", r"no system named 'plnt' at the source"),
        (
            "plant.p_tip",
            "controller.p_tip_world",
            r"plant.p_tip -> controller.p_tip_world: 'plant' has no output port 'p_tip' \(outputs: p_tip_world, "
            r"t_sample_s\)",
        ),
        ("plant.p_tip_world", "controller.p_tp_world", r"'controller' has no input port 'p_tp_world'"),
        (
            "plant.t_sample_s",
            "controller.p_tip_world",
            r"plant.t_sample_s -> controller.p_tip_world: output type float does not fit input type ndarray",
        ),
        (
            "camera.p_tip_camera",
            "controller.p_tip_world",
            r"camera.p_tip_camera -> controller.p_tip_world: the frame or unit changes \('camera' -> 'world'\)",
        ),
        ("plant", "controller.p_goal_world", r"output type Pos does not fit input type ndarray"),
    ],
)
def test_bad_connections_name_both_ends(src, dst, message):
    b = _builder()
    b.connect(src, dst)
    b.connect("controller", "plant")
    with pytest.raises(WiringError, match=message):
        b.build()


def test_missing_and_double_connections():
    b = _builder()
    b.connect("plant.p_tip_world", "controller.p_tip_world")
    b.connect("controller", "plant")
    with pytest.raises(WiringError, match=r"Input controller.p_goal_world is not connected"):
        b.build()
    b.fix_input("controller.p_goal_world", np.zeros(3))
    b.build()  # gain has a default: may stay unconnected
    b.connect("plant.p_tip_world", "controller.p_goal_world")
    with pytest.raises(
        WiringError,
        match=r"plant.p_tip_world -> controller.p_goal_world: input controller.p_goal_world is already driven by "
        r"a fixed value",
    ):
        b.build()


def test_fixed_inputs_are_type_checked_and_frozen():
    b = _builder()
    b.connect("plant.p_tip_world", "controller.p_tip_world")
    b.connect("controller", "plant")
    b.fix_input("controller.p_goal_world", 0.5)
    with pytest.raises(
        WiringError,
        match=r"Cannot fix input controller.p_goal_world: a value of type float does not fit input type ndarray",
    ):
        b.build()
    b = _builder()
    b.connect("plant.p_tip_world", "controller.p_tip_world")
    b.connect("controller", "plant")
    goal = np.array([0.0, 0.0, 0.01])
    b.fix_input("controller.p_goal_world", goal)
    b.fix_input("controller.gain", 1)  # an int fits a float port
    d = b.build()
    goal[2] = 5.0  # the diagram holds its own frozen copy
    assert (
        d.inputs_of("controller").p_goal_world[2] == 0.01 and not d.inputs_of("controller").p_goal_world.flags.writeable
    )


def test_optional_input_accepts_a_required_output_and_sources_have_no_inputs():
    class Maybe(Counter):
        Inputs = MaybeIn

    b = DiagramBuilder()
    b.add("src", ConstantSource(Pos(np.zeros(3)), rate_hz=10.0))
    b.add("m", Maybe(rate_hz=10.0))
    b.connect("src.p_tip_world", "m.p_tip_world")
    b.build()
    b.connect("m.n", "src.p_tip_world")
    with pytest.raises(WiringError, match=r"m.n -> src.p_tip_world: 'src' has no inputs"):
        b.build()


def test_connect_by_name_and_bad_names():
    b = DiagramBuilder()
    b.add("a", ConstantSource(Count(1)))
    b.add("c", Controller())
    b.connect("a", "c")
    with pytest.raises(
        WiringError,
        match=r"Cannot connect a -> c by name: no input of 'c' \(p_tip_world, p_goal_world, gain\) is named like "
        r"an output of 'a' \(n\)",
    ):
        b.build()
    with pytest.raises(WiringError, match="twice"):
        b.add("a", ConstantSource(Count(1)))
    with pytest.raises(WiringError, match="identifier"):
        b.add("a.b", ConstantSource(Count(1)))
    with pytest.raises(WiringError, match=r"Expected system 'x' to be a LeafSystem .* got object"):
        b.add("x", object())


def test_add_requires_a_leaf_system_with_contract_records():
    """Anything with three methods is not a component, and a plain (or unfrozen) dataclass is not a port
    record: its arrays would stay writeable."""
    import dataclasses

    class Duck:
        Inputs, Outputs, rate_hz = None, Count, None

        def step(self, t, inputs):
            return Count(0)

        def reset(self):
            pass

        def initial_output(self):
            return Count(0)

        def output_type(self):
            return Count

        def input_type(self):
            return None

    @dataclasses.dataclass(frozen=True)
    class Plain:
        n: int

    @dataclasses.dataclass
    class Unfrozen(Record):
        n: int

    b = DiagramBuilder()
    with pytest.raises(WiringError, match=r"Expected system 'duck' to be a LeafSystem .* got Duck"):
        b.add("duck", Duck())
    with pytest.raises(WiringError, match=r"Outputs record type .*: Plain does not subclass trocar.system.Record"):
        b.add("plain", ConstantSource(Plain(1)))
    with pytest.raises(WiringError, match=r"Outputs record type .*: Unfrozen is not frozen"):
        b.add("unfrozen", ConstantSource(Unfrozen(1)))

    class TakesPlain(Controller):
        Inputs = Plain

    with pytest.raises(WiringError, match=r"Inputs record type .* or None: Plain does not subclass"):
        b.add("c", TakesPlain())


# ------------------------------------------------------------------ running


def test_closed_loop_converges_and_recorder_logs_each_tick():
    d = _loop_diagram()
    clock = SimulatedClock(d)
    clock.run(1.0)
    cols = d.system("rec").arrays()
    assert len(cols["t_s"]) == 100 and np.allclose(np.diff(cols["t_s"]), 0.01)
    # p_k+1 = p_k - 0.5 (p_k + noise): converges to the noise level (1 mm rms) from 100 mm
    assert np.linalg.norm(d.output("plant").p_tip_world) < 0.01
    # the recorder comes after the plant: its first row is after one step, 100 mm -> 50 mm
    assert abs(np.linalg.norm(cols["p_tip_world"][0]) - 0.05) < 0.005


def _reference_schedule() -> dict:
    """The step instants of the legacy multi-rate loop, recorded (``tests/data/reference_traces/loop_schedule.npz``)."""
    import importlib.util
    import sys
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "trocar_reference_traces", Path(__file__).resolve().parents[1] / "data" / "reference_traces" / "traces.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module.load("loop_schedule")


def test_same_schedule_as_the_legacy_loop_for_rates_that_do_not_divide_the_tick():
    """Bitwise: a step instant is a tick count over the base rate, one IEEE division (the same on every CPU)."""
    legacy = _reference_schedule()
    assert float(legacy["base_rate_hz"]) == 1000.0 and float(legacy["em_rate_hz"]) == 144.0
    assert float(legacy["cam_rate_hz"]) == 30.0
    b = DiagramBuilder()
    src = b.add("src", ConstantSource(Pos(np.zeros(3)), rate_hz=1000.0))
    em = b.add("em", Counter(rate_hz=144.0))
    cam = b.add("cam", Counter(rate_hz=30.0))
    b.connect("src", "em")
    b.connect("src", "cam")
    SimulatedClock(b.build(), 1000.0).run(1.0)
    assert em.times == legacy["em_t_s"].tolist() and len(em.times) == 144
    assert cam.times == legacy["cam_t_s"].tolist() and len(cam.times) == 30
    assert src is not None
    delays = np.array(em.times) - np.arange(144) / 144.0
    assert np.all(delays >= -1e-12) and np.all(delays < 1e-3)


def test_event_driven_system_steps_once_per_new_sample_in_order():
    b = DiagramBuilder()
    b.add("slow", Plant(np.zeros(3), np.random.default_rng(1), rate_hz=10.0))
    b.add("after", Counter())  # added after its source: same tick
    b.add("ctl", ConstantSource(CtrlOut(np.zeros(3))))
    b.connect("ctl", "slow")
    b.connect("slow", "after")
    d = b.build()
    SimulatedClock(d, 100.0).run(1.0)
    assert d.steps_of("slow") == 10 and d.steps_of("after") == 10
    assert d.system("after").times == pytest.approx(np.arange(10) / 10.0)

    b = DiagramBuilder()
    b.add("before", Counter())  # added before its source: the next tick
    b.add("slow", Plant(np.zeros(3), np.random.default_rng(1), rate_hz=10.0))
    b.add("ctl", ConstantSource(CtrlOut(np.zeros(3))))
    b.connect("ctl", "slow")
    b.connect("slow", "before")
    d = b.build()
    SimulatedClock(d, 100.0).run(1.0)
    assert d.system("before").times == pytest.approx(np.arange(10) / 10.0 + 0.01)


def test_injected_samples_trigger_event_driven_readers():
    b = DiagramBuilder()
    b.add("tracker", ExternalSource(Pos(np.zeros(3), -np.inf)))  # event-driven boundary source
    b.add("reader", Counter())
    b.connect("tracker", "reader")
    d = b.build()
    clock = SimulatedClock(d, 100.0)
    clock.run(0.05)
    assert d.steps_of("reader") == 0
    d.inject("tracker", 0.05, Pos(np.ones(3), 0.05))
    clock.run(0.05)
    assert d.steps_of("reader") == 1 and d.output_time("tracker") == 0.05
    with pytest.raises(ValueError, match="event-driven source without inputs"):
        d.inject("reader", 0.1, Count(3))
    with pytest.raises(ValueError, match="Expected tracker.injected sample to return a Pos, got Count"):
        d.inject("tracker", 0.1, Count(3))
    assert d.output("tracker").t_sample_s == 0.05
    with pytest.raises(ValueError, match="Diagram.inject"):
        d.system("tracker").step(0.1, None)


def test_diagram_reset_replays_the_first_run_exactly():
    d = _loop_diagram(seed=4)
    clock = SimulatedClock(d)
    clock.run(0.5)
    first = d.system("rec").arrays()
    clock.reset()
    clock.run(0.5)
    second = d.system("rec").arrays()
    assert np.array_equal(first["p_tip_world"], second["p_tip_world"])
    fresh = _loop_diagram(seed=4)
    SimulatedClock(fresh).run(0.5)
    assert np.array_equal(fresh.system("rec").arrays()["p_tip_world"], first["p_tip_world"])


def test_step_returning_the_wrong_record_is_an_error():
    class Liar(Controller):
        def step(self, t, inputs):
            return Count(1)

    b = DiagramBuilder()
    b.add("c", Liar())
    b.fix_input("c.p_tip_world", np.zeros(3))
    b.fix_input("c.p_goal_world", np.zeros(3))
    with pytest.raises(ValueError, match=r"Expected c.step\(\) to return a CtrlOut, got Count"):
        SimulatedClock(b.build()).run(0.1)


def test_clock_rejects_systems_faster_than_the_tick_and_function_source_is_pure_in_t():
    b = DiagramBuilder()
    b.add("f", FunctionSource(lambda t: Count(int(t * 10)), Count, rate_hz=10.0))
    b.add("fast", Controller(rate_hz=1000.0))
    b.fix_input("fast.p_tip_world", np.zeros(3))
    b.fix_input("fast.p_goal_world", np.zeros(3))
    d = b.build()
    with pytest.raises(ValueError, match=r"rate_hz <= base_rate_hz = 100 for system 'fast'"):
        SimulatedClock(d, 100.0)
    SimulatedClock(d).run(0.5)
    assert d.output("f") == Count(4)


# ----------------------------------------------------------------------------- what a step no longer redoes (issue 31)


@dataclass(frozen=True)
class Raw(Record):
    """A broken record: its __post_init__ skips Record's, so its arrays stay writeable."""

    p_tip_world: np.ndarray

    def __post_init__(self):
        pass


class RawSource(LeafSystem):
    Outputs = Raw
    rate_hz = 10.0

    def initial_output(self):
        return Raw(np.zeros(3))

    def reset(self):
        pass

    def step(self, t, inputs=None):
        return Raw(np.full(3, t))


class Echo(LeafSystem):
    Inputs = Pos
    Outputs = Pos
    rate_hz = 10.0

    def __init__(self):
        self.seen = []

    def initial_output(self):
        return Pos(np.zeros(3))

    def reset(self):
        self.seen = []

    def step(self, t, inputs):
        self.seen.append(inputs)
        return Pos(inputs.p_tip_world + 1.0, t)


def test_a_writeable_initial_output_is_refused_at_build_and_names_the_field():
    b = DiagramBuilder()
    b.add("raw", RawSource())
    with pytest.raises(ValueError, match=r"raw.initial_output\(\).p_tip_world to be read-only"):
        b.build()


def test_input_records_hold_the_producers_frozen_arrays_without_a_copy():
    b = DiagramBuilder()
    src = b.add("src", FunctionSource(lambda t: Pos(np.array([t, 0.0, 0.0]), t), Pos, rate_hz=10.0))
    echo = b.add("echo", Echo())
    b.connect("src", "echo")
    d = b.build()
    SimulatedClock(d, 10.0).run(0.3)
    assert len(echo.seen) == 3 and src is d.system("src")
    for record in echo.seen:
        assert type(record) is Pos and not record.p_tip_world.flags.writeable
    # the last input record holds the very array of the source's last output (nothing copied), and equals the
    # record its constructor would make from the same values
    assert d.inputs_of("echo").p_tip_world is d.output("src").p_tip_world
    assert records_equal(d.inputs_of("echo"), Pos(d.output("src").p_tip_world, d.output("src").t_sample_s))


@dataclass(frozen=True)
class Checked(Record):
    """An input record that validates itself: the diagram still makes it with its constructor at each step."""

    p_tip_world: np.ndarray
    t_sample_s: float = 0.0

    def __post_init__(self):
        if self.t_sample_s < 0.0:
            raise ValueError(f"Expected t_sample_s >= 0, got {self.t_sample_s}")
        super().__post_init__()


class CheckedSink(LeafSystem):
    Inputs = Checked
    Outputs = Pos
    rate_hz = 10.0

    def initial_output(self):
        return Pos(np.zeros(3))

    def reset(self):
        pass

    def step(self, t, inputs):
        return Pos(inputs.p_tip_world, t)


def test_an_input_record_with_its_own_post_init_still_runs_it_at_every_step():
    b = DiagramBuilder()
    b.add("src", FunctionSource(lambda t: Pos(np.zeros(3), 0.15 - t), Pos, rate_hz=10.0))
    b.add("sink", CheckedSink())
    b.connect("src", "sink")
    clock = SimulatedClock(b.build(), 10.0)
    clock.run(0.2)  # sample times 0.15, 0.05: valid
    with pytest.raises(ValueError, match="Expected t_sample_s >= 0"):
        clock.run(0.1)  # 0.15 - 0.2 < 0: the record's own check, run by its constructor
