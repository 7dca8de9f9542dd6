"""A run's per-trial outputs beside its records: the per-tick traces and their MCAP logs.

``traces/<trial_id>.parquet`` holds a trial's trace with its metadata (index, study, params, columns, the run's
metadata); ``mcap/<trial_id>.mcap`` the same as an MCAP log, tracked in the manifest's ``mcap`` entries
(``"writing"`` -> ``"complete"`` per file). On a resume, finished trials keep their files; an MCAP file a
killed run left missing or cut is written again from its stored trace.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from trocar.runner._grid import Trial
from trocar.runner._rundir import RunDirectory, to_jsonable
from trocar.runner._study import Study


def old_manifest(out: Path) -> dict:
    """The manifest a previous run left in ``out`` (empty if none or unreadable)."""
    try:
        return json.loads((out / "manifest.json").read_text())
    except (OSError, ValueError):
        return {}


def carry_over_outputs(run: RunDirectory, old: dict, finished: set) -> None:
    """Keep the traces and MCAP entries of finished trials from the previous run's manifest (a resume)."""
    for rel in old.get("files") or []:
        stem = Path(rel).name.split(".")[0]  # "traces/0-1.parquet", "traces/0-1.frames.npz", "mcap/0-1.mcap"
        if rel.startswith(("traces/", "mcap/")) and stem in finished and (run.path / rel).exists():
            run.register_file(rel)
    # finished trials' files, and the files a killed run left "writing" (so that their rewrite says so)
    entries = {tid: e for tid, e in (old.get("mcap") or {}).items() if tid in finished or e.get("status") == "writing"}
    if entries:
        run.manifest["mcap"] = entries
    run.save_manifest()


def _run_metadata(manifest: dict) -> dict:
    from trocar.runner._mcap import run_metadata  # pure: no optional import

    return run_metadata(manifest)


def _write_mcap(run: RunDirectory, trace, meta: dict, compression: str) -> dict:
    from trocar.runner._mcap import write_trial_mcap

    return write_trial_mcap(run.path, run.manifest, trace, meta, save=run.save_manifest, compression=compression)


class TraceWriter:
    """Writes a trial's trace to ``traces/`` and, for the trials in ``mcap_idx``, its MCAP log to ``mcap/``.

    Parameters
    ----------
    run : RunDirectory
    st : Study
        Names the trace's columns (``Study.trace_columns``).
    mcap_idx : set of int
        Trial indices (the study's trial order) that get an MCAP file.
    compression : {"zstd", "lz4", "none"}
    """

    def __init__(self, run: RunDirectory, st: Study, mcap_idx: set, compression: str):
        self.run, self.st, self.mcap_idx, self.compression = run, st, mcap_idx, compression

    def __call__(self, trial: Trial, trace) -> None:
        run, st = self.run, self.st
        meta = {
            "index": trial.index,
            "study": st.name,
            "params": to_jsonable(trial.params),
            "columns": dict(st.trace_columns),
            "run": _run_metadata(run.manifest),
        }
        run.write_trace(trial.trial_id, trace, meta)
        if trial.index in self.mcap_idx:
            _write_mcap(run, trace, {"trial_id": trial.trial_id, **meta}, self.compression)


def refresh_mcap(run: RunDirectory, trials: list, compression: str, log: Callable[[str], None]) -> None:
    """For finished trials: keep a complete MCAP file, write a missing or cut one from the stored trace."""
    from trocar.io.mcap import mcap_file_status
    from trocar.runner._rundir import read_trace

    for t in trials:
        rel = f"mcap/{t.trial_id}.mcap"
        said = (run.manifest.get("mcap") or {}).get(t.trial_id, {}).get("status")
        st = mcap_file_status(run.path / rel)
        if st["complete"] and said == "complete":
            run.register_file(rel)
            continue
        trace_path = run.path / "traces" / f"{t.trial_id}.parquet"
        if not trace_path.exists():
            log(f"{rel}: no stored trace to write it from")
            continue
        trace, meta = read_trace(trace_path)
        if said == "writing" or (st["error"] not in (None, "missing")):
            log(f"{rel}: cut by a previous run ({st['messages']} messages readable); written again")
            run.manifest.setdefault("mcap", {}).setdefault(t.trial_id, {})["status"] = "writing"
        _write_mcap(run, trace, meta, compression)
