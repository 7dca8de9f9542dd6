"""The unchanged dynamixel-sdk driver against the MX-106 emulator on a pseudo-terminal."""

import math
import time

import numpy as np
import pytest

from trocar.calibration.homing import CommunicationTimeoutError, HomingConfig
from trocar.devices import dynamixel as dx
from trocar.devices.dynamixel import MX106
from trocar.errors import ValidationError
from trocar.hardware.driver import (
    DynamixelCommError,
    DynamixelError,
    DynamixelHardwareError,
    DynamixelModelError,
    DynamixelTimeoutError,
    MX106Driver,
)
from trocar.hardware.emulator import MX106Emulator
from trocar.hardware.homing_run import LOG_HEADER, DriverServo, read_log, run_homing
from trocar.sim.homing.bench import TendonBench, TendonBenchConfig, setup_config


def _emu(**kw):
    cfg = kw.pop("cfg", None) or TendonBenchConfig()
    return MX106Emulator(TendonBench.at_start(cfg, kw.pop("start", 0.0)), **kw)


def test_constructor_does_no_io_and_validates():
    d = MX106Driver("/dev/does-not-exist")
    assert not d.is_connected
    with pytest.raises(ValidationError, match="baudrate"):
        MX106Driver("/dev/ttyUSB0", baudrate=12345)
    with pytest.raises(DynamixelCommError, match="cannot open port /dev/does-not-exist"):
        d.connect()


def test_connect_ping_model_and_configure():
    with _emu() as emu:
        assert emu.port_name.startswith("/dev/")
        with MX106Driver(emu.port_name) as d:
            assert d.model_number == 321
            d.configure(goal_current_a=1.5, watchdog_s=0.1)
            assert emu.operating_mode == 5
            assert emu.goal_current_a == pytest.approx(1.5, abs=0.004)
            assert emu.bus_watchdog == 5
            assert not emu.torque_enabled
            d.torque_on()
            assert emu.torque_enabled
            t, pos, cur = d.read_state()
            assert dx.to_signed(pos, 32) == dx.ticks_from_deg(180.0) and t == pytest.approx(0.01)
        assert not emu.torque_enabled  # torque off on exit


def test_model_mismatch_is_reported():
    with _emu() as emu:
        emu.model_number = 311
        emu._put(MX106.MODEL_NUMBER, 311)
        with pytest.raises(DynamixelModelError, match=r"model 311, expected 321"):
            MX106Driver(emu.port_name).connect()


def test_eeprom_write_with_torque_on_is_refused_naming_the_register():
    with _emu() as emu, MX106Driver(emu.port_name) as d:
        d.torque_on()
        with pytest.raises(DynamixelError, match=r"Operating Mode = 3 \(address 11\) of servo id 1 on /dev/"):
            d.write(MX106.OPERATING_MODE, 3)


def test_wrong_id_times_out_naming_id_and_port():
    with _emu() as emu:
        d = MX106Driver(emu.port_name, dxl_id=7, retries=1)
        with pytest.raises(DynamixelTimeoutError, match=r"ping of servo id 7 on /dev/.* after 2 attempt"):
            d.connect()


def test_dropped_and_corrupted_packets_are_retried():
    with (
        _emu(drop_rate=0.15, corrupt_rate=0.15, rng=np.random.default_rng(3)) as emu,
        MX106Driver(emu.port_name, retries=8) as d,
    ):
        for _ in range(60):
            d.read_state()
        assert d.retry_count > 5
        assert emu.packets_dropped > 0 and emu.packets_corrupted > 0


def test_stalled_device_raises_timeout_naming_the_register():
    with _emu() as emu, MX106Driver(emu.port_name, retries=1) as d:
        emu.stalled = True
        with pytest.raises(
            DynamixelTimeoutError, match=r"sync read of Realtime Tick..Present Position \(addresses 120-135\)"
        ):
            d.read_state()


def test_hardware_error_is_decoded():
    with _emu() as emu, MX106Driver(emu.port_name) as d:
        emu.hardware_error = 0x20
        with pytest.raises(DynamixelHardwareError, match="overload error"):
            d.configure(goal_current_a=1.0)


def test_bus_watchdog_stops_the_motor():
    with _emu(mode="lockstep", step_s=0.01) as emu, MX106Driver(emu.port_name) as d:
        d.configure(goal_current_a=1.5, watchdog_s=0.04)
        d.torque_on()
        d.set_goal(math.radians(230.0), math.radians(30.0))
        d.read_state()
        d.read_state()  # each read is an instruction: 10 ms apart, within the 40 ms watchdog
        assert emu.bus_watchdog == 2
        emu._last_instruction_t -= 1.0  # the host went quiet for a second
        d.read_state()
        assert emu.bus_watchdog == -1
        with pytest.raises(DynamixelError, match="Goal Position"):
            d.set_goal(math.radians(200.0))


def test_homing_end_to_end_through_the_sdk_over_the_pty(tmp_path):
    cfg = setup_config("sine", 53.3, np.random.default_rng(11))
    hc = HomingConfig(method="improved", contact_current_a=1.8)
    bench = TendonBench.at_start(cfg, 15.0)
    with MX106Emulator(bench, step_s=hc.sample_period_s, rng=np.random.default_rng(2)) as emu:
        with MX106Driver(emu.port_name) as d:
            d.configure(goal_current_a=hc.contact_current_a, watchdog_s=0.1)
            run = run_homing(DriverServo(d), hc, log_path=tmp_path / "log.csv")
        assert not emu.torque_enabled
    assert abs(run.result.home_deg - cfg.home_motor_deg) < 0.3
    assert run.result.duration_s < 20.0
    rows = read_log(tmp_path / "log.csv")
    assert (tmp_path / "log.csv").read_text().splitlines()[0] == ",".join(LOG_HEADER)
    assert len(rows) == len(run.rows) and all(0 <= r[2] < 65536 for r in rows)
    assert any(r[2] >= 0x8000 for r in rows)  # negative currents logged as unsigned 16-bit words


