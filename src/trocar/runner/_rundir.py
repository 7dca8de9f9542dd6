"""Run directories: what every computing CLI verb leaves behind.

::

    DIR/
      manifest.json    command, config, seed, versions of trocar and its dependencies,
                       platform, start and end time, wall time, status, files written
      summary.json     the headline metrics, machine-readable
      <table>.parquet  tables (one row per sample or per trial)
      traces/*.parquet per-tick traces of the trials asked for (:func:`write_trace`; one row per tick)
      mcap/*.mcap      the same traces as MCAP logs for Foxglove / Lichtblick (:mod:`trocar.io.mcap`)
      figures/*.png    figures
      .lock            the OS lock of the process writing the directory (its pid, command, start time)

Every verb that writes a run directory holds an exclusive ``fcntl.flock`` on ``DIR/.lock`` while it
writes: a second process on the same directory is refused with one line naming the holder (or waits for it
with ``wait=True``, the CLI's ``--wait``). The kernel releases the lock when the holder exits or is killed,
so a crashed run never leaves the directory locked. The next process that takes the lock of a directory whose
manifest still says ``running`` knows its holder died (a live holder would still hold the lock): it marks the
run ``crashed`` (``manifest["crashed"]``: when it was detected, the holder's lock line) and converts each streamed
table ``<name>.arrows`` (:class:`~trocar.runner.TableStream`) to ``<name>.parquet``, deleting nothing.
:func:`recover_run_directory` does the same for a reader, without taking a directory a live holder has.
"""

from __future__ import annotations

import errno
import fcntl
import json
import math
import os
import platform
import sys
import time
from collections.abc import Mapping
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from trocar.errors import RunDirectoryError, ValidationError

TRACE_METADATA_KEY = b"trocar.trace"

_DEPENDENCIES = (
    "trocar",
    "numpy",
    "scipy",
    "numba",
    "pyarrow",
    "matplotlib",
    "pydantic",
    "typer",
    "rich",
    "opencv-python-headless",
    "scikit-image",
    "dynamixel-sdk",
    "pyserial",
    "dask",
    "distributed",
    "statsmodels",
)


def dependency_versions() -> dict[str, str | None]:
    """Installed versions of trocar, Python and each dependency (``None`` when not installed)."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in _DEPENDENCIES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def to_jsonable(value: Any) -> Any:
    """Convert numpy scalars/arrays, paths and non-finite floats (-> ``None``) for strict JSON."""
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        x = float(value)
        return x if math.isfinite(x) else None
    if isinstance(value, Path):
        return str(value)
    return value


def write_json(path: Path, data: Any) -> None:
    """Write strict JSON atomically (temp file + rename)."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(to_jsonable(data), indent=2, sort_keys=False, allow_nan=False) + "\n")
    os.replace(tmp, path)


def read_json(path: Path) -> Any:
    return json.loads(Path(path).read_text())


#: The bookkeeping columns of ``records.parquet`` (beside the study's own).
META_COLUMNS = ("trial_id", "status", "error", "traceback", "attempts", "duration_s")


def rows_from_table(table) -> list[dict]:
    """Successful rows (``status == "ok"``) of a records table, without the bookkeeping columns."""
    rows = []
    for r in table.to_pylist():
        if r.get("status") != "ok":
            continue
        rows.append({k: v for k, v in r.items() if k not in META_COLUMNS or k == "trial_id"})
    return rows


def load_rows(out: Path) -> tuple[list[dict], list[dict]]:
    """``(ok_rows, failed_rows)`` from ``out/records.parquet``."""
    import pyarrow.parquet as pq

    path = Path(out) / "records.parquet"
    if not path.exists():
        raise ValidationError(f"Expected a run directory with records.parquet, got {str(out)!r} (no records.parquet)")
    table = pq.read_table(path)
    failed = [r for r in table.to_pylist() if r.get("status") != "ok"]
    return rows_from_table(table), failed


