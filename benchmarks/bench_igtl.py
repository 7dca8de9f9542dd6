"""OpenIGTLink: ours beside pyigtl (and the reference C++ library's client) on the same streams.

Run: ``.venv/bin/python -m pytest benchmarks/bench_igtl.py -q -s`` (a short version: 2 s per stream);
``TROCAR_IGTL_BENCH_S=60`` gives 60 s runs. The C++ client rows need
``.ci/install-openigtlink.sh`` (skipped otherwise).

- Decode one TRANSFORM (58 + 48 bytes), CRC-64 included: ours (:func:`trocar.io.igtl.decode`, which
  also checks rigidity) vs pyigtl (``parse_header`` + ``TransformMessage.unpack``, plus crcmod's CRC-64,
  because pyigtl does not check the CRC on receipt). Goal: <= 20 us.
- Decode one 640 x 480 RGB IMAGE, CRC included, same two. Goal: <= 2 ms.
- Streams over loopback, sender in its own process, at 144 Hz and 1 kHz: for each sender (our
  :class:`IgtlServer`, pyigtl's ``OpenIGTLinkServer`` with ``send_message(wait=False)`` so that it keeps
  the schedule) and each receiver (our :class:`IgtlClient` in its thread with the consumer blocked in
  ``get``, or pumped by the consumer's own ``get`` without a thread; pyigtl's ``OpenIGTLinkClient`` with
  the consumer in ``wait_for_message``; the C++ library's client, loss only): messages received of those
  sent, and the latency from the sender's send call
  (its header timestamp carries ``time.monotonic()``, a system-wide clock) to the message being in the
  consumer's hands (median / p99). Goals: 0 lost; median <= 0.5 ms, p99 <= 2 ms.
- Dead peer: a 144 Hz stream that stops, time from the last receipt (``Received.rx_ns``, the read of the last
  byte, the stamp the decision uses) to that connection's own ``disconnected`` event, both
  ``time.monotonic_ns()`` (median, max of 10). Goal: silence of 100 ms, never less.
- The server's read path (``pump`` + framing + CRC + decode), ours (one ``recv`` of at most the 64 KiB
  budget per client per round, large bodies received in place with a running CRC) vs the read path before
  issue 27 (each readable socket read to ``EAGAIN`` in 256 KiB ``recv``s, each frame copied out of the stream
  buffer, its CRC computed whole): one TRANSFORM (a 144 Hz tick), a burst of 1,000, one 32 MiB IMAGE (and
  the longest single ``pump`` round while it arrives: the stall the other clients see). Goal: the budget
  costs nothing measurable on one TRANSFORM.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from trocar.io.igtl import IgtlClient, IgtlServer, Image, Message, Transform, decode, encode

pyigtl = pytest.importorskip("pyigtl")
crcmod = pytest.importorskip("crcmod")
DURATION_S = float(os.environ.get("TROCAR_IGTL_BENCH_S", "2"))
PEER = Path(__file__).resolve().parents[1] / ".ci" / "build" / "igtl_peer"
DEVICE = "BenchToTracker"


# ----------------------------------------------------------------------------- decoding
def _pose():
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    T[:3, 3] = [10.0, 20.0, 30.0]
    return T


_CRC = crcmod.mkCrcFun(0x142F0E1EBA9EA3693, rev=False, initCrc=0, xorOut=0)


def _pyigtl_decode(raw: bytes, cls):
    h = pyigtl.MessageBase.parse_header(raw[:58])
    body = raw[58:]
    if _CRC(body) != int.from_bytes(raw[50:58], "big"):
        raise ValueError("crc")
    m = cls()
    m.unpack(h, body)
    return m


def test_decode_transform_ours(benchmark, ratios):
    raw = encode(Message("NeedleToTracker", Transform(_pose()), 1.0))
    m = benchmark.pedantic(decode, (raw,), rounds=20000, iterations=1, warmup_rounds=200)
    np.testing.assert_allclose(m.content.matrix, _pose(), atol=1e-6)
    ratios.record("decode TRANSFORM incl. CRC-64", "ours", benchmark)


def test_decode_transform_pyigtl(benchmark, ratios):
    raw = encode(Message("NeedleToTracker", Transform(_pose()), 1.0))
    m = benchmark.pedantic(
        _pyigtl_decode, (raw, pyigtl.TransformMessage), rounds=20000, iterations=1, warmup_rounds=200
    )
    np.testing.assert_allclose(m.matrix, _pose(), atol=1e-6)
    ratios.record("decode TRANSFORM incl. CRC-64", "reference", benchmark)


def _rgb_raw():
    rgb = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    return rgb, encode(Message("Video", Image.from_array(rgb)))


def test_decode_image_ours(benchmark, ratios):
    rgb, raw = _rgb_raw()
    m = benchmark.pedantic(decode, (raw,), rounds=200, iterations=1, warmup_rounds=5)
    assert np.array_equal(m.content.pixels[0], rgb)
    ratios.record("decode 640x480 RGB IMAGE incl. CRC-64", "ours", benchmark)


def test_decode_image_pyigtl(benchmark, ratios):
    rgb, raw = _rgb_raw()
    m = benchmark.pedantic(_pyigtl_decode, (raw, pyigtl.ImageMessage), rounds=50, iterations=1, warmup_rounds=2)
    assert np.array_equal(m.image[0], rgb)
    ratios.record("decode 640x480 RGB IMAGE incl. CRC-64", "reference", benchmark)


# ----------------------------------------------------------------------------- streams
def _free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def _send(kind: str, port: int, n: int, rate_hz: float) -> None:
    """Sender process: wait for one client, send n TRANSFORMs (x = index) on an absolute schedule."""
    T = np.eye(4)
    if kind == "ours":
        srv = IgtlServer(port=port).start()
        print("LISTENING", flush=True)
        while not srv.connected:
            time.sleep(0.001)
    else:
        srv = pyigtl.OpenIGTLinkServer(port=port, local_server=True)
        print("LISTENING", flush=True)
        while not srv.is_connected():
            time.sleep(0.001)
    time.sleep(0.3)
    t0 = time.monotonic()
    worst_late = 0.0
    for i in range(n):
        due = t0 + i / rate_hz
        while (left := due - time.monotonic()) > 0:
            time.sleep(left if left > 2e-4 else 0)
        worst_late = max(worst_late, time.monotonic() - due)
        T[0, 3] = i
        if kind == "ours":
            srv.send(Message(DEVICE, Transform(T), time.monotonic()))
        else:
            srv.send_message(pyigtl.TransformMessage(T, timestamp=time.monotonic(), device_name=DEVICE), wait=False)
    time.sleep(1.0)
    print(f"late_max_ms={worst_late * 1e3:.3f}", flush=True)
    if kind == "ours":
        srv.close()
    else:
        srv.stop()


def _start_sender(kind, port, n, rate):
    p = subprocess.Popen(
        [sys.executable, __file__, "send", kind, str(port), str(n), str(rate)], stdout=subprocess.PIPE, text=True
    )
    assert p.stdout.readline().strip() == "LISTENING"
    return p


def _receive_ours(port, n, timeout_s, thread=True):
    """Thread: the client's I/O thread reads, the consumer waits in ``get``. Pumped: no thread, the consumer's
    ``get`` runs the ``select`` itself (a controller loop waiting for its next tick)."""
    cli = IgtlClient("127.0.0.1", port, backoff_initial_s=0.01)
    if thread:
        cli.start()
    seen, lat = set(), []
    deadline = time.monotonic() + timeout_s
    while len(seen) < n and time.monotonic() < deadline:
        r = cli.get(0.05)
        if r is not None:
            now = time.monotonic()
            seen.add(int(r.message.content.matrix[0, 3]))
            lat.append(now - r.message.timestamp_s)
    cli.close()
    return len(seen), np.array(lat)


def _receive_pyigtl(port, n, timeout_s):
    cli = pyigtl.OpenIGTLinkClient("127.0.0.1", port)
    seen, lat = set(), []
    deadline = time.monotonic() + timeout_s
    while len(seen) < n and time.monotonic() < deadline:
        m = cli.wait_for_message(DEVICE, timeout=0.05)
        if m is not None:
            now = time.monotonic()
            seen.add(int(round(m.matrix[0, 3])))
            lat.append(now - m.timestamp)
    cli.stop()
    return len(seen), np.array(lat)


def _receive_cpp(port, n, timeout_s):
    p = subprocess.run(
        [str(PEER), "receive", "127.0.0.1", str(port), str(n)], capture_output=True, text=True, timeout=timeout_s + 10
    )
    got = {
        int(float(line.split()[3]))
        for line in p.stdout.splitlines()
        if line.startswith("TRANSFORM") and line.split()[2] == "1"
    }
    return len(got), np.array([])


RECEIVERS = {
    "ours (thread)": _receive_ours,
    "ours (pumped)": lambda *a: _receive_ours(*a, thread=False),
    "pyigtl": _receive_pyigtl,
    "C++ library": _receive_cpp,
}


@pytest.mark.parametrize("rate_hz", [144, 1000])
@pytest.mark.parametrize("sender", ["ours", "pyigtl"])
@pytest.mark.parametrize("receiver", list(RECEIVERS))
def test_stream_loss_and_latency(rate_hz, sender, receiver, ratios):
    if receiver == "C++ library" and not os.access(PEER, os.X_OK):
        pytest.skip(f"C++ peer not built ({PEER}): run .ci/install-openigtlink.sh")
    n = int(round(DURATION_S * rate_hz))
    port = _free_port()
    proc = _start_sender(sender, port, n, rate_hz)
    try:
        got, lat = RECEIVERS[receiver](port, n, DURATION_S + 3.0)
        out, _ = proc.communicate(timeout=DURATION_S + 20)
    finally:
        proc.kill()
    late = out.strip().split("=")[-1] if out.strip() else "?"
    group = f"stream {rate_hz} Hz from the {sender} server, {DURATION_S:g} s"
    role = f"{receiver} client received {got}/{n}"
    ratios.rows.setdefault(group, {})[role] = (
        (float(np.median(lat)), float(np.percentile(lat, 99))) if lat.size else (float("nan"),) * 2
    )
    print(
        f"\n{group}: {role}; latency median {np.median(lat) * 1e3 if lat.size else float('nan'):.3f} ms, "
        f"p99 {np.percentile(lat, 99) * 1e3 if lat.size else float('nan'):.3f} ms; sender's worst lateness {late} ms"
    )
    if sender == "ours" and receiver != "pyigtl":
        assert got == n  # TCP delivers everything; our sender and every framing reader must not lose any


def _disconnections(endpoint) -> list[tuple[int, str]]:
    """The endpoint's ``disconnected`` events, oldest first: ``(time_ns, text)`` (``time.monotonic_ns()``)."""
    return [(t, text) for t, kind, text in list(endpoint.events) if kind == "disconnected"]


