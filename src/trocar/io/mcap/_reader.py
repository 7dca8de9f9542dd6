"""Read trocar's MCAP logs back (the ``mcap`` package), also files cut by a killed writer.

:func:`read_mcap` walks the file's records in order with ``mcap``'s stream reader, so it needs neither the
summary nor the footer: a file cut mid-write yields every message of its complete chunks, and says where it
stopped (``McapContents.complete`` is False, ``error`` the reader's reason).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trocar.io.mcap._writer import require_mcap_extra


@dataclass(frozen=True)
class McapMessage:
    topic: str
    schema_name: str
    encoding: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes


@dataclass
class McapContents:
    """Everything :func:`read_mcap` found, in file order."""

    header_library: str = ""
    messages: list[McapMessage] = field(default_factory=list)
    schemas: dict[str, tuple[str, bytes]] = field(default_factory=dict)  # schema name -> (encoding, data)
    channels: dict[str, str] = field(default_factory=dict)  # topic -> schema name
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    chunks: int = 0
    compression: set = field(default_factory=set)
    complete: bool = False  # the footer was read: the writer finished the file
    error: str | None = None  # why reading stopped early (a cut file)

    def by_topic(self) -> dict[str, list[McapMessage]]:
        out: dict[str, list[McapMessage]] = {}
        for m in self.messages:
            out.setdefault(m.topic, []).append(m)
        return out


def read_mcap(path, *, with_data: bool = True) -> McapContents:
    """Every record of ``path`` up to its end or, for a cut file, up to its last complete chunk."""
    require_mcap_extra("mcap", "reading MCAP logs")
    from mcap import records as R
    from mcap.stream_reader import StreamReader, breakup_chunk

    out = McapContents()
    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    with open(Path(path), "rb") as fh:
        reader = StreamReader(fh, skip_magic=False, emit_chunks=True, validate_crcs=True)
        try:
            for rec in reader.records:
                recs = [rec]
                if isinstance(rec, R.Chunk):
                    out.chunks += 1
                    out.compression.add(rec.compression)
                    recs = breakup_chunk(rec, validate_crc=True)
                for r in recs:
                    if isinstance(r, R.Header):
                        out.header_library = r.library
                    elif isinstance(r, R.Schema):
                        schemas[r.id] = r
                        out.schemas[r.name] = (r.encoding, bytes(r.data))
                    elif isinstance(r, R.Channel):
                        channels[r.id] = r
                        sch = schemas.get(r.schema_id)
                        out.channels[r.topic] = sch.name if sch is not None else ""
                    elif isinstance(r, R.Message):
                        ch = channels[r.channel_id]
                        sch = schemas.get(ch.schema_id)
                        out.messages.append(
                            McapMessage(
                                ch.topic,
                                sch.name if sch else "",
                                ch.message_encoding,
                                r.log_time,
                                r.publish_time,
                                r.sequence,
                                bytes(r.data) if with_data else b"",
                            )
                        )
                    elif isinstance(r, R.Metadata):
                        out.metadata[r.name] = dict(r.metadata)
                    elif isinstance(r, R.Footer):
                        out.complete = True
        except Exception as exc:  # noqa: BLE001 - a cut file: keep what was complete, say why it stopped
            out.error = f"{type(exc).__name__}: {exc}".strip()
    if not out.complete and out.error is None:
        out.error = "no footer (the writer did not finish the file)"
    return out


_DECODERS: dict = {}


def decode(message: McapMessage, contents: McapContents) -> Any:
    """A message's value: a dict for JSON channels, a protobuf message for foxglove schemas."""
    if message.encoding == "json":
        return json.loads(message.data)
    if message.encoding != "protobuf":
        raise ValueError(f"Expected a json or protobuf message, got encoding {message.encoding!r} on {message.topic!r}")
    dec = _DECODERS.get(message.schema_name)
    if dec is None:
        require_mcap_extra("mcap_protobuf", "decoding foxglove messages")
        from mcap.records import Schema
        from mcap_protobuf.decoder import DecoderFactory

        enc, data = contents.schemas[message.schema_name]
        dec = DecoderFactory().decoder_for("protobuf", Schema(id=1, name=message.schema_name, encoding=enc, data=data))
        _DECODERS[message.schema_name] = dec
    return dec(message.data)


def mcap_file_status(path) -> dict:
    """``{"complete", "messages", "chunks", "bytes", "error"}`` of one file (cut or not)."""
    p = Path(path)
    if not p.exists():
        return {"complete": False, "messages": 0, "chunks": 0, "bytes": 0, "error": "missing"}
    c = read_mcap(p, with_data=False)
    return {
        "complete": c.complete,
        "messages": len(c.messages),
        "chunks": c.chunks,
        "bytes": p.stat().st_size,
        "error": None if c.complete else c.error,
    }
