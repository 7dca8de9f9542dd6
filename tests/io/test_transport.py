"""Client and server on real loopback sockets: every message queued with its receive time, rejections
counted while the connection stays up, a broken framing closes it, allow-list, many clients,
dead-peer detection and reconnection with backoff."""

import socket
import struct
import threading
import time

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.io.igtl import (
    IgtlClient,
    IgtlServer,
    Message,
    String,
    Transform,
    dead_peer_timeout_s,
    encode,
    parse_connect,
    parse_serve,
)


def _T(x):
    T = np.eye(4)
    T[0, 3] = x
    return T


def _wait(cond, timeout=2.0, pump=None):
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        if pump is not None:
            for p in pump:
                p.pump(0.002)
        else:
            time.sleep(0.002)
    return cond()


def test_addresses():
    assert parse_connect("igtl://localhost:18945") == ("localhost", 18945)
    assert parse_connect("igtl://10.0.0.2") == ("10.0.0.2", 18944)
    assert parse_connect("igtl://[::1]:5000") == ("::1", 5000)
    assert parse_serve("18944") == ("127.0.0.1", 18944)
    assert parse_serve("0.0.0.0:5000") == ("0.0.0.0", 5000)
    with pytest.raises(ValidationError, match="igtl://HOST:PORT"):
        parse_connect("tcp://x:1")
    with pytest.raises(ValidationError, match=r"port in \[1, 65535\]"):
        parse_connect("igtl://x:99999")
    with pytest.raises(ValidationError, match="--serve"):
        parse_serve("abc")
    assert dead_peer_timeout_s(1 / 144) == 0.1 and dead_peer_timeout_s(0.05) == pytest.approx(0.25)


def test_every_message_is_queued_in_order_pumped_without_threads():
    srv = IgtlServer(port=0)
    assert srv.host == "127.0.0.1"
    cli = IgtlClient("127.0.0.1", srv.port)
    assert _wait(lambda: srv.connected and cli.connected, pump=[srv, cli])
    burst = b"".join(encode(Message("NeedleToTracker", Transform(_T(i)), 100.0 + i)) for i in range(500))
    srv.send(burst)  # one write: the client must cut 500 frames out of arbitrary TCP chunks
    assert _wait(lambda: cli.pump(0.01) >= 500, pump=[srv])
    got = cli.drain()
    assert [r.message.content.matrix[0, 3] for r in got] == list(range(500))
    assert all(b.rx_ns >= a.rx_ns for a, b in zip(got, got[1:]))
    assert cli.stats["accepted"] == 500 and cli.stats["frames"] == 500
    cli.close()
    srv.close()


def test_bad_messages_are_counted_and_the_connection_stays_up_until_the_framing_breaks():
    srv = IgtlServer(port=0).start()
    raw_sock = socket.create_connection(("127.0.0.1", srv.port))
    good = encode(Message("X", Transform(_T(1.0))))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(encode(Message("X", String("hi"))))
    unknown[2:14] = b"FOOBAR\0\0\0\0\0\0"
    nonrigid = encode(Message("X", Transform(np.diag([2.0, 1.0, 1.0, 1.0]))))
    raw_sock.sendall(bytes(bad_crc) + bytes(unknown) + nonrigid + good)
    assert _wait(lambda: srv.stats["accepted"] == 1)
    assert (srv.stats["crc"], srv.stats["unknown_type"], srv.stats["non_rigid"]) == (1, 1, 1)
    assert len(srv.connections) == 1
    r = srv.get(1.0)
    assert r.message.content.matrix[0, 3] == 1.0 and r.peer.startswith("127.0.0.1:")
    huge = bytearray(good[:58])
    struct.pack_into(">Q", huge, 42, 4 * 1024**3)
    raw_sock.sendall(bytes(huge))
    assert _wait(lambda: srv.stats["framing"] == 1 and not srv.connections)
    assert any("4294967296" in text for _, kind, text in srv.events if kind == "framing")
    raw_sock.close()
    srv.close()


