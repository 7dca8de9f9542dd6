"""A per-tick table streamed to disk as it grows, so a killed process loses at most about a second of it.

::

    DIR/<name>.arrows    while the run runs: an Arrow IPC stream (the ``.arrows`` format), one record batch
                         at most ``interval_s`` apart (0.5 s by default), written by a background thread
    DIR/<name>.parquet   the final form, written by :meth:`TableStream.close` (the ``.arrows`` file is then removed)

Columns: the names given, in order; a 3-vector column ``p`` (rows hold arrays of shape (3,)) is split into
``p_x``, ``p_y``, ``p_z`` float64 columns (as :meth:`trocar.runner.Trace.from_arrays` does), floats are float64,
ints int64, bools bool, anything else a string (an enum's ``value``). Each column's kind is taken from the
first row. The stream's schema metadata (``trocar.table_stream``) holds the table's name and the given column
names with their kinds.

A SIGKILL cuts the file inside (or before) a batch: :func:`read_table_stream` returns every complete batch and
says the stream was cut; the run directory's next opener converts it to ``<name>.parquet``
(:class:`~trocar.runner.RunDirectory` marks such a run ``crashed``). Bytes are handed to the OS with one
``write(2)`` per batch, which is what survives the death of the process (not a power cut: no ``fsync``).
"""

from __future__ import annotations

import atexit
import json
import os
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trocar.errors import RunDirectoryError, ValidationError

STREAM_SUFFIX = ".arrows"
STREAM_METADATA_KEY = b"trocar.table_stream"
_AXES = ("x", "y", "z")
_END_OF_STREAM = b"\xff\xff\xff\xff\x00\x00\x00\x00"


def _kind(value: Any) -> str:
    """The column kind of one value: ``b`` bool, ``i`` int, ``f`` float, ``v`` 3-vector, ``s`` string."""
    if isinstance(value, (bool, np.bool_)):
        return "b"
    if isinstance(value, (int, np.integer)):
        return "i"
    if isinstance(value, (float, np.floating)):
        return "f"
    if isinstance(value, (np.ndarray, list, tuple)) and np.shape(value) == (3,):
        return "v"
    return "s"


def _schema(names: Sequence[str], kinds: Sequence[str], table: str):
    import pyarrow as pa

    types = {"b": pa.bool_(), "i": pa.int64(), "f": pa.float64(), "s": pa.string()}
    fields = []
    for name, kind in zip(names, kinds):
        if kind == "v":
            fields += [pa.field(f"{name}_{a}", pa.float64()) for a in _AXES]
        else:
            fields.append(pa.field(name, types[kind]))
    meta = {"table": table, "columns": [[n, k] for n, k in zip(names, kinds)], "version": 1}
    return pa.schema(fields, metadata={STREAM_METADATA_KEY: json.dumps(meta).encode()})


def _vectors(values: tuple) -> np.ndarray:
    try:
        return np.array(values, dtype=float).reshape(len(values), 3)
    except (TypeError, ValueError):  # a None or a wrong shape among them: NaN for that row
        out = np.full((len(values), 3), np.nan)
        for i, v in enumerate(values):
            if v is not None and np.shape(v) == (3,):
                out[i] = np.asarray(v, dtype=float)
        return out


def _batch(rows: list, kinds: Sequence[str], schema):
    """One record batch of ``rows`` (tuples in column order)."""
    import pyarrow as pa

    arrays = []
    for col, kind in zip(zip(*rows), kinds):
        if kind == "v":
            v = _vectors(col)
            arrays += [pa.array(np.ascontiguousarray(v[:, i])) for i in range(3)]
        elif kind == "s":
            arrays.append(pa.array([None if x is None else str(getattr(x, "value", x)) for x in col], pa.string()))
        elif kind == "f":
            arrays.append(pa.array(col, pa.float64(), from_pandas=False))
        else:
            arrays.append(pa.array(col, pa.bool_() if kind == "b" else pa.int64()))
    return pa.RecordBatch.from_arrays(arrays, schema=schema)


