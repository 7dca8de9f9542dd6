"""The OpenIGTLink backend against a robot on a loopback server: units and registration on the wire,
device names, TransformStatus, a flood of malformed messages, the peer timeout."""

from __future__ import annotations

import socket
import struct
import time

import numpy as np
import pytest
from _peers import IgtlRobotPeer

from trocar.bench import IgtlRobot, OperatingState, open_robot
from trocar.errors import ValidationError
from trocar.geometry import matrix_from_axis_angle


def _wait(cond, timeout_s=2.0):
    t0 = time.monotonic()
    while not cond() and time.monotonic() - t0 < timeout_s:
        time.sleep(0.002)
    return cond()


@pytest.fixture
def peer():
    p = IgtlRobotPeer(measured_device="ArmToBase", servo_device="ArmTargetToBase")
    yield p
    p.close()


def test_servo_cp_goes_out_in_the_trackers_frame_in_mm_and_measured_cp_comes_back_in_the_world(peer):
    T_world_tracker = np.eye(4)
    T_world_tracker[:3, :3] = matrix_from_axis_angle([0.0, 0.0, 1.0], 0.3)
    T_world_tracker[:3, 3] = [0.01, -0.02, 0.03]
    r = IgtlRobot(
        peer.address, measured_device="ArmToBase", servo_device="ArmTargetToBase", T_world_tracker=T_world_tracker
    )
    r.enable()
    m = r.measured_cp()
    p_tracker_m = peer.plant.p
    assert np.allclose(m.p_world, T_world_tracker[:3, :3] @ p_tracker_m + T_world_tracker[:3, 3], atol=1e-6)
    goal_world = m.T_world_tool.copy()
    goal_world[:3, 3] += [0.004, 0.0, -0.002]
    n0 = len(peer.received)
    r.servo_cp(goal_world)
    assert _wait(lambda: len(peer.received) > n0)
    sent_mm = peer.received[-1]
    expected = np.linalg.inv(T_world_tracker) @ goal_world
    assert np.allclose(sent_mm[:3, 3], expected[:3, 3] * 1e3, atol=1e-3)  # float32 on the wire: 1 um at 100 mm
    assert np.allclose(sent_mm[:3, :3], expected[:3, :3], atol=1e-6)
    assert r.move_cp(goal_world).wait(3.0)
    r.close()


def test_an_invalid_transform_status_makes_measured_cp_invalid_and_then_a_fault(peer):
    r = IgtlRobot(peer.address, measured_device="ArmToBase", servo_device="ArmTargetToBase", peer_timeout_s=0.1)
    r.enable()
    peer.status = "OUT_OF_VIEW"
    assert _wait(lambda: not r.measured_cp().valid)
    assert r.measured_cp().t_s == 0.0
    assert _wait(lambda: r.operating_state is OperatingState.FAULT)
    assert "no valid ArmToBase" in r.fault_reason
    peer.status = "OK"
    time.sleep(0.05)
    r.enable()
    assert r.operating_state is OperatingState.ENABLED
    r.close()


def test_silence_beyond_the_peer_timeout_is_a_fault_within_it(peer):
    r = IgtlRobot(peer.address, measured_device="ArmToBase", servo_device="ArmTargetToBase", peer_timeout_s=0.05)
    r.enable()
    peer.streaming = False
    t0 = time.monotonic()
    assert _wait(lambda: r.operating_state is OperatingState.FAULT, 1.0)
    dt = time.monotonic() - t0
    assert 0.04 < dt < 0.5, dt  # 50 ms timeout (plus one 144 Hz period and the loop's 2 ms polling)
    r.close()


def _raw_client(port):
    s = socket.create_connection(("127.0.0.1", port))
    return s


