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


def _drops(endpoint) -> list[tuple[int, str]]:
    return [(t, text) for t, kind, text in list(endpoint.events) if kind == "disconnected"]


def test_dead_peer_detected_within_100_ms_and_the_client_reconnects():
    srv = IgtlServer(port=0).start()
    cli = IgtlClient("127.0.0.1", srv.port, expected_period_s=1 / 144, backoff_initial_s=0.02).start()
    for _ in range(5):  # a loaded machine may keep the server from sending within 100 ms of the connection
        assert _wait(lambda: cli.connected and srv.connected)  # the server's side too, or the send goes nowhere
        n_drops = len(_drops(cli))  # the drops of the connections before this one
        srv.send(Message("X", Transform(_T(0))))
        r = cli.get(0.5)
        if r is not None:
            break
    assert r is not None
    assert _wait(lambda: len(_drops(cli)) > n_drops, 1.0)  # nothing sent: silent > max(100 ms, 5 periods)
    t_drop, text = _drops(cli)[n_drops]  # this connection's
    assert "dead peer" in text, text
    assert _wait(lambda: cli.stats["silent"] >= 1, 1.0)  # counted (just after its event)
    silence_s = (t_drop - r.rx_ns) * 1e-9  # from the last byte's read, both time.monotonic_ns()
    assert 0.1 <= silence_s < 2.0, silence_s  # not before the limit; the upper bound only guards against never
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


# ----------------------------------------------------------------------------- one client cannot stall a server
def _bad(n=1, device="X"):
    raw = bytearray(encode(Message(device, Transform(_T(1.0)))))
    raw[57] ^= 0xFF  # wrong CRC
    return bytes(raw) * n


def _raw_client(port):
    s = socket.create_connection(("127.0.0.1", port))
    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return s


def test_one_round_reads_at_most_the_budget_from_a_flooding_client_and_serves_the_others_in_it():
    srv = IgtlServer(port=0, read_budget_bytes=4096, max_consecutive_bad=None)
    flooder, other = _raw_client(srv.port), _raw_client(srv.port)
    assert _wait(lambda: len(srv.connections) == 2, pump=[srv])
    size = len(_bad())
    flooder.sendall(_bad(2000))  # 212 kB, already in the server's socket buffer when sendall returns
    other.sendall(encode(Message("Other", Transform(_T(2.0)))))
    time.sleep(0.05)
    srv.pump(0.5)
    # one round: the other's message and at most one budget of the flood (4096 bytes: 38 messages)
    assert srv.stats["accepted"] == 1 and srv.get().message.device_name == "Other"
    assert 0 < srv.stats["crc"] <= 4096 // size + 1
    rounds = 1
    while srv.stats["crc"] < 2000 and rounds < 1000:
        srv.pump(0.5)  # the rest waits in the socket: select wakes at once for it
        rounds += 1
    assert srv.stats["crc"] == 2000 and rounds >= 2000 * size // 4096
    flooder.close()
    other.close()
    srv.close()


def test_one_round_handles_at_most_the_frame_budget_and_the_rest_wakes_an_outside_select_at_once():
    import select

    srv = IgtlServer(port=0, read_budget_frames=10)
    peer = _raw_client(srv.port)
    assert _wait(lambda: srv.connected, pump=[srv])
    peer.sendall(b"".join(encode(Message("X", Transform(_T(i)))) for i in range(25)))  # 2.6 kB: one recv
    time.sleep(0.05)
    srv.pump(0.5)
    assert srv.stats["accepted"] == 10
    fds = srv.fds()  # as bench-sim's executor selects on them
    for n in (20, 25):
        ready, _, _ = select.select(fds, [], [], 0.0)  # nothing more in the socket, yet ready: the wake-up pair
        assert ready
        srv.pump(0.0)
        assert srv.stats["accepted"] == n
    assert [r.message.content.matrix[0, 3] for r in srv.drain()] == list(range(25))
    peer.close()
    srv.close()


def test_a_run_of_consecutive_bad_messages_drops_the_client_and_the_others_stay_served():
    srv = IgtlServer(port=0, max_consecutive_bad=10).start()
    good = encode(Message("X", Transform(_T(1.0))))
    unknown = bytearray(encode(Message("X", String("hi"))))
    unknown[2:14] = b"FOOBAR\0\0\0\0\0\0"
    keeper = IgtlClient("127.0.0.1", srv.port).start()
    bad = _raw_client(srv.port)
    assert _wait(lambda: len(srv.connections) == 2 and keeper.connected)
    bad.sendall(_bad(9) + good + _bad(9) + bytes(unknown) * 20)  # never 10 in a row (unknown types do not count)
    assert _wait(lambda: srv.stats["unknown_type"] == 20)
    assert len(srv.connections) == 2 and srv.stats["bad_run"] == 0
    bad.sendall(_bad(1))  # the 10th in a row
    assert _wait(lambda: srv.stats["bad_run"] == 1 and len(srv.connections) == 1)
    for _ in range(3):  # it reconnects and floods again; each time dropped, the keeper served throughout
        again = _raw_client(srv.port)
        again.sendall(_bad(500))
        keeper.send(Message("Keeper", Transform(_T(3.0))))
        r = srv.get(2.0)
        assert r is not None and r.message.device_name in ("X", "Keeper")
        again.close()
    assert _wait(lambda: srv.stats["bad_run"] == 4 and srv.stats["disconnected"] == 4)
    assert any("10 bad messages in a row" in text for _, kind, text in srv.events if kind == "disconnected")
    assert keeper.connected
    keeper.close()
    bad.close()
    srv.close()


