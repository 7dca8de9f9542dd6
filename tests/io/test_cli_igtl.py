"""``trocar igtl record | replay | monitor`` as subprocesses against loopback peers, bounded in time."""

import json
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from trocar.io.igtl import IgtlClient, IgtlServer, Message, String, Transform, decode, encode
from trocar.io.igtl._recording import read_recording

pytest.importorskip("mcap")
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def _trocar(*args, **kw):
    return subprocess.Popen(
        [sys.executable, "-m", "trocar", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
        **kw,
    )


def _wait(cond, timeout=10.0):
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.005)
    return cond()


def _free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def _T(x):
    T = np.eye(4)
    T[:3, 3] = [x, 0.0, 0.0]
    return T


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "run"
    srv = IgtlServer(port=0).start()
    proc = _trocar("igtl", "record", f"igtl://127.0.0.1:{srv.port}", "--out", str(out))
    try:
        assert _wait(lambda: srv.connected), proc.stderr.read() if proc.poll() is not None else "no connection"
        for i in range(40):
            srv.send(Message("NeedleToTracker", Transform(_T(i)), 1000.0 + 0.01 * i, {"TransformStatus": "OK"}, 2))
            time.sleep(0.005)
        srv.send(Message("ControllerState", String("ENABLED")))
        odd = bytearray(encode(Message("X", String("?"))))
        odd[2:14] = b"TDATA\0\0\0\0\0\0\0"  # a type we do not decode: recorded all the same
        srv.send(bytes(odd))
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        out_text, err_text = proc.communicate(timeout=10)
    finally:
        proc.kill()
        srv.close()
    assert proc.returncode == 0, err_text
    assert "recorded 42 messages" in out_text and "SIGINT" in out_text
    return out


def test_record_keeps_every_message_with_its_receive_time(recording):
    manifest = json.loads((recording / "manifest.json").read_text())
    summary = json.loads((recording / "summary.json").read_text())
    assert manifest["status"] == "ok" and "recording.mcap" in manifest["files"]
    assert summary["messages"] == 42 and summary["ended_by"] == "SIGINT"
    msgs = read_recording(recording)
    assert [(m.device, m.type_name) for m in msgs[-2:]] == [("ControllerState", "STRING"), ("X", "TDATA")]
    tr = [decode(m.raw) for m in msgs if m.type_name == "TRANSFORM"]
    assert [t.content.matrix[0, 3] for t in tr] == list(range(40)) and tr[0].metadata == {"TransformStatus": "OK"}
    times = [m.log_time_ns for m in msgs]
    assert times == sorted(times) and (times[39] - times[0]) * 1e-9 > 39 * 0.005 * 0.9  # receive times, not send times
    assert abs(times[0] * 1e-9 - time.time()) < 600  # log time is on the epoch scale


def test_replay_serves_in_order_at_the_paced_speed(recording):
    port = _free_port()
    msgs = read_recording(recording)
    span_s = (msgs[-1].log_time_ns - msgs[0].log_time_ns) * 1e-9
    proc = _trocar("igtl", "replay", str(recording), "--serve", f"127.0.0.1:{port}", "--speed", "2", "--clients", "1")
    try:
        cli = IgtlClient("127.0.0.1", port, allow_unknown=True, backoff_initial_s=0.02)
        got = []
        deadline = time.monotonic() + 10
        while len(got) < len(msgs) and time.monotonic() < deadline:
            r = cli.get(0.1)
            if r is not None:
                got.append(r)
        out_text, err_text = proc.communicate(timeout=10)
        cli.close()
    finally:
        proc.kill()
    assert proc.returncode == 0, err_text
    assert [r.raw for r in got] == [m.raw for m in msgs]
    took = (got[-1].rx_ns - got[0].rx_ns) * 1e-9
    assert span_s / 2 * 0.7 < took < span_s / 2 + 2.0, (took, span_s)  # paced, not dumped at once
    assert "served the recording to 1 client" in out_text


def test_monitor_lists_devices_and_rates():
    srv = IgtlServer(port=0).start()
    proc = _trocar(
        "igtl", "monitor", f"igtl://127.0.0.1:{srv.port}", "--duration", "1.2", "--interval", "0.5", "--json"
    )
    try:
        assert _wait(lambda: srv.connected)
        t_end = time.monotonic() + 1.5
        i = 0
        while time.monotonic() < t_end and proc.poll() is None:
            srv.send(Message("StylusToTracker", Transform(_T(i)), 5.0 + i))
            i += 1
            time.sleep(0.01)
        out_text, err_text = proc.communicate(timeout=10)
    finally:
        proc.kill()
        srv.close()
    assert proc.returncode == 0, err_text
    last = json.loads(out_text.strip().splitlines()[-1])
    (row,) = last["devices"]
    assert row["device"] == "StylusToTracker" and row["type"] == "TRANSFORM" and row["count"] > 20
    assert 5 < row["rate_hz"] < 130  # sent at most every 10 ms (a scheduling stall can bunch a few)
    assert row["last_timestamp_s"] >= 5.0 + row["count"] - 1 - 1e-6


