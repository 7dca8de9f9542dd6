"""Command authority: one client at a time commands a robot behind a trocar OpenIGTLink server.

OpenIGTLink has no notion of who may command; CRTK's ``state_command`` carries the words ``enable`` /
``disable`` / ``pause`` but neither CRTK nor the dVRK says who may send them. This is trocar's own protocol
(``trocar-authority/1``, ``docs/openigtlink.md``, "Command authority"), built on STRING messages with
header version 2 metadata, so that any OpenIGTLink peer (pyigtl, the C++ library, Slicer) can speak it:

========================  ===========  ==========================================================
message                   direction    meaning
========================  ===========  ==========================================================
``ENABLE``                to server    claim control (metadata ``ClientName`` optional)
``DISABLE``               to server    release it (with ``CommandToken``)
``PAUSE``, ``FAULT``      to server    the holder's state (with ``CommandToken``); it keeps control
``GRANTED``               to client    control is yours: metadata ``CommandToken``, ``Holder``
``REFUSED``               to client    not granted / not accepted: ``Holder`` (who holds), ``Reason``
``RELEASED``              to client    your ``DISABLE`` was accepted
``INTRUSION``             to holder    another client tried to command: ``Intruder``, ``Kind``
                                       (``command`` or ``claim``), ``Device``, ``Count``
========================  ===========  ==========================================================

All on one device (default ``RobotCommand``), both ways; a reply goes only to the client concerned (a grant
carries the token), so monitoring clients see none of it and never need to claim. Every robot command
(a ``servo_cp`` TRANSFORM, any future one) must come from the holder's connection *and* carry the token in
its ``CommandToken`` metadata; anything else is refused, counted, logged once per client, and reported to the
holder. The holder's connection closing, or its ``DISABLE``, releases control.

:class:`CommandAuthority` is the server's side, independent of what the server commands: the server calls
:meth:`CommandAuthority.handle` on every received message (it consumes those on the command device),
:meth:`CommandAuthority.authorise` on every robot command before acting on it, and
:meth:`CommandAuthority.disconnected` from its ``on_disconnect`` callback.
"""

from __future__ import annotations

import collections
import hmac
import logging
import secrets
import time
from dataclasses import dataclass

from trocar.errors import ValidationError

AUTHORITY_PROTOCOL = "trocar-authority/1"
DEFAULT_COMMAND_DEVICE = "RobotCommand"
TOKEN_KEY = "CommandToken"
CLIENT_NAME_KEY = "ClientName"
#: A token is 32 hex characters (128 random bits); a presented one longer than this is refused unread.
MAX_TOKEN_CHARS = 64
#: A command word longer than this is refused unread (the longest word is 7 characters).
MAX_TEXT_CHARS = 64
#: A client name (``ClientName``) and anything else echoed from a client: printable ASCII, truncated to this.
MAX_NAME_CHARS = 64
#: A message on the command device, or a robot command, longer than this (bytes on the wire) is refused.
MAX_COMMAND_BYTES = 65536
#: REFUSED answers to one client per second (a flood of claims or bad words is counted, not echoed each time).
MAX_REFUSALS_PER_S = 5
CLIENT_WORDS = ("ENABLE", "DISABLE", "PAUSE", "FAULT")


def sanitize(value, limit: int = MAX_NAME_CHARS) -> str:
    """``value`` as printable ASCII of at most ``limit`` characters (anything a client sent, before it is logged
    or echoed)."""
    text = "".join(c if " " <= c <= "~" else "?" for c in str(value)[: limit + 1])
    return text if len(text) <= limit else text[: limit - 3] + "..."


@dataclass(frozen=True)
class Holder:
    """The client in control: its connection's peer address, the name it gave, its token, when granted (s)."""

    peer: str
    name: str
    token: str
    granted_s: float

    def describe(self) -> str:
        return f"{self.peer} ({self.name})" if self.name else self.peer


