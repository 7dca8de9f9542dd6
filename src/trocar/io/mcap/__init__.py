"""MCAP logs of trocar's loops for Foxglove, Lichtblick and any MCAP reader (``pip install 'trocar[mcap]'``).

- :func:`write_trace_mcap`: a per-tick trace (:class:`trocar.runner.Trace`, what the studies return and
  ``traces/<trial_id>.parquet`` stores) -> one ``.mcap`` file with foxglove schemas; deterministic.
- :class:`McapSink`: the same, tick by tick, attached to a running loop (``trocar live``), images on a
  writer thread.
- :class:`LiveView`: the same channels served live over the Foxglove WebSocket protocol (foxglove-sdk's server,
  read-only), fed from the loop without waiting (a bounded queue, a background thread), optionally written to an
  MCAP file as well (``trocar live --foxglove``, ``trocar bench-sim --foxglove``).
- :func:`read_mcap`, :func:`decode`, :func:`mcap_file_status`: read back (cut files too).
- :func:`layout_path`: the Foxglove layout shipped with trocar (3-D scene, images, plots of depth and state).

Channels (stable; ``docs/viewing.md``): :mod:`trocar.io.mcap._channels`. foxglove-sdk and mcap are imported
where they are used, never at import of this package.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from trocar.io.mcap._channels import (
    EVENT_COLUMNS,
    EVENTS_TOPIC,
    FRAMES,
    PORT_TOPIC,
    SCENE_TOPICS,
    SCHEMAS,
    STATE_TOPIC,
)
from trocar.io.mcap._counts import expected_counts
from trocar.io.mcap._live_view import LiveView, parse_view_address
from trocar.io.mcap._reader import (
    McapContents,
    McapMessage,
    decode,
    mcap_file_status,
    read_mcap,
)
from trocar.io.mcap._writer import (
    COMPRESSIONS,
    DEFAULT_CHUNK_SIZE,
    McapSink,
    require_mcap_extra,
    write_trace_mcap,
)

__all__ = [
    "COMPRESSIONS",
    "DEFAULT_CHUNK_SIZE",
    "EVENTS_TOPIC",
    "EVENT_COLUMNS",
    "FRAMES",
    "LAYOUT_NAME",
    "LiveView",
    "PORT_TOPIC",
    "SCENE_TOPICS",
    "SCHEMAS",
    "STATE_TOPIC",
    "McapContents",
    "McapMessage",
    "McapSink",
    "decode",
    "expected_counts",
    "layout_path",
    "mcap_file_status",
    "parse_view_address",
    "read_mcap",
    "require_mcap_extra",
    "write_trace_mcap",
]

LAYOUT_NAME = "trocar-foxglove-layout.json"


def layout_path() -> Path:
    """The Foxglove / Lichtblick layout file shipped in the package (import it once: Layouts -> Import)."""
    return Path(str(files("trocar.io.mcap") / LAYOUT_NAME))
