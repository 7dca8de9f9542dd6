"""The robot as blocks (``trocar.system.RobotStateSource``, ``RobotCommandSink``, ``RobotJointCommandSink``) over
the simulated wrist robot: the state read has no side effects, commands go out only while ENABLED, a safety
monitor's FAULT faults the robot, a refused setpoint is counted and named, and a diagram wires them like any
other block."""

from __future__ import annotations

import math

import numpy as np
import pytest

from trocar.control.safety import SafetyState
from trocar.errors import ValidationError
from trocar.sim.robot import SimulatedWristRobot
from trocar.system import (
    JointCommandInputs,
    OperatingState,
    RobotCommandInputs,
    RobotCommandSink,
    RobotJointCommandSink,
    RobotReadRequest,
    RobotStateSource,
)

P0 = np.array([0.1, 0.0, 0.05])


class _Clock:
    def __init__(self):
        self.t = 10.0

    def __call__(self):
        return self.t


@pytest.fixture
def robot():
    clock = _Clock()
    r = SimulatedWristRobot(P0, clock=clock, sleep=lambda s: None)
    r.clock = clock
    yield r
    r.close()


def test_the_state_source_reads_the_last_update_only(robot):
    src = RobotStateSource(robot, lambda t_robot_s: t_robot_s - 10.0)
    assert not math.isfinite(src.initial_output().t_wrist_s) and src.initial_output().q_joints.shape == (3,)
    robot.update()
    out = src.step(0.0, RobotReadRequest(0.0))
    assert np.allclose(out.p_wrist_world, P0) and out.t_wrist_s == 0.0 and out.sample_times_s == (0.0,)
    assert out.q_joints.shape == (3,) and out.operating_state is OperatingState.DISABLED
    robot.clock.t = 10.5  # time passes, but nothing reads the link: the same sample
    again = src.step(0.5, RobotReadRequest(0.5))
    assert again.t_wrist_s == 0.0
    src.step(0.5, RobotReadRequest(math.nan))  # the request's time only triggers the read
    src.reset()
    assert not math.isfinite(src.initial_output().t_wrist_s) and src.step(0.6, RobotReadRequest(0.6)).t_wrist_s == 0.0


def test_the_command_sink_sends_while_enabled_and_faults_on_a_monitor_fault(robot):
    sink = RobotCommandSink(robot, lambda: 1.25)
    target = P0 + np.array([0.001, 0.0, 0.0])
    ok = RobotCommandInputs(SafetyState.ENABLED, target, "", "")
    assert sink.step(0.0, ok).sent == 0  # disabled: nothing sent
    robot.enable()
    rep = sink.step(0.01, ok)
    assert rep.sent == 1 and rep.t_sent_s == 1.25 and np.allclose(robot.setpoint_cp().T_world_tool[:3, 3], target)
    bad = sink.step(0.02, RobotCommandInputs(SafetyState.ENABLED, np.array([np.nan, 0.0, 0.0]), "", ""))
    assert bad.failed == 1 and "robot:" in bad.fault_reason and robot.last_state is OperatingState.ENABLED
    fault = sink.step(0.03, RobotCommandInputs(SafetyState.FAULT, target, "fault", "tracking error 12 mm on x"))
    assert robot.last_state is OperatingState.FAULT and fault.sent == 1
    assert robot.fault_reason == "safety monitor: tracking error 12 mm on x"
    assert fault.fault_reason == bad.fault_reason  # the first cause is the one reported
    sink.reset()
    assert sink.step(0.04, ok) == sink.initial_output()  # in FAULT: nothing sent until re-enabled


def test_the_joint_sink_sends_servo_jp_and_refuses_a_wrong_length(robot):
    sink = RobotJointCommandSink(robot, lambda: 2.0)
    robot.enable()
    assert sink.step(0.0, JointCommandInputs(P0 + 1e-3)).sent == 1
    rep = sink.step(0.01, JointCommandInputs(np.zeros(2)))
    assert rep.failed == 1 and "q" in rep.fault_reason


def test_bad_arguments_name_themselves(robot):
    with pytest.raises(ValidationError, match="trocar.system.Robot"):
        RobotStateSource(object(), lambda t: t)
    with pytest.raises(ValidationError, match="to_time_s"):
        RobotStateSource(robot, None)
    with pytest.raises(ValidationError, match="now_s"):
        RobotCommandSink(robot, 3.0)