@pytest.mark.parametrize(
    "args, needle",
    [
        (["igtl", "record", "tcp://h:1", "--out", "x"], "igtl://HOST:PORT"),
        (["igtl", "monitor", "igtl://h:70000"], "port in [1, 65535]"),
        (["igtl", "replay", ".", "--serve", "abc"], "--serve"),
        (["igtl", "replay", "/nonexistent", "--serve", "0"], "recording.mcap"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(args, needle, capsys):
    from trocar.cli import main

    assert main(args) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1, err


# -- a recorder killed mid-stream ---------------------------------------------------------------------------------


def _stream_144hz(srv, stop, sent):
    """TRANSFORMs at 144 Hz until ``stop`` is set (a tracker stream, as PLUS or bench-sim sends it)."""
    i = 0
    t_next = time.monotonic()
    while not stop.is_set():
        srv.send(Message("StylusToTracker", Transform(_T(i * 1e-3)), 2000.0 + i / 144, {"TransformStatus": "OK"}, 2))
        sent.append(time.monotonic())
        i += 1
        t_next += 1 / 144
        time.sleep(max(0.0, t_next - time.monotonic()))


def _killed_recording(out, run_s):
    import threading

    srv = IgtlServer(port=0).start()
    proc = _trocar("igtl", "record", f"igtl://127.0.0.1:{srv.port}", "--out", str(out))
    stop, sent = threading.Event(), []
    sender = threading.Thread(target=_stream_144hz, args=(srv, stop, sent), daemon=True)
    try:
        assert _wait(lambda: srv.connected, 30), proc.stderr.read() if proc.poll() is not None else "no connection"
        sender.start()
        time.sleep(run_s)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        stop.set()
        sender.join(5)
        proc.kill()
        srv.close()
    return len(sent)


def _serve_all(directory, speed):
    """Run ``trocar igtl replay`` for one client and return (messages it received, replay's stderr)."""
    port = _free_port()
    proc = _trocar(
        "igtl", "replay", str(directory), "--serve", f"127.0.0.1:{port}", "--speed", str(speed), "--clients", "1"
    )
    got = []
    try:
        cli = IgtlClient("127.0.0.1", port, allow_unknown=True, backoff_initial_s=0.02)
        deadline = time.monotonic() + 60
        while proc.poll() is None and time.monotonic() < deadline:
            r = cli.get(0.1)
            if r is not None:
                got.append(r)
        while (r := cli.get(0.2)) is not None:
            got.append(r)
        cli.close()
        out_text, err_text = proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert proc.returncode == 0, err_text
    return got, err_text


@pytest.mark.parametrize("run_s, kept_s", [(6.0, 5.0), (21.0, 20.0)])
def test_a_sigkilled_recorder_leaves_what_replay_serves_and_repair_completes(tmp_path, run_s, kept_s):
    from mcap.reader import make_reader

    out = tmp_path / "rec"
    sent = _killed_recording(out, run_s)
    assert json.loads((out / "manifest.json").read_text())["status"] == "running"
    msgs = read_recording(out)
    span = (msgs[-1].log_time_ns - msgs[0].log_time_ns) * 1e-9
    assert span >= kept_s and len(msgs) >= kept_s * 144 * 0.9, (span, len(msgs), sent)
    got, err = _serve_all(out, speed=10)
    assert [r.raw for r in got] == [m.raw for m in msgs]
    (warning,) = [line for line in err.splitlines() if line.startswith("warning:")]
    assert "was cut" in warning and f"{len(msgs)} messages" in warning and "trocar igtl repair" in warning
    assert json.loads((out / "manifest.json").read_text())["status"] == "crashed"  # replay saw the dead holder
    # repair: a complete file that mcap's own reader reads whole, the cut original kept
    cut_bytes = (out / "recording.mcap").read_bytes()
    proc = subprocess.run(
        [sys.executable, "-m", "trocar", "igtl", "repair", str(out)],
        capture_output=True,
        text=True,
        env=ENV,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert f"{len(msgs)} messages" in proc.stdout and (out / "recording.cut.mcap").read_bytes() == cut_bytes
    with open(out / "recording.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary().statistics.message_count == len(msgs)
        assert [bytes(m.data) for _, _, m in reader.iter_messages()] == [m.raw for m in msgs]
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["repaired"]["messages"] == len(msgs) and "recording.cut.mcap" in manifest["files"]
    again = subprocess.run(
        [sys.executable, "-m", "trocar", "igtl", "repair", str(out)],
        capture_output=True,
        text=True,
        env=ENV,
        timeout=60,
    )
    assert again.returncode == 0 and "nothing to repair" in again.stdout


@pytest.mark.parametrize(
    "content, needle",
    [
        (b"", "is empty (0 bytes): the recorder was killed before its first chunk"),
        (b"not an mcap file at all", "not starting with the MCAP magic"),
        (b"\x89MCAP0\r\n\x01", "got none (no footer"),
    ],
)
def test_an_empty_or_garbage_recording_is_one_line_with_a_reason(tmp_path, capsys, content, needle):
    from trocar.cli import main

    (tmp_path / "recording.mcap").write_bytes(content)
    assert main(["igtl", "replay", str(tmp_path), "--serve", "0"]) == 2
    err = capsys.readouterr().err
    assert needle in err and len([ln for ln in err.strip().splitlines() if not ln.startswith("warning:")]) == 1, err
    assert main(["igtl", "repair", str(tmp_path)]) == 2
