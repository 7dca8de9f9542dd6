"""Several emulated MX-106 on one pseudo-terminal: each answers for itself, sync reads in id order."""

import numpy as np
import pytest

from trocar.devices import dynamixel as dx
from trocar.devices.dynamixel import MX106
from trocar.errors import ValidationError
from trocar.hardware.emulator import MX106Emulator
from trocar.sim.homing.bench import TendonBench, TendonBenchConfig


def _bus(offsets_deg=(0.0, 10.0, -20.0)):
    emu = MX106Emulator(TendonBench.at_start(TendonBenchConfig(current_noise_a=0.0), offsets_deg[0]), dxl_id=1)
    for i, off in enumerate(offsets_deg[1:], start=2):
        emu.add_servo(TendonBench.at_start(TendonBenchConfig(current_noise_a=0.0), off), i)
    return emu


def test_sync_read_and_sync_write_reach_each_servo_of_the_chain():
    sdk = pytest.importorskip("dynamixel_sdk")
    with _bus() as emu:
        port = sdk.PortHandler(emu.port_name)
        assert port.openPort() and port.setBaudRate(1_000_000)
        ph = sdk.PacketHandler(2.0)
        for i in (1, 2, 3):
            model, res, err = ph.ping(port, i)
            assert res == sdk.COMM_SUCCESS and model == 321
        g = sdk.GroupSyncRead(port, ph, 132, 4)
        for i in (3, 1, 2):  # the answers come in the order the instruction lists the ids
            g.addParam(i)
        assert g.txRxPacket() == sdk.COMM_SUCCESS
        pos = {i: dx.to_signed(g.getData(i, 132, 4), 32) for i in (1, 2, 3)}
        assert pos == {1: dx.ticks_from_deg(180.0), 2: dx.ticks_from_deg(190.0), 3: dx.ticks_from_deg(160.0)}
        for i in (1, 2, 3):
            ph.write1ByteTxRx(port, i, MX106.TORQUE_ENABLE.address, 1)
        w = sdk.GroupSyncWrite(port, ph, 116, 4)
        goals = {1: dx.ticks_from_deg(185.0), 2: dx.ticks_from_deg(175.0), 3: dx.ticks_from_deg(170.0)}
        for i, t in goals.items():
            w.addParam(i, list(dx.encode_le(MX106.GOAL_POSITION.encode(t), 4)))
        assert w.txPacket() == sdk.COMM_SUCCESS
        for _ in range(100):  # lockstep: each sync read advances every servo by step_s
            g.txRxPacket()
        got = {i: dx.to_signed(g.getData(i, 132, 4), 32) for i in (1, 2, 3)}
        assert got == goals
        assert [s.dxl_id for s in emu.servos] == [1, 2, 3]
        port.closePort()


def test_a_duplicate_id_is_refused():
    emu = _bus()
    with pytest.raises(ValidationError, match=r"dxl_id not yet on the bus \[1, 2, 3\], got 2"):
        emu.add_servo(TendonBench.at_start(TendonBenchConfig(), 0.0), 2)


def test_one_stalled_servo_leaves_the_others_answering():
    sdk = pytest.importorskip("dynamixel_sdk")
    with _bus() as emu:
        emu.servos[1].stalled = True
        port = sdk.PortHandler(emu.port_name)
        assert port.openPort() and port.setBaudRate(1_000_000)
        ph = sdk.PacketHandler(2.0)
        assert ph.ping(port, 1)[1] == sdk.COMM_SUCCESS
        assert ph.ping(port, 2)[1] != sdk.COMM_SUCCESS
        assert ph.ping(port, 3)[1] == sdk.COMM_SUCCESS
        port.closePort()
    assert np.isfinite(emu.servos[2].bench.q_motor)
