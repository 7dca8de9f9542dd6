"""SafetyMonitor: every state and transition (ENABLED / HOLD / FAULT), the speed bound, rejection of bad inputs."""

import numpy as np
import pytest

from trocar.control.safety import EVENTS, SafetyInputs, SafetyMonitor, SafetyState
from trocar.errors import ValidationError

P0 = np.array([0.22, 0.0, 0.139])


def _mon(**kw):
    m = SafetyMonitor(P0, **kw)
    out = m.step(0.0, SafetyInputs(P0, P0, (0.0,)))  # first step: dt = 0
    assert out.state is SafetyState.ENABLED and out.event == ""
    return m


def test_enabled_passes_a_slow_request_through():
    m = _mon(max_speed_m_s=0.2)
    req = P0 + np.array([0.0, 1e-4, 0.0])  # 0.1 mm in 1 ms = 0.1 m/s
    out = m.step(0.001, SafetyInputs(req, P0, (0.001,)))
    assert out.state is SafetyState.ENABLED and out.event == ""
    assert np.array_equal(out.p_wrist_setpoint_world, req)


def test_speed_bound_limits_a_fast_request():
    m = _mon(max_speed_m_s=0.2)
    req = P0 + np.array([0.003, 0.004, 0.0])  # 5 mm in 10 ms = 0.5 m/s
    out = m.step(0.01, SafetyInputs(req, P0, (0.01,)))
    assert out.event == "speed_limited" and out.state is SafetyState.ENABLED
    assert np.linalg.norm(out.p_wrist_setpoint_world - P0) == pytest.approx(0.002, rel=1e-12)
    assert np.allclose((out.p_wrist_setpoint_world - P0) / 0.002, [0.6, 0.8, 0.0])


def test_stale_sample_holds_then_resumes():
    m = _mon()
    req = P0 + np.array([1e-4, 0.0, 0.0])
    out = m.step(0.05, SafetyInputs(req, P0, (0.05, 0.019)))  # tip sample 31 ms old
    assert out.state is SafetyState.HOLD and out.event == "hold_stale"
    assert np.array_equal(out.p_wrist_setpoint_world, P0)
    assert "31.0 ms" in out.message
    again = m.step(0.06, SafetyInputs(req, P0, (0.06, 0.019)))  # still stale: no new event
    assert again.state is SafetyState.HOLD and again.event == ""
    back = m.step(0.07, SafetyInputs(req, P0, (0.07, 0.065)))
    assert back.state is SafetyState.ENABLED and back.event == "resumed"
    assert np.array_equal(back.p_wrist_setpoint_world, req)


def test_exactly_30ms_old_is_not_stale():
    m = _mon()
    out = m.step(0.030, SafetyInputs(P0, P0, (0.0,)))
    assert out.state is SafetyState.ENABLED


@pytest.mark.parametrize(
    "inputs",
    [
        SafetyInputs(np.array([np.nan, 0.0, 0.0]), P0, (0.001,)),
        SafetyInputs(P0, np.array([0.0, np.inf, 0.0]), (0.001,)),
        SafetyInputs(P0, P0, (float("nan"),)),
        SafetyInputs(None, P0, (0.001,)),
        SafetyInputs(P0, np.zeros(2), (0.001,)),
    ],
)
def test_nonfinite_inputs_are_rejected_and_hold(inputs):
    m = _mon()
    out = m.step(0.001, inputs)
    assert out.state is SafetyState.HOLD and out.event == "hold_nonfinite"
    assert np.array_equal(out.p_wrist_setpoint_world, P0)


