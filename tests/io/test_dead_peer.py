"""A dead peer at the limit, never before (issue 31, item 5), with the receiving side held up on purpose.

The rule: a peer is declared dead only after the silence limit (``max(100 ms, 5 expected periods)``) from the
last byte received from it, all times on ``time.monotonic_ns()`` (the clock of ``Received.rx_ns``,
``Connection.last_rx_ns``, the endpoint's events, and of the sender threads here). The receiving loop is
stalled by injected delays:

- inside a ``pump`` round, between the read and the dead-peer check, by an ``on_frame`` tap that sleeps
  longer than the limit now and then (a slow recorder, a preempted thread): the peer's next bytes then wait
  unread in the socket, and the peer is not silent;
- between rounds, by the pumping loop sleeping (a controller tick that overruns);
- between the rounds that work off a read's frames over the frame budget: each frame keeps the time its last
  byte was read, not the time it was handled.

Each drop is checked against the sender's own stamps: the latest send that began before the drop began at
least the limit before it (a necessary consequence of the rule, whatever the receiver did). It is bounded
after: pumped, it comes at the latest in the first round that begins once the limit from the last byte read
has passed (and its frames are handed on), whatever the machine's load made of the rounds' lengths; in its own
thread, within the limit plus the longest stall measured plus ``SLACK_NS`` (the thread's scheduling).
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np

from trocar.io.igtl import IgtlClient, Message, Transform, dead_peer_timeout_s, encode

PERIOD_S = 1 / 144
LIMIT_NS = round(dead_peer_timeout_s(PERIOD_S) * 1e9)  # 100 ms
SLACK_NS = 100_000_000  # the I/O thread's scheduling on a loaded 2-core machine, beyond the stalls measured


class _Sender(threading.Thread):
    """A peer on a raw socket: accepts one client, sends ``n`` TRANSFORMs (x = index) on an absolute
    ``PERIOD_S`` schedule, then stays connected and silent until :attr:`release` is set.

    ``sends`` holds ``(start_ns, end_ns)`` of each ``sendall`` (``time.monotonic_ns()``); the bytes of a send
    cannot arrive before its start."""

    def __init__(self, n: int, burst: int = 1):
        super().__init__(daemon=True)
        self.n, self.burst = n, burst
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.sends: list[tuple[int, int]] = []
        self.done = threading.Event()
        self.release = threading.Event()

    def run(self) -> None:
        conn, _ = self.listener.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        t0 = time.monotonic()
        try:
            for i in range(self.n):
                due = t0 + i * PERIOD_S
                while (left := due - time.monotonic()) > 0:
                    time.sleep(left)
                raw = b"".join(encode(Message("Tool", Transform(_T(i * self.burst + k)))) for k in range(self.burst))
                start = time.monotonic_ns()
                conn.sendall(raw)
                self.sends.append((start, time.monotonic_ns()))
        except OSError:
            pass  # dropped by the client: what the assertions then judge
        finally:
            self.done.set()
            self.release.wait(10.0)
            conn.close()
            self.listener.close()

    def latest_start_before(self, t_ns: int) -> int:
        return max(s for s, _ in self.sends if s < t_ns)

    def longest_gap_ns(self) -> int:
        starts = np.array([s for s, _ in self.sends], dtype=np.int64)
        return int(np.diff(starts).max()) if starts.size > 1 else 0


def _T(x: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = x
    return T


class _Stalls:
    """An ``on_frame`` tap that sleeps ``pattern[k]`` seconds at every ``every``-th frame (cycling);
    ``longest_ns`` is the longest it actually took (a loaded machine oversleeps)."""

    def __init__(self, pattern_s: list[float], every: int):
        self.pattern_s, self.every, self.count, self.longest_ns = pattern_s, every, 0, 0

    def __call__(self, raw, header, rx_ns, peer) -> None:
        self.count += 1
        if self.count % self.every == 0:
            t0 = time.monotonic_ns()
            time.sleep(self.pattern_s[(self.count // self.every) % len(self.pattern_s)])
            self.longest_ns = max(self.longest_ns, time.monotonic_ns() - t0)


class _Rounds:
    """Pump rounds run by the test's thread, each logged as ``(start_ns, end_ns)``."""

    def __init__(self, cli: IgtlClient):
        self.cli, self.log = cli, []

    def pump(self, timeout_s: float) -> None:
        t0 = time.monotonic_ns()
        self.cli.pump(timeout_s)
        self.log.append((t0, time.monotonic_ns()))

    def latest_drop_ns(self, last_rx_ns: int, after_round: int = 0) -> int:
        """The end of the first round (from ``after_round`` on) that began past the limit from ``last_rx_ns``:
        its check found the peer silent past the limit, nothing unread, nothing left to hand on."""
        past = (end for start, end in self.log[after_round:] if start > last_rx_ns + LIMIT_NS)
        return next(past, self.log[-1][1])  # (none: the drop came in the last round, begun before the limit)


def _dead_peer_drops(cli: IgtlClient) -> list[tuple[int, str]]:
    return [(t, text) for t, kind, text in list(cli.events) if kind == "disconnected"]