def write_trace(path, trace, meta: Mapping[str, Any] | None = None) -> Path:
    """Write a :class:`~trocar.runner.Trace` as Parquet, atomically (temp file + rename).

    Columns keep their dtypes (float64 bit for bit, bool, int64, str); the scene and ``meta`` (trial id,
    parameters, the study's column descriptions) travel in the schema metadata under ``trocar.trace``, so the
    file alone rebuilds the trial's MCAP (``trocar export``). The trace's camera ``frames``, if any, go to
    ``<stem>.frames.npz`` beside it (compressed NumPy arrays, written first, also atomically).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    arrays = {}
    for name, values in trace.columns.items():
        arrays[name] = pa.array(values.tolist()) if values.dtype.kind == "U" else pa.array(values)
    table = pa.table(arrays)
    info = {"scene": trace.scene, **dict(meta or {})}
    table = table.replace_schema_metadata({TRACE_METADATA_KEY: json.dumps(to_jsonable(info), allow_nan=False).encode()})
    path.parent.mkdir(parents=True, exist_ok=True)
    frames_path = _frames_path(path)
    if getattr(trace, "frames", None) is not None:
        tmp = frames_path.with_name(frames_path.name + f".tmp-{os.getpid()}")
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **trace.frames)
        os.replace(tmp, frames_path)
    else:
        frames_path.unlink(missing_ok=True)
    tmp = path.with_name(path.name + f".tmp-{os.getpid()}")
    pq.write_table(table, tmp)
    os.replace(tmp, path)
    return path


def _frames_path(path: Path) -> Path:
    return path.with_name(path.stem + ".frames.npz")


def read_trace(path):
    """``(Trace, meta)`` from a file written by :func:`write_trace` (``meta`` without the scene)."""
    import pyarrow.parquet as pq

    from trocar.runner._study import Trace

    table = pq.read_table(Path(path))
    raw = (table.schema.metadata or {}).get(TRACE_METADATA_KEY)
    if raw is None:
        raise RunDirectoryError(
            f"Expected a trace written by trocar (schema metadata {TRACE_METADATA_KEY.decode()}), got {str(path)!r}"
        )
    info = json.loads(raw)
    cols = {}
    for name in table.column_names:
        col = table.column(name)
        if str(col.type) in ("string", "large_string"):
            cols[name] = np.asarray(col.to_pylist(), dtype=str)
        else:
            cols[name] = col.to_numpy()
    scene = info.pop("scene", {})
    frames = None
    fp = _frames_path(Path(path))
    if fp.exists():
        with np.load(fp, allow_pickle=False) as z:
            frames = {k: z[k] for k in z.files}
    return Trace(cols, scene, frames), info


def _now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _cpu_model() -> str | None:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def _blas_info() -> list[dict[str, Any]]:
    """The BLAS/LAPACK and OpenMP libraries numpy and scipy run on, with the kernel in use (threadpoolctl)."""
    try:
        from threadpoolctl import threadpool_info
    except ImportError:  # pragma: no cover - a core dependency
        return []
    import importlib

    for module in ("numpy", "scipy.linalg"):  # load the libraries threadpoolctl inspects (a side effect only)
        importlib.import_module(module)

    keys = ("user_api", "internal_api", "version", "architecture", "threading_layer", "num_threads", "prefix")
    return [{k: lib.get(k) for k in keys} for lib in threadpool_info()]


def platform_info() -> dict[str, Any]:
    """The machine a run ran on: OS, CPU model, core count, the BLAS library and kernel, and the
    ``OPENBLAS_CORETYPE`` override if the environment sets one (what decides how numpy's linear algebra rounds)."""
    return {
        "system": platform.system(),
        "machine": platform.machine(),
        "python": sys.version.split()[0],
        "cpus": os.cpu_count(),
        "cpu_model": _cpu_model(),
        "blas": _blas_info(),
        "openblas_coretype": os.environ.get("OPENBLAS_CORETYPE"),
    }


def prepare_run_directory(path) -> Path:
    """Create the run directory ``path`` (and its parents) or raise :class:`~trocar.errors.RunDirectoryError`
    with one line naming the path and the problem (an existing file, a read-only or virtual file system, no
    permission)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise RunDirectoryError(f"Expected --out to be a directory, got the existing file {str(path)!r}")
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".write-test-{os.getpid()}"  # per process: two runs may probe one directory at once
        probe.write_bytes(b"")
        probe.unlink(missing_ok=True)
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise RunDirectoryError(f"Cannot use --out {str(path)!r} as a run directory: {reason}") from None
    return path


def _lock_line(fd: int) -> str:
    try:
        return os.pread(fd, 512, 0).decode("utf-8", "replace").strip()
    except OSError:
        return ""


def _mark_crashed(path: Path, holder: str, *, write: bool = True) -> dict[str, Any] | None:
    """With the lock of ``path`` held: its manifest (``None``: no readable one), marked ``crashed`` (and
    rewritten, with each streamed table converted, when ``write``) if it still said ``running``."""
    manifest = _read_manifest(path)
    if manifest is None or manifest.get("status") != "running":
        return manifest
    from trocar.runner._table_stream import STREAM_SUFFIX, convert_table_stream

    streams = {}
    files = manifest.setdefault("files", [])
    for stream in sorted(path.glob(f"*{STREAM_SUFFIX}")) if write else ():
        try:
            out, got = convert_table_stream(stream)
            streams[stream.name] = {"rows": len(got), "batches": got.batches, "complete": got.complete}
            streams[stream.name]["parquet"] = out.name if out is not None else None
            for name in (stream.name, out.name if out is not None else None):
                if name is not None and name not in files:
                    files.append(name)
        except Exception as exc:  # a damaged stream must not block the directory: say so, keep the file
            streams[stream.name] = {"error": f"{type(exc).__name__}: {exc}"}
    manifest["status"] = "crashed"
    manifest["crashed"] = {"detected_at": _now_iso(), "holder": holder or None, "streams": streams}
    if write:
        write_json(path / "manifest.json", manifest)
    return manifest


def recover_run_directory(path) -> str | None:
    """The status of the run in directory ``path`` (``None``: no run there), for a verb that only reads it.

    A manifest that says ``running`` while the directory's lock is free is a run whose holder died: it is
    marked ``crashed`` and its streamed tables converted (as :class:`RunDirectoryLock` does), under the lock,
    which is released again. A live holder's directory is not touched (``"running"``); a read-only directory
    is reported ``"crashed"`` without being rewritten. Nothing is created where there is no run.
    """
    path = Path(path)
    if not (path / "manifest.json").is_file():
        return None
    lock_path = path / RunDirectoryLock.FILE
    try:
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        writable = True
    except OSError:
        try:
            fd, writable = os.open(lock_path, os.O_RDONLY | os.O_CLOEXEC), False
        except OSError:
            fd, writable = None, False
    try:
        if fd is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    manifest = _read_manifest(path)
                    return None if manifest is None else manifest.get("status")
                raise
        manifest = _mark_crashed(path, _lock_line(fd) if fd is not None else "", write=writable)
        if writable and fd is not None:
            os.ftruncate(fd, 0)  # the dead holder's line: its death is now recorded in the manifest
        return None if manifest is None else manifest.get("status")
    finally:
        if fd is not None:
            os.close(fd)  # releases the lock


def _read_manifest(path: Path) -> dict[str, Any] | None:
    try:
        m = read_json(path / "manifest.json")
    except (OSError, ValueError):
        return None
    return m if isinstance(m, dict) else None


class RunDirectoryLock:
    """An exclusive OS lock (``fcntl.flock``) on a run directory, held until :meth:`release` or process exit.

    Parameters
    ----------
    path : path-like
        The run directory (created if missing).
    wait : bool
        Block until the holder releases the lock instead of refusing.
    command : str, optional
        Written into the lock file with the pid and the start time, for the refusal message.

    Raises
    ------
    RunDirectoryError
        The directory cannot be created, or another process holds the lock (``wait=False``); the message
        names the path and the holder's pid.
    """

    FILE = ".lock"

    def __init__(self, path, *, wait: bool = False, command: str | None = None):
        self.path = prepare_run_directory(path)
        lock_path = self.path / self.FILE
        try:
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise RunDirectoryError(f"Cannot lock run directory {str(self.path)!r}: {exc.strerror}") from None
        self._acquire(fd, wait)
        holder = _lock_line(fd)  # not empty: the previous holder died without releasing
        info = f"pid {os.getpid()} ({command or 'trocar'}, since {_now_iso()})"
        os.ftruncate(fd, 0)
        os.pwrite(fd, info.encode("utf-8", "replace"), 0)
        self._fd: int | None = fd
        #: The status of the run found in the directory when the lock was taken (``None``: no run there),
        #: ``"crashed"`` when its holder had died (then just marked so); its manifest is :attr:`previous`.
        self.previous: dict[str, Any] | None = _mark_crashed(self.path, holder)
        self.found_status: str | None = None if self.previous is None else self.previous.get("status")

    def _acquire(self, fd: int, wait: bool) -> None:
        """Take the lock on ``fd`` or close it and raise. A refusal with an empty lock file is a holder that has
        just taken the lock (its line not written yet) or just released it: retried for up to 0.2 s."""
        for _ in range(20):
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
                return
            except OSError as exc:
                if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    os.close(fd)
                    raise RunDirectoryError(f"Cannot lock run directory {str(self.path)!r}: {exc.strerror}") from None
            try:
                holder = os.pread(fd, 512, 0).decode("utf-8", "replace").strip()
            except OSError:
                holder = ""
            if holder:
                break
            time.sleep(0.01)
        os.close(fd)
        who = f" by {holder}" if holder else " by another process"
        raise RunDirectoryError(
            f"Run directory {str(self.path)!r} is in use{who}; wait for it with --wait or choose another --out"
        )

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        """Release the lock (idempotent); the lock file stays, empty."""
        if self._fd is None:
            return
        try:
            os.ftruncate(self._fd, 0)
            fcntl.flock(self._fd, fcntl.LOCK_UN)
        finally:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> RunDirectoryLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def __del__(self) -> None:  # the kernel would release it at exit anyway
        try:
            self.release()
        except Exception:
            pass


class RunDirectory:
    """Writer of one run directory.

    Parameters
    ----------
    path : path-like
        Created if missing; an existing directory is reused (files are overwritten).
    command : str
        The command line that produced the run.
    config : mapping
        The effective configuration (JSON-serialisable).
    seed : int
        The seed every random draw of the run derives from.
    lock : RunDirectoryLock, optional
        A lock already taken on ``path`` (to read the directory before writing it); by default the
        constructor takes one.
    wait : bool
        Wait for another process's lock instead of refusing (when ``lock`` is not given).

    Notes
    -----
    The manifest is written at construction (status ``"running"``) and again by
    :meth:`finish`, so an interrupted run still says what it was. The directory stays locked
    (:class:`RunDirectoryLock`) until :meth:`finish` or :meth:`close`.
    """

    def __init__(
        self,
        path,
        *,
        command: str,
        config: Mapping[str, Any],
        seed: int,
        lock: RunDirectoryLock | None = None,
        wait: bool = False,
    ):
        self.lock = lock if lock is not None else RunDirectoryLock(path, wait=wait, command=command)
        self.path = self.lock.path
        try:
            (self.path / "figures").mkdir(exist_ok=True)
        except OSError as exc:
            self.lock.release()
            raise RunDirectoryError(f"Cannot use --out {str(self.path)!r} as a run directory: {exc.strerror}") from None
        self._t0 = time.perf_counter()
        self.manifest: dict[str, Any] = {
            "command": command,
            "config": dict(config),
            "seed": int(seed),
            "versions": dependency_versions(),
            "platform": platform_info(),
            "started_at": _now_iso(),
            "finished_at": None,
            "wall_time_s": None,
            "status": "running",
            "files": [],
        }
        prev = getattr(self.lock, "previous", None)
        if prev is not None:  # what this directory held before: its status (and crash record) stays on file
            keys = ("command", "started_at", "finished_at", "status", "crashed")
            self.manifest["previous_run"] = {k: prev[k] for k in keys if k in prev}
        write_json(self.path / "manifest.json", self.manifest)

    def _register(self, path: Path) -> Path:
        rel = str(path.relative_to(self.path))
        if rel not in self.manifest["files"]:
            self.manifest["files"].append(rel)
        return path

    def write_summary(self, summary: Mapping[str, Any]) -> Path:
        """Write ``summary.json`` (the headline metrics)."""
        path = self.path / "summary.json"
        write_json(path, summary)
        return self._register(path)

    def write_table(self, name: str, columns) -> Path:
        """Write a Parquet table ``<name>.parquet`` from a ``pyarrow.Table``, a dict of columns or a list of row
        dicts."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        if isinstance(columns, pa.Table):
            table = columns
        elif isinstance(columns, Mapping):
            table = pa.table({k: np.asarray(v) for k, v in columns.items()})
        else:
            table = pa.Table.from_pylist(list(columns))
        path = self.path / f"{name}.parquet"
        tmp = path.with_name(path.name + f".tmp-{os.getpid()}")  # atomic: a kill never leaves half a table
        pq.write_table(table, tmp)
        os.replace(tmp, path)
        return self._register(path)

    def write_figure(self, name: str, figure, *, dpi: int = 110) -> Path:
        """Save a matplotlib figure as ``figures/<name>.png`` and close it."""
        import matplotlib.pyplot as plt

        path = self.path / "figures" / f"{name}.png"
        figure.savefig(path, dpi=dpi, bbox_inches="tight")
        plt.close(figure)
        return self._register(path)

    def register_file(self, relative: str) -> Path:
        """Record a file written into the directory by other code."""
        return self._register(self.path / relative)

    def write_trace(self, trial_id: str, trace, meta: Mapping[str, Any] | None = None) -> Path:
        """Write ``traces/<trial_id>.parquet`` (:func:`write_trace`) and record it."""
        path = write_trace(
            self.path / "traces" / f"{trial_id}.parquet", trace, {"trial_id": trial_id, **dict(meta or {})}
        )
        if getattr(trace, "frames", None) is not None:
            self._register(_frames_path(path))
        return self._register(path)

    def save_manifest(self) -> Path:
        """Write the manifest as it is now (status unchanged), e.g. before a file that a kill could cut."""
        path = self.path / "manifest.json"
        write_json(path, self.manifest)
        return path

    def finish(self, status: str = "ok", *, release: bool = True, **extra: Any) -> Path:
        """Write the final manifest with end time and wall time, and release the lock (unless ``release=False``:
        more is to be written)."""
        self.manifest.update(extra)
        self.manifest["finished_at"] = _now_iso()
        self.manifest["wall_time_s"] = time.perf_counter() - self._t0
        self.manifest["status"] = status
        path = self.path / "manifest.json"
        write_json(path, self.manifest)
        if release:
            self.lock.release()
        return path

    def close(self) -> None:
        """Release the lock without writing (idempotent)."""
        self.lock.release()