def test_a_flood_of_malformed_messages_changes_no_command(peer):
    from trocar.io.igtl import Message, Transform, encode

    r = IgtlRobot(peer.address, measured_device="ArmToBase", servo_device="ArmTargetToBase")
    r.enable()
    before = r.measured_cp().T_world_tool.copy()
    assert _wait(lambda: len(peer.received) == 1)  # enable's hold-here setpoint
    time.sleep(0.02)
    n_sent = len(peer.received)
    rng = np.random.default_rng(0)
    good = bytearray(encode(Message("ArmToBase", Transform(np.diag([1.0, 1.0, 1.0, 1.0])))))
    conn = peer.server.connections[0]
    bad = []
    for k in range(300):
        b = bytearray(good)
        if k % 3 == 0:
            b[-1 - int(rng.integers(0, 48))] ^= 0xFF  # body flipped: CRC fails
        elif k % 3 == 1:
            nan_T = struct.pack(">12f", *([float("nan")] * 12))
            b = bytearray(encode(Message("ArmToBase", Transform(np.eye(4)))))
            b[58:] = nan_T  # NaN body ...
            from trocar.io.igtl import crc64

            b[50:58] = struct.pack(">Q", crc64(bytes(b[58:])))  # ... with a right CRC: non-finite, refused
        else:
            scaled = np.diag([3.0, 1.0, 1.0, 1.0])
            b = bytearray(encode(Message("ArmToBase", Transform(scaled))))  # not rigid, refused
        bad.append(bytes(b))
    # fewer than the transport's max_consecutive_bad (64) in a row: each refused and counted, the link kept
    peer.server.send(b"".join(bad[:60]), to=conn)
    time.sleep(0.2)
    st = r.stats
    assert st["crc"] + st["non_rigid"] >= 58
    assert r.operating_state is OperatingState.ENABLED
    assert np.allclose(r.measured_cp().T_world_tool, before, atol=1e-4)  # still the robot's own pose (holding)
    assert len(peer.received) == n_sent  # nothing commanded by the flood
    # a run of 240 more: the link is broken; the client closes it, and a robot that lost its link FAULTs (holds)
    peer.server.send(b"".join(bad[60:]), to=conn)
    assert _wait(lambda: r.operating_state is OperatingState.FAULT)
    assert r.stats["bad_run"] >= 1 and "connection lost" in r.fault_reason
    assert len(peer.received) == n_sent  # nothing commanded by the flood (the fault's hold has no link to go out on)
    r.close()


def test_device_names_and_address_are_validated():
    with pytest.raises(ValidationError, match="--robot igtl://HOST:PORT"):
        IgtlRobot("tcp://localhost:1")
    with pytest.raises(ValidationError, match="servo_device"):
        IgtlRobot("igtl://127.0.0.1:18944", servo_device="A" * 21)
    with pytest.raises(ValidationError, match="measured_device"):
        IgtlRobot("igtl://127.0.0.1:18944", measured_device="")
    r = open_robot("igtl://127.0.0.1:1", connect_timeout_s=0.2)
    assert isinstance(r, IgtlRobot)
    with pytest.raises(
        Exception, match="no valid WristToTracker from igtl://127.0.0.1:1 within 0.2 s \\(not connected\\)"
    ):
        r.enable()
    assert r.operating_state is OperatingState.FAULT
    r.close()
    with pytest.raises(ValidationError, match="--robot sim, igtl://HOST:PORT or dxl:PORT"):
        open_robot("ur5")


def test_power_state_strings_when_a_command_device_is_set():
    peer = IgtlRobotPeer(measured_device="ArmToBase", servo_device="ArmTargetToBase", command_device="ArmCommand")
    r = IgtlRobot(
        peer.address, measured_device="ArmToBase", servo_device="ArmTargetToBase", command_device="ArmCommand"
    )
    r.enable()
    r.pause()
    r.resume()
    r.fault("x")
    r.disable()
    assert _wait(lambda: peer.strings[-4:] == ["ENABLE", "PAUSE", "FAULT", "DISABLE"]), peer.strings
    r.close()
    peer.close()
