"""The one PD wrist block (periodic and event-driven schedules) and the wrist sensor, both leaf systems."""

import math
from dataclasses import dataclass

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.sim import WristInputs, WristOutputs, WristPDPlant, WristSensor, WristSensorOutputs
from trocar.sim._wrist import WristTickInputs
from trocar.system import DiagramBuilder, ExternalSource, FunctionSource, Record

P0 = np.array([0.2, 0.01, 0.15])


def _setpoints(n: int) -> np.ndarray:
    rng = np.random.default_rng(4)
    return P0 + np.cumsum(1e-4 * rng.normal(size=(n, 3)), axis=0)


def test_event_driven_wrist_on_the_servo_grid_is_bitwise_the_periodic_one():
    """A command at tick k, then a call at every later tick: the same integration, bit for bit."""
    periodic, event = WristPDPlant(P0, rate_hz=1000.0), WristPDPlant(P0, rate_hz=1000.0, event_driven=True)
    sps = _setpoints(500)
    event.step(0.0 - 1e-3, WristTickInputs(sps[0]))  # before the grid: adopts the first setpoint, no step
    for k in range(1, 500):
        a = periodic.step(k / 1000.0, WristInputs(sps[k - 1]))
        b = event.step((k - 1) / 1000.0, WristTickInputs(sps[k]))
        assert np.array_equal(a.p_wrist_world, b.p_wrist_world) and np.array_equal(a.v_wrist_world, b.v_wrist_world), k
    assert event.dropped_substeps == 0 and event.steps_done == 499


def test_event_driven_wrist_catches_up_holds_the_setpoint_and_counts_what_it_drops():
    w = WristPDPlant(P0, rate_hz=1000.0, event_driven=True, max_substeps=50)
    target = P0 + np.array([0.005, 0.0, 0.0])
    out0 = w.step(0.0, WristTickInputs(target))  # one step under the initial setpoint (P0): at rest
    assert np.array_equal(out0.p_wrist_world, P0) and w.steps_done == 1
    out = w.step(0.0304, WristTickInputs(target))  # 30 ms late: 30 steps toward the held target
    ref = WristPDPlant(P0, rate_hz=1000.0)
    ref.step(0.0, WristInputs(P0))
    for _ in range(30):
        expected = ref.step(0.0, WristInputs(target))
    assert np.array_equal(out.p_wrist_world, expected.p_wrist_world) and w.steps_done == 31
    assert w.step(0.0305, WristTickInputs(P0)) is out  # same servo step: nothing integrated, the last output
    w.step(1.0, WristTickInputs(P0))  # a 1 s stall: 50 steps made, the rest dropped
    assert w.dropped_substeps == 970 - 50 and w.steps_done == 1001
    w.reset()
    assert w.steps_done == 0 and w.dropped_substeps == 0 and np.array_equal(w.outputs().p_wrist_world, P0)


def test_the_schedule_sets_the_declared_rate_and_input_ports():
    periodic, event = WristPDPlant(P0, rate_hz=500.0), WristPDPlant(P0, rate_hz=500.0, event_driven=True)
    assert periodic.rate_hz == 500.0 and periodic.input_type() is WristInputs
    assert event.rate_hz is None and event.input_type() is WristTickInputs and event.dt == 1 / 500.0
    with pytest.raises(ValidationError, match="max_substeps"):
        WristPDPlant(P0, event_driven=True, max_substeps=0)

    @dataclass(frozen=True)
    class Tick(Record):
        t_tick_s: float

    b = DiagramBuilder()  # the bench-sim wiring: a command source and a clock trigger the wrist
    b.add("servo_rx", ExternalSource(WristInputs(P0)))
    b.add("clock", FunctionSource(Tick, Tick, 144.0))
    b.add("wrist", event)
    b.connect("servo_rx.p_wrist_setpoint_world", "wrist.p_wrist_setpoint_world")
    b.connect("clock.t_tick_s", "wrist.t_tick_s")
    assert b.build().rate_hz("wrist") is None


def test_wrist_sensor_is_a_leaf_system_that_replays_after_reset():
    s = WristSensor(np.random.default_rng(3), P0, noise_m=1e-4, rate_hz=100.0)
    assert s.initial_output().t_sample_s == -math.inf and np.array_equal(s.initial_output().p_wrist_world, P0)
    truth = WristOutputs(P0, np.zeros(3))
    first = [s.step(k / 100.0, truth) for k in range(5)]
    s.reset()
    again = [s.step(k / 100.0, truth) for k in range(5)]
    assert all(isinstance(o, WristSensorOutputs) for o in first)
    assert [o.p_wrist_world.tolist() for o in first] == [o.p_wrist_world.tolist() for o in again]
    assert first[2].t_sample_s == 0.02 and 0 < np.std([o.p_wrist_world - P0 for o in first]) < 1e-3
    exact = WristSensor(np.random.default_rng(3), P0, noise_m=0.0)
    assert np.array_equal(exact.step(0.0, truth).p_wrist_world, P0)