def _wait_for(cond, timeout_s: float):
    deadline = time.monotonic() + timeout_s
    while not (got := cond()) and time.monotonic() < deadline:
        time.sleep(0.0005)
    return got


def _one_dead_peer(srv: IgtlServer, cli: IgtlClient) -> float | None:
    """One message on a fresh connection, then silence: seconds from the message's receipt (``Received.rx_ns``,
    the read of its last byte, which is the connection's ``last_rx_ns``) to the client's ``disconnected`` event
    of that connection, both ``time.monotonic_ns()``, the clock of the drop decision. None when the message did
    not come (the connection silent since it was made, the server late on a loaded machine): that drop is judged
    from the connection's making."""
    n_before = len(_disconnections(cli))
    assert n_before < 400  # (events keeps the last 500)
    assert cli.wait_connected(2.0)
    conns = cli.connections
    conn = conns[0] if conns else None
    r = None
    if conn is not None:
        try:
            here = f"127.0.0.1:{conn.sock.getsockname()[1]}"  # how the server names this connection
        except OSError:  # dropped already
            here = None
        theirs = _wait_for(lambda: [c for c in srv.connections if c.peer == here], 2.0) if here else []
        if theirs:
            srv.send(Message(DEVICE, Transform(np.eye(4))), to=theirs[0])
            r = cli.get(1.0)
    assert _wait_for(lambda: len(_disconnections(cli)) > n_before, 2.0), "never dropped"
    t_drop, why = _disconnections(cli)[n_before]  # this connection's drop, whether it came early or late
    assert "dead peer" in why, why
    if conn is None:
        return None
    if r is None:
        assert t_drop - conn.last_rx_ns >= cli.silence_s * 1e9, why
        return None
    assert r.rx_ns == conn.last_rx_ns  # the receipt measured is the stamp the decision used
    return (t_drop - r.rx_ns) * 1e-9


