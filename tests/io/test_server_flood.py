"""Servers that one client cannot stall, end to end with real processes on loopback (issue 27, deliverable 5).

- A flood of wrong-CRC messages (at least 40,000 a second, for 3 s) from one client that reconnects each
  time it is dropped keeps ``trocar bench-sim``'s tracker stream to another client at or above 140 Hz in
  every second of the flood, and ``trocar igtl replay``'s 144 Hz stream the same.
- Ten valid 32 MiB IMAGE messages sent to bench-sim stall its stream to another client by at most a few
  milliseconds beyond the stream's period (measured and printed; the bound asserted is the issue's 140 Hz).
- Three rounds of 10 x 32 MiB valid messages leave ``trocar igtl replay``'s resident memory within 50 MB
  of where it started.

The flooder is this file run as a script in its own process (``python test_server_flood.py flood ...``):
it targets 127.0.0.1 only and is bounded in time and in the number of messages it sends.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
HERE = Path(__file__).resolve()
FLOOD_S = 3.0
FLOOD_RATE = 50_000  # messages/s the flooder paces itself at (the floor is 40,000)
BIG_BYTES = 32 * 1024 * 1024


# ----------------------------------------------------------------------------- the flooder process
def _bad_crc_batch(n: int, mixed: bool = False) -> bytes:
    """``n`` wrong-CRC TRANSFORMs; ``mixed``: every 50th one valid, so the client is never dropped for a
    run of bad messages (only the read budget protects the others from it)."""
    from trocar.io.igtl import Message, Transform, encode

    good = encode(Message("Flood", Transform(np.eye(4)), 1.0))
    raw = bytearray(good)
    raw[57] ^= 0xFF  # the CRC's last byte: framed right, checked wrong
    if not mixed:
        return bytes(raw) * n
    return ((bytes(raw) * 49 + good) * (n // 50 + 1))[: n * len(good)]


def _big_image() -> bytes:
    from trocar.io.igtl import Image, Message, encode

    side = int(np.sqrt(BIG_BYTES // 2))
    return encode(Message("BigImage", Image.from_array(np.ones((side, side), dtype=np.uint16))))


def flood(port: int, seconds: float, rate: float, max_messages: int, mixed: bool = False) -> dict:
    """Send wrong-CRC TRANSFORMs to 127.0.0.1:port at ``rate`` a second for ``seconds`` (at most
    ``max_messages``), reconnecting each time the server drops the connection."""
    batch = _bad_crc_batch(200, mixed)
    size = len(batch) // 200
    sent_bytes, connections, refused = 0, 0, 0
    t0 = time.monotonic()
    sock, pending = None, memoryview(b"")
    while (now := time.monotonic()) - t0 < seconds and sent_bytes // size < max_messages:
        if sock is None:
            try:
                sock = socket.create_connection(("127.0.0.1", port), timeout=1.0)
            except OSError:
                refused += 1
                time.sleep(0.001)
                continue
            sock.setblocking(False)
            connections += 1
            pending = memoryview(b"")
        if sent_bytes >= (now - t0) * rate * size:  # ahead of the pace
            time.sleep(0.0005)
            continue
        if not pending:
            pending = memoryview(batch)
        try:
            n = sock.send(pending)
        except (BlockingIOError, InterruptedError):
            time.sleep(0.0002)
            continue
        except OSError:  # dropped by the server: reconnect and flood again
            sock.close()
            sock = None
            continue
        sent_bytes += n
        pending = pending[n:]
    if sock is not None:
        sock.close()
    took = time.monotonic() - t0
    return {"sent": sent_bytes // size, "seconds": took, "connections": connections, "refused": refused}


def send_big(port: int, count: int, rounds: int) -> dict:
    """Send ``rounds`` x ``count`` valid 32 MiB IMAGE messages to 127.0.0.1:port; each round on its own
    connection, ended by a half-close and a wait for the server to close (so it has read everything)."""
    raw = _big_image()
    took = []
    for _ in range(rounds):
        t0 = time.monotonic()
        with socket.create_connection(("127.0.0.1", port), timeout=60.0) as s:
            for _ in range(count):
                s.sendall(raw)
            s.shutdown(socket.SHUT_WR)
            while s.recv(65536):
                pass
        took.append(time.monotonic() - t0)
        print(json.dumps({"round_s": took[-1]}), flush=True)
    return {"bytes": len(raw), "rounds_s": took}


# ----------------------------------------------------------------------------- helpers
def _script(*args) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, str(HERE), *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV
    )


def _trocar(*args) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "trocar", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )


def _drain_in_background(stream, lines: list) -> threading.Thread:
    """Read a child's pipe to its end (a child whose pipe fills blocks on its writes)."""

    def run():
        for line in stream:
            lines.append(line)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise AssertionError(f"no VmRSS for pid {pid}")


