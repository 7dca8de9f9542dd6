"""What the OpenIGTLink client and server share: non-blocking connections on one selector, every
received message queued with its receive time, bounded outgoing queues, counted rejections.

Why not pyigtl's transport (measured in ``docs/openigtlink.md``): its client keeps only the latest
message per device name, ``wait_for_message`` polls in 10 ms sleeps, its server serves one client and
installs signal handlers in its constructor. Here one ``select`` round (:meth:`pump`) reads every
readable socket to ``EAGAIN``, frames and checks each message, and queues all of them; a caller waits
on the queue (:meth:`get`) and is woken as soon as a message is queued. ``selectors.SelectSelector``
is used because epoll rounds its timeout up to whole milliseconds.

Run it either pumped by the caller (``pump(timeout_s)`` in the caller's loop; no thread) or in its
own thread (:meth:`start` / :meth:`close`). No signal handler is installed.

Rejections are counted in :attr:`stats` under the error's ``kind`` (``crc``, ``unknown_type``,
``malformed``, ``non_rigid``, ``header``, ``framing``) and logged (:attr:`events`, and the
``trocar.io.igtl`` logger). A framing error closes that connection; every other kind skips one message.
"""

from __future__ import annotations

import collections
import logging
import selectors
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from trocar._validation import check_positive
from trocar.io.igtl._codec import DEFAULT_MAX_BODY_BYTES, Message, decode_body, encode
from trocar.io.igtl._content import DEFAULT_RIGID_ATOL
from trocar.io.igtl._crc import crc64, warm_up
from trocar.io.igtl._errors import CrcError, FramingError, IgtlError
from trocar.io.igtl._framing import Frame, FrameParser
from trocar.io.igtl._header import HEADER_SIZE

__all__ = ["Received", "Connection", "Endpoint", "dead_peer_timeout_s"]

log = logging.getLogger("trocar.io.igtl")
_CHUNK = 262144


def dead_peer_timeout_s(expected_period_s: float | None) -> float | None:
    """Silence after which a peer is dead: ``max(100 ms, 5 expected periods)`` (None: no period, no timeout)."""
    return None if expected_period_s is None else max(0.1, 5.0 * float(expected_period_s))


@dataclass(frozen=True)
class Received:
    """A received message with its receive time (``time.monotonic_ns()`` when its last byte was read)."""

    message: Message
    rx_ns: int
    peer: str
    raw: bytes


