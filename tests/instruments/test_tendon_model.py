"""Tendon-sheath model: capstan, bend angles, elasto-plastic transmission with backlash."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trocar.errors import ValidationError
from trocar.instruments.tendon import (
    TendonSheath,
    capstan_output_tension,
    capstan_ratio,
    distal_equilibrium,
    elastic_torque,
    free_sliding_torque,
    sheath_bend_angle,
)


def test_capstan_equation():
    assert capstan_ratio(0.2, math.pi) == pytest.approx(math.exp(0.2 * math.pi))
    assert capstan_output_tension(10.0, 0.2, math.pi) == pytest.approx(10.0 * math.exp(-0.2 * math.pi))
    assert capstan_ratio(0.5, 0.0) == 1.0
    with pytest.raises(ValidationError, match="mu"):
        capstan_ratio(-0.1, 1.0)


def test_bend_angles_of_the_report_shapes():
    assert sheath_bend_angle("straight") == 0.0
    assert sheath_bend_angle("half-sine") == pytest.approx(2 * math.atan(0.5), abs=1e-6)
    assert sheath_bend_angle("sine") == pytest.approx(math.pi, abs=1e-6)
    with pytest.raises(ValidationError, match="shape"):
        sheath_bend_angle("zigzag")


def test_free_sliding_torque_limits():
    assert free_sliding_torque(20.0, 0.01, 0.3, 0.0) == 0.0
    # small mu phi: 2 r T0 mu phi; large: 2 r T0
    assert free_sliding_torque(20.0, 0.01, 1e-4, 1.0) == pytest.approx(2 * 0.01 * 20 * 1e-4, rel=1e-6)
    assert free_sliding_torque(20.0, 0.01, 10.0, 10.0) == pytest.approx(0.4)


TS = TendonSheath(
    k_plus_nm_per_rad=3.0, k_minus_nm_per_rad=2.0, backlash_rad=0.01, tau_f_plus_nm=0.3, tau_f_minus_nm=0.2
)


def test_sticks_inside_the_hysteresis_band():
    qd, tau = distal_equilibrium(TS, 0.05, 0.0)
    assert qd == 0.0 and tau == pytest.approx(3.0 * 0.04)


def test_free_sliding_lag_is_backlash_plus_friction_over_stiffness():
    qd, tau = distal_equilibrium(TS, 1.0, 0.0)
    assert 1.0 - qd == pytest.approx(TS.lag_rad(+1)) == pytest.approx(0.01 + 0.1)
    assert tau == pytest.approx(0.3)
    qd, tau = distal_equilibrium(TS, -1.0, 0.0)
    assert qd - (-1.0) == pytest.approx(0.01 + 0.1) and tau == pytest.approx(-0.2)


def test_wall_contact_slope_is_series_stiffness():
    kw = 30.0
    q1, t1 = distal_equilibrium(TS, 1.0, 0.8, wall_hi=0.8, wall_stiffness=kw)
    q2, t2 = distal_equilibrium(TS, 1.1, q1, wall_hi=0.8, wall_stiffness=kw)
    assert (t2 - t1) / 0.1 == pytest.approx(3.0 * kw / (3.0 + kw))
    assert q2 > 0.8


def test_frictionless_transmission_follows_the_motor_minus_backlash():
    ts = TendonSheath(2.0, 2.0, 0.0, 0.0, 0.0)
    qd, tau = distal_equilibrium(ts, 0.3, 0.0)
    assert qd == pytest.approx(0.3) and tau == pytest.approx(0.0)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.floats(-2.0, 2.0), min_size=1, max_size=30))
def test_net_torque_on_the_distal_pulley_stays_within_the_friction_band(path):
    qd = 0.0
    for qm in path:
        qd, tau = distal_equilibrium(TS, qm, qd)
        assert -TS.tau_f_minus_nm - 1e-9 <= elastic_torque(TS, qm - qd) <= TS.tau_f_plus_nm + 1e-9


def test_invalid_parameters_name_the_field():
    with pytest.raises(ValidationError, match="k_plus_nm_per_rad"):
        TendonSheath(0.0, 1.0, 0.0, 0.0, 0.0)