def test_tracking_error_faults_once_with_the_axis_and_never_recovers_by_itself():
    m = _mon(tracking_error_limit_m=[0.01, 0.01, 0.005])
    measured = P0 + np.array([0.004, 0.0, -0.006])  # z beyond its 5 mm limit
    out = m.step(0.001, SafetyInputs(P0, measured, (0.001,)))
    assert out.state is SafetyState.FAULT and out.event == "fault" and out.fault_axis == "z"
    assert "axis z" in out.message and "6.000 mm" in out.message
    for k in range(5):  # good inputs again: still FAULT, reported only once, setpoint frozen
        later = m.step(0.002 + k * 0.001, SafetyInputs(P0 + 0.001, P0, (0.002 + k * 0.001,)))
        assert later.state is SafetyState.FAULT and later.event == "" and later.fault_axis == "z"
        assert np.array_equal(later.p_wrist_setpoint_world, P0)
    assert m.faults_reported == 1
    m.acknowledge(P0 + 0.0005)
    assert m.state is SafetyState.ENABLED and m.fault_axis is None
    assert np.array_equal(m.setpoint, P0 + 0.0005)


def test_fault_from_hold():
    m = _mon()
    m.step(0.001, SafetyInputs(P0, P0, (-0.05,)))
    assert m.state is SafetyState.HOLD
    out = m.step(0.002, SafetyInputs(P0, P0 + np.array([0.0, 0.02, 0.0]), (0.002,)))
    assert out.state is SafetyState.FAULT and out.fault_axis == "y"


def test_validation_and_event_names():
    with pytest.raises(ValidationError, match="tracking_error_limit_m"):
        SafetyMonitor(P0, tracking_error_limit_m=[0.01, -1.0, 0.01])
    with pytest.raises(ValidationError, match="max_sample_age_s"):
        SafetyMonitor(P0, max_sample_age_s=0.0)
    with pytest.raises(ValidationError, match="SafetyInputs"):
        SafetyMonitor(P0).step(0.0, (P0, P0))
    assert set(EVENTS) == {"", "hold_stale", "hold_nonfinite", "resumed", "fault", "speed_limited"}
    m = _mon()
    m.reset()
    assert m.state is SafetyState.ENABLED and m.faults_reported == 0


def _inputs(p_req, p_meas=(0.0, 0.0, 0.0), times=()):
    from trocar.control.safety import SafetyInputs

    return SafetyInputs(
        p_wrist_requested_world=np.asarray(p_req, float),
        p_wrist_measured_world=np.asarray(p_meas, float),
        sample_times_s=times,
    )


def test_non_finite_time_holds_and_does_not_disable_the_speed_bound():
    from trocar.control.safety import SafetyMonitor, SafetyState

    mon = SafetyMonitor([0.0, 0.0, 0.0], max_speed_m_s=0.2)
    mon.step(0.0, _inputs([0, 0, 0]))
    out = mon.step(float("nan"), _inputs([0.009, 0, 0]))
    assert out.state is SafetyState.HOLD and out.event == "hold_nonfinite"
    assert np.allclose(out.p_wrist_setpoint_world, 0.0)
    out = mon.step(0.001, _inputs([0.009, 0, 0]))  # 1 ms later: at most 0.2 mm
    assert np.linalg.norm(out.p_wrist_setpoint_world) <= 0.2 * 0.001 + 1e-15


def test_a_late_step_after_a_gap_moves_at_most_one_watchdog_period():
    from trocar.control.safety import SafetyMonitor

    mon = SafetyMonitor([0.0, 0.0, 0.0], max_speed_m_s=0.2, max_sample_age_s=0.03)
    mon.step(0.0, _inputs([0, 0, 0]))
    out = mon.step(1.0, _inputs([0.009, 0, 0], times=(1.0,)))  # 1 s gap
    assert np.linalg.norm(out.p_wrist_setpoint_world) == pytest.approx(0.2 * 0.03)


def test_numpy_sample_times_are_accepted_and_bad_limit_shape_is_named():
    from trocar.control.safety import SafetyMonitor, SafetyState

    mon = SafetyMonitor([0.0, 0.0, 0.0])
    mon.step(0.0, _inputs([0, 0, 0]))
    out = mon.step(0.001, _inputs([0, 0, 0], times=(np.float32(0.001),)))
    assert out.state is SafetyState.ENABLED
    with pytest.raises(ValueError, match="tracking_error_limit_m"):
        SafetyMonitor([0.0, 0.0, 0.0], tracking_error_limit_m=[0.01] * 4)