class Connection:
    """One TCP peer: its socket, framing state, partial and queued outgoing bytes."""

    def __init__(self, sock: socket.socket, peer: str, max_body_bytes: int, out_queue: int):
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock, self.peer = sock, peer
        self.parser = FrameParser(max_body_bytes)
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
        The peer's expected message period; silence longer than ``max(0.1, 5 periods)`` s is a dead peer.
    on_frame : callable(raw, header, rx_ns, peer), optional
        Called for every frame whose CRC is right, before decoding (the recorder's tap).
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
    ):
        self.max_body_bytes = int(check_positive(max_body_bytes, "max_body_bytes"))
        self.rigid_atol, self.allow_unknown = rigid_atol, bool(allow_unknown)
        self.out_queue = int(check_positive(out_queue, "out_queue"))
        self.silence_s = dead_peer_timeout_s(
            None if expected_period_s is None else check_positive(expected_period_s, "expected_period_s")
        )
        self.on_frame = on_frame
        warm_up()  # before the first message, not during it
        self.stats: collections.Counter = collections.Counter()
        self.events: collections.deque = collections.deque(maxlen=500)
        self._inbox: collections.deque[Received] = collections.deque(
            maxlen=int(check_positive(inbox_size, "inbox_size"))
        )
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
    def log_event(self, kind: str, text: str, level: int = logging.WARNING) -> None:
        """Keep ``(time_ns, kind, text)`` in :attr:`events` and log it on the ``trocar.io.igtl`` logger."""
        self.events.append((time.monotonic_ns(), kind, text))
        log.log(level, "%s: %s", kind, text)

    @property
    def connections(self) -> list[Connection]:
        return [c for c in list(self._conns.values()) if not c.closed]

    @property
    def connected(self) -> bool:
        return bool(self.connections)

    def _add(self, sock: socket.socket, peer: str) -> Connection:
        conn = Connection(sock, peer, self.max_body_bytes, self.out_queue)
        self._conns[sock.fileno()] = conn
        self._sel.register(sock, selectors.EVENT_READ, conn)
        self.stats["connected"] += 1
        self.log_event("connected", peer, logging.INFO)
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
        self.stats["disconnected"] += 1
        self.log_event("disconnected", f"{conn.peer}: {why}", logging.INFO)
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
            crc = crc64(body)
            if crc != h.crc:
                raise CrcError(
                    f"Expected CRC-64 {h.crc:#018x} of {h.type_name} {h.device_name!r}, computed {crc:#018x}"
                )
            if self.on_frame is not None:
                self.on_frame(frame.raw, h, rx_ns, conn.peer)
            msg = decode_body(h, body, rigid_atol=self.rigid_atol, allow_unknown=self.allow_unknown, check_crc=False)
        except IgtlError as exc:
            self.stats[exc.kind] += 1
            self.log_event(exc.kind, f"{conn.peer}: {exc}")
            return
        self.stats["accepted"] += 1
        with self._cond:
            if len(self._inbox) == self._inbox.maxlen:
                self.stats["inbox_dropped"] += 1
            self._inbox.append(Received(msg, rx_ns, conn.peer, frame.raw))
            self._cond.notify_all()

    def _read(self, conn: Connection) -> None:
        while True:
            try:
                data = conn.sock.recv(_CHUNK)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self._drop(conn, f"receive failed: {exc}")
                return
            rx_ns = time.monotonic_ns()
            if not data:
                self._drop(conn, "closed by peer")
                return
            conn.last_rx_ns = rx_ns
            conn.parser.feed(data)
            try:
                while (frame := conn.parser.next_frame()) is not None:
                    self._frame(conn, frame, rx_ns)
            except FramingError as exc:
                self.stats[exc.kind] += 1
                self.log_event(exc.kind, f"{conn.peer}: {exc}")
                self._drop(conn, "framing broken")
                return
            if len(data) < _CHUNK:
                return

    # ------------------------------------------------------------------ send
    def send(self, message: Message | bytes, to: Connection | None = None) -> int:
        """Queue ``message`` (a :class:`Message` or encoded bytes) to ``to`` or to every connection;
        write what the socket takes now, never block. Returns the number of connections it was queued to."""
        data = message if isinstance(message, (bytes, bytearray)) else encode(message)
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
        Returns the number of messages now waiting in the queue."""
        now = time.monotonic_ns()
        extra = self._poll_extra(now)
        timeout = timeout_s if extra is None else min(timeout_s, max(0.0, extra))
        if self.silence_s is not None:  # wake up when the first peer would pass its silence limit
            for conn in self.connections:
                timeout = min(timeout, max(0.0, self.silence_s - (now - conn.last_rx_ns) * 1e-9) + 1e-4)
        for conn in list(self._conns.values()):
            ev = selectors.EVENT_READ | (selectors.EVENT_WRITE if conn.pending() else 0)
            try:
                self._sel.modify(conn.sock, ev, conn)
            except (KeyError, ValueError):
                pass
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
                    self._read(obj)
                if mask & selectors.EVENT_WRITE and not obj.closed:
                    with obj.lock:
                        try:
                            obj.flush()
                        except OSError as exc:
                            self._drop(obj, f"send failed: {exc}")
            else:
                obj(mask)
        if self.silence_s is not None:
            now = time.monotonic_ns()
            for conn in self.connections:
                if (now - conn.last_rx_ns) * 1e-9 > self.silence_s:
                    self.stats["silent"] += 1
                    self._drop(conn, f"dead peer: silent for more than {self.silence_s * 1e3:.0f} ms")
        return len(self._inbox)

    def get(self, timeout_s: float = 0.0) -> Received | None:
        """The oldest queued message, waiting up to ``timeout_s`` (pumping itself when no thread runs)."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self._cond:
                if self._inbox:
                    return self._inbox.popleft()
                left = deadline - time.monotonic()
                if self._thread is not None:
                    if left <= 0:
                        return None
                    self._cond.wait(left)
                    continue
            self.pump(max(0.0, left))  # pumped: at least one round, even with timeout 0
            if left <= 0:
                with self._cond:
                    return self._inbox.popleft() if self._inbox else None

    def drain(self) -> list[Received]:
        """Every queued message, oldest first (the queue is emptied)."""
        with self._cond:
            out = list(self._inbox)
            self._inbox.clear()
        return out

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
