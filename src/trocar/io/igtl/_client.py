"""An OpenIGTLink client that reconnects with exponential backoff.

The connection is opened without blocking (``connect_ex`` then wait for writability in the same
``select`` as everything else), so neither :meth:`pump` nor a control tick ever waits for a TCP
handshake. After a failure or a dead peer (closed, or silent longer than ``max(100 ms, 5 expected
periods)``) the next attempt comes after ``backoff_initial_s``, doubling up to ``backoff_max_s``;
a successful connection resets the backoff.
"""

from __future__ import annotations

import errno
import socket
import time

from trocar._validation import check_positive
from trocar.errors import ValidationError
from trocar.io.igtl._endpoint import Endpoint


class IgtlClient(Endpoint):
    """Connect to an OpenIGTLink server at ``host:port`` (PLUS, Slicer in server mode, a replay).

    Parameters
    ----------
    host, port : the server
    backoff_initial_s, backoff_max_s : float
        Reconnection delays (default 0.05 s doubling up to 2 s).
    **kwargs
        Those of :class:`~trocar.io.igtl._endpoint.Endpoint` (``expected_period_s`` enables the
        silence check).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 18944,
        *,
        backoff_initial_s: float = 0.05,
        backoff_max_s: float = 2.0,
        **kwargs,
    ):
        if not isinstance(port, int) or not 1 <= port <= 65535:
            raise ValidationError(f"Expected port in [1, 65535], got {port!r}")
        super().__init__(**kwargs)
        self.host, self.port = host, port
        self.backoff_initial_s = check_positive(backoff_initial_s, "backoff_initial_s")
        self.backoff_max_s = max(check_positive(backoff_max_s, "backoff_max_s"), self.backoff_initial_s)
        self._backoff = self.backoff_initial_s
        self._next_attempt_ns = 0
        self._pending: socket.socket | None = None

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    def _poll_extra(self, now_ns: int) -> float | None:
        if self.connections or self._pending is not None or self._stop:
            return None
        if now_ns < self._next_attempt_ns:
            return (self._next_attempt_ns - now_ns) * 1e-9
        self.stats["connect_attempts"] += 1
        sock = socket.socket(socket.AF_INET6 if ":" in self.host else socket.AF_INET, socket.SOCK_STREAM)
        sock.setblocking(False)
        rc = sock.connect_ex((self.host, self.port))
        if rc not in (0, errno.EINPROGRESS, errno.EWOULDBLOCK):
            sock.close()
            self._failed(errno.errorcode.get(rc, str(rc)))
            return self._backoff
        self._pending = sock
        self._sel.register(sock, 2, self._connected_cb)  # EVENT_WRITE
        return None

    def _failed(self, why: str) -> None:
        self.stats["connect_failed"] += 1
        if self.stats["connect_failed"] in (1, 10) or self.stats["connect_failed"] % 100 == 0:
            self.log_event(
                "connect_failed",
                f"{self.address}: {why} (attempt {self.stats['connect_attempts']}, next in {self._backoff:.2f} s)",
            )
        self._next_attempt_ns = time.monotonic_ns() + int(self._backoff * 1e9)
        self._backoff = min(2.0 * self._backoff, self.backoff_max_s)

    def _connected_cb(self, mask: int) -> None:
        sock, self._pending = self._pending, None
        self._sel.unregister(sock)
        err = sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
        if err:
            sock.close()
            self._failed(errno.errorcode.get(err, str(err)))
            return
        self._backoff = self.backoff_initial_s
        self._add(sock, self.address)

    def _on_disconnect(self, conn) -> None:
        self._next_attempt_ns = time.monotonic_ns() + int(self._backoff * 1e9)
        self._backoff = min(2.0 * self._backoff, self.backoff_max_s)

    def wait_connected(self, timeout_s: float = 2.0) -> bool:
        """Pump (or, with a thread, wait) until connected or ``timeout_s`` passed."""
        deadline = time.monotonic() + timeout_s
        while not self.connected and time.monotonic() < deadline:
            if self._thread is None:
                self.pump(min(0.01, max(0.0, deadline - time.monotonic())))
            else:
                time.sleep(0.001)
        return self.connected

    def _close_extra(self) -> None:
        if self._pending is not None:
            try:
                self._sel.unregister(self._pending)
            except (KeyError, ValueError):
                pass
            self._pending.close()
