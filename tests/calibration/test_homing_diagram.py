"""The homing bench as a diagram: the tendon bench (periodic plant) and the homing state machine
(event-driven on each sample) give the same home as the lockstep runner on the same bench."""

import math

import numpy as np
import pytest

from trocar.calibration import HomingConfig, HomingSample, HomingStateMachine
from trocar.hardware.homing_run import run_homing
from trocar.sim.homing.bench import REPORT_CONTACT_CURRENT_A, BenchServo, TendonBench, TendonBenchSystem, setup_config
from trocar.system import DiagramBuilder, Recorder, SimulatedClock


def _bench(sheath, seed, start):
    c = setup_config(sheath, 53.3, np.random.default_rng(seed))
    b = TendonBench.at_start(c, start)
    return b


@pytest.mark.parametrize(
    "method, sheath, seed, start", [("baseline", "straight", 0, 10.0), ("improved", "sine", 1, -20.0)]
)
def test_homing_diagram_equals_the_lockstep_runner(method, sheath, seed, start):
    hc = HomingConfig(method=method, contact_current_a=REPORT_CONTACT_CURRENT_A[sheath])
    b = _bench(sheath, seed, start)
    b.goal_current_a = hc.contact_current_a
    ref = run_homing(BenchServo(b, np.random.default_rng(seed + 100), hc.sample_period_s), hc, raise_errors=False)

    b2 = _bench(sheath, seed, start)
    b2.goal_current_a = hc.contact_current_a
    bench = TendonBenchSystem(b2, np.random.default_rng(seed + 100), rate_hz=1.0 / hc.sample_period_s)
    machine = HomingStateMachine(hc)
    d = DiagramBuilder()
    d.add("bench", bench)
    d.add("machine", machine)
    d.add("log", Recorder({"position_rad": float, "current_a": float}))
    d.connect("bench", "machine")
    d.connect("machine", "bench.command")
    d.connect("bench", "log")
    diagram = d.build()
    clock = SimulatedClock(diagram, 1.0 / hc.sample_period_s)
    t = 0.0
    while machine.state not in ("done", "failed") and t < 60.0:
        t = clock.run(1.0)
    assert machine.state == "done" and ref.result is not None
    assert machine.result_.home_rad == ref.result.home_rad  # the same samples, the same arithmetic
    assert [c.position_rad for c in machine.result_.contacts] == [c.position_rad for c in ref.result.contacts]
    assert abs(math.degrees(machine.result_.home_rad - b2.true_home_rad)) < 1.0


def test_a_held_command_is_applied_once_and_an_unstamped_one_never():
    from trocar.calibration import HomingCommand
    from trocar.calibration.homing import ServoCommandInputs

    b = _bench("straight", 0, 0.0)
    sys_ = TendonBenchSystem(b, None)
    go = HomingCommand(goal_position_rad=b.q_motor + 0.2, profile_velocity_rad_s=0.5, torque=True, t_sample_s=0.0)
    sys_.step(0.01, ServoCommandInputs(go))
    q_ref_after_first = sys_.bench._q_ref
    sys_.step(0.02, ServoCommandInputs(go))  # held: not applied again (the profile is not restarted)
    assert sys_.bench._q_ref > q_ref_after_first
    fresh = TendonBenchSystem(b, None)
    fresh.step(0.01, ServoCommandInputs(HomingCommand(torque=True)))  # unstamped (-inf): never applied
    assert not fresh.bench.torque_enabled


def test_machine_step_stamps_commands_with_the_sample_time():
    m = HomingStateMachine(HomingConfig())
    out = m.step(0.5, HomingSample(0.25, 0.0, 0.1))
    assert out.t_sample_s == 0.25
