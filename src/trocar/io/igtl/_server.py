"""An OpenIGTLink server: many clients, 127.0.0.1 unless told otherwise, an optional peer allow-list.

OpenIGTLink has no authentication, so the default bind is the loopback interface; listening on a
network interface is an explicit ``host=`` and can be limited to known peers (``allow=``). A refused
peer is closed at once and counted (``stats["refused_peer"]``).
"""

from __future__ import annotations

import ipaddress
import socket
from collections.abc import Callable, Iterable

from trocar.errors import ValidationError
from trocar.io.igtl._endpoint import Connection, Endpoint


class IgtlServer(Endpoint):
    """Listen on ``host:port`` (port 0: any free port, read back from :attr:`port`) and serve every client.

    Parameters
    ----------
    host : str
        Interface address (default ``"127.0.0.1"``).
    port : int
        TCP port (OpenIGTLink's default is 18944).
    allow : iterable of str, optional
        Peer addresses or networks (``"10.0.0.5"``, ``"10.0.0.0/24"``) allowed to connect; default any.
    on_connect, on_disconnect : callable(Connection), optional
    listen : bool
        Listen at once (default). ``False``: the port is bound (so it is reserved and :attr:`port` is known)
        but a client's connection is refused until :meth:`listen`, e.g. until a server's own warm-up is done,
        so that no client connects to a server that cannot serve it yet.
    **kwargs
        Those of :class:`~trocar.io.igtl._endpoint.Endpoint`: among them the read budget per client per round
        (``read_budget_bytes``, ``read_budget_frames``), ``max_consecutive_bad``, ``inbox_bytes`` and
        ``receive=False`` for a server that only sends (``trocar igtl replay``).

    Notes
    -----
    The socket is bound in the constructor (and listens there unless ``listen=False``); nothing runs until
    :meth:`pump` or :meth:`start`. One client cannot stall the others: each is read at most one budget per
    round, dropped after a run of bad messages (it may reconnect), and its rejections are logged at most
    once a second per kind and address (``docs/openigtlink.md``, "Bad input").
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 18944,
        *,
        allow: Iterable[str] | None = None,
        on_connect: Callable | None = None,
        on_disconnect: Callable | None = None,
        listen: bool = True,
        **kwargs,
    ):
        if not isinstance(port, int) or not 0 <= port <= 65535:
            raise ValidationError(f"Expected port in [0, 65535], got {port!r}")
        try:
            self.allow = None if allow is None else [ipaddress.ip_network(a, strict=False) for a in allow]
        except ValueError as exc:
            raise ValidationError(
                f"Expected allow to list IP addresses or networks, got {list(allow)!r}: {exc}"
            ) from None
        super().__init__(**kwargs)
        self.on_connect_cb, self.on_disconnect_cb = on_connect, on_disconnect
        self.listening = False  # before the bind: a failed bind's clean-up reads it
        self._listener = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listener.bind((host, port))
        except OSError as exc:
            self._listener.close()
            super().close()
            raise ValidationError(
                f"Expected --serve {host}:{port} to be free to listen on, got: {exc.strerror or exc}"
            ) from None
        self._listener.setblocking(False)
        self.host = host
        self.port = self._listener.getsockname()[1]
        if listen:
            self.listen()

    def listen(self) -> None:
        """Start accepting connections (idempotent): before it, a client's connection is refused."""
        if self.listening:
            return
        self._listener.listen(16)
        self._sel.register(self._listener, 1, self._accept)
        self.listening = True

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    def _allowed(self, ip: str) -> bool:
        if self.allow is None:
            return True
        addr = ipaddress.ip_address(ip.split("%", 1)[0])
        return any(addr in net for net in self.allow)

    def _accept(self, mask: int) -> None:
        while True:
            try:
                sock, addr = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self.log_event("accept_failed", str(exc))
                return
            peer = f"{addr[0]}:{addr[1]}"
            if not self._allowed(addr[0]):
                sock.close()
                self.stats["refused_peer"] += 1
                self.log_event("refused_peer", f"{peer} is not in the allow-list")
                continue
            self._add(sock, peer)

    def _on_connect(self, conn: Connection) -> None:
        if self.on_connect_cb is not None:
            self.on_connect_cb(conn)

    def _on_disconnect(self, conn: Connection) -> None:
        if self.on_disconnect_cb is not None:
            self.on_disconnect_cb(conn)

    def _close_extra(self) -> None:
        try:
            if self.listening:
                self._sel.unregister(self._listener)
        except (KeyError, ValueError):
            pass
        self._listener.close()
