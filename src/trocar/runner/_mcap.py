"""MCAP files of a run directory: written beside the traces, rebuilt from them, checked for cuts.

``DIR/mcap/<trial_id>.mcap`` is written from ``DIR/traces/<trial_id>.parquet`` (the trace and, in its
metadata, the run's and the trial's description: the file alone rebuilds the MCAP, byte for byte with the
same foxglove-sdk). Before a file is written the manifest records it as ``"writing"``, after it as
``"complete"`` with its message count and size: a run killed mid-file leaves the manifest saying
``"writing"`` and a file readable up to its last complete chunk (:func:`mcap_entries` reports it as
``"cut"``); resuming or ``trocar export`` writes it again.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from trocar.io.mcap._channels import SCHEMAS
from trocar.io.mcap._reader import mcap_file_status
from trocar.io.mcap._writer import DEFAULT_CHUNK_SIZE, write_trace_mcap

MCAP_DIR = "mcap"
_RUN_KEYS = ("command", "seed", "started_at", "versions", "platform")


def run_metadata(manifest: Mapping[str, Any]) -> dict:
    """The part of a run manifest that is fixed when the run starts (what each MCAP carries as metadata)."""
    run = {k: manifest.get(k) for k in _RUN_KEYS}
    run["config"] = {
        k: v for k, v in (manifest.get("config") or {}).items() if k != "cluster"
    }  # cluster: known only at the end
    return run


def trace_metadata(trace_meta: Mapping[str, Any]) -> dict[str, dict[str, str]]:
    """MCAP metadata records from a stored trace's metadata (``run``, trial id, study, parameters, columns)."""

    def strs(d):
        return {str(k): (v if isinstance(v, str) else json.dumps(v, sort_keys=True)) for k, v in d.items()}

    out = {}
    if trace_meta.get("run"):
        out["trocar.run"] = strs(trace_meta["run"])
    trial = {k: trace_meta.get(k) for k in ("trial_id", "index", "study", "params") if k in trace_meta}
    out["trocar.trial"] = strs(trial)
    if trace_meta.get("columns"):
        out["trocar.columns"] = strs(trace_meta["columns"])
    out["trocar.channels"] = dict(SCHEMAS)
    return out


def write_trial_mcap(
    run_path: Path,
    manifest: dict,
    trace,
    trace_meta: Mapping[str, Any],
    *,
    save: Callable[[], Any],
    compression: str = "zstd",
    chunk_size: int = DEFAULT_CHUNK_SIZE,
) -> dict:
    """Write ``mcap/<trial_id>.mcap`` of a run from a trace: manifest entry ``"writing"`` (saved), the file, then
    ``"complete"`` (saved). Returns the entry."""
    trial_id = str(trace_meta["trial_id"])
    rel = f"{MCAP_DIR}/{trial_id}.mcap"
    entries = manifest.setdefault("mcap", {})
    prev = entries.get(trial_id, {})
    entry = {"file": rel, "status": "writing", "compression": compression}
    if prev.get("status") == "writing":  # the previous writer was killed mid-file
        entry["rewritten_after_cut"] = True
    entries[trial_id] = entry
    save()
    scene_meta = {"trocar.scene": {"scene": trace.scene}}
    counts = write_trace_mcap(
        Path(run_path) / rel,
        trace,
        metadata={**trace_metadata(trace_meta), **scene_meta},
        compression=compression,
        chunk_size=chunk_size,
    )
    entry.update(
        status="complete",
        messages=int(sum(counts.values())),
        bytes=(Path(run_path) / rel).stat().st_size,
        topics=counts,
    )
    files = manifest.setdefault("files", [])
    if rel not in files:
        files.append(rel)
    save()
    return entry


def mcap_entries(run_path) -> dict[str, dict]:
    """Each MCAP file of a run directory with its state: ``"complete"``, ``"cut"`` (the manifest says
    ``"writing"`` or the file has no footer; ``readable_messages`` are those of its complete chunks) or
    ``"missing"``."""
    from trocar.runner._rundir import read_json

    run_path = Path(run_path)
    manifest = read_json(run_path / "manifest.json") if (run_path / "manifest.json").exists() else {}
    recorded = dict(manifest.get("mcap") or {})
    out = {}
    names = {p.stem for p in (run_path / MCAP_DIR).glob("*.mcap")} | set(recorded)
    for tid in sorted(names):
        st = mcap_file_status(run_path / MCAP_DIR / f"{tid}.mcap")
        said = recorded.get(tid, {}).get("status")
        state = (
            "missing" if st["error"] == "missing" else ("complete" if st["complete"] and said != "writing" else "cut")
        )
        out[tid] = {
            "state": state,
            "manifest_status": said,
            "readable_messages": st["messages"],
            "chunks": st["chunks"],
            "bytes": st["bytes"],
            "error": st["error"],
        }
    return out


def export_run_mcap(
    run_path,
    *,
    select: Callable[[list[int]], Iterable[int]] | None = None,
    wait: bool = False,
    compression: str = "zstd",
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    log: Callable[[str], None] = lambda s: None,
) -> list[dict]:
    """Rebuild ``mcap/*.mcap`` of a run directory from its stored traces alone (holding the directory's lock).

    ``select(indices)`` picks among the traces' trial indices (grid order); default all. Returns one entry per
    file written (``trial_id``, ``messages``, ``bytes``, ``was``: the state before, from :func:`mcap_entries`).
    """
    from trocar.errors import ValidationError
    from trocar.runner._rundir import RunDirectoryLock, read_json, read_trace, write_json

    run_path = Path(run_path)
    if not (run_path / "manifest.json").exists():
        raise ValidationError(f"Expected a run directory with manifest.json, got {str(run_path)!r}")
    paths = sorted((run_path / "traces").glob("*.parquet"))
    if not paths:
        raise ValidationError(
            f"Expected stored traces in {str(run_path / 'traces')!r} (run with --traces or --mcap), got none"
        )
    with RunDirectoryLock(run_path, wait=wait, command="trocar export"):
        before = mcap_entries(run_path)
        manifest = read_json(run_path / "manifest.json")
        loaded = []
        for p in paths:
            trace, meta = read_trace(p)
            loaded.append((int(meta.get("index", len(loaded))), trace, meta))
        loaded.sort(key=lambda x: x[0])
        wanted = set(select([i for i, _, _ in loaded])) if select is not None else {i for i, _, _ in loaded}
        done = []
        for index, trace, meta in loaded:
            if index not in wanted:
                continue
            entry = write_trial_mcap(
                run_path,
                manifest,
                trace,
                meta,
                save=lambda: write_json(run_path / "manifest.json", manifest),
                compression=compression,
                chunk_size=chunk_size,
            )
            was = before.get(str(meta["trial_id"]), {}).get("state", "missing")
            done.append(
                {"trial_id": meta["trial_id"], "messages": entry["messages"], "bytes": entry["bytes"], "was": was}
            )
            log(f"mcap/{meta['trial_id']}.mcap: {entry['messages']} messages, {entry['bytes']} bytes (was {was})")
        return done
