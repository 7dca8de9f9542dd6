"""Command authority (``trocar-authority/1``): the server's :class:`CommandAuthority` on a fake endpoint (grant,
refusal naming the holder, release by DISABLE and by the holder's loss, tokens, once-per-client logging, reports,
bounds), then :class:`IgtlRobot` claiming it from a loopback server (grant, refusal, intrusion as a FAULT, a server
without the protocol, ``authority="none"``)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.io.igtl import (
    TOKEN_KEY,
    CommandAuthority,
    IgtlRobot,
    IgtlServer,
    Message,
    String,
    Transform,
    encode,
)
from trocar.io.igtl._endpoint import Received
from trocar.system import OperatingState, RobotError


class FakeConn:
    def __init__(self, peer):
        self.peer = peer


class FakeEndpoint:
    """What the authority needs of a server: its connections, ``send(message, to=)`` and ``log_event``."""

    def __init__(self, *peers):
        self.conns = {p: FakeConn(p) for p in peers}
        self.sent: list[tuple[str, Message]] = []
        self.logged: list[tuple[str, str]] = []

    @property
    def connections(self):
        return list(self.conns.values())

    def send(self, message, to=None):
        self.sent.append((to.peer, message))
        return 1

    def log_event(self, kind, text, level=None):
        self.logged.append((kind, text))

    def replies(self, peer):
        return [(m.content.text, m.metadata) for p, m in self.sent if p == peer]

    def drop(self, peer, auth):
        auth.disconnected(self.conns.pop(peer))


def rec(peer, message) -> Received:
    return Received(message, time.monotonic_ns(), peer, encode(message))


def say(peer, word, **meta):
    return rec(peer, Message("RobotCommand", String(word), 0.0, {k: str(v) for k, v in meta.items()}, header_version=2))


def servo(peer, token=None, x_mm=150.0):
    T = np.eye(4)
    T[0, 3] = x_mm
    meta = {"TransformStatus": "OK"} | ({TOKEN_KEY: token} if token is not None else {})
    return rec(peer, Message("WristTargetToTracker", Transform(T), 0.0, meta, header_version=2))


A, B, C = "127.0.0.1:40001", "127.0.0.1:40002", "127.0.0.1:40003"


@pytest.fixture
def setup():
    ep = FakeEndpoint(A, B, C)
    return ep, CommandAuthority(ep)


def grant(ep, auth, peer, name="live"):
    assert auth.handle(say(peer, "ENABLE", ClientName=name))
    word, meta = ep.replies(peer)[-1]
    assert word == "GRANTED", (word, meta)
    return meta[TOKEN_KEY]


def test_a_claim_is_granted_with_a_token_and_commands_must_carry_it(setup):
    ep, auth = setup
    assert not auth.authorise(servo(A))  # nobody holds it: a client must claim before it commands
    assert auth.counts["unclaimed"] == 1
    token = grant(ep, auth, A)
    assert len(token) == 32 and int(token, 16) >= 0
    assert auth.holder.peer == A and auth.holder_description == f"{A} (live)"
    assert auth.authorise(servo(A, token))
    assert not auth.authorise(servo(A))  # the holder's connection without its token
    assert not auth.authorise(servo(A, "0" * 32))  # with a wrong one
    assert not auth.authorise(servo(A, "x" * 10_000))  # an overlong one, refused unread
    assert auth.counts["bad_token"] == 3 and auth.counts["authorised"] == 1
    assert not auth.handle(servo(A, token))  # not on the command device: the server's business


def test_another_client_is_refused_logged_once_and_reported_to_the_holder(setup):
    ep, auth = setup
    token = grant(ep, auth, A)
    assert auth.handle(say(B, "ENABLE", ClientName="intruder"))
    word, meta = ep.replies(B)[-1]
    assert word == "REFUSED" and meta["Holder"] == f"{A} (live)" and A in meta["Reason"]
    assert TOKEN_KEY not in meta
    for _ in range(500):
        assert not auth.authorise(servo(B, token))  # even with the holder's token: not the holder's connection
    assert auth.counts["unauthorised"] == 500 and auth.counts["claims_refused"] == 1
    lines = [t for k, t in ep.logged if k == "authority" and B in t]
    assert len(lines) == 1, lines  # once per client, not per message
    reports = [m for w, m in ep.replies(A) if w == "INTRUSION"]
    assert reports[0]["Kind"] == "claim" and "intruder" in reports[0]["Intruder"]
    # the first command is reported at once, the rest at most once per report interval (1 s)
    cmd = [m for m in reports if m["Kind"] == "command"]
    assert len(cmd) == 1 and cmd[0]["Device"] == "WristTargetToTracker" and B in cmd[0]["Intruder"]
    s = auth.summary()
    assert s["holder"] == f"{A} (live)" and s["refused_clients"][0]["refused"] == 501


def test_release_by_disable_and_by_the_holders_loss(setup):
    ep, auth = setup
    token = grant(ep, auth, A)
    assert auth.handle(say(B, "DISABLE"))  # only the holder releases
    assert ep.replies(B)[-1][0] == "REFUSED" and auth.holder.peer == A
    assert auth.handle(say(A, "DISABLE"))  # without the token: refused
    assert ep.replies(A)[-1][0] == "REFUSED" and auth.holder.peer == A
    assert auth.handle(say(A, "PAUSE", **{TOKEN_KEY: token}))  # the holder's state: it keeps control
    assert auth.holder.peer == A and auth.counts["pause"] == 1
    assert auth.handle(say(A, "DISABLE", **{TOKEN_KEY: token}))
    assert ep.replies(A)[-1][0] == "RELEASED" and auth.holder is None
    assert not auth.authorise(servo(A, token))  # a released token is void
    token_b = grant(ep, auth, B, "second")
    assert token_b != token
    ep.drop(B, auth)  # its connection closes
    assert auth.holder is None and auth.counts["connection_lost"] == 1
    grant(ep, auth, C)
    hist = auth.summary()["holders"]
    assert [h["holder"] for h in hist] == [f"{A} (live)", f"{B} (second)", f"{C} (live)"]
    assert hist[0]["why"] == "DISABLE" and "connection closed" in hist[1]["why"] and "released_s" not in hist[2]


def test_what_the_holder_sent_before_its_connection_closed_stays_its_own(setup):
    # a server reads a round of messages, then sees the close, then handles the queue: the queued ones are the
    # holder's (received before the close); nothing received after it, and nothing after a new grant, is
    ep, auth = setup
    token = grant(ep, auth, A)
    queued = servo(A, token)
    disable = rec(A, Message("RobotCommand", String("DISABLE"), 0.0, {TOKEN_KEY: token}, header_version=2))
    ep.drop(A, auth)
    assert auth.holder is None
    assert auth.authorise(queued) and auth.counts["authorised_before_close"] == 1
    assert auth.handle(disable) and auth.counts["released_after_close"] == 1
    late = servo(A, token)
    object.__setattr__(late, "rx_ns", time.monotonic_ns() + 10**9)  # (received after the close: impossible)
    assert not auth.authorise(late)
    grant(ep, auth, B)
    assert not auth.authorise(queued)  # a new holder: the old one's queue is void


def test_the_holder_claiming_again_keeps_its_token(setup):
    ep, auth = setup
    token = grant(ep, auth, A)
    assert grant(ep, auth, A) == token and auth.counts["regranted"] == 1


def test_bounds_malformed_and_unknown_words(setup):
    ep, auth = setup
    assert auth.handle(rec(A, Message("RobotCommand", Transform(np.eye(4)), 0.0)))  # not a STRING
    assert auth.handle(say(A, "E" * 5000))  # too long a word: refused unread
    assert auth.handle(say(A, "SELF_DESTRUCT"))
    assert auth.counts["malformed"] == 3 and auth.holder is None
    assert ep.replies(A)[-1][0] == "REFUSED" and "unknown command" in ep.replies(A)[-1][1]["Reason"]
    grant(ep, auth, A, name="\x1b[31mred\x00" + "n" * 500)  # a client's name: printable ASCII, truncated
    assert len(auth.holder.name) <= 64 and "\x1b" not in auth.holder.name and "\x00" not in auth.holder.name


def test_refused_clients_tracked_are_bounded_and_log_lines_rate_limited():
    peers = [f"127.0.0.1:{50000 + i}" for i in range(100)]
    ep = FakeEndpoint(*peers)
    auth = CommandAuthority(ep, max_clients=8, max_logs_per_s=5, clock=lambda: 1000.0)
    grant(ep, auth, peers[0])
    for p in peers[1:]:
        for _ in range(3):
            auth.authorise(servo(p))
    assert len(auth._clients) == 8 and auth.counts["clients_forgotten"] == 99 - 8
    assert len([1 for k, t in ep.logged if "refused" in t]) == 5 and auth.counts["logs_suppressed"] == 99 - 5
    assert auth.counts["unauthorised"] == 297


def test_a_flood_of_claims_and_bad_words_is_not_echoed_each_time():
    ep = FakeEndpoint(A, B, C)
    auth = CommandAuthority(ep, clock=lambda: 1000.0)  # all within one second
    grant(ep, auth, A)
    for _ in range(1000):
        auth.handle(say(B, "ENABLE"))
        auth.handle(say(C, "GIMME"))
    assert auth.counts["claims_refused"] == 1000 and auth.counts["malformed"] == 1000
    assert len(ep.replies(B)) == 5 and len(ep.replies(C)) == 5  # MAX_REFUSALS_PER_S within the second
    assert auth.counts["replies_suppressed"] == 2 * 995
    assert len([1 for w, m in ep.replies(A) if w == "INTRUSION"]) == 1  # the claims reported once


@pytest.mark.parametrize(
    "kw, needle",
    [
        (dict(device=""), "device"),
        (dict(device="D" * 21), "device"),
        (dict(max_clients=0), "max_clients"),
        (dict(report_interval_s=-1.0), "report_interval_s"),
    ],
)
def test_bad_arguments_name_themselves(kw, needle):
    with pytest.raises(ValidationError, match=needle):
        CommandAuthority(FakeEndpoint(), **kw)


# ---------------------------------------------------------------------- IgtlRobot against a loopback server


class AuthorityPeer:
    """A robot server on loopback that streams ``WristToTracker`` at 144 Hz and keeps its setpoint from the
    holder of command authority only (``grants=False``: a server without the protocol, which ignores strings)."""

    def __init__(self, grants: bool = True):
        self.server = IgtlServer("127.0.0.1", 0)
        self.auth = CommandAuthority(self.server) if grants else None
        if grants:
            self.server.on_disconnect_cb = self.auth.disconnected
        self.accepted: list[np.ndarray] = []
        self.refused = 0
        self.p_mm = np.array([50.0, 0.0, 100.0])
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def address(self):
        return f"igtl://127.0.0.1:{self.server.port}"

    def _run(self):
        t_next = time.monotonic()
        while not self._stop.is_set():
            self.server.pump(max(0.0, min(0.002, t_next - time.monotonic())))
            for r in self.server.drain():
                if self.auth is not None and self.auth.handle(r):
                    continue
                if r.message.device_name == "WristTargetToTracker":
                    if self.auth is None or self.auth.authorise(r, "servo_cp"):
                        self.accepted.append(np.array(r.message.content.matrix))
                    else:
                        self.refused += 1
            if time.monotonic() >= t_next:
                t_next += 1 / 144
                T = np.eye(4)
                T[:3, 3] = self.p_mm
                self.server.send(Message("WristToTracker", Transform(T), time.time(), {"TransformStatus": "OK"}, 2))

    def close(self):
        self._stop.set()
        self._thread.join(2.0)
        self.server.close()


@pytest.fixture
def peer():
    peers = []

    def make(**kw):
        p = AuthorityPeer(**kw)
        peers.append(p)
        return p

    yield make
    for p in peers:
        p.close()


def _wait(cond, timeout=3.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


def test_igtl_robot_claims_carries_its_token_and_releases(peer):
    p = peer()
    r = IgtlRobot(p.address, peer_timeout_s=0.5, client_name="test robot")
    r.enable()
    assert p.auth.holder is not None and p.auth.holder.name == "test robot"
    T = np.eye(4)
    T[:3, 3] = [0.051, 0.0, 0.1]
    r.servo_cp(T)
    assert _wait(lambda: any(abs(M[0, 3] - 51.0) < 1e-3 for M in p.accepted)), p.accepted
    assert p.refused == 0
    r.disable()
    assert _wait(lambda: p.auth.holder is None)
    assert p.auth.counts["released"] == 1 and p.refused == 0  # the hold setpoint went before the release
    r.close()


def test_a_refused_claim_names_the_holder_and_an_intrusion_faults_the_holder(peer):
    p = peer()
    live = IgtlRobot(p.address, peer_timeout_s=0.5, client_name="first")
    live.enable()
    other = IgtlRobot(p.address, peer_timeout_s=0.5, client_name="second")
    with pytest.raises(
        RobotError, match=r"refused on RobotCommand: command authority is held by 127\.0\.0\.1:\d+ \(first\)"
    ):
        other.enable()
    assert other.operating_state is OperatingState.FAULT
    live.update()
    assert live.operating_state is OperatingState.ENABLED  # a refused claim alone moves nothing: no fault
    # a raw intruder sends a servo_cp: refused by the server, reported to the holder, which faults
    from trocar.io.igtl import IgtlClient

    intruder = IgtlClient("127.0.0.1", p.server.port).start()
    assert intruder.wait_connected(2.0)
    local = "127.0.0.1:%d" % intruder.connections[0].sock.getsockname()[1]
    T = np.eye(4)
    T[0, 3] = 150.0
    intruder.send(Message("WristTargetToTracker", Transform(T), time.time(), {"TransformStatus": "OK"}, 2))
    assert _wait(lambda: live.operating_state is OperatingState.FAULT)
    assert local in live.fault_reason and "another client commanded the robot" in live.fault_reason
    assert all(abs(M[0, 3] - 150.0) > 1.0 for M in p.accepted)
    live.close()
    other.close()
    intruder.close()
    assert _wait(lambda: p.auth.holder is None)


def test_a_server_without_the_protocol_is_an_error_unless_authority_none(peer):
    p = peer(grants=False)
    r = IgtlRobot(p.address, peer_timeout_s=0.5, connect_timeout_s=0.5)
    with pytest.raises(RobotError, match="no answer to the claim.*authority='none'"):
        r.enable()
    assert not p.accepted  # nothing was commanded before the claim
    r.close()
    r = IgtlRobot(p.address, peer_timeout_s=0.5, authority="none")
    assert r.command_device is None
    r.enable()
    assert _wait(lambda: len(p.accepted) >= 1)
    assert TOKEN_KEY not in r._transform_message(np.eye(4)).metadata
    r.close()
    with pytest.raises(ValidationError, match="authority"):
        IgtlRobot(p.address, authority="maybe")
    with pytest.raises(ValidationError, match="client_name"):
        IgtlRobot(p.address, client_name="x" * 65)
