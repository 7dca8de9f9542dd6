"""An independent client of the Foxglove WebSocket protocol (not foxglove-sdk's), for the live-view tests.

Written from the protocol's specification (foxglove/ws-protocol, ``docs/spec.md``): the client connects with the
subprotocol ``foxglove.websocket.v1`` or its successor ``foxglove.sdk.v1`` (the same messages; foxglove-sdk 0.30's
server accepts only the latter and answers HTTP 400 to the former alone); the server sends the JSON ``serverInfo``
(``name``, ``capabilities``, ...) and ``advertise`` (``channels``: ``id``, ``topic``, ``encoding``,
``schemaName``, ``schema``, ``schemaEncoding``); the client sends ``subscribe`` (``subscriptions``: ``id``,
``channelId``); the server then sends binary ``messageData`` frames: opcode 0x01, the subscription id (u32,
little-endian), the log time (u64 ns, little-endian), the payload. A protobuf channel's ``schema`` is a base64
``FileDescriptorSet``: the payload is decoded with ``google.protobuf``'s descriptor pool and message factory; a
JSON channel's payload is JSON.
"""

from __future__ import annotations

import base64
import json
import struct
import time
from typing import Any

from websockets.exceptions import ConnectionClosed

SUBPROTOCOLS = ("foxglove.websocket.v1", "foxglove.sdk.v1")
OP_MESSAGE_DATA = 0x01


def _message_class(schema_name: str, schema_b64: str):
    """The protobuf message class of ``schema_name`` from a base64 FileDescriptorSet."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    for _ in range(len(pending) + 1):  # dependencies first, whatever order the set lists them in
        rest = []
        for f in pending:
            try:
                pool.Add(f)
            except (TypeError, KeyError):
                rest.append(f)
        if not rest:
            break
        pending = rest
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


class FoxgloveClient:
    """One connection to a Foxglove WebSocket server (``websockets``' synchronous client), loopback only."""

    def __init__(self, host: str, port: int, *, timeout_s: float = 10.0):
        from websockets.sync.client import connect

        self._connection = connect(
            f"ws://{host}:{port}",
            subprotocols=list(SUBPROTOCOLS),
            open_timeout=timeout_s,
            max_size=None,
            compression=None,
        )
        self.ws = self._connection.__enter__()
        self.subprotocol = self.ws.subprotocol
        self.server_info: dict | None = None
        self.channels: dict[int, dict] = {}  # channel id -> its advertisement
        self._by_sub: dict[int, int] = {}  # subscription id -> channel id
        self._decoders: dict[int, Any] = {}
        self.messages: dict[str, list[tuple[int, Any]]] = {}  # topic -> [(log time ns, decoded)]
        self.other_ops: list[str] = []
        self.closed_by_server = False

    def close(self) -> None:
        self._connection.__exit__(None, None, None)

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def topics(self) -> dict[str, dict]:
        return {c["topic"]: c for c in self.channels.values()}

    def _handle(self, frame) -> None:
        if isinstance(frame, str):
            msg = json.loads(frame)
            op = msg.get("op")
            if op == "serverInfo":
                self.server_info = msg
            elif op == "advertise":
                for c in msg["channels"]:
                    self.channels[int(c["id"])] = c
            elif op == "unadvertise":
                for cid in msg["channelIds"]:
                    self.channels.pop(int(cid), None)
            else:
                self.other_ops.append(str(op))
            return
        if not frame or frame[0] != OP_MESSAGE_DATA:
            return
        sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
        cid = self._by_sub.get(sub_id)
        if cid is None:
            return
        topic = self.channels[cid]["topic"]
        self.messages.setdefault(topic, []).append((log_time, self._decode(cid, bytes(frame[13:]))))

    def _decode(self, cid: int, payload: bytes):
        c = self.channels[cid]
        if c["encoding"] == "json":
            return json.loads(payload)
        if c["encoding"] != "protobuf":
            return payload
        if cid not in self._decoders:
            self._decoders[cid] = _message_class(c["schemaName"], c["schema"])
        return self._decoders[cid].FromString(payload)

    def pump(self, until, timeout_s: float) -> bool:
        """Read frames until ``until(self)`` is true or ``timeout_s`` passes; whether it came true."""
        deadline = time.monotonic() + timeout_s
        while not until(self):
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            try:
                self._handle(self.ws.recv(timeout=min(left, 0.5)))
            except TimeoutError:
                continue
            except ConnectionClosed:  # the server went away (its process ended)
                self.closed_by_server = True
                return bool(until(self))
        return True

    def subscribe(self, topics, timeout_s: float = 10.0) -> list[str]:
        """Subscribe to the advertised ``topics`` (waits up to ``timeout_s`` for their advertisements); the
        topics subscribed to."""
        want = set(topics)
        self.pump(lambda c: c.server_info is not None and want <= set(c.topics), timeout_s)
        subs = []
        for cid, c in self.channels.items():
            if c["topic"] in want and cid not in self._by_sub.values():
                sid = len(self._by_sub) + 1
                self._by_sub[sid] = cid
                subs.append({"id": sid, "channelId": cid})
        if subs:
            self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        return sorted(self.channels[s["channelId"]]["topic"] for s in subs)

    def collect(self, counts: dict[str, int], timeout_s: float = 10.0) -> bool:
        """Read until each topic of ``counts`` has at least that many messages (or ``timeout_s``)."""
        return self.pump(lambda c: all(len(c.messages.get(t, ())) >= n for t, n in counts.items()), timeout_s)