def _write_parquet(path: Path, table) -> None:
    """Write ``table`` (a ``pyarrow.Table``, or a dict of 1-D columns) as Parquet, atomically."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not isinstance(table, pa.Table):
        table = pa.table({k: np.asarray(v) for k, v in table.items()})
    tmp = path.with_name(path.name + f".tmp-{os.getpid()}")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


class TableStream:
    """A table written to disk while it grows: :meth:`append` a row per tick, :meth:`close` at the end.

    Parameters
    ----------
    target : RunDirectory or path-like
        The run directory (the files are registered in its manifest) or a directory path.
    name : str
        The table's name: the stream is ``<name>.arrows``, the final table ``<name>.parquet``.
    columns : sequence of str
        The column names, in the order of a row's values.
    interval_s : float
        Longest time between two batches reaching the file, in (0, 1] s.
    keep_rows : bool
        Keep every row in :attr:`rows` (the caller builds its final table from them); ``False`` drops each
        row once written (bounded memory; :meth:`close` then builds the Parquet table from the stream file).

    Notes
    -----
    :meth:`append` only appends to a list (about 0.1 us; ``benchmarks/bench_table_stream.py``); a background
    thread turns the new rows into one record batch every ``interval_s`` and writes it with one ``write(2)``.
    A failed write (disk full) stops the streaming, never the caller's loop: the rows are still kept,
    :attr:`error` says why, and :meth:`close` raises it after writing the final table.
    """

    def __init__(self, target, name: str, columns: Sequence[str], *, interval_s: float = 0.5, keep_rows: bool = True):
        if not (isinstance(name, str) and name and "/" not in name and not name.startswith(".")):
            raise ValidationError(f"Expected name to be a plain file name, got {name!r}")
        columns = tuple(str(c) for c in columns)
        if not columns or len(set(columns)) != len(columns):
            raise ValidationError(f"Expected columns to be distinct names, at least one, got {columns!r}")
        if not 0 < interval_s <= 1.0:
            raise ValidationError(f"Expected interval_s in (0, 1] s, got {interval_s!r}")
        import pyarrow as pa  # here, not in the thread's first batch (a first import holds the GIL for ~0.3 s)

        _batch([(0.0, 0, True, "", np.zeros(3))], "fibsv", _schema("fibsv", "fibsv", name)).serialize()  # warm up
        pa.ipc.open_stream  # noqa: B018  (loads pyarrow.ipc)
        self._run = target if hasattr(target, "register_file") else None
        self.directory = Path(target.path if self._run is not None else target)
        self.name = name
        self.columns = columns
        self.interval_s = float(interval_s)
        self.path = self.directory / f"{name}{STREAM_SUFFIX}"
        self.parquet_path = self.directory / f"{name}.parquet"
        self.rows: list[tuple] = []
        self.keep_rows = keep_rows
        self.error: str | None = None
        self.batches = 0
        self.rows_written = 0
        self._written = 0  # index in self.rows of the first row not yet written (keep_rows=True)
        self._kinds: tuple[str, ...] | None = None
        self._schema = None
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise RunDirectoryError(f"Cannot write the table stream {str(self.path)!r}: {exc.strerror}") from None
        if self._run is not None:
            self._run.register_file(self.path.name)
            self._run.save_manifest()
        self._stop = threading.Event()
        self._lock = threading.Lock()  # one writer at a time: the thread, or close()
        self._thread = threading.Thread(target=self._run_writer, name=f"trocar-{name}-stream", daemon=True)
        self._thread.start()
        atexit.register(self.flush)  # an exception that ends the interpreter still writes the last rows

    def append(self, row: tuple) -> None:
        """Add one row (a tuple in the order of :attr:`columns`); it reaches the file within ``interval_s``."""
        self.rows.append(row)

    def __len__(self) -> int:
        return self._written + len(self.rows) if not self.keep_rows else len(self.rows)

    def _run_writer(self) -> None:
        while not self._stop.wait(self.interval_s):
            self.flush()

    def flush(self) -> int:
        """Write the rows appended since the last batch as one batch now (the thread does it every ``interval_s``);
        returns the number of rows written."""
        with self._lock:
            if self.error is not None or self._fd is None:
                return 0
            n = len(self.rows)
            start = self._written if self.keep_rows else 0
            if n <= start:
                return 0
            rows = self.rows[start:n]
            try:
                self._write(rows)
            except Exception as exc:  # disk full, a value that does not fit its column: stop streaming, keep the rows
                self.error = f"{type(exc).__name__}: {exc}"
                return 0
            if self.keep_rows:
                self._written = n
            else:
                del self.rows[:n]
                self._written += n
            return len(rows)

    def _write(self, rows: list) -> None:
        if self._kinds is None:
            self._kinds = tuple(_kind(v) for v in rows[0])
            if len(self._kinds) != len(self.columns):
                raise ValidationError(f"Expected rows of {len(self.columns)} values, got {len(rows[0])}")
            self._schema = _schema(self.columns, self._kinds, self.name)
        data = _batch(rows, self._kinds, self._schema).serialize()
        if not self.batches:  # the schema message goes out with the first batch, in the same write
            data = self._schema.serialize().to_pybytes() + data.to_pybytes()
        self._os_write(data)
        self.batches += 1
        self.rows_written += len(rows)

    def _os_write(self, data) -> None:
        """Hand ``data`` to the OS (one ``write(2)`` unless the kernel takes less)."""
        view = memoryview(data)
        while view:
            view = view[os.write(self._fd, view) :]

    def close(self, table: Any = None) -> Path:
        """Stop the stream and write ``<name>.parquet``; returns its path.

        Parameters
        ----------
        table : pyarrow.Table or mapping of str -> 1-D array, optional
            The final table (e.g. the caller's trace columns, with derived columns); by default the streamed
            rows themselves. Once it is written the ``.arrows`` stream is removed.
        """
        if self._fd is None:
            return self.parquet_path
        self._stop.set()
        self._thread.join()
        atexit.unregister(self.flush)
        self.flush()
        with self._lock:
            if self.batches and self.error is None:
                try:
                    self._os_write(_END_OF_STREAM)
                except OSError as exc:
                    self.error = f"{type(exc).__name__}: {exc}"
            os.close(self._fd)
            self._fd = None
        if table is None:
            table = self._final_table()
        _write_parquet(self.parquet_path, table)
        if self.error is None:
            self.path.unlink(missing_ok=True)
        if self._run is not None:
            self._run.register_file(self.parquet_path.name)
            if self.error is None and self.path.name in self._run.manifest["files"]:
                self._run.manifest["files"].remove(self.path.name)
        if self.error is not None:
            raise RunDirectoryError(f"The table stream {str(self.path)!r} stopped: {self.error} (kept)")
        return self.parquet_path

    def _final_table(self):
        """The streamed rows as one table (no schema metadata, as a trace's table): from memory when kept (and
        convertible), else from the file."""
        import pyarrow as pa

        if self.keep_rows and self.rows and self._kinds is not None:
            try:
                return pa.Table.from_batches([_batch(self.rows, self._kinds, self._schema)]).replace_schema_metadata()
            except Exception:  # the value that stopped the stream: what the file holds
                pass
        if self.batches:
            return read_table_stream(self.path).table.replace_schema_metadata()
        return pa.table({name: pa.array([], pa.float64()) for name in self.columns})

    def __enter__(self) -> TableStream:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass(frozen=True)
class StreamedTable:
    """What :func:`read_table_stream` read: the table, whether the stream ended with its end-of-stream marker,
    how many batches it held, and why reading stopped when it was cut (``""`` when complete)."""

    table: Any
    complete: bool
    batches: int
    cut_reason: str = ""

    def __len__(self) -> int:
        return self.table.num_rows

    def rows(self) -> list[tuple]:
        """The rows as :meth:`TableStream.append` got them: tuples in the stream's column order, 3-vectors as
        arrays of shape (3,) (so a caller's row-based table builder runs on a cut stream as on a live one)."""
        meta = stream_metadata(self.table.schema)
        if not meta or not self.table.num_rows:
            return []
        cols = []
        for name, kind in meta["columns"]:
            if kind == "v":
                xyz = [self.table.column(f"{name}_{a}").to_numpy(zero_copy_only=False) for a in _AXES]
                cols.append(list(np.column_stack(xyz)))
            else:
                cols.append(self.table.column(name).to_pylist())
        return list(zip(*cols))


def read_table_stream(path) -> StreamedTable:
    """The rows of a ``.arrows`` stream, also one cut by a kill (the partial last batch is ignored).

    A file cut before its schema (0 bytes: the writer died before its first batch) gives an empty table.
    """
    import pyarrow as pa

    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise RunDirectoryError(f"Cannot read the table stream {str(path)!r}: {exc.strerror}") from None
    if not data:
        return StreamedTable(pa.table({}), False, 0, "empty (0 bytes): killed before its first batch")
    try:
        reader = pa.ipc.open_stream(pa.py_buffer(data))
    except pa.ArrowInvalid as exc:
        return StreamedTable(pa.table({}), False, 0, f"no schema: {exc}")
    batches, complete, reason = [], False, ""
    while True:
        try:
            batches.append(reader.read_next_batch())
        except StopIteration:
            complete = True
            break
        except (pa.ArrowInvalid, OSError) as exc:
            reason = str(exc)
            break
    if complete and not data.endswith(_END_OF_STREAM):
        complete, reason = False, "cut between two batches"
    table = pa.Table.from_batches(batches, schema=reader.schema)
    return StreamedTable(table, complete, len(batches), reason)


def convert_table_stream(path) -> tuple[Path | None, StreamedTable]:
    """Write ``<name>.parquet`` beside the stream ``path`` from what it holds, unless a Parquet table newer than the
    stream is already there (the run's own final form); the stream is kept. Returns the Parquet path written
    (``None``: nothing written) and what was read."""
    path = Path(path)
    out = path.with_suffix(".parquet")
    got = read_table_stream(path)
    if out.exists() and out.stat().st_mtime_ns >= path.stat().st_mtime_ns:
        return None, got
    if not got.table.num_columns:
        return None, got
    _write_parquet(out, got.table)
    return out, got


def stream_metadata(schema) -> Mapping[str, Any]:
    """The ``trocar.table_stream`` metadata of a stream's schema (``{}`` when absent)."""
    raw = (schema.metadata or {}).get(STREAM_METADATA_KEY)
    return json.loads(raw) if raw else {}
