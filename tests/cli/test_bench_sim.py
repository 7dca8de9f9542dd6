"""``trocar bench-sim``: a real subprocess on loopback, read by our IgtlClient and by pyigtl. The streams and
their rate (from the sender's timestamps, not from the wall clock of the reader), a servo_cp moving the wrist,
a flood of malformed input changing nothing, command authority (one client at a time: claim, refusal, a second
client's commands moving nothing, release by DISABLE and by the holder's loss), scripted dropouts, SIGTERM ending
it cleanly, bad arguments."""

import json
import math
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from trocar.bench import DEVICES, bench_sim_config, pose_from_direction
from trocar.cli import main
from trocar.io.igtl import IgtlClient, Message, String, Transform, crc64, encode
from trocar.sim.flexion.bench import initial_wrist
from trocar.sim.flexion.plant import BenchGeometry

HOOK = Path(__file__).with_name("_blocked_imports.py")


class BenchSimProcess:
    """``trocar bench-sim --serve 0 ...`` in a subprocess; its port read from the first stdout line."""

    def __init__(self, *args, blocked: str | None = None):
        cmd = [sys.executable, "-m", "trocar", "bench-sim", "--serve", "0", *args]
        if blocked is not None:
            cmd = [sys.executable, str(HOOK), blocked, "--", "bench-sim", "--serve", "0", *args]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        if "serving on" not in line:
            out, err = self.proc.communicate(timeout=30)
            raise AssertionError(f"bench-sim did not start: {line!r} {out!r} {err!r}")
        self.host, port = line.strip().rsplit(" ", 1)[-1].rsplit(":", 1)
        self.port = int(port)

    def stop(self, sig=signal.SIGTERM, timeout=30):
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        out, err = self.proc.communicate(timeout=timeout)
        return self.proc.returncode, out, err

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate(timeout=30)


@pytest.fixture
def bench():
    procs = []

    def start(*args, **kw):
        p = BenchSimProcess(*args, **kw)
        procs.append(p)
        return p

    yield start
    for p in procs:
        p.kill()


def collect(client: IgtlClient, seconds: float) -> list:
    """Every message received during ``seconds`` (pumped by the reader: no thread)."""
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        client.pump(0.01)
        out += client.drain()
    return out


def by_device(recs) -> dict:
    d = {}
    for r in recs:
        d.setdefault(r.message.device_name, []).append(r.message)
    return d


def wait_connected(client, timeout=10.0):
    end = time.monotonic() + timeout
    while not client.connected and time.monotonic() < end:
        client.pump(0.01)
    assert client.connected


GEO_CFG = bench_sim_config("realistic")
GEO = BenchGeometry.from_config(GEO_CFG)
P_W0_MM = 1e3 * initial_wrist(GEO_CFG, GEO)


COMMAND = "RobotCommand"  # bench-sim's command-authority device (BenchSimInfo "command_authority")


def claim(client: IgtlClient, name: str = "test", timeout_s: float = 5.0, word: str = "ENABLE", **meta):
    """Send ``word`` (ENABLE: claim control) on the command device and return the bench's answer
    ``(word, metadata)`` (and every other message read meanwhile, in ``client.kept``)."""
    client.send(Message(COMMAND, String(word), time.time(), {"ClientName": name, **meta}, header_version=2))
    end = time.monotonic() + timeout_s
    kept = getattr(client, "kept", [])
    while time.monotonic() < end:
        client.pump(0.01)
        for r in client.drain():
            if r.message.device_name == COMMAND:
                client.kept = kept
                return r.message.content.text, r.message.metadata
            kept.append(r)
    raise AssertionError(f"no answer on {COMMAND} within {timeout_s} s")


def servo(p_mm, status="OK", device=DEVICES["servo"], token=None, **meta):
    if token is not None:
        meta["CommandToken"] = token
    return Message(
        device,
        Transform(pose_from_direction(np.asarray(p_mm, dtype=float))),
        timestamp_s=time.time(),
        metadata={"TransformStatus": status, **meta},
        header_version=2,
    )


def nan_transform(p_mm) -> bytes:
    """A header-version-1 servo TRANSFORM whose x translation is NaN, with the CRC of that body."""
    raw = encode(Message(DEVICES["servo"], Transform(pose_from_direction(np.asarray(p_mm, dtype=float))), 0.0))
    body = bytearray(raw[58:])
    body[36:40] = struct.pack(">f", math.nan)  # the 10th float: translation x
    return raw[:50] + struct.pack(">Q", crc64(bytes(body))) + bytes(body)


