"""Simulated homing test bed: identified friction, current limit, quantised readings."""

import math

import numpy as np
import pytest

from trocar.devices import dynamixel as dx
from trocar.errors import ValidationError
from trocar.sim.homing.bench import REPORT_BASELINE_CURRENT_A, BenchServo, TendonBench, TendonBenchConfig, setup_config


@pytest.mark.parametrize("sheath", ["straight", "half-sine", "sine"])
def test_identified_friction_reproduces_the_report_baseline_currents(sheath):
    assert TendonBenchConfig(sheath=sheath).free_current_a(+1) == pytest.approx(
        REPORT_BASELINE_CURRENT_A[sheath], abs=0.005
    )


def _sweep(cfg, goal_deg, seconds, cap=1.2):
    b = TendonBench.at_start(cfg, 0.0)
    b.set_torque(True)
    b.goal_current_a = cap
    b.profile_velocity_rad_s = math.radians(45)
    b.set_goal(b.true_home_rad + math.radians(goal_deg))
    for _ in range(int(seconds / 0.01)):
        b.advance(0.01)
    return b


def test_free_motion_current_and_lag():
    cfg = TendonBenchConfig(sheath="sine", current_noise_a=0.0)
    b = _sweep(cfg, 40.0, 0.7)  # still sliding freely (wall at 53.3 deg)
    assert b.current_a == pytest.approx(cfg.free_current_a(+1), abs=1e-6)
    assert b.q_motor - b.q_distal == pytest.approx(cfg.transmission().lag_rad(+1), abs=1e-9)


def test_blocked_motor_current_saturates_at_goal_current():
    cfg = TendonBenchConfig(sheath="straight", current_noise_a=0.0)
    b = _sweep(cfg, 120.0, 3.0, cap=1.2)
    assert abs(b.current_a) == pytest.approx(1.2, abs=1e-3)
    assert math.degrees(b.q_distal - b.true_home_rad) == pytest.approx(53.3, abs=2.0)


def test_raw_readings_are_quantised_and_reproducible():
    cfg = TendonBenchConfig(current_noise_a=0.02)
    b = TendonBench.at_start(cfg, 10.0)
    s1 = BenchServo(b, np.random.default_rng(5))
    t, pos, cur = s1.read_raw()
    assert pos == dx.ticks_from_rad(b.q_motor) and 0 <= cur < 65536
    b2 = TendonBench.at_start(cfg, 10.0)
    assert BenchServo(b2, np.random.default_rng(5)).read_raw() == (t, pos, cur)


def test_setup_config_draws_asymmetries_from_the_generator():
    a = setup_config("sine", 52.7, np.random.default_rng(1))
    b = setup_config("sine", 52.7, np.random.default_rng(1))
    c = setup_config("sine", 52.7, np.random.default_rng(2))
    assert a == b and a != c
    assert abs(a.stiffness_asymmetry) <= 0.15 and abs(a.friction_asymmetry) <= 0.15


def test_bad_configuration_is_rejected():
    with pytest.raises(ValidationError, match="sheath"):
        TendonBenchConfig(sheath="loop")
    with pytest.raises(ValidationError, match="friction_asymmetry"):
        TendonBenchConfig(friction_asymmetry=0.9)
