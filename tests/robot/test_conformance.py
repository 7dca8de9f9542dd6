"""One conformance test of the CRTK-named robot interface, run over every backend: the simulated
wrist (a fake clock), a robot behind a loopback OpenIGTLink server (real sockets, wall clock) and a
chain of three emulated MX-106 on one pseudo-terminal (dynamixel-sdk, lockstep physics)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from _peers import FakeClock, IgtlRobotPeer, emulated_chain

from trocar.bench import (
    DynamixelRobot,
    IgtlRobot,
    OperatingState,
    RobotCapabilityError,
    RobotStateError,
    SimulatedWristRobot,
)
from trocar.errors import ValidationError

Q_START = np.array([0.2, 0.1, -0.7])  # the example arm's start (rad from each joint's home)


class SimHarness:
    tol_m = 2e-4

    def __init__(self):
        self.clock = FakeClock()
        self.robot = SimulatedWristRobot([0.05, 0.0, 0.1], clock=self.clock, sleep=self.clock.advance)

    def advance(self, dt):
        self.clock.advance(dt)
        self.robot.update()

    def lose_peer(self):
        return False

    def close(self):
        self.robot.close()


class IgtlHarness:
    tol_m = 3e-4

    def __init__(self):
        self.peer = IgtlRobotPeer()
        self.robot = IgtlRobot(self.peer.address, command_device="RobotCommand").connect()

    def advance(self, dt):
        end = time.monotonic() + dt
        while time.monotonic() < end:
            time.sleep(0.005)
            self.robot.update()

    def lose_peer(self):
        self.peer.close()
        return True

    def close(self):
        self.robot.close()
        self.peer.close()


class DxlHarness:
    tol_m = 1.5e-3  # joint tolerance 0.5 deg at 0.18 m reach

    def __init__(self):
        from trocar.hardware.kinematics import EXAMPLE_ARM

        self.emu = emulated_chain(Q_START).start()
        # a saved calibration: the test beds' true homes (sensorless homing is tested in test_dxl_robot.py)
        self.robot = DynamixelRobot(
            self.emu.port_name, ids=(1, 2, 3), kinematics=EXAMPLE_ARM, home_deg=[180.0] * 3, homing_pace=False
        ).connect()

    def advance(self, dt):
        for _ in range(max(1, int(round(dt / self.emu.step_s)))):  # lockstep: each state read advances step_s
            self.robot.update()

    def lose_peer(self):
        self.emu.stalled = True
        return True

    def close(self):
        self.robot.close()
        self.emu.stop()


HARNESSES = {"sim": SimHarness, "igtl": IgtlHarness, "dxl": DxlHarness}


@pytest.fixture(params=list(HARNESSES))
def h(request):
    harness = HARNESSES[request.param]()
    yield harness
    harness.close()


def _offset(T, d_m):
    T = np.array(T)
    T[:3, 3] = T[:3, 3] + np.asarray(d_m)
    return T


def _enabled(h):
    h.robot.enable()
    if not h.robot.is_homed:
        assert h.robot.home().wait(5.0)
    return h.robot.measured_cp()


def _dist(a, b):
    return float(np.linalg.norm(np.asarray(a)[:3, 3] - np.asarray(b)[:3, 3]))


def test_starts_disabled_and_refuses_motion(h):
    r = h.robot
    assert r.operating_state is OperatingState.DISABLED
    assert not r.setpoint_cp().valid and r.setpoint_cp().t_s == 0.0
    with pytest.raises(RobotStateError, match=r"ENABLED for servo_cp, got DISABLED"):
        r.servo_cp(np.eye(4) if not r.measured_cp().valid else r.measured_cp().T_world_tool)


def test_enable_holds_the_present_pose_with_valid_stamped_values(h):
    m0 = _enabled(h)
    r = h.robot
    assert r.operating_state is OperatingState.ENABLED and r.is_homed and r.fault_reason is None
    assert m0.valid and m0.t_s > 0
    R = m0.T_world_tool[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-5) and np.allclose(m0.T_world_tool[3], [0, 0, 0, 1])
    h.advance(0.3)
    m1 = r.measured_cp()
    assert m1.t_s > m0.t_s
    assert _dist(m1.T_world_tool, m0.T_world_tool) < h.tol_m  # holding: nothing commanded, nothing moved


def test_servo_cp_is_followed_and_setpoint_reported(h):
    m0 = _enabled(h)
    r = h.robot
    target = _offset(m0.T_world_tool, [0.008, -0.006, 0.004])
    t_before = r.setpoint_cp().t_s
    r.servo_cp(target)
    sp = r.setpoint_cp()
    assert sp.valid and sp.t_s >= t_before
    assert _dist(sp.T_world_tool, target) < 1e-9 or isinstance(r, DynamixelRobot)  # dxl: the FK of the commanded joints
    assert _dist(sp.T_world_tool, target) < h.tol_m
    assert _dist(r.measured_cp().T_world_tool, target) > 0.002  # not there yet (10.8 mm away)
    h.advance(1.0)
    assert _dist(r.measured_cp().T_world_tool, target) < h.tol_m


def test_move_cp_handle_is_busy_then_reaches_the_goal(h):
    m0 = _enabled(h)
    r = h.robot
    goal = _offset(m0.T_world_tool, [0.005, 0.004, 0.0])
    handle = r.move_cp(goal)
    assert handle.is_busy and r.is_busy
    assert handle.wait(5.0) is True
    assert not handle.is_busy and handle.succeeded and not r.is_busy
    assert _dist(r.measured_cp().T_world_tool, goal) < h.tol_m


def test_a_newer_command_supersedes_a_move(h):
    m0 = _enabled(h)
    r = h.robot
    handle = r.move_cp(_offset(m0.T_world_tool, [0.006, 0.0, 0.0]))
    r.servo_cp(_offset(m0.T_world_tool, [0.0, 0.004, 0.0]))
    assert not handle.is_busy and handle.aborted and not handle.succeeded
    assert handle.wait(0.1) is False


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.eye(3), r"T_world_tool with shape \(4, 4\)"),
        (np.full((4, 4), np.nan), r"T_world_tool to be finite"),
        (np.diag([1.1, 1.0, 1.0, 1.0]), r"T_world_tool\[:3, :3\] to be orthonormal"),
        (np.diag([-1.0, 1.0, 1.0, 1.0]), r"proper rotation"),
        ("pose", r"T_world_tool to be a numeric array"),
    ],
)
def test_bad_poses_are_refused_and_change_nothing(h, bad, match):
    _enabled(h)
    r = h.robot
    sp = r.setpoint_cp()
    with pytest.raises(ValidationError, match=match):
        r.servo_cp(bad)
    with pytest.raises(ValidationError, match=match):
        r.move_cp(bad)
    after = r.setpoint_cp()
    assert after.t_s == sp.t_s and (not sp.valid or np.array_equal(after.T_world_tool, sp.T_world_tool))
    assert r.operating_state is OperatingState.ENABLED


def test_disable_holds_and_refuses_motion(h):
    m0 = _enabled(h)
    r = h.robot
    target = _offset(m0.T_world_tool, [0.010, 0.0, 0.0])
    r.servo_cp(target)
    h.advance(0.02)
    r.disable()
    assert r.operating_state is OperatingState.DISABLED
    with pytest.raises(RobotStateError, match="got DISABLED"):
        r.servo_cp(target)
    at_disable = r.measured_cp().T_world_tool
    h.advance(1.0)
    m = r.measured_cp().T_world_tool
    assert _dist(m, target) > 0.005  # it did not go on to the target
    assert _dist(m, at_disable) < 0.003  # it stopped within its braking distance


def test_pause_holds_and_resume_accepts_commands_again(h):
    m0 = _enabled(h)
    r = h.robot
    r.pause()
    assert r.operating_state is OperatingState.PAUSED
    with pytest.raises(RobotStateError, match="got PAUSED"):
        r.servo_cp(m0.T_world_tool)
    with pytest.raises(RobotStateError, match="ENABLED for pause"):
        r.pause()
    r.resume()
    assert r.operating_state is OperatingState.ENABLED
    target = _offset(m0.T_world_tool, [0.0, 0.0, 0.003])
    assert r.move_cp(target).wait(5.0)


def test_fault_holds_refuses_and_enable_acknowledges(h):
    m0 = _enabled(h)
    r = h.robot
    r.servo_cp(_offset(m0.T_world_tool, [0.010, 0.0, 0.0]))
    r.fault("tracking error 4.1 mm > 3 mm")
    assert r.operating_state is OperatingState.FAULT
    assert r.fault_reason == "tracking error 4.1 mm > 3 mm"
    with pytest.raises(RobotStateError, match=r"got FAULT \(tracking error 4.1 mm > 3 mm\)"):
        r.servo_cp(m0.T_world_tool)
    h.advance(0.5)
    assert _dist(r.measured_cp().T_world_tool, m0.T_world_tool) < 0.006  # held, not at the target 10 mm away
    r.enable()
    assert r.operating_state is OperatingState.ENABLED and r.fault_reason is None
    assert r.move_cp(_offset(r.measured_cp().T_world_tool, [0.0, 0.002, 0.0])).wait(5.0)


def test_a_lost_peer_is_a_fault_and_commands_are_refused(h):
    m0 = _enabled(h)
    r = h.robot
    if not h.lose_peer():
        pytest.skip(f"{r.name} has no peer to lose")
    t0 = time.monotonic()
    while r.operating_state is not OperatingState.FAULT and time.monotonic() - t0 < 2.0:
        time.sleep(0.002)
    assert r.operating_state is OperatingState.FAULT
    assert r.fault_reason and r.name in r.fault_reason
    with pytest.raises(RobotStateError, match="got FAULT"):
        r.servo_cp(m0.T_world_tool)
    m = r.measured_cp()
    assert m.t_s <= m0.t_s + 3.0  # the last value keeps its old timestamp


def test_joint_space(h):
    _enabled(h)
    r = h.robot
    if not r.joint_names:
        with pytest.raises(RobotCapabilityError):
            r.servo_jp([0.0])
        with pytest.raises(RobotCapabilityError):
            r.measured_js()
        return
    n = len(r.joint_names)
    js = r.measured_js()
    assert js.valid and js.position.shape == (n,) and np.all(np.isfinite(js.position))
    assert len(r.joint_units) == n
    with pytest.raises(ValidationError, match=rf"q with shape \({n},\)"):
        r.servo_jp(np.zeros(n + 1))
    with pytest.raises(ValidationError, match="q to be finite"):
        r.servo_jp(np.full(n, np.nan))
    step = 0.003 if r.joint_units[0] == "m" else math.radians(3.0)
    goal = js.position + step
    handle = r.move_jp(goal)
    assert handle.wait(5.0)
    assert r.setpoint_js().valid and np.allclose(r.setpoint_js().position, goal)
    tol = r.position_tolerance_m if r.joint_units[0] == "m" else r.joint_tolerance_rad
    assert np.max(np.abs(r.measured_js().position - goal)) <= tol


def test_home_requires_enabled_and_leaves_the_robot_homed_and_enabled(h):
    r = h.robot
    with pytest.raises(RobotStateError, match="ENABLED for home, got DISABLED"):
        r.home()
    r.enable()
    if isinstance(r, DynamixelRobot):
        pytest.skip("the sensorless homing of a chain is tested in test_dxl_robot.py (seconds per joint)")
    handle = r.home()
    assert not handle.is_busy and handle.succeeded and handle.wait(0.0)
    assert r.is_homed and r.operating_state is OperatingState.ENABLED


def test_close_disables_and_refuses(h):
    m0 = _enabled(h)
    r = h.robot
    r.close()
    assert r.operating_state is OperatingState.DISABLED
    with pytest.raises(RobotStateError, match="closed"):
        r.servo_cp(m0.T_world_tool)
    r.close()  # twice is fine
