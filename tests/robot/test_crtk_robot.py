"""The robot interface's forces, twists and joint efforts (CRTK measured_cf, servo_cf, servo_cv, servo_jf): every
backend says what it offers and refuses the rest by name; IgtlRobot speaks them over OpenIGTLink as sawOpenIGTLink
maps them, against a loopback robot (tests/robot/_crtk_peer.py); and the whole conformance suite passes over an
IgtlRobot of sawOpenIGTLink-named devices."""

from __future__ import annotations

import time

import numpy as np
import pytest
from _crtk_peer import CrtkRobotPeer
from _peers import FakeClock, IgtlRobotPeer, emulated_chain

# the conformance suite, collected here again with this module's fixture ``h``: a CRTK-named IgtlRobot
from test_conformance import (  # noqa: F401
    test_a_lost_peer_is_a_fault_and_commands_are_refused,
    test_a_newer_command_supersedes_a_move,
    test_bad_poses_are_refused_and_change_nothing,
    test_close_disables_and_refuses,
    test_disable_holds_and_refuses_motion,
    test_enable_holds_the_present_pose_with_valid_stamped_values,
    test_fault_holds_refuses_and_enable_acknowledges,
    test_home_requires_enabled_and_leaves_the_robot_homed_and_enabled,
    test_joint_space,
    test_move_cp_handle_is_busy_then_reaches_the_goal,
    test_pause_holds_and_resume_accepts_commands_again,
    test_servo_cp_is_followed_and_setpoint_reported,
    test_starts_disabled_and_refuses_motion,
)

from trocar.errors import ValidationError
from trocar.geometry import matrix_from_axis_angle
from trocar.io.igtl import CRTK_COMMANDS, CrtkDevices, IgtlRobot
from trocar.system import OperatingState, RobotCapabilityError, RobotStateError, StampedWrench
from trocar.system._robot import COMMAND_HOOKS

FORCES = ("measured_cf", "servo_cf", "servo_cv", "servo_jf")
ALL = tuple(CRTK_COMMANDS)


def _wait(cond, timeout_s=2.0):
    t0 = time.monotonic()
    while not cond() and time.monotonic() - t0 < timeout_s:
        time.sleep(0.002)
    return cond()


