"""The simulated wrist robot: the same trajectory as the PD plant stepped directly, on a fake clock."""

import numpy as np
import pytest
from _peers import FakeClock

from trocar.bench import OperatingState, SimulatedWristRobot
from trocar.errors import ValidationError
from trocar.sim._wrist import WristInputs, WristPDPlant


def test_the_robot_on_a_clock_is_the_plant_stepped_at_its_rate():
    clock = FakeClock(50.0)
    r = SimulatedWristRobot([0.0, 0.0, 0.1], clock=clock, sleep=clock.advance, rate_hz=500.0)
    plant = WristPDPlant(np.array([0.0, 0.0, 0.1]), rate_hz=500.0)
    r.enable()
    T = np.eye(4)
    T[:3, 3] = [0.01, -0.005, 0.1]
    r.servo_cp(T)
    for k in range(100):  # 0.2 s in uneven reads: 1, 2, 3 ... ms
        clock.advance(0.001 * (1 + k % 3))
        r.update()
    n = int(np.floor((clock.t - 50.0) * 500.0 + 1e-6))  # whole 2 ms steps due by now
    for _ in range(n):
        plant.step(0.0, WristInputs(T[:3, 3]))
    m = r.measured_cp()
    assert np.allclose(m.p_world, plant.p, atol=1e-12)
    assert m.t_s == pytest.approx(50.0 + n / 500.0)
    assert r.measured_js().velocity == pytest.approx(plant.v, abs=1e-12)


def test_a_long_gap_is_integrated_for_at_most_max_catch_up():
    clock = FakeClock(10.0)
    r = SimulatedWristRobot([0.0, 0.0, 0.0], clock=clock, max_catch_up_s=0.5)
    r.enable()
    clock.advance(3600.0)
    assert r.measured_cp().t_s == pytest.approx(3610.0)
    assert r.operating_state is OperatingState.ENABLED


def test_noise_needs_a_generator():
    with pytest.raises(ValidationError, match="rng"):
        SimulatedWristRobot(noise_m=1e-5)
    clock = FakeClock()
    a = SimulatedWristRobot(noise_m=1e-5, rng=np.random.default_rng(1), clock=clock)
    b = SimulatedWristRobot(noise_m=1e-5, rng=np.random.default_rng(1), clock=clock)
    clock.advance(0.01)
    assert np.array_equal(a.measured_cp().p_world, b.measured_cp().p_world)
    assert 0 < np.abs(a.measured_cp().p_world).max() < 1e-4
