"""``trocar home`` on a servo goes through named stages (warming, connecting, waiting, armed, homing, stopping),
recorded with their times in the manifest and shown on the status line; the torque ends off on every way out."""

import contextlib
import json

import pytest

from trocar.calibration.homing import CommunicationTimeoutError, HomingCommand, HomingConfig
from trocar.cli import main
from trocar.cli._home_servo import HOME_STAGES, StagedServo, home_servo
from trocar.hardware.driver import DynamixelCommError, MX106Driver
from trocar.hardware.emulator import MX106Emulator
from trocar.runner import RunStages
from trocar.sim.homing.bench import TendonBench, setup_seeded


def _manifest(out):
    return json.loads((out / "manifest.json").read_text())


def test_emulated_home_records_every_stage_in_order_with_times(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["home", "--emulate", "--status", "--json", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out.strip().splitlines()[-1])["method"] == "improved"  # stdout stays the result
    manifest = _manifest(out)
    assert manifest["status"] == "ok"
    stages = manifest["stages"]
    assert [s["stage"] for s in stages] == list(HOME_STAGES)
    t = [s["t_s"] for s in stages]
    assert t == sorted(t) and all(s["at"].endswith("+00:00") for s in stages)
    detail = {s["stage"]: s["detail"] for s in stages}
    assert "no compiled kernels" in detail["warming"] and "3116 samples, done" in detail["warming"]
    assert "model 321" in detail["connecting"] and "no hardware error" in detail["connecting"]
    assert detail["waiting"].startswith("first status read: ") and " deg, " in detail["waiting"]
    assert "torque on" in detail["armed"] and "homing done" in detail["stopping"]
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary["stage_durations_s"]) == list(HOME_STAGES)
    # the status line: one line at each stage (and one per finding), on stderr, prefixed with the verb
    lines = captured.err.strip().splitlines()
    assert all(line.startswith("home: ") for line in lines)
    seen = [line.split()[1] for line in lines]
    assert [s for k, s in enumerate(seen) if k == 0 or seen[k - 1] != s] == list(HOME_STAGES)


def test_status_line_is_off_when_stderr_is_not_a_terminal(tmp_path, capsys):
    assert main(["home", "--emulate", "--out", str(tmp_path / "run")]) == 0
    assert capsys.readouterr().err == ""
    assert [s["stage"] for s in _manifest(tmp_path / "run")["stages"]] == list(HOME_STAGES)