def _run(robot, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        time.sleep(0.005)
        robot.update()


class CrtkHarness:
    """The conformance suite's harness for an IgtlRobot of ``arm/<command>`` devices (three prismatic joints)."""

    tol_m = 3e-4

    def __init__(self):
        self.peer = CrtkRobotPeer("arm", ALL)
        self.robot = IgtlRobot(
            self.peer.address, devices=self.peer.devices, joint_names=("x", "y", "z"), joint_units=("m", "m", "m")
        ).connect()

    def advance(self, dt):
        _run(self.robot, dt)

    def lose_peer(self):
        self.peer.close()
        return True

    def close(self):
        self.robot.close()
        self.peer.close()


@pytest.fixture
def h():
    harness = CrtkHarness()
    yield harness
    harness.close()


@pytest.fixture
def arm():
    peer = CrtkRobotPeer("arm", ALL)
    T = np.eye(4)
    T[:3, :3] = matrix_from_axis_angle([0.0, 0.0, 1.0], np.pi / 2)  # the robot's base x is the world's y
    robot = IgtlRobot(
        peer.address,
        devices=peer.devices,
        joint_names=("x", "y", "z"),
        joint_units=("m", "m", "m"),
        T_world_tracker=T,
    )
    yield peer, robot
    robot.close()
    peer.close()


# ---------------------------------------------------------------------- what each backend offers
def test_every_backend_says_what_it_offers_and_refuses_the_rest_by_name():
    from trocar.hardware.dxl_robot import DynamixelRobot
    from trocar.hardware.kinematics import EXAMPLE_ARM
    from trocar.sim.robot import SimulatedWristRobot

    clock = FakeClock()
    sim = SimulatedWristRobot(clock=clock, sleep=clock.advance)
    assert sim.capabilities == {"measured_cp", "servo_cp", "move_cp", "measured_js", "servo_jp", "move_jp"}
    flexion = IgtlRobot("igtl://127.0.0.1:1")
    assert flexion.capabilities == {"measured_cp", "servo_cp", "move_cp"}
    emu = emulated_chain(np.zeros(3)).start()
    try:
        dxl = DynamixelRobot(emu.port_name, ids=(1, 2, 3), home_deg=[180.0] * 3, homing_pace=False)
        assert dxl.capabilities == {"measured_js", "servo_jp", "move_jp"}  # no kinematics: no Cartesian commands
        assert DynamixelRobot(emu.port_name, kinematics=EXAMPLE_ARM).capabilities >= {"servo_cp", "measured_cp"}
        assert dxl.joint_effort_units == ("A",) * 3  # its effort is the motor current
        for robot, backend in ((sim, "SimulatedWristRobot"), (flexion, "IgtlRobot"), (dxl, "DynamixelRobot")):
            with pytest.raises(RobotCapabilityError, match=rf"\({backend}\) offers no measured_cf .it needs a force"):
                robot.measured_cf()
            with pytest.raises(RobotCapabilityError, match="offers no servo_cv .it needs Cartesian velocity"):
                robot.servo_cv([0.0, 0.0, 0.0])
            with pytest.raises(RobotCapabilityError, match="offers no servo_jf .it needs joint effort"):
                robot.servo_jf(np.zeros(max(1, len(robot.joint_names))))
            with pytest.raises(RobotCapabilityError, match="offers no servo_cf"):
                robot.servo_cf([0.0, 0.0, 1.0])
            assert not robot.last_measured_cf.valid and np.isnan(robot.last_measured_cf.force_world_n).all()
            assert robot.operating_state is OperatingState.DISABLED  # nothing changed
        with pytest.raises(RobotCapabilityError, match=r"measured_cp needs --kinematics"):
            dxl.measured_cp()
        assert "IgtlRobot(devices=CrtkDevices(..., servo_jf=" in str(_raises(flexion.servo_jf, [0.0]))
        dxl.close()
    finally:
        emu.stop()
    assert sim.joint_effort_units == ("N", "N", "N") and set(COMMAND_HOOKS) >= set(FORCES)


def _raises(fn, *args):
    with pytest.raises(RobotCapabilityError) as info:
        fn(*args)
    return info.value


def test_a_command_of_the_wrong_kind_is_refused_before_the_state_is_checked():
    """Capability first, then the values, then the state: a disabled robot still says it has no servo_jf."""
    peer = CrtkRobotPeer("haptic", ("measured_js", "servo_jf"), joint_units=("rad",) * 3)
    robot = IgtlRobot(peer.address, devices=peer.devices, joint_names=("pitch", "yaw", "insertion"))
    try:
        assert robot.capabilities == {"measured_js", "servo_jf"}
        assert robot.joint_effort_units == ("N*m",) * 3
        with pytest.raises(RobotCapabilityError, match=r"offers no measured_cp .* it offers measured_js, servo_jf"):
            robot.measured_cp()
        with pytest.raises(ValidationError, match=r"effort with shape \(3,\)"):
            robot.servo_jf([0.0, 0.0])
        with pytest.raises(RobotStateError, match="ENABLED for servo_jf, got DISABLED"):
            robot.servo_jf([0.0, 0.0, 0.0])
        assert not robot.last_measured_cp.valid  # a read without a pose device is invalid, not an error
    finally:
        robot.close()
        peer.close()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(devices=CrtkDevices.namespace("haptic", ["measured_js"])), "joint_names for the measured_js"),
        (dict(devices=CrtkDevices.namespace("arm", ["servo_cv"])), "a measured device"),
        (dict(devices=CrtkDevices(), measured_device="X"), "devices or measured_device"),
        (
            dict(devices=CrtkDevices.namespace("a", ["measured_js"]), joint_names=("q",), joint_units=("deg",)),
            "joint_units one of 'rad' or 'm'",
        ),
        (dict(devices=CrtkDevices(measured_cp="RobotCommand")), "command_device apart from the CRTK devices"),
    ],
)
def test_igtl_robot_configuration_is_checked(kwargs, match):
    with pytest.raises(ValidationError, match=match):
        IgtlRobot("igtl://127.0.0.1:1", **kwargs)