def test_bus_failure_during_homing_is_a_communication_timeout_and_torque_goes_off():
    hc = HomingConfig(method="baseline", contact_current_a=1.2)
    with _emu(step_s=hc.sample_period_s) as emu, MX106Driver(emu.port_name, retries=1) as d:
        d.configure(goal_current_a=1.2)
        servo = DriverServo(d)
        calls = {"n": 0}
        real = servo.read_raw

        def flaky():
            calls["n"] += 1
            if calls["n"] == 50:
                emu.stalled = True
            return real()

        servo.read_raw = flaky
        offs = []
        real_off = servo.torque_off
        # the bus comes back, but the first torque-off packet is still lost: only a retry switches it off
        servo.torque_off = lambda: (
            offs.append(1),
            setattr(emu, "ignore_next", 1),
            setattr(emu, "stalled", False),
            real_off(),
        )
        with pytest.raises(CommunicationTimeoutError, match=r"bus failure while homing: .*sync read"):
            run_homing(servo, hc)
        assert offs == [1]
        assert not emu.torque_enabled


def test_emulator_answers_a_corrupted_instruction_with_a_crc_error():
    from trocar.hardware import _protocol2 as p2

    emu = _emu()
    pkt = bytearray(p2.build_packet(1, p2.INST_PING))
    pkt[-1] ^= 0xFF
    (parsed,) = p2.PacketParser().feed(bytes(pkt))
    reply = emu.handle(parsed)
    (status,) = p2.PacketParser().feed(reply)
    assert status.instruction == p2.INST_STATUS and status.params[0] == p2.ERR_CRC


def test_sync_write_and_realtime_clock():
    import dynamixel_sdk as sdk

    with _emu(mode="realtime") as emu, MX106Driver(emu.port_name) as d:
        d.configure(goal_current_a=1.0, watchdog_s=None)
        d.torque_on()
        gw = sdk.GroupSyncWrite(d._port, d._ph, MX106.GOAL_POSITION.address, 4)
        gw.addParam(1, list(dx.encode_le(dx.to_unsigned(2100, 32), 4)))
        assert gw.txPacket() == sdk.COMM_SUCCESS
        t1, _, _ = d.read_state()
        time.sleep(0.2)
        t2, pos, _ = d.read_state()
        assert emu.bench.goal_position_rad == pytest.approx(dx.rad_from_ticks(2100))
        assert 0.15 <= t2 - t1 <= 0.6  # the Realtime Tick follows the wall clock
        assert dx.to_signed(pos, 32) > dx.ticks_from_deg(180.0)


def test_homing_over_a_lossy_link_still_succeeds():
    cfg = setup_config("straight", 52.7, np.random.default_rng(4))
    hc = HomingConfig(method="improved", contact_current_a=1.2)
    bench = TendonBench.at_start(cfg, -20.0)
    with (
        MX106Emulator(
            bench, step_s=hc.sample_period_s, drop_rate=0.02, corrupt_rate=0.02, rng=np.random.default_rng(9)
        ) as emu,
        MX106Driver(emu.port_name, retries=5) as d,
    ):
        d.configure(goal_current_a=1.2)
        run = run_homing(DriverServo(d), hc)
        assert d.retry_count > 20 and emu.packets_dropped > 0 and emu.packets_corrupted > 0
    assert abs(run.result.home_deg - cfg.home_motor_deg) < 0.3


def test_hardware_error_during_homing_stops_it_with_torque_off():
    from trocar.calibration.homing import HomingError

    hc = HomingConfig(method="improved", contact_current_a=1.2)
    with _emu(step_s=hc.sample_period_s) as emu, MX106Driver(emu.port_name) as d:
        d.configure(goal_current_a=1.2)
        servo = DriverServo(d, hardware_check_every=50)
        real = servo.read_raw
        n = {"k": 0}

        def reads():
            n["k"] += 1
            if n["k"] == 120:
                emu.hardware_error = 0x20  # overload
            return real()

        servo.read_raw = reads
        with pytest.raises(HomingError, match=r"servo hardware error while homing: .*0x20 \(overload error\)"):
            run_homing(servo, hc)
        assert not emu.torque_enabled


def test_best_effort_torque_off_retries_through_a_transient_outage():
    """The bus that failed is the bus torque-off must use: it is retried, not tried once."""
    with _emu() as emu, MX106Driver(emu.port_name, retries=3) as d:
        d.configure(goal_current_a=1.0, watchdog_s=None)
        d.torque_on()
        assert emu.torque_enabled
        emu.ignore_next = 2  # the next two instruction packets get no answer
        d.torque_off(best_effort=True)
        assert d.torque_off_confirmed is True
        assert not emu.torque_enabled
        assert emu.ignore_next == 0


def test_best_effort_torque_off_reports_a_dead_bus():
    with _emu() as emu, MX106Driver(emu.port_name, retries=1) as d:
        d.configure(goal_current_a=1.0, watchdog_s=None)
        d.torque_on()
        emu.stalled = True
        d.torque_off(best_effort=True)
        assert d.torque_off_confirmed is False
        assert emu.torque_enabled  # honest: a dead bus cannot be told to switch off
        emu.stalled = False