def test_a_port_that_does_not_open_stops_after_connecting(tmp_path, capsys):
    out = tmp_path / "f"
    assert main(["home", "--port", "/dev/ttyNOPE9", "--status", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("trocar: error: ") and "ttyNOPE9" in err[-1]
    manifest = _manifest(out)
    assert manifest["status"] == "failed"
    assert [s["stage"] for s in manifest["stages"]] == ["warming", "connecting", "stopping"]
    assert "DynamixelCommError" in manifest["stages"][-1]["detail"]


class _Flaky(MX106Driver):
    """The real driver whose state reads fail (as a dead bus does, after the retries) from the n-th on."""

    fail_after = 400

    def read_state(self):
        self._n = getattr(self, "_n", 0) + 1
        if self._n > self.fail_after:
            raise DynamixelCommError(f"sync read failed on {self.port} (injected)")
        return super().read_state()


def test_a_bus_lost_while_homing_ends_in_stopping_with_the_torque_off(tmp_path):
    hc = HomingConfig(contact_current_a=1.2)
    emu = MX106Emulator(TendonBench.at_start(setup_seeded("straight", 53.3, 0), 5.0), step_s=hc.sample_period_s)

    @contextlib.contextmanager
    def bus():
        with emu, _Flaky(emu.port_name) as drv:
            yield drv

    class Run:
        def __init__(self):
            self.manifest = {}

        def save_manifest(self):
            pass

    stages = RunStages(Run(), names=HOME_STAGES)
    with pytest.raises(CommunicationTimeoutError, match="injected"):
        home_servo(stages, bus, hc, log_path=tmp_path / "log.csv", pace=False, warm_sheath="straight", where="x")
    assert [s["stage"] for s in stages.entered] == list(HOME_STAGES)
    assert "CommunicationTimeoutError" in stages.entered[-1]["detail"]
    assert "torque switched off" in stages.entered[-1]["detail"]
    assert not emu.torque_enabled
    assert len((tmp_path / "log.csv").read_text().splitlines()) == 1 + _Flaky.fail_after  # no read of its own


class _Recorder:
    def __init__(self):
        self.calls = []

    def read_raw(self):
        self.calls.append("read")
        return 0.0, 4096, 0xFFFF  # 360 deg, -3.36 mA

    def command(self, cmd):
        self.calls.append((cmd.torque, cmd.goal_position_rad, cmd.profile_velocity_rad_s))
        return None if cmd.goal_position_rad is None else 7

    def torque_off(self):
        self.calls.append("off")


def test_staged_servo_enables_the_torque_before_the_first_goal_and_says_so():
    inner, entered, found = _Recorder(), [], []
    servo = StagedServo(inner, lambda stage, detail="": entered.append(stage), found.append)
    assert servo.read_raw() == (0.0, 4096, 0xFFFF) and servo.read_raw() == (0.0, 4096, 0xFFFF)
    assert found == ["first status read: 360.00 deg, -0.003 A"] and entered == []  # told once
    inner.calls.clear()
    assert servo.command(HomingCommand()) is None and entered == []  # nothing to do yet: no stage
    assert servo.command(HomingCommand(goal_position_rad=1.0, profile_velocity_rad_s=2.0, torque=True)) == 7
    assert entered == ["armed", "homing"]
    assert inner.calls == [(None, None, None), (True, None, None), (True, 1.0, 2.0)]
    servo.command(HomingCommand(goal_position_rad=0.5, torque=True))
    servo.command(HomingCommand(torque=False, done=True))
    servo.torque_off()
    assert entered == ["armed", "homing"] and inner.calls[-2:] == [(False, None, None), "off"]


def test_staged_servo_makes_the_same_driver_writes_as_the_plain_one():
    """DriverServo behind StagedServo: torque on, then Profile Velocity and Goal Position, as without it."""
    from trocar.hardware.homing_run import DriverServo

    class Driver:
        dxl_id, port = 1, "fake"

        def __init__(self):
            self.log = []

        def torque_on(self):
            self.log.append("torque_on")

        def torque_off(self, best_effort=False):
            self.log.append("torque_off")

        def set_goal(self, position_rad=None, profile_velocity_rad_s=None):
            self.log.append(("goal", position_rad, profile_velocity_rad_s))
            return 5

    cmds = [
        HomingCommand(goal_position_rad=1.0, profile_velocity_rad_s=2.0, torque=True),
        HomingCommand(goal_position_rad=1.5, torque=True),
        HomingCommand(torque=False, done=True),
    ]
    plain, staged = Driver(), Driver()
    p, s = DriverServo(plain), StagedServo(DriverServo(staged), lambda *a: None)
    for c in cmds:
        p.command(c)
        s.command(c)
    assert staged.log == plain.log == ["torque_on", ("goal", 1.0, 2.0), ("goal", 1.5, None), "torque_off"]


def test_the_stages_change_nothing_the_servo_sees():
    """The same bed homed through StagedServo and without it: the same log rows, so the same reads and writes
    (each read advances the physics and draws the noise, as the lockstep emulator does). On the simulated bed
    (BenchServo), not the emulator: over the pty a read that times out under load is retried and the two
    runs then differ by a sample, with or without the stages."""
    import numpy as np

    from trocar.hardware.homing_run import run_homing
    from trocar.sim.homing.bench import BenchServo

    hc = HomingConfig(contact_current_a=1.5)

    def servo():
        bench = TendonBench.at_start(setup_seeded("half-sine", 53.9, 7), 20.0)
        return BenchServo(bench, np.random.default_rng(7), step_s=hc.sample_period_s)

    plain = run_homing(servo(), hc)
    entered, found = [], []
    staged = run_homing(StagedServo(servo(), lambda stage, detail="": entered.append(stage), found.append), hc)
    assert staged.rows == plain.rows and staged.result.home_deg == plain.result.home_deg
    assert entered == ["armed", "homing"] and len(found) == 1


@pytest.mark.parametrize("error", ["HomingInterrupted", "KeyboardInterrupt", "TooFewSamplesError"])
def test_a_signal_during_warming_stops_the_run(monkeypatch, error):
    """SIGTERM (HomingInterrupted, a HomingError) or Ctrl-C in the warm-up is raised, not taken for the warm-up's
    own failure; a homing failure of the simulated bed is only reported."""
    import trocar.calibration.homing as homing
    from trocar.cli._home_servo import warm_up
    from trocar.hardware import homing_run
    from trocar.sim.homing import bench

    exc_type = getattr(homing_run, error, None) or getattr(homing, error, None) or KeyboardInterrupt
    reads = []

    def read_raw(self):
        reads.append(1)
        if len(reads) == 50:
            raise exc_type("injected")
        return real(self)

    real = bench.BenchServo.read_raw
    monkeypatch.setattr(bench.BenchServo, "read_raw", read_raw)
    if error == "TooFewSamplesError":
        assert "ended by TooFewSamplesError" in warm_up(HomingConfig())
    else:
        with pytest.raises(exc_type, match="injected"):
            warm_up(HomingConfig())


def test_a_servo_that_does_not_answer_is_one_line_saying_how_long_and_what_to_check(tmp_path, capsys):
    from trocar.sim.homing.bench import TendonBenchConfig

    with MX106Emulator(TendonBench.at_start(TendonBenchConfig(), 0.0)) as emu:  # id 1 on the bus, asked for id 2
        assert main(["home", "--port", emu.port_name, "--id", "2", "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("trocar: error: ") and "during ping of servo id 2" in err[0]
    assert ", after " in err[0] and " s connecting); check the servo's power, its id (--id)" in err[0]
    assert main(["home", "--port", "/dev/ttyNOPE9", "--out", str(tmp_path / "p")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot open port /dev/ttyNOPE9" in err[0] and "check the device path" in err[0]