# ---------------------------------------------------------------------- the cooperative arm: wrench in, twist out
def test_measured_cf_is_the_handle_wrench_rotated_into_the_world(arm):
    peer, robot = arm
    robot.enable()
    w = robot.measured_cf()
    assert isinstance(w, StampedWrench) and w.valid and 0 < w.t_s <= time.monotonic()
    # at rest the spring is slack: the sensor's bias alone, base x -> world y, base y -> world -x
    np.testing.assert_allclose(w.force_world_n, [0.2, 0.3, 0.1], atol=2e-3)
    np.testing.assert_allclose(w.torque_world_nm, [0.02, 0.01, 0.005], atol=1e-9)
    assert robot.last_measured_cf.t_s == w.t_s  # the read without side effects: the same sample


def test_servo_cv_moves_at_the_twist_until_it_stops_and_disable_sends_a_zero_twist(arm):
    peer, robot = arm
    robot.enable()
    p0 = robot.measured_cp().p_world.copy()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.4:  # 100 Hz, as the admittance loop
        robot.servo_cv([0.0, 0.01, 0.0], [0.0, 0.0, 0.0])  # 10 mm/s along the world's y: the base's x
        time.sleep(0.01)
    assert robot.setpoint_cv().valid and robot.setpoint_cv().v_world_m_s.tolist() == [0.0, 0.01, 0.0]
    sent = peer.commands_of("servo_cv")
    assert len(sent) >= 20
    np.testing.assert_allclose(sent[-1].v_world_m_s, [0.01, 0.0, 0.0], atol=1e-15)  # base frame on the wire
    _run(robot, 0.4)  # no more commands: the robot's watchdog stops it after 0.1 s; the PD loop settles
    p1 = robot.measured_cp().p_world
    assert 0.003 < p1[1] - p0[1] < 0.0055 and abs(p1[0] - p0[0]) < 3e-4  # 4 mm in 0.4 s, minus the lag
    f = robot.measured_cf().force_world_n
    assert f[1] < -0.5  # the handle's spring pulls back against the motion (200 N/m x 4 mm)
    n = len(peer.commands_of("servo_cv"))
    robot.disable()
    assert _wait(lambda: len(peer.commands_of("servo_cv")) > n)
    assert np.array_equal(peer.commands_of("servo_cv")[-1].v_world_m_s, np.zeros(3))  # the hold: a zero twist
    with pytest.raises(RobotStateError, match="got DISABLED"):
        robot.servo_cv([0.0, 0.01, 0.0])


def test_servo_cf_goes_out_and_a_fault_sends_a_zero_wrench(arm):
    peer, robot = arm
    robot.enable()
    robot.servo_cf([0.0, 1.5, 0.0], [0.0, 0.0, 0.1])
    assert _wait(lambda: any(np.allclose(w.force_world_n, [1.5, 0, 0]) for w in peer.commands_of("servo_cf")))
    assert robot.setpoint_cf().force_world_n.tolist() == [0.0, 1.5, 0.0]
    robot.fault("wall lost")
    assert _wait(lambda: np.array_equal(peer.commands_of("servo_cf")[-1].force_world_n, np.zeros(3)))