def _check_drop(cli: IgtlClient, sender: _Sender, conn, received, latest_drop_ns) -> None:
    """The one drop: after the limit from the last byte read and from the sender's last send before it, and
    at the latest at ``latest_drop_ns(last_rx_ns)``."""
    drops = _dead_peer_drops(cli)
    assert len(drops) == 1 and "dead peer" in drops[0][1], drops
    t_drop = drops[0][0]
    silence_from_send_ns = t_drop - sender.latest_start_before(t_drop)
    assert silence_from_send_ns >= LIMIT_NS, (
        f"dropped {silence_from_send_ns * 1e-6:.1f} ms after the peer began its last send (limit "
        f"{LIMIT_NS * 1e-6:.0f} ms; sender's longest gap {sender.longest_gap_ns() * 1e-6:.1f} ms; {drops[0][1]})"
    )
    if sender.longest_gap_ns() < LIMIT_NS:  # the peer itself never paused that long: it died when it stopped
        assert len(received) == sender.n * sender.burst, (len(received), sender.n * sender.burst, drops[0][1])
    assert received[-1].rx_ns == conn.last_rx_ns  # the last message's receipt is the last byte's read
    last_send_start_ns = sender.sends[(len(received) - 1) // sender.burst][0]
    assert conn.last_rx_ns >= last_send_start_ns  # read after it was sent: one clock
    silence_ns = t_drop - conn.last_rx_ns
    late_ns = latest_drop_ns(conn.last_rx_ns) - conn.last_rx_ns
    assert LIMIT_NS <= silence_ns <= late_ns, (silence_ns * 1e-6, late_ns * 1e-6)


def test_a_pumped_receiver_stalled_past_the_limit_never_drops_a_peer_that_keeps_sending():
    """Pumped in this thread: a 250 ms or 150 ms stall inside a round every 40 frames (after the read, before
    the check), and 0-30 ms (now and then 150 ms) between rounds; 1.4 s of a 144 Hz stream, then silence."""
    stalls_in_round = [0.15, 0.25, 0.0]
    sender = _Sender(n=200)
    sender.start()
    rng = np.random.default_rng(31)
    cli = IgtlClient(
        "127.0.0.1",
        sender.port,
        expected_period_s=PERIOD_S,
        backoff_initial_s=30.0,  # no reconnection in the test's time: one connection, judged alone
        on_frame=_Stalls(stalls_in_round, every=40),
    )
    received, rounds = [], _Rounds(cli)
    try:
        assert cli.wait_connected(2.0)
        conn = cli.connections[0]
        deadline = time.monotonic() + 10.0
        while cli.stats["silent"] == 0 and time.monotonic() < deadline:
            rounds.pump(0.005)
            received += cli.drain()
            time.sleep(0.15 if rng.random() < 0.02 else rng.uniform(0.0, 0.03))  # the loop's own overruns
        received += cli.drain()
        assert cli.stats["silent"] == 1
        _check_drop(cli, sender, conn, received, rounds.latest_drop_ns)
        assert cli.stats["silent_unread"] >= 1  # the stalls did make the limit pass with bytes unread
    finally:
        sender.release.set()
        cli.close()
        sender.join(5.0)


def test_a_threaded_receiver_stalled_past_the_limit_never_drops_a_peer_that_keeps_sending():
    """The client's own I/O thread, stalled 150 ms or 250 ms inside a round every 30 frames; the consumer
    drains in this thread."""
    stalls = _Stalls([0.25, 0.0, 0.15], every=30)
    sender = _Sender(n=200)
    sender.start()
    cli = IgtlClient(
        "127.0.0.1", sender.port, expected_period_s=PERIOD_S, backoff_initial_s=30.0, on_frame=stalls
    ).start()
    received = []
    try:
        assert cli.wait_connected(2.0)
        conn = cli.connections[0]
        deadline = time.monotonic() + 10.0
        while not _dead_peer_drops(cli) and time.monotonic() < deadline:
            time.sleep(0.01)
            received += cli.drain()
        received += cli.drain()
        _check_drop(cli, sender, conn, received, lambda rx_ns: rx_ns + LIMIT_NS + stalls.longest_ns + SLACK_NS)
        assert cli.stats["silent"] == 1 and cli.stats["silent_unread"] >= 1
    finally:
        sender.release.set()
        cli.close()
        sender.join(5.0)


def test_frames_worked_off_over_the_frame_budget_keep_the_time_their_last_byte_was_read():
    """40 frames in one write, 4 handled per round, 15 ms stalls between rounds (150 ms in all, past the
    limit): every message's ``rx_ns`` is the read that brought it (the connection's ``last_rx_ns`` after that
    round), not the round that handled it; every one is delivered before the silent peer is dropped, which
    happens once they are (the limit from that read having passed)."""
    sender = _Sender(n=1, burst=40)
    sender.start()
    cli = IgtlClient("127.0.0.1", sender.port, expected_period_s=PERIOD_S, backoff_initial_s=30.0, read_budget_frames=4)
    try:
        assert cli.wait_connected(2.0)
        conn = cli.connections[0]
        assert sender.done.wait(2.0)
        time.sleep(0.02)  # the whole write in the socket: one read takes it
        received, rounds = [], _Rounds(cli)
        while len(received) < 40 and len(rounds.log) < 30:
            rounds.pump(0.0)
            got = cli.drain()
            assert all(r.rx_ns == conn.last_rx_ns for r in got), (
                [(r.rx_ns - conn.last_rx_ns) * 1e-6 for r in got],
                len(rounds.log),
            )
            received += got
            time.sleep(0.015)  # the loop held up between rounds (a tick that overran)
        assert [r.message.content.matrix[0, 3] for r in received] == list(range(40))
        handed_on = len(rounds.log) - 1  # the round that handed on the last of them
        assert handed_on >= 9  # the budget did spread them over rounds
        assert len({r.rx_ns for r in received}) == 1  # one read brought all 40
        while cli.stats["silent"] == 0 and time.monotonic() - received[0].rx_ns * 1e-9 < 2.0:
            rounds.pump(0.01)
        _check_drop(cli, sender, conn, received, lambda rx_ns: rounds.latest_drop_ns(rx_ns, after_round=handed_on))
    finally:
        sender.release.set()
        cli.close()
        sender.join(5.0)