def test_streams_servo_flood_and_sigterm(bench):
    b = bench("--seed", "3", "--duration", "60")
    client = IgtlClient(b.host, b.port)
    try:
        wait_connected(client)
        recs = collect(client, 2.0)
        dev = by_device(recs)
        # the info STRING first, then every device
        assert recs[0].message.device_name == DEVICES["info"]
        info = json.loads(recs[0].message.content.text)
        assert info["units"] == "mm" and info["devices"] == DEVICES and info["seed"] == 3
        np.testing.assert_allclose(info["wrist_initial_mm"], P_W0_MM, atol=1e-6)
        for key in ("tip", "wrist_sensor", "wrist", "master", "truth"):
            msgs = dev[DEVICES[key]]
            assert len(msgs) > 50, key
            assert all(m.header_version == 2 and m.metadata.get("TransformStatus") == "OK" for m in msgs), key
            ts = np.array([m.timestamp_s for m in msgs])
            assert np.all(np.diff(ts) > 0), key
            # 144 Hz by the sender's own clock (median period; the executor's lateness is microseconds to a few ms)
            assert abs(np.median(np.diff(ts)) - 1 / 144) < 0.5e-3, (key, np.median(np.diff(ts)))
        # the tracked tip near the silicone (x = 740 mm), the truth beside it within the sensor model's errors
        tip = np.array([m.content.matrix[:3, 3] for m in dev[DEVICES["tip"]]])
        true = np.array([m.content.matrix[:3, 3] for m in dev[DEVICES["truth"]]])
        assert np.all(np.abs(tip[:, 0] - 735.0) < 30.0)
        n = min(len(tip), len(true))
        assert np.median(np.linalg.norm(tip[:n] - true[:n], axis=1)) < 5.0
        # the robot's measured_cp: exactly where it started (the PD plant at rest on its initial setpoint)
        wrist = np.array([m.content.matrix[:3, 3] for m in dev[DEVICES["wrist"]]])
        np.testing.assert_allclose(wrist, np.tile(P_W0_MM, (len(wrist), 1)), atol=1e-3)
        p_rest = wrist[-1].copy()

        # ---- a flood of malformed input changes nothing (from the holder of command authority: past that check) ----
        flood_client = IgtlClient(b.host, b.port)
        wait_connected(flood_client)
        word, meta = claim(flood_client, "flood")
        assert word == "GRANTED", (word, meta)
        tok = meta["CommandToken"]
        flood = flood_client.connections[0].sock
        flood.setblocking(True)
        flood.settimeout(5.0)
        good = encode(servo(P_W0_MM + [0.0, 5.0, 0.0], token=tok))
        rng = np.random.default_rng(0)
        bad = []
        bad.append(good[:-8] + bytes(8 - 1) + b"\x01")  # wrong CRC (last byte of the body changed)
        h = bytearray(good)
        h[2:14] = b"NOTATYPE\x00\x00\x00\x00"  # unknown type
        bad.append(bytes(h))
        bad.append(nan_transform(P_W0_MM + [0.0, 5.0, 0.0]))  # NaN, with a right CRC
        skew = pose_from_direction(P_W0_MM + [0.0, 5.0, 0.0])
        skew[:3, :3] *= 1.5  # not rigid
        bad.append(
            encode(Message(DEVICES["servo"], Transform(skew), 0.0, {"TransformStatus": "OK", "CommandToken": tok}, 2))
        )
        bad.append(encode(servo(P_W0_MM + [0.0, 5.0, 0.0], status="INVALID", token=tok)))
        bad.append(encode(servo(P_W0_MM + [0.0, 5.0, 0.0], Units="m", token=tok)))  # wrong units
        bad.append(encode(servo(P_W0_MM + [500.0, 0.0, 0.0], token=tok)))  # outside the workspace
        bad.append(
            encode(servo(P_W0_MM + [25.0, 0.0, 0.0], token=tok))
        )  # the straight tip 20 mm deep: through the dish's 15 mm bottom
        bad.append(encode(servo(P_W0_MM + [0.0, 5.0, 0.0], device="OtherToTracker", token=tok)))  # another device
        bad.append(encode(Message(DEVICES["servo"], String("move!"), 0.0, {}, 2)))  # right name, wrong type
        for _ in range(20):
            for m in bad:
                flood.sendall(m)
        # then random bytes and a header announcing a 4 GiB body (closes that connection, nothing else)
        flood.sendall(rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
        time.sleep(
            0.5
        )  # closing with the bench's stream unread resets the connection, which may discard what it has not read yet
        flood_client.close()  # (the random bytes broke its framing: the bench closed it, and released its authority)
        huge = socket.create_connection((b.host, b.port))
        hdr = bytearray(good[:58])
        struct.pack_into(">Q", hdr, 42, 4 * 1024**3)
        huge.sendall(bytes(hdr))
        time.sleep(0.3)
        huge.close()
        client.drain()
        recs = collect(client, 1.0)
        wrist = np.array([m.content.matrix[:3, 3] for m in by_device(recs)[DEVICES["wrist"]]])
        assert len(wrist) > 20
        np.testing.assert_array_equal(wrist, np.tile(p_rest, (len(wrist), 1)))  # not a micrometre of motion

        # ---- a servo_cp moves the wrist (once this client holds command authority) ----
        word, meta = claim(client, "main")
        assert word == "GRANTED", (word, meta)  # the flood's authority was released when its connection closed
        target = P_W0_MM + np.array([0.0, 5.0, 0.0])
        client.send(servo(target, token=meta["CommandToken"]))
        recs = collect(client, 1.5)
        wrist = np.array([m.content.matrix[:3, 3] for m in by_device(recs)[DEVICES["wrist"]]])
        np.testing.assert_allclose(wrist[-1], target, atol=0.2)  # the 8 Hz critically damped PD loop has settled
        assert np.all(np.diff(wrist[:, 1]) >= -1e-3)  # approached monotonically (critically damped)
    finally:
        client.close()
    code, out, err = b.stop(signal.SIGTERM)
    assert code == 0, err
    line = out.strip().splitlines()[-1]
    assert line.startswith("bench-sim: stopped (SIGTERM)"), out
    # the good one accepted; refused: 20 x (status INVALID, units m, outside the workspace, through the dish); the NaN
    # and the non-rigid ones never got past the codec, the other device and the STRING are ignored
    assert " 1 servo_cp accepted, 80 refused" in line, line


def _wrist_mm(recs) -> np.ndarray:
    return np.array([m.content.matrix[:3, 3] for m in by_device(recs).get(DEVICES["wrist"], [])])


def test_one_client_commands_at_a_time(bench, tmp_path):
    # with no controller a client must claim before it commands; while one holds control a second client's claim
    # is refused naming the holder, its commands move nothing and the holder is told; the holder's DISABLE, or its
    # connection closing, releases control
    b = bench("--duration", "60", "--no-rt", "--out", str(tmp_path / "run"))
    a, c = IgtlClient(b.host, b.port), IgtlClient(b.host, b.port)
    try:
        wait_connected(a)
        wait_connected(c)
        recs = collect(a, 0.5)
        info = json.loads(recs[0].message.content.text)
        assert info["command_authority"] == {
            "protocol": "trocar-authority/1",
            "device": COMMAND,
            "token_key": "CommandToken",
            "commands": [DEVICES["servo"]],
        }
        a_addr = "127.0.0.1:%d" % a.connections[0].sock.getsockname()[1]
        c_addr = "127.0.0.1:%d" % c.connections[0].sock.getsockname()[1]
        # ---- nobody holds control: a command without a claim moves nothing ----
        for _ in range(50):
            a.send(servo(P_W0_MM + [0.0, 5.0, 0.0]))
        wrist = _wrist_mm(collect(a, 0.7))
        assert len(wrist) > 30
        np.testing.assert_allclose(wrist, np.tile(P_W0_MM, (len(wrist), 1)), atol=1e-3)
        # ---- a claims; c's claim is refused naming a ----
        word, meta = claim(a, "controller-a")
        assert word == "GRANTED" and len(meta["CommandToken"]) == 32 and meta["Holder"] == f"{a_addr} (controller-a)"
        tok_a = meta["CommandToken"]
        word, meta = claim(c, "intruder-c")
        assert word == "REFUSED" and meta["Holder"] == f"{a_addr} (controller-a)" and "CommandToken" not in meta
        # ---- c's commands (even with a's token) move nothing; a is told ----
        a.drain()
        for _ in range(200):
            c.send(servo(P_W0_MM + [0.0, -5.0, 0.0], token=tok_a, ClientName="intruder-c"))
        target_a = P_W0_MM + np.array([0.0, 0.0, 3.0])
        a.send(servo(target_a, token=tok_a))
        recs = collect(a, 1.5)
        reports = [r.message for r in recs if r.message.device_name == COMMAND]
        assert reports and all(m.content.text == "INTRUSION" for m in reports), reports
        kinds = {m.metadata["Kind"] for m in reports}
        assert "command" in kinds and all(c_addr in m.metadata["Intruder"] for m in reports)
        assert len(reports) <= 3  # the first at once, then at most once a second: not one per command
        wrist = _wrist_mm(recs)
        np.testing.assert_allclose(wrist[-1], target_a, atol=0.2)  # a's setpoint, reached
        assert np.all(wrist[:, 1] > P_W0_MM[1] - 0.01)  # never a step toward c's -5 mm
        # ---- a releases (DISABLE with its token); c claims and commands ----
        word, meta = claim(a, "controller-a", word="DISABLE", CommandToken=tok_a)
        assert word == "RELEASED", (word, meta)
        word, meta = claim(c, "intruder-c")
        assert word == "GRANTED", (word, meta)
        tok_c = meta["CommandToken"]
        assert tok_c != tok_a
        # ---- c's connection closes: control is released, a claims again ----
        c.close()
        time.sleep(0.3)
        word, meta = claim(a, "controller-a")
        assert word == "GRANTED" and meta["CommandToken"] not in (tok_a, tok_c), (word, meta)
    finally:
        a.close()
        c.close()
    code, out, err = b.stop(signal.SIGTERM)
    assert code == 0, err
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    counts, auth = summary["counts"], summary["authority"]
    assert counts["servo_accepted"] == 1 and counts["servo_unauthorised"] == 250, counts
    assert auth["counts"]["unclaimed"] == 50 and auth["counts"]["unauthorised"] == 200, auth["counts"]
    assert [h["holder"] for h in auth["holders"]] == [
        f"{a_addr} (controller-a)",
        f"{c_addr} (intruder-c)",
        f"{a_addr} (controller-a)",
    ]
    assert auth["holders"][0]["why"] == "DISABLE" and "connection closed" in auth["holders"][1]["why"]
    assert "authority" in err and err.count(f"{c_addr}") <= 6, err  # logged once per client, not per message


def test_scripted_dropouts_and_pyigtl_reads_the_streams(bench):
    pyigtl = pytest.importorskip("pyigtl")
    b = bench("--drop-tip", "0.8:1.2", "--drop-wrist", "0.8:1.2", "--drop-style", "status", "--duration", "60")
    client = IgtlClient(b.host, b.port)
    try:
        wait_connected(client)
        recs = collect(client, 2.0)
    finally:
        client.close()
    dev = by_device(recs)
    for key in ("tip", "wrist"):
        msgs = dev[DEVICES[key]]
        status = [m.metadata["TransformStatus"] for m in msgs]
        ts = np.array([m.timestamp_s for m in msgs])
        missing = ts[np.array(status) == "MISSING"]
        assert len(missing) > 30, key  # 0.4 s at 144 Hz: about 58
        assert missing.max() - missing.min() < 0.42, key
        ok = ts[np.array(status) == "OK"]
        assert np.any(ok < missing.min()) and np.any(ok > missing.max()), key
    # pyigtl, the independent peer, parses the same stream
    c = pyigtl.OpenIGTLinkClient(b.host, b.port)
    try:
        msg = c.wait_for_message(DEVICES["tip"], timeout=10)
        assert msg is not None and msg.matrix.shape == (4, 4)
        assert abs(msg.matrix[0, 3] - 735.0) < 30.0
    finally:
        code, _, err = (
            b.stop()
        )  # first: pyigtl's stop() waits for its reader thread, which waits for the server to close
        c.stop()
    assert code == 0, err


def test_silent_wrist_dropout_sends_nothing(bench):
    b = bench("--drop-wrist", "0.5:1.0", "--drop-style", "silent", "--duration", "60", "--no-rt")
    client = IgtlClient(b.host, b.port)
    try:
        wait_connected(client)
        recs = collect(client, 1.6)
    finally:
        client.close()
    dev = by_device(recs)
    ts_tip = np.array([m.timestamp_s for m in dev[DEVICES["tip"]]])
    ts_w = np.array([m.timestamp_s for m in dev[DEVICES["wrist"]]])
    gap = np.max(np.diff(ts_w))
    assert 0.45 < gap < 0.52  # the wrist stream stops for the window, the tip stream does not
    assert np.max(np.diff(ts_tip)) < 0.1
    assert all(m.metadata["TransformStatus"] == "OK" for m in dev[DEVICES["wrist"]])
    assert b.stop()[0] == 0


def test_runs_in_a_core_install_and_writes_its_timing(bench, tmp_path):
    from trocar._optional import EXTRAS

    b = bench("--duration", "0.5", "--out", str(tmp_path / "run"), blocked=",".join(sorted(EXTRAS)))
    code, _, err = b.proc.wait(timeout=60), *b.proc.communicate(timeout=30)
    assert code == 0, err
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert manifest["status"] == "ok"
    for key in (
        "lateness_median_ms",
        "lateness_p99_ms",
        "lateness_p999_ms",
        "lateness_max_ms",
        "overruns",
        "late_2ms_fraction",
        "steal_ms",
        "rt_options",
    ):
        assert key in manifest["timing"], key
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["counts"]["tracker_updates"] > 10 and summary["ended"] == "duration"


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--serve", "99999"], "--serve"),
        (["--surface", "wavy"], "--surface"),
        (["--sensor-model", "perfect"], "--sensor-model"),
        (["--drop-tip", "5:1"], "--drop-tip"),
        (["--drop-wrist", "x"], "--drop-wrist"),
        (["--drop-style", "loud"], "--drop-style"),
        (["--duration", "-1"], "--duration"),
        (["--seed", "-2"], "--seed"),
    ],
)
def test_bad_arguments_exit_2_naming_the_option(args, needle, capsys):
    assert main(["bench-sim", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err


def test_breathing_surface_streams_the_endoscope_pair_and_its_calibration(bench):
    from trocar.bench import EndoscopeSystem
    from trocar.sim.image_guided.scene import BreathingSurface

    b = bench("--surface", "breathing", "--seed", "5", "--duration", "60")
    client = IgtlClient(b.host, b.port)
    try:
        wait_connected(client)
        recs = collect(client, 1.5)
    finally:
        client.close()
    assert b.stop()[0] == 0
    dev = by_device(recs)
    names = [r.message.device_name for r in recs[:3]]
    assert names == [DEVICES["info"], DEVICES["calibration"], DEVICES["camera"]]  # at connect, before any stream
    cal = json.loads(dev[DEVICES["calibration"]][0].content.text)
    assert (cal["width"], cal["height"], cal["f_px"], cal["baseline_mm"]) == (160, 120, 200.0, 12.0)
    np.testing.assert_allclose(dev[DEVICES["camera"]][0].content.matrix, cal["T_tracker_left_camera_mm"], atol=1e-3)
    info = json.loads(dev[DEVICES["info"]][0].content.text)
    assert info["surface"] == "breathing" and info["breathing"]["respiration_bpm"] == 75.0
    # the expected noise-free pairs: the same camera generator (the third child of --seed, after the subject's and
    # the sensors')
    geo_surface = BreathingSurface.for_bench(GEO, "breathing")
    ref = EndoscopeSystem(geo_surface, np.random.default_rng(5).spawn(3)[2])
    for side, base in (("left_image", ref.left), ("right_image", ref.right)):
        msgs = dev[DEVICES[side]]
        assert len(msgs) > 20
        ts = np.array([m.timestamp_s for m in msgs])
        assert abs(np.median(np.diff(ts)) - 1 / 30) < 1e-3  # 30 Hz by the sender's clock
        frames = [int(m.metadata["FrameNumber"]) for m in msgs]
        assert frames == sorted(frames) and len(set(frames)) == len(frames)
        for m, k in zip(msgs[::7], frames[::7]):
            img = m.content.pixels[0, :, :, 0]
            assert img.dtype == np.uint8 and img.shape == (120, 160)
            r = img.astype(float) - base[k % len(base)]
            assert 1.5 < r.std() < 2.6 and abs(r.mean()) < 0.3, (
                side,
                k,
                r.std(),
                r.mean(),
            )  # the 2-grey-level camera noise, nothing else
            others = np.array([np.std(img.astype(float) - b) for b in base])
            assert (
                r.std() <= others.min() + 0.05
            )  # no other phase matches better (two phases of equal amplitude render alike)
            assert np.median(others) > r.std() + 1.0  # and the surface does move: most phases look different