def test_each_kind_of_rejection_is_logged_once_per_interval_per_peer_address_with_a_count(caplog):
    srv = IgtlServer(port=0, max_consecutive_bad=None).start()
    flooder = _raw_client(srv.port)
    with caplog.at_level("WARNING", logger="trocar.io.igtl"):
        flooder.sendall(_bad(3000))
        assert _wait(lambda: srv.stats["crc"] == 3000)
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("crc:")]
    assert len(lines) <= 2, lines  # one; a second with its count only if the burst straddled a second
    assert len(srv.events) == srv.events.maxlen  # every one kept (the last 500) and counted
    flooder.close()
    srv.close()


def test_rate_limited_log_says_how_many_it_held_back():
    from trocar.io.igtl._endpoint import RateLimitedLog

    now = [0]
    out = []
    lim = RateLimitedLog(1.0, lambda level, line: out.append(line), clock=lambda: now[0])
    assert lim.log("crc", "127.0.0.1:5555", "127.0.0.1:5555: a", 30)
    for i in range(4812):
        now[0] += 100_000  # 0.48 s in all
        assert not lim.log("crc", f"127.0.0.1:{6000 + i % 7}", "127.0.0.1:6000: b", 30)  # same address
    assert lim.log("crc", "10.0.0.2:1", "10.0.0.2:1: c", 30)  # another address: its own budget
    assert lim.log("header", "127.0.0.1:5555", "127.0.0.1:5555: d", 30)  # another kind: its own budget
    now[0] = 1_200_000_000
    assert lim.log("crc", "127.0.0.1:5555", "127.0.0.1:5555: e", 30)
    assert out == [
        "crc: 127.0.0.1:5555: a",
        "crc: 10.0.0.2:1: c",
        "header: 127.0.0.1:5555: d",
        "crc: 127.0.0.1:5555: e (4,812 more in the last 1.2 s)",
    ]
    lim.log("crc", "127.0.0.1:1", "127.0.0.1:1: f", 30)
    lim.log("crc", "127.0.0.1:1", "127.0.0.1:1: g", 30)
    now[0] = 2_500_000_000
    lim.flush()  # a flood that stopped is still reported
    assert out[-1] == "crc: 127.0.0.1:1: g (the last of 2 in the last 1.3 s)"
    with pytest.raises(ValidationError, match="log_interval_s"):
        RateLimitedLog(0.0, print)


def test_a_large_message_is_received_in_pieces_with_its_crc_computed_as_it_arrives():
    from trocar.io.igtl import Image

    srv = IgtlServer(port=0, read_budget_bytes=65536)
    cli = IgtlClient("127.0.0.1", srv.port)
    assert _wait(lambda: srv.connected and cli.connected, pump=[srv, cli])
    pixels = np.arange(512 * 1024, dtype=np.uint16).reshape(512, 1024)
    raw = encode(Message("Big", Image.from_array(pixels)))
    wrong = bytearray(raw)
    wrong[-1] ^= 1  # last pixel byte: the CRC computed piece by piece must see it
    cli.send(bytes(wrong) + raw)
    rounds = 0
    while srv.stats["accepted"] < 1 and rounds < 10000:
        srv.pump(0.05)
        cli.pump(0.0)
        rounds += 1
    assert srv.stats["crc"] == 1 and srv.stats["accepted"] == 1
    assert rounds >= 2 * len(raw) // 65536  # in pieces of at most the budget
    r = srv.get()
    assert bytes(r.raw) == raw and np.array_equal(r.message.content.pixels[0, :, :, 0], pixels)
    cli.close()
    srv.close()


def test_a_send_only_server_checks_and_counts_what_it_is_sent_but_keeps_nothing():
    from trocar.io.igtl import Image

    srv = IgtlServer(port=0, receive=False, max_consecutive_bad=5)
    cli = IgtlClient("127.0.0.1", srv.port)
    assert _wait(lambda: srv.connected and cli.connected, pump=[srv, cli])
    big = encode(Message("Big", Image.from_array(np.ones((1024, 1024), dtype=np.uint16))))
    cli.send(encode(Message("X", Transform(_T(1.0)))) + big + _bad(3))
    assert _wait(lambda: srv.stats["discarded"] == 2 and srv.stats["crc"] == 3, pump=[srv, cli])
    assert srv.stats["accepted"] == 0 and srv.pump(0.0) == 0 and srv.connected
    assert srv.connections[0].parser.buffered == 0
    cli.send(_bad(5))  # the bad-run rule holds for it too
    assert _wait(lambda: srv.stats["bad_run"] == 1, pump=[srv, cli])
    cli.close()
    srv.close()


def test_the_inbox_is_bounded_in_bytes_oldest_dropped_and_counted():
    srv = IgtlServer(port=0, inbox_bytes=1000)
    cli = IgtlClient("127.0.0.1", srv.port)
    assert _wait(lambda: srv.connected and cli.connected, pump=[srv, cli])
    one = encode(Message("X", Transform(_T(0.0))))
    cli.send(b"".join(encode(Message("X", Transform(_T(i)))) for i in range(20)))
    assert _wait(lambda: srv.stats["accepted"] == 20, pump=[srv, cli])
    kept = srv.drain()
    assert len(kept) == 1000 // len(one) and srv.stats["inbox_dropped"] == 20 - len(kept)
    assert [r.message.content.matrix[0, 3] for r in kept] == list(range(20 - len(kept), 20))  # the newest
    for bad_arg in (
        {"inbox_bytes": 0},
        {"read_budget_bytes": 1.5},
        {"read_budget_frames": 0},
        {"max_consecutive_bad": -1},
    ):
        with pytest.raises(ValidationError, match=next(iter(bad_arg))):
            IgtlServer(port=0, **bad_arg)
    cli.close()
    srv.close()
