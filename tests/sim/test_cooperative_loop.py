"""The cooperative loop built once (sim.cooperative.loop): the handle's tare and gravity compensation against a hand
computation, the deadman gate, the fixture on the arm's kinematics, the in-process twin."""

from __future__ import annotations

import numpy as np
import pytest

from trocar.control.fixtures import FixtureGains
from trocar.errors import ValidationError
from trocar.sim.cooperative import (
    DeadmanGate,
    DeadmanInputs,
    GripInputs,
    HandleCompensation,
    HandleCompensationInputs,
    HandleModel,
    compensate_wrench,
    controller_for_fixture,
    gravity_wrench,
    make_cooperative_arm,
    make_scene,
    run_cooperative_twin,
    tare_bias,
)

# 90 deg about world x: the tool's z axis points along world -y
R_X90 = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
HANDLE = HandleModel(mass_kg=0.2, p_com_tool_m=(0.0, 0.0, -0.05), bias_sensor=(0.1, 0.2, 0.3, 0.01, 0.02, 0.03))


def test_gravity_wrench_by_hand():
    # m g = (0, 0, -1.962) N; the centre of mass R c = (0, 0.05, 0) m; torque (0, 0.05, 0) x (0, 0, -1.962)
    F, T = gravity_wrench(R_X90, HANDLE)
    np.testing.assert_allclose(F, [0.0, 0.0, -1.962], atol=1e-12)
    np.testing.assert_allclose(T, [-0.0981, 0.0, 0.0], atol=1e-12)
    F, T = gravity_wrench(np.eye(3), HANDLE)  # the centre of mass straight below the sensor: no torque
    np.testing.assert_allclose(T, 0.0, atol=1e-15)


def test_tare_and_compensation_by_hand():
    # hands off at R_X90: the reading is the weight plus the bias rotated into the base frame, R b
    f_b = np.array([0.0, 0.0, -1.962]) + np.array([0.1, -0.3, 0.2])
    t_b = np.array([-0.0981, 0.0, 0.0]) + np.array([0.01, -0.03, 0.02])
    bias = tare_bias([f_b], [t_b], R_X90, HANDLE)
    np.testing.assert_allclose(bias, HANDLE.bias_sensor, atol=1e-12)
    # at the identity, the operator pushes 1 N along x: the reading is (1.1, 0.2, -1.662) N, (0.01, 0.02, 0.03) N*m
    F, T = compensate_wrench([1.1, 0.2, -1.662], [0.01, 0.02, 0.03], np.eye(3), bias, HANDLE)
    np.testing.assert_allclose(F, [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(T, [0.0, 0.0, 0.0], atol=1e-12)


def test_the_bench_sensor_is_undone_by_the_compensation_at_any_pose():
    arm = make_cooperative_arm("alignment", "plane", 3, handle=HANDLE)
    rng = np.random.default_rng(0)
    comp = HandleCompensation(HANDLE, tare_bias(*_hands_off(arm, arm.scene.R0), arm.scene.R0, HANDLE))
    for _ in range(20):
        q, _r = np.linalg.qr(rng.normal(size=(3, 3)))
        R = q * np.sign(np.linalg.det(q))
        f, t = rng.normal(size=3), 0.01 * rng.normal(size=3)
        r = arm.sensor.reading(f, t, R, noise=False)
        assert np.linalg.norm(r.force_world - f) > 0.1  # the raw reading is off by the bias and the weight
        out = comp.step(0.0, HandleCompensationInputs(r.force_world, r.torque_world, R))
        np.testing.assert_allclose(out.force_world, f, atol=1e-12)
        np.testing.assert_allclose(out.torque_world, t, atol=1e-12)


def _hands_off(arm, R):
    r = arm.sensor.reading(np.zeros(3), np.zeros(3), R, noise=False)
    return [r.force_world], [r.torque_world]


def test_tare_refuses_bad_readings():
    with pytest.raises(ValidationError, match=r"shape \(N, 3\)"):
        tare_bias(np.zeros((2, 2)), np.zeros((2, 2)), np.eye(3), HANDLE)
    with pytest.raises(ValidationError, match="non-finite"):
        tare_bias([[np.nan, 0.0, 0.0]], [[0.0, 0.0, 0.0]], np.eye(3), HANDLE)


def test_deadman_gate_passes_only_while_held():
    g = DeadmanGate()
    v, w = np.array([0.01, 0.0, -0.002]), np.array([0.0, 0.1, 0.0])
    held = g.step(0.0, DeadmanInputs(v, w, True))
    released = g.step(0.01, DeadmanInputs(v, w, False))
    np.testing.assert_array_equal(held.v_world, v)
    np.testing.assert_array_equal(released.v_world, 0.0)
    np.testing.assert_array_equal(released.omega_world, 0.0)


def test_gripping_operator_hands_off_until_the_grip():
    arm = make_cooperative_arm("targeting", "plane", 1, grip_s=0.5)
    x = GripInputs(arm.scene.p0, arm.scene.R0[:, 2])
    before = arm.operator.step(0.49, x)
    after = arm.operator.step(0.5, x)
    assert not before.deadman and not np.any(before.force_world)
    assert after.deadman and np.linalg.norm(after.force_world) > 0.0


def test_kinematic_controller_needs_the_tool_axis_and_refuses_another_task():
    from trocar.sim.cooperative import ControllerInputs, HandWrench

    scene = make_scene("alignment", "plane", np.random.default_rng(0))
    ctrl = controller_for_fixture(scene, "alignment", FixtureGains())
    w = HandWrench(np.array([0.2, 0.0, -0.3]), np.array([0.0, 0.005, 0.0]))
    out = ctrl.step(0.0, ControllerInputs(w, None, scene.p0, None))
    np.testing.assert_array_equal(out.v_world, 0.0)  # no axis: hold still
    out = ctrl.step(0.01, ControllerInputs(w, None, scene.p0, scene.R0[:, 2]))
    assert np.linalg.norm(out.omega_world) > 0.0
    with pytest.raises(ValidationError, match="bench's task 'alignment'"):
        controller_for_fixture(scene, "targeting", FixtureGains())
    with pytest.raises(ValidationError, match="free.*surface_following.*alignment.*targeting"):
        controller_for_fixture(scene, "gentle", FixtureGains())


def test_twin_fixture_beats_free_motion_in_alignment_and_tares_the_bias():
    fx = run_cooperative_twin("alignment", "alignment", seed=0, duration_s=4.0)
    free = run_cooperative_twin("alignment", "free", seed=0, duration_s=4.0)
    assert fx["measure"]["unit"] == "deg"
    assert fx["measure"]["final_error"] < 0.5 < free["measure"]["final_error"]
    # 50 noisy readings: the tare is within a few sigma/sqrt(50) of the bias
    np.testing.assert_allclose(fx["bias_sensor"][:3], HandleModel().bias_sensor[:3], atol=0.01)