# ---------------------------------------------------------------------- the haptic device: joints in, efforts out
def test_servo_jf_goes_out_in_n_m_and_comes_back_as_the_measured_effort():
    peer = CrtkRobotPeer("haptic", ("measured_js", "servo_jf"), rate_hz=1000.0, joint_units=("rad",) * 3)
    robot = IgtlRobot(peer.address, devices=peer.devices, joint_names=("pitch", "yaw", "insertion"))
    try:
        robot.enable()
        js = robot.measured_js()
        assert js.valid and js.position.shape == (3,) and np.isfinite(js.velocity).all()
        assert _wait(lambda: len(peer.commands_of("servo_jf")) == 1)
        assert not np.any(peer.commands_of("servo_jf")[0].effort)  # the hold at enable: zero efforts
        tau = np.array([0.012, -0.034, 0.056])
        robot.servo_jf(tau)
        assert np.isnan(robot.setpoint_js().position).all() and robot.setpoint_js().effort.tolist() == tau.tolist()
        assert _wait(lambda: robot.measured_js().effort.tolist() == tau.tolist())  # float64 on the wire: exact
        assert peer.refused == 0 and peer.malformed == 0
        robot.disable()
        assert _wait(lambda: not np.any(peer.commands_of("servo_jf")[-1].effort))  # the hold: zero efforts
    finally:
        robot.close()
        peer.close()


def test_silence_of_any_measured_device_is_a_fault():
    peer = CrtkRobotPeer("haptic", ("measured_js", "servo_jf"), rate_hz=500.0, joint_units=("rad",) * 3)
    robot = IgtlRobot(peer.address, devices=peer.devices, joint_names=("q1", "q2", "q3"), peer_timeout_s=0.05)
    try:
        robot.enable()
        peer.streaming = False
        assert _wait(lambda: robot.operating_state is OperatingState.FAULT)
        assert "no valid haptic/measured_js for" in robot.fault_reason and "peer timeout 50 ms" in robot.fault_reason
        with pytest.raises(RobotStateError, match="got FAULT"):
            robot.servo_jf([0.0, 0.0, 0.0])
    finally:
        robot.close()
        peer.close()


def test_an_efforts_command_without_authority_is_refused_by_the_robot():
    peer = CrtkRobotPeer("haptic", ("measured_js", "servo_jf"), joint_units=("rad",) * 3)
    holder = IgtlRobot(peer.address, devices=peer.devices, joint_names=("a", "b", "c"), client_name="holder")
    intruder = IgtlRobot(
        peer.address, devices=peer.devices, joint_names=("a", "b", "c"), authority="none", client_name="other"
    )
    try:
        holder.enable()
        intruder.enable()  # authority "none": no claim; its commands carry no token
        n = len(peer.commands_of("servo_jf"))
        intruder.servo_jf([1.0, 1.0, 1.0])
        assert _wait(lambda: peer.refused >= 1)
        assert len(peer.commands_of("servo_jf")) == n  # not applied
        assert _wait(lambda: holder.operating_state is OperatingState.FAULT)  # the holder is told: a fault
        assert "another client commanded the robot" in holder.fault_reason
    finally:
        intruder.close()
        holder.close()
        peer.close()


def test_the_flexion_robot_still_speaks_its_two_devices():
    """The default IgtlRobot (trocar bench-sim's flexion bench) is unchanged: WristToTracker in, WristTargetToTracker
    out, nothing else sent (no zero twist or effort on enable)."""
    peer = IgtlRobotPeer()
    robot = IgtlRobot(peer.address)
    try:
        robot.enable()
        assert robot.devices == CrtkDevices() and robot.measured_device == "WristToTracker"
        assert _wait(lambda: len(peer.received) >= 1)  # the hold at enable
        m = robot.measured_cp()
        robot.servo_cp(m.T_world_tool)
        assert _wait(lambda: len(peer.received) >= 2)
        assert set(peer.strings) == {"ENABLE"}
    finally:
        robot.close()
        peer.close()
