"""The Dynamixel backend on an emulated MX-106 chain: sensorless homing of every joint, torque off on
disable and fault, a stalled bus, a tripped bus watchdog, joint limits; the example kinematics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _peers import emulated_chain

from trocar.bench import (
    DynamixelRobot,
    OperatingState,
    RobotCapabilityError,
    RobotStateError,
    open_robot,
)
from trocar.calibration.homing import HomingConfig
from trocar.devices.dynamixel import MX106
from trocar.errors import ValidationError
from trocar.hardware.kinematics import EXAMPLE_ARM, ElbowArm, load_kinematics

Q0 = np.array([0.2, 0.1, -0.7])


@pytest.fixture
def chain():
    emu = emulated_chain(Q0).start()
    yield emu
    emu.stop()


def _home_chain(ids):
    # one contact pair per joint (pairs=1) to keep the test short; the straight sheath's contact current (Yi 4.2.3)
    emu = emulated_chain(Q0[: len(ids)], dxl_ids=ids).start()
    try:
        r = DynamixelRobot(
            emu.port_name, ids=ids, homing=HomingConfig(pairs=1, contact_current_a=1.2), homing_pace=False
        )
        r.enable()
        assert not r.is_homed
        with pytest.raises(RobotStateError, match="homed for servo_jp"):
            r.servo_jp(np.zeros(len(ids)))
        assert r.home().succeeded and r.is_homed
        err_deg = np.degrees(r.home_rad) - [s.true_home_deg() for s in emu.servos]
        assert np.all(np.abs(err_deg) < 0.3), err_deg  # the homing study's accuracy class
        assert r.operating_state is OperatingState.ENABLED and all(s.torque_enabled for s in emu.servos)
        # back in operation: the operating goal current, watchdogs re-armed
        assert all(s.goal_current_a == pytest.approx(1.5, abs=0.004) and s.bus_watchdog == 5 for s in emu.servos)
        js = r.measured_js()
        assert js.valid and np.all(np.abs(js.position) < math.radians(3.0))  # it settled at the home
        assert r.move_jp(np.full(len(ids), 0.1)).wait(5.0)
    finally:
        r.close()
        emu.stop()


def test_home_runs_the_sensorless_homing_on_every_joint_of_a_chain():
    _home_chain((1, 2))


def test_joints_come_from_each_servo_of_the_chain(chain):
    r = DynamixelRobot(chain.port_name, ids=(1, 2, 3), kinematics=EXAMPLE_ARM, home_deg=[180.0] * 3, homing_pace=False)
    r.enable()
    js = r.measured_js()
    # each joint reads its own test bed (the sync read's answers in id order); encoder quantisation 0.088 deg + backlash
    assert np.allclose(js.position, Q0, atol=math.radians(1.0))
    goal = Q0 + np.radians([5.0, -4.0, 3.0])
    assert r.move_jp(goal).wait(5.0)
    motor_deg = np.array([math.degrees(s.bench.q_motor) for s in chain.servos])
    assert np.allclose(motor_deg - 180.0, np.degrees(goal), atol=0.5)
    assert np.allclose(r.measured_cp().T_world_tool, EXAMPLE_ARM.forward(r.measured_js().position))
    r.close()


def test_disable_and_fault_switch_torque_off_on_every_joint(chain):
    r = DynamixelRobot(chain.port_name, ids=(1, 2, 3), kinematics=EXAMPLE_ARM, home_deg=[180.0] * 3, homing_pace=False)
    r.enable()
    assert all(s.torque_enabled for s in chain.servos)
    r.disable()
    assert not any(s.torque_enabled for s in chain.servos) and r.torque_off_confirmed
    r.enable()
    r.pause()
    assert all(s.torque_enabled for s in chain.servos)  # pause holds with torque on
    r.resume()
    r.fault("safety monitor: tracking error")
    assert not any(s.torque_enabled for s in chain.servos)
    assert not r.setpoint_js().valid
    r.enable()
    assert all(s.torque_enabled for s in chain.servos) and r.operating_state is OperatingState.ENABLED
    r.close()
    assert not any(s.torque_enabled for s in chain.servos)


def test_a_stalled_bus_is_a_fault_and_the_torque_off_is_not_confirmed(chain):
    r = DynamixelRobot(chain.port_name, ids=(1, 2, 3), home_deg=[180.0] * 3, retries=1, homing_pace=False)
    r.enable()
    chain.stalled = True
    assert r.update() is OperatingState.FAULT
    assert "sync read" in r.fault_reason and "servo ids [1, 2, 3]" in r.fault_reason
    assert r.torque_off_confirmed is False  # the servos' bus watchdog is what stops them now
    with pytest.raises(Exception, match="could not be enabled"):
        r.enable()
    chain.stalled = False
    r.enable()
    assert r.operating_state is OperatingState.ENABLED
    r.close()


def test_a_tripped_bus_watchdog_is_a_fault(chain):
    r = DynamixelRobot(chain.port_name, ids=(1, 2, 3), home_deg=[180.0] * 3, check_every=1, homing_pace=False)
    r.enable()
    chain.servos[1]._put(MX106.BUS_WATCHDOG, -1)  # as the emulator does when no instruction came in time
    assert r.update() is OperatingState.FAULT
    assert "servo id 2: bus watchdog tripped" in r.fault_reason
    r.close()


def test_joint_limits_and_unreachable_poses_are_refused_before_sending(chain):
    r = DynamixelRobot(chain.port_name, ids=(1, 2, 3), kinematics=EXAMPLE_ARM, home_deg=[180.0] * 3, homing_pace=False)
    r.enable()
    goals_before = [s._get(MX106.GOAL_POSITION) for s in chain.servos]
    with pytest.raises(ValidationError, match=r"q\[1\] \(shoulder\) in \[-50.0, 50.0\] deg, got 57.30 deg"):
        r.servo_jp([0.0, 1.0, 0.0])
    far = np.eye(4)
    far[:3, 3] = [0.5, 0.0, 0.05]
    with pytest.raises(ValidationError, match="within the arm's reach"):
        r.servo_cp(far)
    goals_after = [s._get(MX106.GOAL_POSITION) for s in chain.servos]
    assert goals_after == goals_before
    r.close()


def test_without_kinematics_cartesian_commands_are_not_offered(chain):
    r = DynamixelRobot(chain.port_name, ids=(1, 2, 3), home_deg=[180.0] * 3, homing_pace=False)
    r.enable()
    with pytest.raises(RobotCapabilityError, match="needs --kinematics"):
        r.measured_cp()
    with pytest.raises(RobotCapabilityError, match="needs --kinematics"):
        r.servo_cp(np.eye(4))
    r.close()


def test_constructor_checks_its_arguments():
    with pytest.raises(ValidationError, match="kinematics with 2 joints"):
        DynamixelRobot("/dev/null", ids=(1, 2), kinematics=EXAMPLE_ARM)
    with pytest.raises(ValidationError, match="distinct servo ids"):
        DynamixelRobot("/dev/null", ids=(1, 1, 2))
    with pytest.raises(ValidationError, match="home_deg with 3 finite"):
        DynamixelRobot("/dev/null", home_deg=[180.0, np.nan, 180.0])
    with pytest.raises(ValidationError, match="goal_current_a"):
        DynamixelRobot("/dev/null", goal_current_a=9.0)
    r = open_robot("dxl:/dev/does-not-exist", ids=(1,))
    assert isinstance(r, DynamixelRobot) and r.name == "dxl:/dev/does-not-exist"
    with pytest.raises(Exception, match="could not be enabled: cannot open port /dev/does-not-exist"):
        r.enable()
    assert r.operating_state is OperatingState.FAULT


# ---------------------------------------------------------------------- the example kinematics
def test_example_arm_forward_at_the_stretched_configuration():
    T = EXAMPLE_ARM.forward([0.0, 0.0, 0.0])
    assert np.allclose(T[:3, 3], [0.18, 0.0, 0.05]) and np.allclose(T[:3, :3], np.eye(3))
    T = EXAMPLE_ARM.forward([math.pi / 2, 0.0, 0.0])  # yaw 90 deg: along +y, tool x along +y
    assert np.allclose(T[:3, 3], [0.0, 0.18, 0.05]) and np.allclose(T[:3, 0], [0.0, 1.0, 0.0])
    T = EXAMPLE_ARM.forward([0.0, math.pi / 2, -math.pi / 2])  # upper arm up, forearm level
    assert np.allclose(T[:3, 3], [0.08, 0.0, 0.15])


def test_example_arm_inverse_inverts_forward_on_both_elbow_branches():
    rng = np.random.default_rng(4)
    for _ in range(200):
        q = rng.uniform(-0.85, 0.85, 3)
        q[2] = math.copysign(max(abs(q[2]), 0.05), q[2])  # away from the stretched singularity
        T = EXAMPLE_ARM.forward(q)
        q_back = EXAMPLE_ARM.inverse(T, q)
        assert np.allclose(q_back, q, atol=1e-9)
        assert np.allclose(EXAMPLE_ARM.forward(q_back), T, atol=1e-12)


def test_example_arm_position_jacobian_matches_central_differences_of_inverse():
    # the inverse is a local inverse of the position map: d(FK o IK)/dp = I, by central differences
    q = np.array([0.2, 0.1, -0.7])
    T = EXAMPLE_ARM.forward(q)
    h = 1e-6
    J = np.empty((3, 3))
    for k in range(3):
        Tp, Tm = T.copy(), T.copy()
        Tp[k, 3] += h
        Tm[k, 3] -= h
        J[:, k] = (
            EXAMPLE_ARM.forward(EXAMPLE_ARM.inverse(Tp, q))[:3, 3]
            - EXAMPLE_ARM.forward(EXAMPLE_ARM.inverse(Tm, q))[:3, 3]
        ) / (2 * h)
    assert np.allclose(J, np.eye(3), atol=1e-6)


def test_load_kinematics():
    assert load_kinematics("trocar.hardware.kinematics:EXAMPLE_ARM") is EXAMPLE_ARM
    assert isinstance(load_kinematics("trocar.hardware.kinematics:ElbowArm"), ElbowArm)
    with pytest.raises(ValidationError, match="module:attribute"):
        load_kinematics("EXAMPLE_ARM")
    with pytest.raises(ValidationError, match="module 'no_such_module' to be importable"):
        load_kinematics("no_such_module:X")
    with pytest.raises(ValidationError, match="attribute 'NOPE'"):
        load_kinematics("trocar.hardware.kinematics:NOPE")
    with pytest.raises(ValidationError, match="without joint_names, forward, inverse"):
        load_kinematics("math:pi")
