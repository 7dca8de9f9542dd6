"""What the OpenIGTLink client and server share: non-blocking connections on one selector, every
received message queued with its receive time, bounded outgoing queues, counted rejections.

Why not pyigtl's transport (measured in ``docs/openigtlink.md``): its client keeps only the latest
message per device name, ``wait_for_message`` polls in 10 ms sleeps, its server serves one client and
installs signal handlers in its constructor. Here one ``select`` round (:meth:`pump`) reads each
readable socket once, at most ``read_budget_bytes`` (64 KiB) from each, frames, checks and queues at most
``read_budget_frames`` (64) of its messages; a caller waits on the queue (:meth:`get`) and is woken as
soon as a message is queued. What a peer sent beyond the budget stays in its socket (or, whole frames
beyond the frame budget, in its parser, with the wake-up pair made readable) for the next round, which
comes at once, so a client that floods delays the others by at most one budget's worth of work per round
(about 1 ms), whether it is dropped or not.
A body larger than 64 KiB is received in place and its CRC-64 computed piece by piece as it arrives
(:class:`~trocar.io.igtl._framing.FrameParser`): a 32 MiB message is read over many rounds, none long.
``selectors.SelectSelector`` is used because epoll rounds its timeout up to whole milliseconds.

A peer given an ``expected_period_s`` is dead after ``max(100 ms, 5 periods)`` of silence from its last
received byte, stamp and decision on one clock (``time.monotonic_ns()``), and never because this side was
slow to read: see :meth:`Endpoint.pump`.

Run it either pumped by the caller (``pump(timeout_s)`` in the caller's loop; no thread) or in its
own thread (:meth:`start` / :meth:`close`). No signal handler is installed.

Rejections are counted in :attr:`stats` under the error's ``kind`` (``crc``, ``unknown_type``,
``malformed``, ``non_rigid``, ``header``, ``framing``), kept in :attr:`events` and logged on the
``trocar.io.igtl`` logger at most once per ``log_interval_s`` (1 s) per kind and peer address, the line
after a quiet spell saying how many were not logged (``crc: 127.0.0.1:5555: ... (4,812 more in the last
1.0 s)``). A framing error closes that connection; every other kind skips one message, and a run of
``max_consecutive_bad`` (64) rejected messages in a row (any kind but ``unknown_type``, which a peer may
legitimately send) closes it too (``stats["bad_run"]``): a peer that sends nothing valid is broken or
hostile, and the connection is not worth its cost. It may reconnect; the others are served meanwhile.

Memory: the receive queue is bounded by count (``inbox_size``) and by the raw bytes it holds
(``inbox_bytes``, 256 MiB); beyond either the oldest are dropped and counted (``stats["inbox_dropped"]``).
A send-only endpoint (``receive=False``) frames and checks everything it is sent (so the budget and the
bad-run rule hold) but decodes and queues nothing (``stats["discarded"]``), and drops a large body piece
by piece as its CRC is computed.
"""

from __future__ import annotations

import collections
import logging
import mmap
import selectors
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from trocar._validation import check_positive
from trocar.errors import ValidationError
from trocar.io.igtl._codec import DEFAULT_MAX_BODY_BYTES, Message, decode_body, encode
from trocar.io.igtl._content import DEFAULT_RIGID_ATOL
from trocar.io.igtl._crc import crc64, warm_up
from trocar.io.igtl._errors import CrcError, FramingError, IgtlError
from trocar.io.igtl._framing import Frame, FrameParser
from trocar.io.igtl._header import HEADER_SIZE

log = logging.getLogger("trocar.io.igtl")
READ_BUDGET_BYTES = 65536
READ_BUDGET_FRAMES = 64
MAX_CONSECUTIVE_BAD = 64
INBOX_BYTES = 256 * 1024 * 1024
_NOT_BAD = frozenset({"unknown_type"})  # a rejection that does not count towards a bad run


def _positive_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValidationError(f"Expected {name} an integer >= 1, got {value!r}")
    return value


def dead_peer_timeout_s(expected_period_s: float | None) -> float | None:
    """Silence after which a peer is dead: ``max(100 ms, 5 expected periods)`` (None: no period, no timeout)."""
    return None if expected_period_s is None else max(0.1, 5.0 * float(expected_period_s))


