"""Homing state machine: filters and detectors, both methods, every named error, replay."""

import numpy as np
import pytest

from trocar.calibration.homing import (
    CommunicationTimeoutError,
    ContactBeforeMovementError,
    HomingConfig,
    HomingSample,
    HomingStateMachine,
    InconsistentSweepsError,
    NoContactError,
    SafetyLimitError,
    detect_threshold_contact,
    fit_contact_onset,
    moving_average,
    replay,
    threshold_current,
)
from trocar.errors import ValidationError
from trocar.hardware.homing_run import run_homing, samples_from_log
from trocar.sim.homing.bench import REPORT_CONTACT_CURRENT_A, BenchServo, TendonBench, setup_config


def test_threshold_of_the_sine_sheath_is_1_5_amp_not_1_7():
    assert threshold_current(0.8, 1.8) == pytest.approx(1.5)  # erratum: report prints 1.7 A
    assert threshold_current(0.5, 1.2) == pytest.approx(0.99)
    assert threshold_current(0.7, 1.5) == pytest.approx(1.26)


def test_moving_average_is_trailing_window():
    ma = moving_average([0, 0, 8, 8, 8, 8], 4)
    assert ma.tolist() == [0, 0, 8 / 3, 4, 6, 8]


def test_threshold_detection_compensates_the_filter_delay_on_a_ramp():
    q = np.arange(100) * 0.01
    i = np.where(q > 0.5, (q - 0.5) * 10.0, 0.0)
    k, pos = detect_threshold_contact(q, i, 1.0, 8)
    # the raw signal reaches 1.0 A at q = 0.6; the delay-compensated position recovers it
    assert pos == pytest.approx(0.6, abs=0.006)
    assert q[k] > 0.63  # the filtered crossing itself lags


def test_hinge_fit_recovers_onset_level_and_slope_exactly():
    q = -np.linspace(0.0, 0.3, 200)  # a sweep toward -
    y = 0.7 + 2.5 * np.maximum(0.0, -(q + 0.2))
    q_on, level, slope = fit_contact_onset(q, y, -1)
    assert q_on == pytest.approx(-0.2, abs=3e-4)
    assert level == pytest.approx(0.7, abs=1e-3) and slope == pytest.approx(2.5, rel=1e-2)


def _bench(sheath="straight", contact=53.3, start=10.0, seed=0, **cfg):
    c = setup_config(sheath, contact, np.random.default_rng(seed), **cfg)
    b = TendonBench.at_start(c, start)
    return c, b


def _home(method, sheath="straight", contact=53.3, start=10.0, seed=0, bench_kw=None, **hk):
    c, b = _bench(sheath, contact, start, seed, **(bench_kw or {}))
    hc = HomingConfig(
        method=method, contact_current_a=hk.pop("contact_current_a", REPORT_CONTACT_CURRENT_A[sheath]), **hk
    )
    b.goal_current_a = hc.contact_current_a
    run = run_homing(BenchServo(b, np.random.default_rng(seed + 100), hc.sample_period_s), hc, raise_errors=False)
    return c, b, hc, run


@pytest.mark.parametrize("sheath", ["straight", "sine"])
def test_improved_beats_baseline_on_the_same_trials(sheath):
    eb, ei = [], []
    for seed, start in ((1, -30.0), (2, 25.0)):
        c, _, _, rb = _home("baseline", sheath, 52.7, start, seed)
        _, _, _, ri = _home("improved", sheath, 52.7, start, seed)
        eb.append(abs(rb.result.home_deg - c.home_motor_deg))
        ei.append(abs(ri.result.home_deg - c.home_motor_deg))
        assert ri.result.duration_s < 20.0
    assert max(ei) < 0.3
    assert np.mean(ei) < np.mean(eb)


def test_no_contact_within_travel():
    _, b, _, run = _home("improved", travel_limit_deg=20.0)
    assert isinstance(run.error, NoContactError)
    assert "no contact within 20.0 deg of travel in sweep 0 toward +" in str(run.error)
    assert not b.torque_enabled


def test_contact_before_movement_on_a_jammed_motor():
    _, b, _, run = _home("baseline", bench_kw={"jammed": True})
    assert isinstance(run.error, ContactBeforeMovementError)
    assert "at the start of sweep 0 toward +" in str(run.error)
    assert not b.torque_enabled


def test_current_above_the_safety_limit():
    _, b, _, run = _home("improved", safety_current_a=0.6, contact_current_a=0.55)
    assert isinstance(run.error, SafetyLimitError)
    assert "above the safety limit 0.6 A" in str(run.error)
    assert not b.torque_enabled


def test_communication_timeout_on_a_sample_gap():
    m = HomingStateMachine(HomingConfig())
    m.step(0.0, HomingSample(0.0, 0.0, 0.0))
    m.step(0.005, HomingSample(0.005, 0.001, 0.4))
    with pytest.raises(
        CommunicationTimeoutError, match=r"no sample for 0.995 s \(limit 0.5 s\) during sweep 0 toward \+"
    ):
        m.step(1.0, HomingSample(1.0, 0.002, 0.4))
    assert m.state == "failed" and m.final_command.torque is False


def test_inconsistent_sweeps_after_retries():
    _, b, _, run = _home(
        "improved", spread_tolerance_deg=1e-4, max_retries=1, pairs=2, sheath="sine", bench_kw={"current_noise_a": 0.05}
    )
    assert isinstance(run.error, InconsistentSweepsError)
    assert "after 1 retries" in str(run.error)
    assert not b.torque_enabled


def test_replay_of_the_log_reproduces_result_and_commands():
    c, _, hc, run = _home("baseline", "half-sine", 53.9, -20.0, 3)
    res, cmds = replay(samples_from_log(run.rows), hc)
    assert res.home_rad == pytest.approx(run.result.home_rad, abs=1e-12)
    assert len(res.contacts) == len(run.result.contacts) == 6
    assert sum(1 for cm in cmds if cm.goal_position_rad is not None) >= 6


def test_config_validation_names_the_argument():
    with pytest.raises(ValidationError, match="method"):
        HomingConfig(method="magic")
    with pytest.raises(ValidationError, match="contact_current_a < safety_current_a"):
        HomingConfig(contact_current_a=2.5)


@pytest.mark.parametrize(
    "field, value, needle",
    [
        ("stall_time_s", float("nan"), "stall_time_s > 0"),
        ("no_load_current_a", -0.1, "no_load_current_a > 0"),
        ("backoff_deg", float("inf"), "backoff_deg > 0"),
        ("baseline_settle_s", -1.0, "baseline_settle_s >= 0"),
        ("pairs", 2.5, "pairs an integer"),
        ("max_backoffs", -1, "max_backoffs an integer"),
    ],
)
def test_every_config_field_is_validated(field, value, needle):
    from trocar.calibration.homing import HomingConfig

    with pytest.raises(ValueError, match=needle):
        HomingConfig(**{field: value})