def test_dead_peer_detection(ratios):
    """A 144 Hz stream that stops: time from the last message's receipt to the connection being dropped, both on
    the decision's clock (rule: silence > max(100 ms, 5 periods) since the last received byte), ten connections.
    Goal: within 100 ms of silence, never before it."""
    srv = IgtlServer(port=0).start()
    cli = IgtlClient("127.0.0.1", srv.port, expected_period_s=1 / 144, backoff_initial_s=0.02).start()
    delays, attempts = [], 0
    try:
        while len(delays) < 10 and attempts < 30:
            attempts += 1
            d = _one_dead_peer(srv, cli)
            if d is not None:
                delays.append(d)
    finally:
        cli.close()
        srv.close()
    assert len(delays) == 10, f"{attempts} attempts gave {len(delays)} measurements"
    d = np.array(delays)
    ratios.rows.setdefault("dead peer at 144 Hz: last receipt -> dropped", {})["ours (10 runs)"] = (
        float(np.median(d)),
        float(d.max()),
    )
    print(
        f"\ndead peer: dropped {np.median(d) * 1e3:.1f} ms (min {d.min() * 1e3:.1f}, max {d.max() * 1e3:.1f} ms) "
        f"after the last message's receipt ({attempts} connections for 10 measurements; sorted, ms: "
        f"{' '.join(f'{x * 1e3:.1f}' for x in np.sort(d))})"
    )
    assert np.all(d >= 0.1)  # never before the silence limit