def test_allow_list_and_many_clients():
    srv = IgtlServer(port=0, allow=["10.1.2.0/24"]).start()
    c = socket.create_connection(("127.0.0.1", srv.port))
    c.settimeout(1.0)
    assert c.recv(10) == b""  # refused: closed at once
    assert _wait(lambda: srv.stats["refused_peer"] == 1)
    c.close()
    srv.close()
    srv = IgtlServer(port=0).start()
    clients = [IgtlClient("127.0.0.1", srv.port).start() for _ in range(3)]
    assert _wait(lambda: len(srv.connections) == 3 and all(c.connected for c in clients))
    assert srv.send(Message("ControllerState", String("ENABLED"))) == 3
    assert all(c.get(1.0).message.content.text == "ENABLED" for c in clients)
    for c in clients:
        c.close()
    srv.close()


def test_dead_peer_detected_within_100_ms_and_the_client_reconnects():
    srv = IgtlServer(port=0).start()
    cli = IgtlClient("127.0.0.1", srv.port, expected_period_s=1 / 144, backoff_initial_s=0.02).start()
    assert _wait(lambda: cli.connected)
    srv.send(Message("X", Transform(_T(0))))
    assert cli.get(1.0) is not None
    t0 = time.monotonic()
    assert _wait(lambda: cli.stats["silent"] >= 1, 1.0)  # nothing sent: silent > max(100 ms, 5 periods)
    dt = time.monotonic() - t0
    assert 0.09 < dt < 2.0, dt  # not before max(100 ms, 5 periods); the upper bound only guards against never
    assert _wait(lambda: cli.stats["connected"] >= 2, 2.0)  # reconnected after the backoff
    cli.close()
    srv.close()


def test_closed_peer_and_backoff_when_nobody_listens():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    cli = IgtlClient("127.0.0.1", port, backoff_initial_s=0.01, backoff_max_s=0.08)
    deadline = time.monotonic() + 0.5
    while time.monotonic() < deadline:
        cli.pump(0.005)
    n = cli.stats["connect_attempts"]
    # delays 10, 20, 40, 80, 80 ... ms: about 8 attempts in 0.5 s, far fewer than 100 polls
    assert 2 <= n <= 12, n
    srv = IgtlServer(port=port)
    assert _wait(lambda: cli.connected, 1.0, pump=[cli, srv])
    srv.close()
    assert _wait(lambda: not cli.connected, 1.0, pump=[cli])
    assert cli.stats["disconnected"] == 1
    cli.close()


def test_send_never_blocks_on_a_peer_that_does_not_read():
    srv = IgtlServer(port=0, out_queue=8)
    peer = socket.create_connection(("127.0.0.1", srv.port))  # never reads
    peer.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    assert _wait(lambda: srv.connected, pump=[srv])
    blob = encode(Message("S", String("x" * 60000)))
    t0 = time.monotonic()
    for _ in range(200):
        srv.send(blob)
    assert time.monotonic() - t0 < 5.0  # 12 MB offered to a stalled peer returns (a blocking send would hang here)
    assert srv.stats["send_dropped"] > 0 and len(srv.connections[0].out) <= 8
    peer.close()
    srv.close()


def test_server_runs_off_the_main_thread_without_signal_handlers():
    import signal

    before = signal.getsignal(signal.SIGINT)
    out = {}

    def run():
        s = IgtlServer(port=0)
        out["port"] = s.port
        s.close()

    t = threading.Thread(target=run)
    t.start()
    t.join(2)
    assert out["port"] > 0 and signal.getsignal(signal.SIGINT) is before


def test_get_with_zero_timeout_pumps_once_without_a_thread():
    srv = IgtlServer(port=0)
    cli = IgtlClient("127.0.0.1", srv.port)
    assert _wait(lambda: srv.connected and cli.connected, pump=[srv, cli])
    srv.send(Message("X", Transform(_T(3.0))))
    got = None
    for _ in range(200):  # a control loop polling each tick without waiting
        got = cli.get(0.0)
        if got is not None:
            break
        time.sleep(0.001)
    assert got is not None and got.message.content.matrix[0, 3] == 3.0
    cli.close()
    srv.close()