class _Stream:
    """A client in its own thread keeping the receive time of every message of one device."""

    def __init__(self, port: int, device: str):
        from trocar.io.igtl import IgtlClient

        self.device = device
        self.client = IgtlClient("127.0.0.1", port, allow_unknown=True, backoff_initial_s=0.02)
        self.rx: list[float] = []
        self.sent: list[float] = []  # the sender's header timestamps (its own delays, not the receiver's)
        self.before: list[int] = []  # messages per second in the 3 s before a flood
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop:
            r = self.client.get(0.05)
            if r is not None and r.message.device_name == self.device:
                self.rx.append(r.rx_ns * 1e-9)
                self.sent.append(r.message.timestamp_s)

    def wait_for(self, n: int, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while len(self.rx) < n and time.monotonic() < deadline:
            time.sleep(0.01)
        return len(self.rx) >= n

    def between(self, t0: float, t1: float, sent: bool = False) -> np.ndarray:
        t = np.asarray(self.rx)
        keep = (t >= t0) & (t < t1)
        return np.asarray(self.sent)[keep] if sent else t[keep]

    def close(self):
        self._stop = True
        self._thread.join(2.0)
        self.client.close()


def _cpu_s(pid: int) -> float:
    """User + system CPU time of a process (s), from /proc/PID/stat."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _per_second(t: np.ndarray, t0: float, seconds: float) -> list[int]:
    return [int(np.count_nonzero((t >= t0 + k) & (t < t0 + k + 1))) for k in range(int(seconds))]


def _max_gap_ms(t: np.ndarray) -> float:
    return float(np.diff(t).max() * 1e3) if t.size > 1 else float("nan")


def _run_flood(
    port: int, stream: _Stream, mixed: bool = False, pid: int | None = None
) -> tuple[dict, list[int], float]:
    """The flood, with the stream's rate in each second of it (and, printed, in the 3 s before it: the
    same machine's load without the flood)."""
    assert stream.wait_for(int(3.5 * 144), 30.0), "the stream did not run for 3.5 s before the flood"
    cpu0 = _cpu_s(pid) if pid else 0.0
    time.sleep(1.0)
    t_before = time.monotonic()
    cpu1 = _cpu_s(pid) if pid else 0.0
    before = _per_second(stream.between(t_before - 3.0, t_before), t_before - 3.0, 3.0)
    print(f"\nper second in the 3 s before the flood: {before}", end="")
    proc = _script("flood", port, FLOOD_S, FLOOD_RATE, int(FLOOD_RATE * FLOOD_S * 1.1), int(mixed))
    t0 = time.monotonic()
    try:
        out, err = proc.communicate(timeout=FLOOD_S + 30)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    res = json.loads(out.strip().splitlines()[-1])
    t = stream.between(t0, t0 + FLOOD_S)
    sent_gap = _max_gap_ms(stream.between(t0, t0 + FLOOD_S, True))
    print(f"; the max gap of the sender's timestamps during it: {sent_gap:.1f} ms", end="")
    if pid:
        cpu2 = _cpu_s(pid)
        print(
            f"; the server's CPU {100 * (cpu1 - cpu0):.0f} % before, {100 * (cpu2 - cpu1) / (time.monotonic() - t_before):.0f} % during",
            end="",
        )
    print()
    stream.before = before
    return res, _per_second(t, t0, FLOOD_S), _max_gap_ms(t)


def _serving_address(proc: subprocess.Popen, needle: str, timeout_s: float) -> tuple[str, list]:
    """Wait for the child's ``needle HOST:PORT`` line (bench-sim on stdout)."""
    lines: list[str] = []
    found = threading.Event()
    addr = {}

    def run():
        for line in proc.stdout:
            lines.append(line)
            if needle in line and not found.is_set():
                addr["a"] = line.split(needle, 1)[1].split()[0]
                found.set()

    threading.Thread(target=run, daemon=True).start()
    found.wait(timeout_s)
    assert found.is_set(), f"no {needle!r} within {timeout_s} s: {lines} {proc.poll()}"
    return addr["a"], lines


# ----------------------------------------------------------------------------- bench-sim
@pytest.fixture(scope="module")
def bench_sim():
    # the first start compiles numba kernels into the cache (tens of seconds on 2 cores): waited for here
    proc = _trocar("bench-sim", "--serve", "127.0.0.1:0", "--no-rt")
    err: list[str] = []
    _drain_in_background(proc.stderr, err)
    try:
        addr, _ = _serving_address(proc, "serving on ", 240.0)
        yield proc, int(addr.rsplit(":", 1)[1]), err
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


@pytest.mark.parametrize("mixed", [False, True], ids=["dropped", "never-dropped"])
def test_a_reconnecting_wrong_crc_flood_keeps_bench_sims_stream_at_140_hz(bench_sim, mixed):
    proc, port, err = bench_sim
    stream = _Stream(port, "TipToTracker")
    try:
        assert stream.wait_for(200, 30.0), f"no TipToTracker stream from bench-sim: {err[-5:]}"
        n_err = len(err)
        res, per_s, gap = _run_flood(port, stream, mixed, proc.pid)
        assert proc.poll() is None, err[-10:]
    finally:
        stream.close()
    rate = res["sent"] / res["seconds"]
    print(
        f"\nbench-sim under a {'never-dropped' if mixed else 'dropped'} flood of {res['sent']} wrong-CRC messages in {res['seconds']:.2f} s ({rate:,.0f}/s, "
        f"{res['connections']} connections): TipToTracker per second {per_s}, max gap {gap:.1f} ms; "
        f"{len(err) - n_err} lines on its stderr"
    )
    if mixed:  # never dropped: it sends as fast as the server reads (TCP's window), up to 50,000 a second
        assert res["connections"] == 1, res
    else:  # the flood the issue asks for, dropped and back
        assert rate >= 40_000 and res["connections"] >= 2, res
    assert min(per_s) >= 140, f"{per_s} per second in the flood, {stream.before} in the 3 s before it"
    lines = [e for e in err if "crc:" in e]
    assert len(lines) <= 10 * FLOOD_S, lines[:20]  # once a second per client and kind, with a count


def test_large_valid_messages_stall_bench_sims_stream_by_a_few_milliseconds(bench_sim):
    proc, port, err = bench_sim
    stream = _Stream(port, "TipToTracker")
    try:
        assert stream.wait_for(200, 30.0), f"no TipToTracker stream from bench-sim: {err[-5:]}"
        t0 = time.monotonic()
        sender = _script("big", port, 10, 1)
        out, serr = sender.communicate(timeout=120)
        t1 = time.monotonic()
        assert sender.returncode == 0, serr
        time.sleep(0.2)
        assert proc.poll() is None, err[-10:]
    finally:
        stream.close()
    t = stream.between(t0, t1)
    res = json.loads(out.strip().splitlines()[-1])
    gap, sent_gap = _max_gap_ms(t), _max_gap_ms(stream.between(t0, t1, True))
    print(
        f"\nbench-sim while 10 x {res['bytes'] / 2**20:.0f} MiB IMAGE messages arrived in {t1 - t0:.2f} s: "
        f"TipToTracker max gap {gap:.1f} ms received, {sent_gap:.1f} ms in its timestamps (period 6.9 ms), "
        f"{t.size / (t1 - t0):.1f} Hz"
    )
    assert t.size / (t1 - t0) >= 140


def test_a_running_live_keeps_running_through_the_flood(bench_sim, tmp_path):
    proc, port, err = bench_sim
    out = tmp_path / "run"
    addr = f"igtl://127.0.0.1:{port}"
    live = _trocar(
        "live",
        "--tracker",
        addr,
        "--robot",
        addr,
        "--duration",
        "10",
        "--out",
        out,
        "--no-rt",
        "--connect-timeout",
        "30",
    )
    try:
        deadline = time.monotonic() + 30
        while not (out / "manifest.json").exists() and live.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(2.0)  # running (its own timeouts armed) before the flood starts
        assert live.poll() is None, live.communicate()
        flooder = _script("flood", port, FLOOD_S, FLOOD_RATE, int(FLOOD_RATE * FLOOD_S * 1.1))
        fout, ferr = flooder.communicate(timeout=FLOOD_S + 30)
        stdout, stderr = live.communicate(timeout=60)
    finally:
        live.kill()
    res = json.loads(fout.strip().splitlines()[-1])
    print(
        f"\nlive through a flood of {res['sent']} messages ({res['connections']} connections): exit {live.returncode}"
    )
    assert res["sent"] / res["seconds"] >= 40_000, res
    assert live.returncode == 0, stdout[-2000:] + stderr[-2000:]
    assert proc.poll() is None


# ----------------------------------------------------------------------------- igtl replay
@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """60 s of a 144 Hz TipToTracker stream, written with the recorder itself."""
    pytest.importorskip("mcap")
    from trocar.io.igtl import Message, Transform, encode, unpack_header
    from trocar.io.igtl._recording import McapRecorder

    out = tmp_path_factory.mktemp("flood") / "run"
    out.mkdir()
    rec = McapRecorder(out / "recording.mcap")
    t0 = time.monotonic_ns()
    for i in range(144 * 60):
        raw = encode(Message("TipToTracker", Transform(np.eye(4)), 1000.0 + i / 144))
        rec(raw, unpack_header(raw), t0 + int(i * 1e9 / 144), "127.0.0.1:1")
    rec.close()
    return out


def _replay(recording) -> tuple[subprocess.Popen, int, list]:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    proc = _trocar("igtl", "replay", recording, "--serve", f"127.0.0.1:{port}")
    err: list[str] = []
    found = threading.Event()

    def run():
        for line in proc.stderr:
            err.append(line)
            if "serving" in line:
                found.set()

    threading.Thread(target=run, daemon=True).start()
    found.wait(60.0)
    assert found.is_set(), (err, proc.poll())
    return proc, port, err


def test_a_reconnecting_wrong_crc_flood_keeps_igtl_replays_stream_at_140_hz(recording):
    proc, port, err = _replay(recording)
    stream = _Stream(port, "TipToTracker")
    try:
        assert stream.wait_for(200, 30.0), f"no stream from igtl replay: {err[-5:]}"
        res, per_s, gap = _run_flood(port, stream, pid=proc.pid)
        assert proc.poll() is None, err[-10:]
    finally:
        stream.close()
        proc.terminate()
        proc.wait(10)
    rate = res["sent"] / res["seconds"]
    print(
        f"\nigtl replay under a flood of {res['sent']} wrong-CRC messages in {res['seconds']:.2f} s ({rate:,.0f}/s, "
        f"{res['connections']} connections): TipToTracker per second {per_s}, max gap {gap:.1f} ms"
    )
    assert rate >= 40_000 and res["connections"] >= 2, res
    assert min(per_s) >= 140, f"{per_s} per second in the flood, {stream.before} in the 3 s before it"
    assert len([e for e in err if "crc:" in e]) <= 10 * FLOOD_S


def test_igtl_replay_memory_stays_bounded_under_large_valid_messages(recording):
    proc, port, err = _replay(recording)
    try:
        time.sleep(0.5)
        rss0 = _rss_mb(proc.pid)
        sender = _script("big", port, 10, 3)
        peak = rss0
        while sender.poll() is None:
            peak = max(peak, _rss_mb(proc.pid))
            time.sleep(0.05)
        out, serr = sender.communicate(timeout=10)
        assert sender.returncode == 0, serr
        time.sleep(0.5)
        rss1 = _rss_mb(proc.pid)
        assert proc.poll() is None, err[-10:]
    finally:
        proc.terminate()
        proc.wait(10)
    rounds = [json.loads(line)["round_s"] for line in out.strip().splitlines()[:-1]]
    print(
        f"\nigtl replay RSS {rss0:.0f} MB before, {rss1:.0f} MB after 3 rounds of 10 x 32 MiB "
        f"(peak {peak:.0f} MB; rounds took {[round(r, 2) for r in rounds]} s)"
    )
    assert rss1 - rss0 <= 50.0, (rss0, rss1, peak)


if __name__ == "__main__":
    if sys.argv[1] == "flood":
        args = (int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]), int(sys.argv[5]))
        print(json.dumps(flood(*args, mixed=len(sys.argv) > 6 and sys.argv[6] == "1")))
    elif sys.argv[1] == "big":
        print(json.dumps(send_big(int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]))))