# ----------------------------------------------------------------------------- the server's read path
class _UnbudgetedServer(IgtlServer):
    """The read path before issue 27 (the reference): every readable socket read to EAGAIN in 256 KiB
    ``recv``s, every frame copied out of the stream buffer and its CRC computed whole."""

    def _add(self, sock, peer):
        from trocar.io.igtl import FrameParser

        conn = super()._add(sock, peer)
        conn.parser = FrameParser(self.max_body_bytes, direct_bytes=1 << 62)  # never in place
        return conn

    def _read(self, conn):
        from trocar.io.igtl import FramingError

        while True:
            try:
                data = conn.sock.recv(262144)
            except (BlockingIOError, InterruptedError):
                return
            rx_ns = time.monotonic_ns()
            if not data:
                self._drop(conn, "closed by peer")
                return
            conn.parser.feed(data)
            try:
                while (frame := conn.parser.next_frame()) is not None:
                    self._frame(conn, frame, rx_ns)
            except FramingError:
                self._drop(conn, "framing broken")
                return
            if len(data) < 262144:
                return


_SERVERS = {"ours": IgtlServer, "reference": _UnbudgetedServer}


def _pair(role):
    srv = _SERVERS[role](port=0, max_consecutive_bad=None)
    peer = socket.create_connection(("127.0.0.1", srv.port))
    peer.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    while not srv.connected:
        srv.pump(0.01)
    return srv, peer


def _pump_until(srv, n, rounds):
    """Wait in ``select`` outside, then one ``pump(0)`` round timed (its work, not its waiting), until ``n``."""
    import select

    while srv.stats["accepted"] < n:
        select.select(srv.fds(), [], [], 0.5)
        t0 = time.perf_counter()
        srv.pump(0.0)
        rounds.append(time.perf_counter() - t0)
    srv.drain()


@pytest.mark.parametrize("role", ["ours", "reference"])
@pytest.mark.parametrize("burst", [1, 1000])
def test_read_path_transforms(benchmark, ratios, role, burst):
    srv, peer = _pair(role)
    raw = encode(Message(DEVICE, Transform(_pose()), 1.0)) * burst
    rounds: list[float] = []

    def one():
        peer.sendall(raw)
        _pump_until(srv, srv.stats["accepted"] + burst, rounds)

    benchmark.pedantic(one, rounds=3000 if burst == 1 else 200, iterations=1, warmup_rounds=20)
    ratios.record(f"server read path: {burst} TRANSFORM(s) sent -> framed, checked, queued", role, benchmark)
    peer.close()
    srv.close()


def _send_big(port: int, count: int) -> None:
    """Sender process: a 32 MiB IMAGE each time the server sends a byte, ``count`` times (in its own process:
    a sender thread would hold the GIL in the pumping thread's rounds; on request: the reference may read
    several messages in one round)."""
    side = int(np.sqrt(16 * 1024 * 1024))
    raw = encode(Message("Big", Image.from_array(np.ones((side, side), dtype=np.uint16))))
    with socket.create_connection(("127.0.0.1", port)) as s:
        for _ in range(count):
            if not s.recv(1):
                return
            s.sendall(raw)


@pytest.mark.parametrize("role", ["ours", "reference"])
def test_read_path_32_mib_image(benchmark, ratios, role):
    srv = _SERVERS[role](port=0)
    proc = subprocess.Popen([sys.executable, __file__, "big", str(srv.port), "9"])
    rounds: list[float] = []
    try:
        while not srv.connected:
            srv.pump(0.05)

        def one():
            srv.send(b"g")
            _pump_until(srv, srv.stats["accepted"] + 1, rounds)

        benchmark.pedantic(one, rounds=8, iterations=1, warmup_rounds=1)
    finally:
        srv.close()
        proc.wait(30)
    ratios.record("server read path: one 32 MiB IMAGE sent -> framed, checked, queued", role, benchmark)
    longest = max(rounds)
    ratios.rows.setdefault("server read path: pump rounds while 32 MiB IMAGEs arrive (median, longest)", {})[role] = (
        float(np.median(rounds)),
        longest,
    )
    print(f"\n{role}: 32 MiB IMAGE in {len(rounds) / 9:.0f} pump rounds each, the longest {longest * 1e3:.1f} ms")


if __name__ == "__main__" and len(sys.argv) == 4 and sys.argv[1] == "big":
    _send_big(int(sys.argv[2]), int(sys.argv[3]))
if __name__ == "__main__" and len(sys.argv) == 6 and sys.argv[1] == "send":
    _send(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5]))