def _bytes_waiting(sock: socket.socket) -> bool:
    """Whether bytes from the peer wait unread in ``sock`` (a non-blocking peek: nothing is consumed; an end of
    stream or an error is not a byte)."""
    try:
        return bool(sock.recv(1, socket.MSG_PEEK))
    except OSError:  # BlockingIOError (nothing there) included
        return False


@dataclass(frozen=True)
class Received:
    """A received message with its receive time (``time.monotonic_ns()`` when its last byte was read: the
    ``recv`` that completed it returned; a frame handled in a later round, over the frame budget, keeps it).

    ``raw`` is the message's bytes (``bytes``; for a body over 64 KiB, the :class:`mmap.mmap` it was
    received into, which reads like bytes)."""

    message: Message
    rx_ns: int
    peer: str
    raw: bytes


class RateLimitedLog:
    """Log each key (kind, peer address) at most once per ``interval_s``; the next line logged for a key
    says how many were held back since the last, and :meth:`flush` logs a pending count once its interval
    has passed without a new line (so a flood that stops is still reported).

    ``emit(level, line)`` writes a line; the clock is ``time.monotonic_ns`` unless given.
    """

    def __init__(
        self, interval_s: float, emit: Callable[[int, str], None], clock: Callable[[], int] = time.monotonic_ns
    ):
        self.interval_ns = int(check_positive(interval_s, "log_interval_s") * 1e9)
        self.emit, self.clock = emit, clock
        self._keys: dict[tuple[str, str], list] = {}  # key -> [time logged (ns), held back, last text, level]
        self._next_flush_ns = 0

    def log(self, kind: str, peer: str, text: str, level: int) -> bool:
        """Log ``kind: text`` unless ``kind`` was logged for ``peer``'s address less than an interval ago
        (then count it); returns whether a line was written."""
        now = self.clock()
        key = (kind, peer.rsplit(":", 1)[0])
        st = self._keys.get(key)
        if st is not None and now - st[0] < self.interval_ns:
            st[1] += 1
            st[2], st[3] = text, level
            return False
        if st is not None and st[1]:
            self.emit(level, f"{kind}: {text} ({st[1]:,} more in the last {(now - st[0]) * 1e-9:.1f} s)")
        else:
            self.emit(level, f"{kind}: {text}")
        self._keys[key] = [now, 0, None, level]
        return True

    def flush(self) -> None:
        """Log the count held back for each key whose interval has passed; forget idle keys."""
        now = self.clock()
        if not self._keys or now < self._next_flush_ns:
            return
        self._next_flush_ns = now + self.interval_ns // 4
        for key, st in list(self._keys.items()):
            if now - st[0] < self.interval_ns:
                continue
            if st[1]:
                self.emit(st[3], f"{key[0]}: {st[2]} (the last of {st[1]:,} in the last {(now - st[0]) * 1e-9:.1f} s)")
                self._keys[key] = [now, 0, None, st[3]]
            else:
                del self._keys[key]


class Connection:
    """One TCP peer: its socket, framing state, partial and queued outgoing bytes.

    ``last_rx_ns`` is ``time.monotonic_ns()`` when the last ``recv`` that returned bytes from it returned (at
    first, when the connection was made): the time of its last received byte, the clock of the dead-peer rule.
    """

    def __init__(self, sock: socket.socket, peer: str, max_body_bytes: int, out_queue: int, keep_bodies: bool = True):
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock, self.peer = sock, peer
        self.parser = FrameParser(max_body_bytes, keep_bodies=keep_bodies)
        self.bad_run = 0  # rejected messages in a row
        self.out: collections.deque[bytes] = collections.deque(maxlen=out_queue)
        self.partial = memoryview(b"")
        self.lock = threading.Lock()
        self.last_rx_ns = time.monotonic_ns()
        self.closed = False

    def pending(self) -> bool:
        return bool(self.partial) or bool(self.out)

    def flush(self) -> None:
        """Write as much as the socket takes without blocking (caller holds :attr:`lock`)."""
        while True:
            if not self.partial:
                if not self.out:
                    return
                self.partial = memoryview(self.out.popleft())
            try:
                n = self.sock.send(self.partial)
            except (BlockingIOError, InterruptedError):
                return
            self.partial = self.partial[n:]


