"""``trocar live`` end to end over loopback: against ``trocar bench-sim`` in another process (the loop closes,
scripted tip and wrist dropouts, killing the bench), and against a bench played by this process (a flood of
malformed messages, a tracking-error FAULT with and without ``--interactive``), plus bad arguments."""

from __future__ import annotations

import json
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from trocar.cli import main


def _read_run(out: Path):
    import pyarrow.parquet as pq

    manifest = json.loads((out / "manifest.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    ticks = pq.read_table(out / "ticks.parquet").to_pydict()
    return manifest, summary, {k: np.asarray(v) for k, v in ticks.items()}


class Proc:
    """A ``trocar`` subprocess; its stderr read line by line in a thread (the live status lines)."""

    def __init__(self, *args, stdin=None, env=None):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "trocar", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            stdin=stdin,
            text=True,
            env=env,
        )
        self.err_lines: list[str] = []
        self._t = threading.Thread(target=self._read_err, daemon=True)
        self._t.start()

    def _read_err(self):
        for line in self.proc.stderr:
            self.err_lines.append(line)

    def wait_err(self, text: str, timeout_s: float = 20.0) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if any(text in line for line in self.err_lines):
                return True
            if self.proc.poll() is not None:
                time.sleep(0.1)
                return any(text in line for line in self.err_lines)
            time.sleep(0.01)
        return False

    def finish(self, timeout_s: float = 30.0):
        out = self.proc.stdout.read() if self.proc.stdout else ""
        self.proc.wait(timeout_s)
        self._t.join(2.0)
        return self.proc.returncode, out, "".join(self.err_lines)

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _bench_sim(*args, serve: str = "0") -> tuple[Proc, int]:
    p = Proc("bench-sim", "--serve", serve, "--no-rt", *args)
    line = p.proc.stdout.readline()
    if "serving on" not in line:
        p.kill()
        raise AssertionError(f"bench-sim did not start: {line!r} {''.join(p.err_lines)!r}")
    return p, int(line.strip().rsplit(":", 1)[-1])


# ---------------------------------------------------------------------- against bench-sim


def test_live_against_bench_sim_closes_the_loop_handles_dropouts_and_faults_when_the_bench_dies(tmp_path, procs):
    # one bench-sim for both runs (its start-up costs seconds). live is started first and waits for the bench
    # (--connect-timeout), so both start in parallel and live begins within about 2 s of the bench (the client's
    # reconnection backoff). Bench clock: a 1 s tip dropout from 3.0 s and a 60 ms wrist (measured_cp) dropout at
    # 4.5 s, both sent with TransformStatus MISSING (PLUS's way). Timeouts of a lost peer relaxed to 0.5 s for the
    # loaded CI machine (a stall of the bench is not what these runs test).
    port = _free_port()
    addr = f"igtl://127.0.0.1:{port}"
    out = tmp_path / "run"
    live = Proc(
        "live",
        "--tracker",
        addr,
        "--robot",
        addr,
        "--duration",
        "5",
        "--out",
        str(out),
        "--no-rt",
        "--tracker-timeout",
        "0.5",
        "--robot-timeout",
        "0.5",
        "--connect-timeout",
        "30",
        "--mcap",
    )
    procs.append(live)
    bench, _ = _bench_sim("--drop-tip", "3.0:4.0", "--drop-wrist", "4.5:4.56", serve=f"127.0.0.1:{port}")
    procs.append(bench)
    code, stdout, stderr = live.finish()
    assert code == 0, stdout + stderr
    assert "live: duration after 5.0" in stdout
    manifest, summary, t = _read_run(out)
    assert manifest["status"] == "ok" and manifest["reason"] == "duration" and manifest["exit_code"] == 0
    timing = manifest["timing"]
    assert timing["ticks"] > 300 and timing["lateness_p99_ms"] is not None and "sched_fifo" in timing["rt_options"]
    # the loop closed: one update per tracker sample, each sent as servo_cp
    n = summary["updates"]
    assert 100 <= summary["update_rate_hz"] <= 150 and n == len(t["t_s"]) and summary["servo_sent"] >= n - 2
    assert summary["truth_available"] and 0.0 <= summary["incursion"]["max_depth_mm"] < 10.0
    assert np.all(
        np.isfinite(
            np.stack([t["p_wrist_setpoint_world_x"], t["p_wrist_setpoint_world_y"], t["p_wrist_setpoint_world_z"]])
        )
    )
    assert summary["latency_rx_to_servo_ms"]["median"] < 5.0  # goal 1 ms (docs/live.md has the measured numbers)
    # each update's stage stamps (STAGE_COLUMNS) in the order the update passes them, and its receipt -> servo_cp
    # the sent stamp minus the receipt
    from trocar.bench import STAGE_COLUMNS

    sent = np.isfinite(t["t_sent_s"])
    assert sent.sum() >= n - 2
    stamps = np.stack([t[c][sent] for c in STAGE_COLUMNS])
    assert np.all(np.diff(stamps, axis=0) >= 0.0)
    assert np.all(t["t_readable_s"][sent] <= t["t_sent_s"][sent])
    np.testing.assert_allclose(
        1e3 * (t["t_sent_s"] - t["t_rx_s"])[sent][-50:], t["latency_ms"][sent][-50:], rtol=0, atol=1e-9
    )
    # tip dropout: every update on a MISSING tip took the Track -> Calculate fallback, none otherwise
    missing = t["tip_status"] == "MISSING"
    assert missing.sum() >= 60, missing.sum()
    # (a hold for another reason, e.g. a stale wrist while the loaded machine stalls, outranks the fallback)
    took = (t["fallback"][missing] == "tip_invalid") | t["hold"][missing]
    assert np.all(took), sorted(set(t["fallback"][missing][~took]))
    assert np.mean(t["fallback"][missing] == "tip_invalid") > 0.9
    assert np.all(t["fallback"][~missing] != "tip_invalid")
    # wrist dropout: every update whose measured_cp is older than the 30 ms watchdog holds, and no other update holds
    # for staleness (timing-independent: the first update after the watchdog expired is the HOLD)
    age = t["t_s"] - t["t_wrist_sample_s"]
    stale = age > 0.030
    assert stale.sum() >= 1, age.max()
    assert np.all(t["safety_state"][stale] == "HOLD")
    assert not np.any(t["safety_event"][~stale] == "hold_stale")
    k = int(
        np.nonzero(t["safety_event"] == "hold_stale")[0][-1]
    )  # the dropout's (a stall of the loaded machine may add others)
    assert "resumed" in t["safety_event"][k:]  # and back to ENABLED when measured_cp returns
    assert summary["robot_state_final"] == "DISABLED" and summary["robot_fault_reason"] is None
    # --mcap: the same per-tick table as an MCAP log, one /state message and one tip pose per update
    from trocar.io.mcap import read_mcap

    log = read_mcap(out / "mcap" / "live.mcap")
    assert log.complete and log.error is None
    topics = log.by_topic()
    assert len(topics["/state"]) == n and summary["mcap"]["messages"] == len(log.messages)
    assert [m.log_time_ns for m in topics["/state"]] == sorted(m.log_time_ns for m in topics["/state"])

    # the bench dies: FAULT within 100 ms, robot disabled, run directory finished with the reason, exit 3
    out2 = tmp_path / "run2"
    # the closed connection, not a timeout, must fault it; SCHED_FIFO (as a deployment would run it; where the OS
    # refuses it the run says so in rt_options) so that the busy machine does not deschedule it past 100 ms
    live = Proc(
        "live",
        "--tracker",
        addr,
        "--robot",
        addr,
        "--duration",
        "30",
        "--out",
        str(out2),
        "--rt",
        "--tracker-timeout",
        "0.5",
        "--robot-timeout",
        "0.5",
    )
    procs.append(live)
    assert live.wait_err("live t=   1.0"), live.finish()
    bench.proc.kill()
    t_kill = time.monotonic()
    code, stdout, stderr = live.finish()
    assert code == 3, stdout + stderr
    manifest, summary, _ = _read_run(out2)
    assert manifest["status"] == "fault" and manifest["exit_code"] == 3
    assert "lost" in manifest["reason"] or "connection" in manifest["reason"], manifest["reason"]
    assert summary["fault_monotonic_s"] - t_kill < 0.100, summary["fault_monotonic_s"] - t_kill
    assert summary["robot_state_final"] == "DISABLED"


# ---------------------------------------------------------------------- against a bench played here


class FakeBench:
    """A bench on a loopback IgtlServer in this process: the robot's PD wrist follows ``WristTargetToTracker``
    and is streamed as ``WristToTracker``; the tip is the straight rod's (eq. (4)) through the port plus
    noise; the master holds still in front of the surface. ``flood`` malformed frames follow every tick (to
    the first client: live's tracker connection);
    ``wrist_offset_m`` is added to the reported wrist (a spike that trips the tracking-error limit). As bench-sim,
    it takes ``WristTargetToTracker`` only from the client holding command authority (the same
    :class:`~trocar.io.igtl.CommandAuthority`, on ``RobotCommand``)."""

    def __init__(self, flood: int = 0, seed: int = 0):
        from trocar.bench import bench_sim_config
        from trocar.io.igtl import CommandAuthority, IgtlServer
        from trocar.sim._wrist import WristPDPlant
        from trocar.sim.flexion.bench import initial_wrist
        from trocar.sim.flexion.plant import BenchGeometry

        self.cfg = cfg = bench_sim_config("ideal")
        self.geo = geo = BenchGeometry.from_config(cfg)
        self.p_w0 = initial_wrist(cfg, geo)
        self.plant = WristPDPlant(self.p_w0, rate_hz=1000.0)
        self.target = self.p_w0.copy()
        self.rng = np.random.default_rng(seed)
        self.flood = flood
        self.wrist_offset_m = np.zeros(3)
        self.sent_tips: list[np.ndarray] = []
        self.tips_sent = 0
        self.flood_sent = 0
        self.servo = 0
        self.server = IgtlServer("127.0.0.1", 0, on_connect=self._on_connect)
        self.authority = CommandAuthority(self.server)
        self.server.on_disconnect_cb = self.authority.disconnected
        self.servo_unauthorised = 0
        self.port = self.server.port
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def info(self) -> dict:
        g, c = self.geo, self.cfg
        mm = lambda v: [1e3 * float(x) for x in v]
        return {
            "port_mm": mm(g.p_port),
            "surface_center_mm": mm(g.surface_center),
            "surface_normal_out": [float(x) for x in g.normal_out],
            "wall_depth_mm": 1e3 * c.wall_depth_m,
            "rod_length_mm": 1e3 * c.rod_length_m,
            "EI_n_m2": c.EI,
            "tracker_rate_hz": 144.0,
            "wrist_initial_mm": mm(self.p_w0),
        }

    def _on_connect(self, conn):
        from trocar.io.igtl import Message, String

        self.server.send(Message("BenchSimInfo", String(json.dumps(self.info()))), to=conn)

    def _msg(self, device, p_m, z=None, status="OK"):
        from trocar.bench import pose_from_direction
        from trocar.io.igtl import Message, Transform

        return Message(
            device,
            Transform(pose_from_direction(1e3 * np.asarray(p_m), z)),
            time.time(),
            {"TransformStatus": status},
            header_version=2,
        )

    def _bad_frames(self) -> list[bytes]:
        from trocar.io.igtl import crc64, encode

        good = bytearray(encode(self._msg("TipToTracker", self.geo.p_tip_nominal + 0.02)))
        out = []
        for k in range(self.flood):
            b = bytearray(good)
            kind = (self.flood_sent + k) % 4  # every kind, whatever the flood per tick
            if kind == 0:
                b[-1 - int(self.rng.integers(0, 40))] ^= 0x5A  # CRC fails
            elif kind == 1:
                body = bytearray(b[58:])
                body[12:60] = struct.pack(">12f", *([float("nan")] * 12))  # NaN transform, right CRC
                b[58:] = body
                b[50:58] = struct.pack(">Q", crc64(bytes(b[58:])))
            elif kind == 2:
                body = bytearray(b[58:])
                body[12:16] = struct.pack(">f", 3.0)  # scaled rotation: not rigid, right CRC
                b[58:] = body
                b[50:58] = struct.pack(">Q", crc64(bytes(b[58:])))
            else:
                b[2:14] = b"BOGUS\0\0\0\0\0\0\0"  # unknown type
                b[50:58] = struct.pack(">Q", crc64(bytes(b[58:])))
            out.append(bytes(b))
        return out

    def _run(self):
        from trocar.instruments import RigidShaft
        from trocar.io.igtl import Transform
        from trocar.sim._wrist import WristInputs

        rod = RigidShaft(self.cfg.rod_length_m)
        p_port = self.geo.p_port
        period, t_next, t_plant = 1.0 / 144.0, time.monotonic(), time.monotonic()
        master = self.geo.surface_center + 0.004 * self.geo.normal_out
        while not self._stop.is_set():
            self.server.pump(max(0.0, min(0.002, t_next - time.monotonic())))
            for rec in self.server.drain():
                m = rec.message
                if self.authority.handle(rec):
                    continue
                if m.device_name == "WristTargetToTracker" and isinstance(m.content, Transform):
                    if not self.authority.authorise(rec, "servo_cp"):
                        self.servo_unauthorised += 1
                        continue
                    self.target = np.array(m.content.matrix[:3, 3]) * 1e-3
                    self.servo += 1
            now = time.monotonic()
            n = int((now - t_plant) * 1000.0)
            for _ in range(n):
                self.plant.step(0.0, WristInputs(self.target.copy()))
            t_plant += n * 1e-3
            if not self.server.connections:
                t_next = now + period  # no catch-up burst when the first client arrives
                continue
            if now < t_next:
                continue
            t_next += period
            p_w = self.plant.p.copy()
            tip = rod.tip_position(p_w, p_port) + self.rng.normal(0.0, 5e-5, 3)
            d_tip = (tip - p_port) / np.linalg.norm(tip - p_port)
            d_w = (p_port - p_w) / np.linalg.norm(p_port - p_w)
            send = self.server.send
            send(self._msg("TipToTracker", tip, d_tip))
            self.sent_tips.append(np.asarray(1e3 * tip, dtype=np.float32).astype(float) * 1e-3)
            self.tips_sent += 1
            send(self._msg("WristSensorToTracker", p_w + self.rng.normal(0.0, 5e-5, 3), d_w))
            send(self._msg("WristToTracker", p_w + self.wrist_offset_m))
            send(self._msg("StylusTipToTracker", master + self.rng.normal(0.0, 2e-5, 3)))
            if self.flood and self.server.connections:  # to the first client (live's tracker connection)
                self.server.send(b"".join(self._bad_frames()), to=self.server.connections[0])
                self.flood_sent += self.flood

    def close(self):
        self._stop.set()
        self._thread.join(2.0)
        self.server.close()


@pytest.fixture
def fake_bench():
    benches = []

    def make(**kw):
        b = FakeBench(**kw)
        benches.append(b)
        return b

    yield make
    for b in benches:
        b.close()


def test_a_flood_of_malformed_messages_changes_no_command(tmp_path, procs, fake_bench):
    from trocar.io.igtl import IgtlServer

    bench = fake_bench(flood=3)
    slicer = IgtlServer("127.0.0.1", 0).start()  # plays 3D Slicer's OpenIGTLinkIF in server mode (--publish)
    out = tmp_path / "run"
    addr = f"igtl://127.0.0.1:{bench.port}"
    live = Proc(
        "live",
        "--tracker",
        addr,
        "--robot",
        addr,
        "--controller",
        "straight_track",
        "--duration",
        "2.5",
        "--out",
        str(out),
        "--no-rt",
        "--no-status",
        "--tracker-timeout",
        "0.5",
        "--robot-timeout",
        "0.5",
        "--publish",
        f"igtl://127.0.0.1:{slicer.port}",
    )
    procs.append(live)
    code, stdout, stderr = live.finish()
    assert code == 0, stdout + stderr
    published = {r.message.device_name for r in slicer.drain()}
    slicer.close()
    assert {
        "TipToReference",
        "TipGoalToReference",
        "WristToReference",
        "WallToReference",
        "ControllerState",
    } <= published, published
    manifest, summary, t = _read_run(out)
    st = summary["igtl_tracker"]
    rejected = st.get("crc", 0) + st.get("non_rigid", 0) + st.get("unknown_type", 0)
    assert summary["updates"] >= 50, summary[
        "updates"
    ]  # the loop ran through the flood (its rate is the busy machine's business)
    assert rejected >= 0.9 * summary["updates"] * 3, st  # 3 malformed frames per tick, every one refused
    assert st.get("crc", 0) > 0 and st.get("non_rigid", 0) > 0 and st.get("unknown_type", 0) > 0
    # no malformed frame became a measurement: every tip the controller used is one the bench sent
    used = np.stack([t["p_tip_measured_world_x"], t["p_tip_measured_world_y"], t["p_tip_measured_world_z"]], axis=1)
    sent = np.array(bench.sent_tips)
    nearest = np.array([np.min(np.linalg.norm(sent - u, axis=1)) for u in used])
    assert np.all(nearest < 1e-6), nearest.max()
    assert np.all(t["tip_status"] == "OK") and not np.any(t["fallback"] == "tip_invalid")
    assert summary["safety_events"].get("fault", 0) == 0 and summary["servo_sent"] >= summary["updates"] - 2


def _fault_run(tmp_path, procs, fake_bench, interactive: bool):
    bench = fake_bench()
    out = tmp_path / ("interactive" if interactive else "plain")
    addr = f"igtl://127.0.0.1:{bench.port}"
    args = [
        "live",
        "--tracker",
        addr,
        "--robot",
        addr,
        "--duration",
        "4",
        "--out",
        str(out),
        "--no-rt",
        "--tracker-timeout",
        "0.5",
        "--robot-timeout",
        "0.5",
    ] + (["--interactive"] if interactive else [])
    live = Proc(*args, stdin=subprocess.PIPE if interactive else None)
    procs.append(live)
    assert live.wait_err("live t=   1.0"), live.finish()
    bench.wrist_offset_m = np.array([0.0, 0.015, 0.0])  # the robot reports a wrist 15 mm off its setpoint
    return bench, live, out


def test_a_tracking_error_fault_disables_the_robot_and_exits_3(tmp_path, procs, fake_bench):
    bench, live, out = _fault_run(tmp_path, procs, fake_bench, interactive=False)
    code, stdout, stderr = live.finish()
    assert code == 3, stdout + stderr
    manifest, summary, t = _read_run(out)
    assert manifest["status"] == "fault" and "tracking error on axis y" in manifest["reason"]
    assert summary["safety_events"]["fault"] == 1 and summary["robot_state_final"] == "DISABLED"
    assert t["safety_state"][-1] == "FAULT"


def test_interactive_enter_acknowledges_the_fault_and_re_enables(tmp_path, procs, fake_bench):
    bench, live, out = _fault_run(tmp_path, procs, fake_bench, interactive=True)
    assert live.wait_err("press Enter to acknowledge"), "".join(live.err_lines)
    bench.wrist_offset_m = np.zeros(3)
    time.sleep(0.2)
    live.proc.stdin.write("\n")
    live.proc.stdin.flush()
    assert live.wait_err("fault acknowledged: re-enabled"), "".join(live.err_lines)
    code, stdout, stderr = live.finish()
    assert code == 0, stdout + stderr
    manifest, summary, t = _read_run(out)
    assert manifest["status"] == "ok" and summary["fault_acknowledged"] == 1 and summary["safety_events"]["fault"] == 1
    k = int(np.nonzero(t["safety_state"] == "FAULT")[0][-1])
    assert (
        np.all(t["safety_state"][k + 1 :] != "FAULT") and len(t["t_s"]) - k > 50
    )  # running again after the acknowledgement


# ---------------------------------------------------------------------- arguments


@pytest.mark.parametrize(
    "args, match",
    [
        (["--tracker", "tcp://x:1"], "--tracker igtl://HOST:PORT"),
        (["--tracker", "igtl://127.0.0.1:1", "--controller", "pid"], "--controller"),
        (["--tracker", "igtl://127.0.0.1:1", "--wall", "flat"], "--wall"),
        (["--tracker", "igtl://127.0.0.1:1", "--camera", "opencv:0"], "only with --wall tracked"),
        (["--tracker", "igtl://127.0.0.1:1", "--wall", "tracked", "--camera", "usb:0"], "--camera opencv:INDEX"),
        (["--tracker", "igtl://127.0.0.1:1", "--wall", "tracked", "--camera", "opencv:0"], "--camera-calibration FILE"),
        (
            ["--tracker", "igtl://127.0.0.1:1", "--wall", "tracked", "--camera-calibration", "/nonexistent.json"],
            "--camera-calibration",
        ),
        (["--tracker", "igtl://127.0.0.1:1", "--duration", "0"], "--duration > 0"),
        (["--tracker", "igtl://127.0.0.1:1", "--robot", "ur5"], "--robot sim, igtl://HOST:PORT or dxl:PORT"),
        (["--tracker", "igtl://127.0.0.1:1", "--robot", "dxl:/dev/null"], "--kinematics module:attribute"),
        (["--tracker", "igtl://127.0.0.1:1", "--tip-device", "X" * 21], "--tip-device"),
        (["--tracker", "igtl://127.0.0.1:1", "--registration", "/nonexistent.npy"], "--registration"),
    ],
)
def test_bad_arguments_exit_2_naming_the_argument(tmp_path, capsys, args, match):
    geo = tmp_path / "geo.json"
    geo.write_text(json.dumps(_GEOMETRY))
    extra = ["--geometry", str(geo)] if "--robot" in args else []
    assert main(["live", *args, *extra, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert match in err and err.count("\n") == 1, err


_GEOMETRY = {
    "port_mm": [460.0, 0.0, 0.0],
    "surface_center_mm": [740.0, 0.0, 0.0],
    "surface_normal_out": [-1.0, 0.0, 0.0],
    "wall_depth_mm": 6.0,
    "rod_length_mm": 400.0,
    "EI_n_m2": 0.5,
    "tracker_rate_hz": 144.0,
}


def test_an_unreachable_tracker_exits_1_with_one_line_and_a_failed_run(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["live", "--tracker", "igtl://127.0.0.1:1", "--out", str(out), "--connect-timeout", "0.3"]) == 1
    err = capsys.readouterr().err
    # a refused connection is not a missing BenchSimInfo: the line says nothing listens, and no --geometry hint
    assert "trocar: error: tracker igtl://127.0.0.1:1: not connected after" in err and "ECONNREFUSED" in err, err
    assert "nothing listens there" in err and "--geometry" not in err
    assert json.loads((out / "manifest.json").read_text())["status"] == "failed"


# ---------------------------------------------------------------------- measurement (opt-in, not a unit test)


@pytest.mark.slow
@pytest.mark.skipif(
    not __import__("os").environ.get("TROCAR_LIVE_COMPARE"), reason="a 2-minute measurement: TROCAR_LIVE_COMPARE=1"
)
def test_flex_track_through_live_beside_the_in_process_trial(tmp_path, procs):
    """Goal of the live bench: ``bench-sim`` + ``trocar live`` (Flex-Track, 3 subjects x 20 s, seed 0) give a mean max
    incursion within 1.5x of the in-process trial of the same bench (config, subject traits, seeds, spawn order).
    ``TROCAR_LIVE_COMPARE=1 .venv/bin/python -m pytest tests/cli/test_live.py -k in_process -s`` prints the table."""
    from trocar.bench import bench_sim_config
    from trocar.sim.flexion.bench import run_flexion_trial
    from trocar.sim.flexion.operator import SyntheticSubject, sample_traits
    from trocar.sim.flexion.plant import BenchGeometry

    cfg = bench_sim_config()
    geo = BenchGeometry.from_config(cfg)
    rt = __import__("os").environ.get("TROCAR_LIVE_COMPARE_RT", "1") == "1"
    rows = []
    for subject in range(3):
        rng = np.random.default_rng(0)
        op_rng, sensor_rng = rng.spawn(2)  # as bench-sim: the subject's, then the sensors'
        traits = sample_traits(np.random.default_rng(np.random.SeedSequence(0, spawn_key=(subject,))))
        op = SyntheticSubject(
            traits,
            op_rng,
            surface_center=geo.surface_center,
            normal_out=geo.normal_out,
            e_lateral=geo.e_lateral,
            e_vertical=geo.e_vertical,
            wall_depth_m=cfg.wall_depth_m,
            circle_radius_m=cfg.circle_diameter_m / 2,
            rate_hz=cfg.sensor_rate_hz,
        )
        log = run_flexion_trial("flex_track", op, sensor_rng, duration_s=20.0, cfg=cfg)
        inproc = 1e3 * max(float(log.depth_beyond_wall_m.max()), 0.0)
        port = _free_port()
        addr = f"igtl://127.0.0.1:{port}"
        out = tmp_path / f"s{subject}"
        live = Proc(
            "live",
            "--tracker",
            addr,
            "--robot",
            addr,
            "--duration",
            "20",
            "--out",
            str(out),
            "--connect-timeout",
            "60",
            "--no-status",
            "--tracker-timeout",
            "0.5",
            "--robot-timeout",
            "0.5",
            *([] if rt else ["--no-rt"]),
        )
        procs.append(live)
        bench, _ = _bench_sim("--seed", "0", "--subject", str(subject), "--duration", "40", serve=f"127.0.0.1:{port}")
        procs.append(bench)
        code, stdout, stderr = live.finish(timeout_s=120)
        bench.kill()
        assert code == 0, stdout + stderr
        manifest, summary, t = _read_run(out)
        lat = summary["latency_rx_to_servo_ms"]
        rows.append(
            (
                subject,
                inproc,
                summary["incursion"]["max_depth_mm"],
                dict(log.fallbacks).get("fit_failed", 0),
                summary["fallbacks"].get("fit_failed", 0),
                lat["median"],
                lat["p99"],
                manifest["timing"]["lateness_p99_ms"],
                manifest["timing"]["rt_options"]["sched_fifo"]["applied"],
            )
        )
    print(
        "\nsubject | in-process max depth mm | live max depth mm | ratio | fit_failed in-process / live | "
        "rx->servo median / p99 ms | live lateness p99 ms | SCHED_FIFO"
    )
    for r in rows:
        print(
            f"{r[0]} | {r[1]:.3f} | {r[2]:.3f} | {r[2] / r[1]:.2f} | {r[3]} / {r[4]} | "
            f"{r[5]:.2f} / {r[6]:.2f} | {r[7]:.3f} | {r[8]}"
        )
    a, b = np.mean([r[1] for r in rows]), np.mean([r[2] for r in rows])
    print(f"mean | {a:.3f} | {b:.3f} | {b / a:.2f}")
    assert b <= 1.5 * a and a <= 1.5 * b


def test_a_dynamixel_robot_without_the_hardware_extra_says_which_in_one_line(tmp_path, fake_bench):
    bench = fake_bench()
    hook = Path(__file__).with_name("_blocked_imports.py")
    proc = subprocess.run(
        [
            sys.executable,
            str(hook),
            "dynamixel_sdk,serial",
            "--",
            "live",
            "--tracker",
            f"igtl://127.0.0.1:{bench.port}",
            "--robot",
            "dxl:/dev/null",
            "--kinematics",
            "trocar.hardware.kinematics:EXAMPLE_ARM",
            "--duration",
            "1",
            "--out",
            str(tmp_path / "run"),
            "--no-rt",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("trocar: error")]
    assert len(lines) == 1 and "trocar[hardware]" in lines[0], proc.stderr
    assert json.loads((tmp_path / "run" / "manifest.json").read_text())["status"] == "failed"


def test_sigterm_disables_the_robot_and_finishes_the_run_with_the_reason(tmp_path, procs, fake_bench):
    bench = fake_bench()
    addr = f"igtl://127.0.0.1:{bench.port}"
    out = tmp_path / "run"
    live = Proc(
        "live",
        "--tracker",
        addr,
        "--robot",
        addr,
        "--duration",
        "30",
        "--out",
        str(out),
        "--no-rt",
        "--tracker-timeout",
        "0.5",
        "--robot-timeout",
        "0.5",
    )
    procs.append(live)
    assert live.wait_err("live t=   1.0"), live.finish()
    n_servo = bench.servo
    live.proc.send_signal(signal.SIGTERM)
    code, stdout, stderr = live.finish()
    assert code == 143, stdout + stderr
    manifest, summary, t = _read_run(out)
    assert manifest["status"] == "interrupted" and manifest["reason"] == "terminated (SIGTERM)"
    assert summary["robot_state_final"] == "DISABLED" and len(t["t_s"]) > 50
    assert bench.servo > n_servo  # it was commanding until the signal


def test_warm_up_runs_the_flexed_fit_and_the_straight_fallback():
    """Both compiled paths of the Flex-Track update run before the clock starts (a cold cache cost the first
    ticks 1.5-4.5 s on the loaded machine: a lost tracker)."""
    from trocar.bench import LiveGeometry, LiveLoop, LiveOptions, SimulatedWristRobot
    from trocar.io.igtl import IgtlClient

    geo = LiveGeometry.from_info(dict(_GEOMETRY, wrist_initial_mm=[100.0, 0.0, 0.0]))
    client = IgtlClient("127.0.0.1", 1)
    loop = LiveLoop(client, SimulatedWristRobot([0.1, 0.0, 0.0]), geo, LiveOptions())
    assert loop.warm_up() == {"none": 2, "fit_failed": 1}
    assert loop.diagram.system("controller")._last_setpoint is None  # reset afterwards
    client.close()