class _Client:
    """What is kept of one client that was refused (bounded: :attr:`CommandAuthority.max_clients`)."""

    __slots__ = ("peer", "name", "refused", "first_s", "reported_s", "logged", "replies")

    def __init__(self, peer: str, now: float):
        self.peer, self.name, self.refused, self.first_s = peer, "", 0, now
        self.logged = False
        self.replies = (0.0, 0)  # (window start s, REFUSED replies in it): a flood of bad words is not echoed
        self.reported_s: dict[str, float] = {}  # per kind ("claim", "command"): the first of each is reported at once

    def describe(self) -> str:
        return f"{self.peer} ({self.name})" if self.name else self.peer


class CommandAuthority:
    """The server's side of ``trocar-authority/1``: who holds command authority, grants, refusals, reports.

    Parameters
    ----------
    endpoint : IgtlServer or Endpoint
        What the replies are sent through (``send(message, to=conn)``, ``connections``, ``log_event``).
    device : str
        The command device (1-20 bytes; default ``RobotCommand``).
    max_clients : int
        How many refused clients are remembered (for once-per-client logging, the reports and the summary);
        beyond it the oldest is forgotten (counted as ``clients_forgotten``; it may then be logged again).
    report_interval_s : float
        The holder is told of an intruder at its first refused message, then at most once per interval
        (with the running count).
    max_logs_per_s : int
        First-refusal log lines per second over all clients (a client that reconnects on every refusal has a
        new address each time); beyond it they are counted as ``logs_suppressed``.
    clock : callable
        Time in s (default ``time.monotonic``).

    Notes
    -----
    Not thread-safe: call it from the thread that pumps the endpoint.
    """

    def __init__(
        self,
        endpoint,
        *,
        device: str = DEFAULT_COMMAND_DEVICE,
        max_clients: int = 256,
        report_interval_s: float = 1.0,
        max_logs_per_s: int = 10,
        clock=time.monotonic,
    ):
        if not isinstance(device, str) or not 1 <= len(device.encode("utf-8")) <= 20:
            raise ValidationError(f"Expected device a device name of 1-20 bytes (e.g. 'RobotCommand'), got {device!r}")
        for name, v, lo in (("max_clients", max_clients, 1), ("max_logs_per_s", max_logs_per_s, 0)):
            if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= 1_000_000:
                raise ValidationError(f"Expected {name} an integer in [{lo}, 1000000], got {v!r}")
        if not (isinstance(report_interval_s, (int, float)) and 0.0 <= report_interval_s <= 3600.0):
            raise ValidationError(f"Expected report_interval_s in [0, 3600] s, got {report_interval_s!r}")
        self.endpoint, self.device = endpoint, device
        self.max_clients, self.report_interval_s, self.max_logs_per_s = (
            max_clients,
            float(report_interval_s),
            max_logs_per_s,
        )
        self._clock = clock
        self.t0_s = clock()
        self.holder: Holder | None = None
        self._closed: tuple[Holder, int] | None = None  # the last holder whose connection closed, and when (ns)
        self.counts: collections.Counter = collections.Counter()
        self.history: collections.deque = collections.deque(maxlen=16)  # past and present holders
        self._clients: collections.OrderedDict[str, _Client] = collections.OrderedDict()
        self._log_window = (0.0, 0)

    # ------------------------------------------------------------------ server hooks
    def handle(self, rec) -> bool:
        """Take a received message if it is on the command device (True: consumed; the server ignores it)."""
        msg = rec.message
        if msg.device_name != self.device:
            return False
        text = getattr(msg.content, "text", None)
        if text is None or len(rec.raw) > MAX_COMMAND_BYTES or len(text) > MAX_TEXT_CHARS:
            self.counts["malformed"] += 1
            self._log_once(
                self._client(rec.peer, None),
                f"{rec.peer}: a {msg.type} of {len(rec.raw)} bytes on {self.device} ignored "
                f"(expected a STRING of at most {MAX_TEXT_CHARS} characters: {', '.join(CLIENT_WORDS)})",
            )
            return True
        word = text.strip().upper()
        if word == "ENABLE":
            self._claim(rec)
        elif word == "DISABLE":
            self._release(rec)
        elif word in ("PAUSE", "FAULT"):
            if self.authorise(rec, f"{word} on {self.device}"):
                self.counts[word.lower()] += 1
        else:
            self.counts["malformed"] += 1
            self._reply(
                rec.peer,
                "REFUSED",
                Reason=f"unknown command {sanitize(text, 20)!r}; expected one of {', '.join(CLIENT_WORDS)}",
            )
        return True

    def authorise(self, rec, what: str = "command") -> bool:
        """True when ``rec`` (a robot command) comes from the holder's connection with the holder's token;
        otherwise it is refused: counted, logged once per client, and reported to the holder."""
        token = rec.message.metadata.get(TOKEN_KEY, "") if rec.message.metadata else ""
        h = self.holder
        if h is not None and rec.peer == h.peer and len(rec.raw) <= MAX_COMMAND_BYTES and _same(token, h.token):
            self.counts["authorised"] += 1
            return True
        if self._sent_before_close(rec, token):
            self.counts["authorised_before_close"] += 1
            return True
        if h is None:
            why, kind = "no client holds command authority (claim it first: ENABLE)", "unclaimed"
        elif rec.peer != h.peer:
            why, kind = f"command authority is held by {h.describe()}", "unauthorised"
        else:
            why, kind = f"the holder's {TOKEN_KEY} is {'missing' if not token else 'wrong'}", "bad_token"
        self.counts[kind] += 1
        c = self._client(rec.peer, rec.message.metadata)
        c.refused += 1
        self._log_once(
            c, f"{c.describe()}: {what} refused: {why}; further refusals of this client are counted, not logged"
        )
        if kind == "unauthorised":
            self._report(c, "command", rec.message.device_name)
        return False

    def disconnected(self, conn) -> None:
        """The server's ``on_disconnect``: the holder's connection closing releases control."""
        if self.holder is not None and conn.peer == self.holder.peer:
            # what it sent before it closed may still be queued (read in the same round as the close): those are
            # the holder's, and stay authorised until a new claim is granted (the queue is in receive order)
            self._closed = (self.holder, time.monotonic_ns())
            self._end(f"its connection closed ({sanitize(getattr(conn, 'peer', ''))})", "connection_lost")

    # ------------------------------------------------------------------ what the server reports
    @property
    def holder_description(self) -> str | None:
        return None if self.holder is None else self.holder.describe()

    def summary(self) -> dict:
        """Who held control and when (s from the authority's start), what was refused, the worst intruders."""
        worst = sorted(self._clients.values(), key=lambda c: -c.refused)[:16]
        return {
            "protocol": AUTHORITY_PROTOCOL,
            "device": self.device,
            "holder": self.holder_description,
            "holders": [dict(h) for h in self.history],
            "counts": dict(self.counts),
            "refused_clients": [
                {"client": c.describe(), "refused": c.refused, "first_s": round(c.first_s - self.t0_s, 6)}
                for c in worst
                if c.refused
            ],
        }

    # ------------------------------------------------------------------ internals
    def _conn(self, peer: str):
        for conn in self.endpoint.connections:
            if conn.peer == peer:
                return conn
        return None

    def _reply(self, peer: str, word: str, **metadata) -> None:
        from trocar.io.igtl._codec import Message
        from trocar.io.igtl._content import String

        if word == "REFUSED":  # at most MAX_REFUSALS_PER_S a second to one client
            c = self._client(peer, None)
            start, n = c.replies
            now = self._clock()
            if now - start >= 1.0:
                start, n = now, 0
            if n >= MAX_REFUSALS_PER_S:
                self.counts["replies_suppressed"] += 1
                return
            c.replies = (start, n + 1)
        conn = self._conn(peer)
        if conn is None:
            return
        meta = {"Protocol": AUTHORITY_PROTOCOL, **{k: str(v) for k, v in metadata.items()}}
        self.endpoint.send(Message(self.device, String(word), time.time(), meta, header_version=2), to=conn)
        self.counts[f"sent_{word.lower()}"] += 1

    def _client(self, peer: str, metadata) -> _Client:
        c = self._clients.get(peer)
        if c is None:
            if len(self._clients) >= self.max_clients:
                self._clients.popitem(last=False)
                self.counts["clients_forgotten"] += 1
            c = self._clients[peer] = _Client(peer, self._clock())
        else:
            self._clients.move_to_end(peer)
        name = (metadata or {}).get(CLIENT_NAME_KEY)
        if name and not c.name:
            c.name = sanitize(name)
        return c

    def _log_once(self, c: _Client, text: str) -> None:
        if c.logged:
            return
        c.logged = True
        now = self._clock()
        start, n = self._log_window
        if now - start >= 1.0:
            start, n = now, 0
        if n >= self.max_logs_per_s:
            self.counts["logs_suppressed"] += 1
        else:
            n += 1
            self.endpoint.log_event("authority", sanitize(text, 300), logging.WARNING)
        self._log_window = (start, n)

    def _report(self, c: _Client, kind: str, device: str) -> None:
        h = self.holder
        if h is None:
            return
        now = self._clock()
        last = c.reported_s.get(kind)
        if last is not None and now - last < self.report_interval_s:
            return
        c.reported_s[kind] = now
        self.counts["reports"] += 1
        self._reply(h.peer, "INTRUSION", Intruder=c.describe(), Kind=kind, Device=sanitize(device, 20), Count=c.refused)

    def _claim(self, rec) -> None:
        meta = rec.message.metadata or {}
        name = sanitize(meta.get(CLIENT_NAME_KEY, ""))
        h = self.holder
        if h is not None and h.peer == rec.peer:
            self.counts["regranted"] += 1  # the holder claims again (e.g. re-enabled after a fault): same token
            self._reply(rec.peer, "GRANTED", CommandToken=h.token, Holder=h.describe())
            return
        if h is not None:
            self.counts["claims_refused"] += 1
            c = self._client(rec.peer, meta)
            c.refused += 1
            self._reply(rec.peer, "REFUSED", Holder=h.describe(), Reason=f"command authority is held by {h.describe()}")
            self._log_once(c, f"{c.describe()}: claim refused: command authority is held by {h.describe()}")
            self._report(c, "claim", self.device)
            return
        self.holder = Holder(rec.peer, name, secrets.token_hex(16), self._clock())
        self._closed = None
        self.counts["granted"] += 1
        self.history.append(
            {"holder": self.holder.describe(), "granted_s": round(self.holder.granted_s - self.t0_s, 6)}
        )
        self.endpoint.log_event("authority", f"command authority granted to {self.holder.describe()}", logging.INFO)
        self._reply(rec.peer, "GRANTED", CommandToken=self.holder.token, Holder=self.holder.describe())

    def _sent_before_close(self, rec, token: str) -> bool:
        if self._closed is None:
            return False
        h, closed_ns = self._closed
        return rec.peer == h.peer and rec.rx_ns <= closed_ns and _same(token, h.token)

    def _release(self, rec) -> None:
        h = self.holder
        token = (rec.message.metadata or {}).get(TOKEN_KEY, "")
        if h is None and self._sent_before_close(rec, token):
            self.counts["released_after_close"] += 1  # released when its connection closed, read in the same round
            last = self.history[-1] if self.history else {}
            if last.get("holder") == self._closed[0].describe():
                last["why"] = "DISABLE"
            return
        if h is None or h.peer != rec.peer:
            self.counts["release_refused"] += 1
            self._reply(
                rec.peer, "REFUSED", Holder=self.holder_description or "", Reason="you do not hold command authority"
            )
            return
        if not self.authorise(rec, f"DISABLE on {self.device}"):
            self._reply(rec.peer, "REFUSED", Holder=h.describe(), Reason=f"{TOKEN_KEY} missing or wrong")
            return
        self._end("DISABLE", "released")
        self._reply(rec.peer, "RELEASED", Reason="DISABLE")

    def _end(self, why: str, count: str) -> None:
        h, self.holder = self.holder, None
        self.counts[count] += 1
        if self.history and self.history[-1].get("holder") == h.describe() and "released_s" not in self.history[-1]:
            self.history[-1].update(released_s=round(self._clock() - self.t0_s, 6), why=why)
        self.endpoint.log_event("authority", f"command authority of {h.describe()} released: {why}", logging.INFO)


def _same(a: str, b: str) -> bool:
    if not a or len(a) > MAX_TOKEN_CHARS:
        return False
    return hmac.compare_digest(a.encode("ascii", "replace"), b.encode("ascii"))