class Endpoint:
    """Base of :class:`~trocar.io.igtl.IgtlClient` and :class:`~trocar.io.igtl.IgtlServer`.

    Parameters
    ----------
    max_body_bytes : int
        Bound on an announced body size (default 64 MiB); beyond it the connection is closed.
    rigid_atol : float or None
        Tolerance of the TRANSFORM rigidity check (None: accept any finite matrix).
    allow_unknown : bool
        Queue messages of unknown types with their raw content instead of rejecting them.
    inbox_size : int
        Bound of the receive queue; when a caller stops reading, the oldest are dropped and counted.
    out_queue : int
        Bound of each connection's outgoing queue (oldest whole message dropped and counted).
    expected_period_s : float, optional
        The peer's expected message period; silence longer than ``max(0.1, 5 periods)`` s since its last
        received byte is a dead peer (see :meth:`pump`).
    on_frame : callable(raw, header, rx_ns, peer), optional
        Called for every frame whose CRC is right, before decoding (the recorder's tap).
    read_budget_bytes : int
        At most this many bytes are read from one connection per :meth:`pump` round (default 64 KiB).
    read_budget_frames : int
        At most this many frames are handled from one connection per round (default 64, about 1 ms of
        work); the rest of what was read waits, the next round coming at once.
    max_consecutive_bad : int or None
        Close a connection after this many rejected messages in a row (default 64; None: never).
    inbox_bytes : int
        Bound of the raw bytes held in the receive queue (default 256 MiB; oldest dropped and counted).
    receive : bool
        ``False``: a send-only endpoint; what peers send is framed, CRC-checked and counted
        (``stats["discarded"]``, and ``on_frame`` still called) but neither decoded nor queued.
    log_interval_s : float
        Each kind of event is logged at most once per this interval per peer address (default 1 s);
        every one is still counted in :attr:`stats` and kept in :attr:`events`.
    """

    def __init__(
        self,
        *,
        max_body_bytes: int = DEFAULT_MAX_BODY_BYTES,
        rigid_atol: float | None = DEFAULT_RIGID_ATOL,
        allow_unknown: bool = False,
        inbox_size: int = 100_000,
        out_queue: int = 1024,
        expected_period_s: float | None = None,
        on_frame: Callable | None = None,
        read_budget_bytes: int = READ_BUDGET_BYTES,
        read_budget_frames: int = READ_BUDGET_FRAMES,
        max_consecutive_bad: int | None = MAX_CONSECUTIVE_BAD,
        inbox_bytes: int = INBOX_BYTES,
        receive: bool = True,
        log_interval_s: float = 1.0,
    ):
        self.read_budget_bytes = _positive_int(read_budget_bytes, "read_budget_bytes")
        self.read_budget_frames = _positive_int(read_budget_frames, "read_budget_frames")
        self._backlog: set[Connection] = set()  # connections with whole frames left over from their budget
        self.max_consecutive_bad = (
            None if max_consecutive_bad is None else _positive_int(max_consecutive_bad, "max_consecutive_bad")
        )
        self.inbox_bytes = _positive_int(inbox_bytes, "inbox_bytes")
        self.receive = bool(receive)
        self._limiter = RateLimitedLog(log_interval_s, lambda level, line: log.log(level, "%s", line))
        self.max_body_bytes = int(check_positive(max_body_bytes, "max_body_bytes"))
        self.rigid_atol, self.allow_unknown = rigid_atol, bool(allow_unknown)
        self.out_queue = int(check_positive(out_queue, "out_queue"))
        self.silence_s = dead_peer_timeout_s(
            None if expected_period_s is None else check_positive(expected_period_s, "expected_period_s")
        )
        self._silence_ns = None if self.silence_s is None else round(self.silence_s * 1e9)
        self.on_frame = on_frame
        warm_up()  # before the first message, not during it
        self.stats: collections.Counter = collections.Counter()
        self.events: collections.deque = collections.deque(maxlen=500)
        self._inbox: collections.deque[Received] = collections.deque(
            maxlen=int(check_positive(inbox_size, "inbox_size"))
        )
        self._inbox_nbytes = 0
        self._cond = threading.Condition()
        self._sel = selectors.SelectSelector()
        self._conns: dict[int, Connection] = {}
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, None)
        self._thread: threading.Thread | None = None
        self._stop = False
        self._closed = False

    # ------------------------------------------------------------------ events
    def log_event(self, kind: str, text: str, level: int = logging.WARNING, *, peer: str | None = None) -> None:
        """Keep ``(time_ns, kind, text)`` in :attr:`events` and log it on the ``trocar.io.igtl`` logger.

        With ``peer``, the log line is rate-limited: at most one per ``log_interval_s`` per ``kind`` and
        peer address, with the count of those held back (:class:`RateLimitedLog`); without it, every
        event is logged (the caller thins its own)."""
        self.events.append((time.monotonic_ns(), kind, text))
        if peer is None:
            log.log(level, "%s: %s", kind, text)
        else:
            self._limiter.log(kind, peer, text, level)

    @property
    def connections(self) -> list[Connection]:
        return [c for c in list(self._conns.values()) if not c.closed]

    @property
    def connected(self) -> bool:
        return bool(self.connections)

    @property
    def threaded(self) -> bool:
        """True once :meth:`start` gave the endpoint a thread of its own (it then pumps itself)."""
        return self._thread is not None

    def fds(self) -> list[int]:
        """The file descriptors a caller that pumps this endpoint (no thread) watches for reading: its sockets
        (the listener, the connections, a pending connect) and its wake-up pair; when one is readable, call
        :meth:`pump`."""
        return [key.fd for key in self._sel.get_map().values()]

    def _add(self, sock: socket.socket, peer: str) -> Connection:
        conn = Connection(
            sock, peer, self.max_body_bytes, self.out_queue, keep_bodies=self.receive or self.on_frame is not None
        )
        self._conns[sock.fileno()] = conn
        self._sel.register(sock, selectors.EVENT_READ, conn)
        self.stats["connected"] += 1
        self.log_event("connected", peer, logging.INFO, peer=peer)
        self._on_connect(conn)
        return conn

    def _on_connect(self, conn: Connection) -> None:
        pass

    def _drop(self, conn: Connection, why: str) -> None:
        if conn.closed:
            return
        conn.closed = True
        try:
            self._sel.unregister(conn.sock)
        except (KeyError, ValueError):
            pass
        self._conns.pop(conn.sock.fileno(), None)
        conn.sock.close()
        self.log_event("disconnected", f"{conn.peer}: {why}", logging.INFO, peer=conn.peer)
        self.stats["disconnected"] += 1  # after the event: a thread that sees the count finds the event
        self._on_disconnect(conn)

    def _on_disconnect(self, conn: Connection) -> None:
        pass

    def disconnect(self, conn: Connection, why: str = "closed locally") -> None:
        """Close one connection (call from the thread that pumps)."""
        self._drop(conn, why)

    # ------------------------------------------------------------------ receive
    def _frame(self, conn: Connection, frame: Frame, rx_ns: int) -> None:
        self.stats["frames"] += 1
        try:
            if frame.error is not None:
                raise frame.error
            h = frame.header
            body = memoryview(frame.raw)[HEADER_SIZE:]
            crc = frame.body_crc if frame.body_crc is not None else crc64(body)
            if crc != h.crc:
                raise CrcError(
                    f"Expected CRC-64 {h.crc:#018x} of {h.type_name} {h.device_name!r}, computed {crc:#018x}"
                )
            if self.on_frame is not None:
                self.on_frame(frame.raw, h, rx_ns, conn.peer)
            if not self.receive:
                conn.bad_run = 0
                self.stats["discarded"] += 1
                return
            msg = decode_body(h, body, rigid_atol=self.rigid_atol, allow_unknown=self.allow_unknown, check_crc=False)
        except IgtlError as exc:
            self.stats[exc.kind] += 1
            if exc.kind not in _NOT_BAD:
                conn.bad_run += 1
            self.log_event(exc.kind, f"{conn.peer}: {exc}", peer=conn.peer)
            return
        conn.bad_run = 0
        self.stats["accepted"] += 1
        self._queue(Received(msg, rx_ns, conn.peer, frame.raw))

    def _queue(self, rec: Received) -> None:
        """Append to the inbox, dropping the oldest beyond its count or byte bound (the newest is kept)."""
        size = len(rec.raw)
        with self._cond:
            inbox = self._inbox
            while inbox and (len(inbox) >= inbox.maxlen or self._inbox_nbytes + size > self.inbox_bytes):
                self._inbox_nbytes -= len(inbox.popleft().raw)
                self.stats["inbox_dropped"] += 1
            inbox.append(rec)
            self._inbox_nbytes += size
            self._cond.notify_all()

    def _read(self, conn: Connection) -> None:
        """One receive of at most :attr:`read_budget_bytes` (the rest waits in the socket for the next round),
        then at most :attr:`read_budget_frames` of the whole frames buffered (the rest: next round)."""
        parser = conn.parser
        self._backlog.discard(conn)
        if parser.has_frame():  # frames left over from the last round: handle those, receive nothing more
            # each was completed by the last recv (none comes while whole frames wait), so that is its receive time
            self._handle_frames(conn, conn.last_rx_ns)
            return
        view = parser.receive_buffer(self.read_budget_bytes)  # a large body: straight into its buffer
        try:
            if view is None:
                data = conn.sock.recv(self.read_budget_bytes)
                n = len(data)
            else:
                n = conn.sock.recv_into(view)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._drop(conn, f"receive failed: {exc}")
            return
        finally:
            if view is not None:
                view.release()
        rx_ns = time.monotonic_ns()
        if not n:
            self._drop(conn, "closed by peer")
            return
        conn.last_rx_ns = rx_ns
        if view is None:
            parser.feed(data)
        else:
            parser.received(n)
        self._handle_frames(conn, rx_ns)

    def _handle_frames(self, conn: Connection, rx_ns: int) -> None:
        parser = conn.parser
        try:
            for _ in range(self.read_budget_frames):
                frame = parser.next_frame()
                if frame is None:
                    return
                self._frame(conn, frame, rx_ns)
                if self.max_consecutive_bad is not None and conn.bad_run >= self.max_consecutive_bad:
                    self.stats["bad_run"] += 1
                    self._drop(conn, f"{conn.bad_run} bad messages in a row (max_consecutive_bad)")
                    return
            if parser.has_frame():
                self._backlog.add(conn)
        except FramingError as exc:
            self.stats[exc.kind] += 1
            self.log_event(exc.kind, f"{conn.peer}: {exc}", peer=conn.peer)
            self._drop(conn, "framing broken")

    # ------------------------------------------------------------------ send
    def send(self, message: Message | bytes, to: Connection | None = None) -> int:
        """Queue ``message`` (a :class:`Message` or encoded bytes) to ``to`` or to every connection;
        write what the socket takes now, never block. Returns the number of connections it was queued to."""
        data = message if isinstance(message, (bytes, bytearray, memoryview, mmap.mmap)) else encode(message)
        targets = [to] if to is not None else self.connections
        n = 0
        wake = False
        for conn in targets:
            if conn.closed:
                continue
            with conn.lock:
                if len(conn.out) == conn.out.maxlen:
                    self.stats["send_dropped"] += 1
                    if self.stats["send_dropped"] in (1, 10, 100, 1000) or self.stats["send_dropped"] % 10000 == 0:
                        self.log_event(
                            "send_dropped",
                            f"{conn.peer}: outgoing queue full ({conn.out.maxlen}); "
                            f"{self.stats['send_dropped']} oldest messages dropped so far",
                        )
                conn.out.append(bytes(data))
                try:
                    conn.flush()
                except OSError:
                    pass  # the IO loop sees the error and drops the connection
                wake |= conn.pending()
            n += 1
        self.stats["sent"] += n
        if wake:
            self._wake()
        return n

    def _wake(self) -> None:
        try:
            self._wake_w.send(b"\0")
        except (BlockingIOError, OSError):
            pass

    # ------------------------------------------------------------------ loop
    def _poll_extra(self, now_ns: int) -> float | None:
        """Subclass hook (reconnect, accept); returns a deadline in s from now, or None."""
        return None

    def pump(self, timeout_s: float = 0.0) -> int:
        """One ``select`` round: wait up to ``timeout_s`` for I/O, read, write, detect dead peers.
        Returns the number of messages now waiting in the queue.

        Dead peers (with ``expected_period_s``): a peer is dropped when more than the silence limit has passed
        since its last received byte (:attr:`Connection.last_rx_ns`; one clock, ``time.monotonic_ns()``, for
        the stamp and the decision), and only if, at the decision, no byte of it waits unread in its socket
        and no whole frame of it waits in its parser. The two exceptions are the receiving side's delays, not
        the peer's silence: this thread held up after its reads (a slow ``on_frame``, a preempted thread, a
        caller that pumps late) would otherwise drop a peer whose next bytes arrived in time
        (``stats["silent_unread"]`` counts the decisions so revised); its frames over the frame budget are
        handed on before it is dropped. The ``select`` timeout is capped at the first peer's limit, so a
        silent peer is dropped within about a round of its limit."""
        now = time.monotonic_ns()
        extra = self._poll_extra(now)
        timeout = timeout_s if extra is None else min(timeout_s, max(0.0, extra))
        if self._backlog:
            timeout = 0.0
        if self._silence_ns is not None:  # wake up when the first peer would pass its silence limit
            for conn in self.connections:
                timeout = min(timeout, max(0, self._silence_ns - (now - conn.last_rx_ns)) * 1e-9 + 1e-4)
        for conn in list(self._conns.values()):
            ev = selectors.EVENT_READ | (selectors.EVENT_WRITE if conn.pending() else 0)
            try:
                self._sel.modify(conn.sock, ev, conn)
            except (KeyError, ValueError):
                pass
        backlog, self._backlog = self._backlog, set()
        for key, mask in self._sel.select(max(0.0, timeout)):
            obj = key.data
            if obj is None:
                try:
                    while self._wake_r.recv(4096):
                        pass
                except (BlockingIOError, OSError):
                    pass
            elif isinstance(obj, Connection):
                if mask & selectors.EVENT_READ:
                    backlog.discard(obj)
                    self._read(obj)
                if mask & selectors.EVENT_WRITE and not obj.closed:
                    with obj.lock:
                        try:
                            obj.flush()
                        except OSError as exc:
                            self._drop(obj, f"send failed: {exc}")
            else:
                obj(mask)
        for conn in backlog:  # whole frames left over from the last round, their sockets not readable now
            if not conn.closed:
                self._read(conn)
        if self._backlog:
            self._wake()  # the next round at once, also for a caller that selects on our sockets itself
        self._limiter.flush()
        if self._silence_ns is not None:
            self._drop_silent()
        return len(self._inbox)

    def _drop_silent(self) -> None:
        """Drop every peer silent for more than the limit since its last received byte (see :meth:`pump`)."""
        now = time.monotonic_ns()
        for conn in self.connections:
            silent_ns = now - conn.last_rx_ns
            if silent_ns <= self._silence_ns or conn in self._backlog:
                continue
            if _bytes_waiting(conn.sock):  # it did speak; this thread was late to read it
                self.stats["silent_unread"] += 1
                continue
            self._drop(
                conn,
                f"dead peer: silent for {silent_ns * 1e-6:.1f} ms since its last byte "
                f"(limit {self._silence_ns * 1e-6:.0f} ms)",
            )
            self.stats["silent"] += 1  # after the drop and its event (see _drop)

    def get(self, timeout_s: float = 0.0) -> Received | None:
        """The oldest queued message, waiting up to ``timeout_s`` (pumping itself when no thread runs)."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self._cond:
                if self._inbox:
                    return self._pop()
                left = deadline - time.monotonic()
                if self._thread is not None:
                    if left <= 0:
                        return None
                    self._cond.wait(left)
                    continue
            self.pump(max(0.0, left))  # pumped: at least one round, even with timeout 0
            if left <= 0:
                with self._cond:
                    return self._pop() if self._inbox else None

    def drain(self) -> list[Received]:
        """Every queued message, oldest first (the queue is emptied)."""
        with self._cond:
            out = list(self._inbox)
            self._inbox.clear()
            self._inbox_nbytes = 0
        return out

    def _pop(self) -> Received:
        rec = self._inbox.popleft()  # caller holds the condition
        self._inbox_nbytes -= len(rec.raw)
        return rec

    def start(self) -> Endpoint:
        """Run :meth:`pump` in a daemon thread until :meth:`close`."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"igtl-{type(self).__name__}", daemon=True)
            self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop:
            self.pump(0.05)

    def close(self) -> None:
        """Stop the thread (if any) and close every socket."""
        if self._closed:
            return
        self._stop = True
        self._wake()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(2.0)
        for conn in list(self._conns.values()):
            self._drop(conn, "closed locally")
        self._close_extra()
        self._sel.close()
        self._wake_r.close()
        self._wake_w.close()
        self._closed = True

    def _close_extra(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
