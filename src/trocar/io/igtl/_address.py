"""Addresses, the same in every command: ``igtl://HOST:PORT`` connects, ``[HOST:]PORT`` listens
(host 127.0.0.1 unless given)."""

from __future__ import annotations

from trocar.errors import ValidationError

DEFAULT_PORT = 18944


def _port(text: str, what: str, value: str, low: int) -> int:
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not low <= port <= 65535:
        raise ValidationError(f"Expected {what} with a port in [{low}, 65535], got {value!r}")
    return port


def _split(rest: str) -> tuple[str, str]:
    if rest.startswith("["):  # [IPv6]:port
        host, _, tail = rest[1:].partition("]")
        return host, tail[1:] if tail.startswith(":") else ""
    host, _, port = rest.rpartition(":")
    return host, port


def parse_connect(address: str, what: str = "an address igtl://HOST:PORT") -> tuple[str, int]:
    """``igtl://HOST:PORT`` (port default 18944 when omitted) -> ``(host, port)``."""
    text = str(address).strip()
    if not text.startswith("igtl://"):
        raise ValidationError(f"Expected {what}, got {address!r}")
    rest = text[len("igtl://") :].rstrip("/")
    if not rest:
        raise ValidationError(f"Expected {what}, got {address!r}")
    if ":" not in rest or (rest.startswith("[") and "]:" not in rest):
        return rest.strip("[]"), DEFAULT_PORT
    host, port = _split(rest)
    if not host:
        raise ValidationError(f"Expected {what} with a host, got {address!r}")
    return host, _port(port, what, address, 1)


def parse_serve(address: str | int, what: str = "--serve [HOST:]PORT") -> tuple[str, int]:
    """``[HOST:]PORT`` -> ``(host, port)``; host 127.0.0.1 unless given; port 0 picks a free one."""
    text = str(address).strip()
    if ":" not in text:
        return "127.0.0.1", _port(text, what, text, 0)
    host, port = _split(text)
    return host or "127.0.0.1", _port(port, what, text, 0)
