"""Running a study into a run directory, with resume.

::

    DIR/
      manifest.json     command, study, seed, quick, options, executor, versions, times
      trials.jsonl      journal: a header line, then one line per finished trial (flushed
                        as each arrives, so an interrupted run loses nothing finished)
      records.parquet   one row per trial: grid values, record fields, trial_id, status,
                        error, traceback, attempts, duration_s
      summary.json      the study's headline metrics plus {"trials": {"total", "failed"}}
      traces/<id>.parquet  per-tick traces of the trials asked for (--traces, --mcap; one row per tick)
      mcap/<id>.mcap    the same as MCAP logs (--mcap; manifest "mcap": "writing" -> "complete" per file)
      figures/*.png     the report's figures
      report.html       self-contained report (see :mod:`trocar.runner._report`)

Rerunning with the same ``--out`` and the same study, seed, ``--quick`` and options resumes:
trials already in the journal with status ``ok`` are not run again; failed ones are. Traces and MCAP files
of finished trials are kept; a finished trial newly asked for a trace is run again for it (its record in
the journal stays), an MCAP file missing or cut (a killed run) is written again from its stored trace.
"""

from __future__ import annotations

import json
import os
import shlex
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from trocar._optional import available, missing_extra, require
from trocar.errors import ValidationError
from trocar.runner._execute import run_in_pool, run_in_process, run_on_dask
from trocar.runner._grid import Trial, expand_grid
from trocar.runner._registry import get_study, study_reference
from trocar.runner._report import write_report
from trocar.runner._rundir import RunDirectory, RunDirectoryLock, rows_from_table, to_jsonable
from trocar.runner._study import Study

__all__ = ["StudyRun", "run_study", "EXECUTORS", "parse_trial_selection"]

EXECUTORS = ("inprocess", "pool", "dask")
JOURNAL = "trials.jsonl"


@dataclass(frozen=True)
class StudyRun:
    """What :func:`run_study` produced."""

    out: Path
    summary: dict
    rows: list[dict]
    total: int
    failed: int
    resumed: int
    report: Path
    tables: list = None  # the report's ReportTable list
    first_error: str | None = None  # the error of the first failed trial, in trial order


def _journal_header(ref: str, seed: int, quick: bool, options: Mapping[str, Any], n: int) -> dict:
    return {
        "kind": "header",
        "study": ref,
        "seed": int(seed),
        "quick": bool(quick),
        "options": to_jsonable(dict(options)),
        "trials": n,
    }


def _write_journal(path: Path, header: dict, entries: list[dict]) -> None:
    """Write the journal afresh (atomically): the header line, then one line per entry."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    with tmp.open("w") as fh:
        fh.write(json.dumps(header) + "\n")
        for e in entries:
            fh.write(json.dumps(to_jsonable(e)) + "\n")
    os.replace(tmp, path)


def require_study_extras(st: Study) -> None:
    """Raise :class:`~trocar.errors.MissingExtraError` (one line naming the extra) if an optional module the
    study's trials need is not installed."""
    for module in st.requires:
        if not available(module):
            raise missing_extra(module, f"the {st.name} study")


def _read_journal(path: Path, header: dict) -> dict[str, dict]:
    """Finished trials of a previous run with the same header (``trial_id -> entry``)."""
    if not path.exists():
        return {}
    done: dict[str, dict] = {}
    with path.open() as fh:
        lines = fh.read().splitlines()
    if not lines:
        return {}
    old = json.loads(lines[0])
    keys = ("study", "seed", "quick", "options", "trials")
    if any(old.get(k) != header[k] for k in keys):
        diff = ", ".join(f"{k}: {old.get(k)!r} on disk vs {header[k]!r} now" for k in keys if old.get(k) != header[k])
        raise ValidationError(
            f"Expected --out to hold a run of the same study and arguments to resume it, got a different one ({diff}); use another --out"
        )
    for line in lines[1:]:
        try:
            entry = json.loads(line)
        except json.JSONDecodeError:  # a line cut short by an interruption
            continue
        if entry.get("kind") == "trial":
            done[entry["trial_id"]] = entry
    return done


def _row(trial: Trial, axes: list[str], entry: dict) -> dict:
    """One records row: the study's scalar options (what the trial ran with), its axis values,
    its record, then the bookkeeping columns."""
    row = {k: v for k, v in trial.params.items() if k not in axes and isinstance(v, (bool, int, float, str))}
    row.update({a: trial.params[a] for a in axes})
    row.update(entry.get("record") or {})
    row.update(
        trial_id=trial.trial_id,
        status=entry["status"],
        error=entry.get("error"),
        traceback=entry.get("traceback"),
        attempts=entry.get("attempts", 1),
        duration_s=entry.get("duration_s"),
    )
    return row


def _table_from_rows(rows: list[dict]):
    """A pyarrow table from row dicts, columns unified (missing -> null; int+float -> float; mixed -> str)."""
    import pyarrow as pa

    columns: list[str] = []
    for r in rows:
        for k in r:
            if k not in columns:
                columns.append(k)
    arrays = {}
    for c in columns:
        values = [r.get(c) for r in rows]
        try:
            arrays[c] = pa.array(values)
        except (pa.ArrowInvalid, pa.ArrowTypeError):
            arrays[c] = pa.array([None if v is None else str(v) for v in values])
    return pa.table(arrays)


def parse_trial_selection(spec: str, n: int, option: str = "--mcap-trials") -> list[int]:
    """Trial indices (the study's trial order, from 0) of ``all``, ``first``, ``none`` or a list like ``0,3-5``."""
    text = str(spec).strip().lower()
    allowed = f"all, first, none or a list of indices in 0..{n - 1} like 0,3-5"
    if text == "all":
        return list(range(n))
    if text == "first":
        return [0] if n else []
    if text == "none":
        return []
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        lo, sep, hi = part.partition("-")
        try:
            a = int(lo)
            b = int(hi) if sep else a
        except ValueError:
            raise ValidationError(f"Expected {option} {allowed}, got {spec!r}") from None
        if not (0 <= a <= b < n):
            raise ValidationError(
                f"Expected {option} {allowed}, got {spec!r} ({part!r} is outside 0..{n - 1} or reversed)"
            )
        out.extend(i for i in range(a, b + 1) if i not in out)
    return sorted(out)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def check_study_options(st: Study, opts: dict, given: set) -> None:
    """Refuse bad option values before any trial runs: a given option whose default is a number must be a
    number, then the study's own ``check_options``. Raises ``ValidationError`` naming the option."""
    for key in sorted(given):
        default = st.options.get(key)
        if _is_number(default) and not _is_number(opts[key]):
            raise ValidationError(
                f"Expected option {key} of study {st.name!r} to be a number (default {default!r}), got {opts[key]!r}"
            )
    if st.check_options is not None:
        try:
            st.check_options(dict(opts))
        except ValueError as exc:  # ValidationError is a ValueError
            raise ValidationError(f"Bad option of study {st.name!r}: {exc}") from None


def run_study(
    study: str,
    out,
    *,
    quick: bool = False,
    seed: int = 0,
    options: Mapping[str, Any] | None = None,
    executor: str = "pool",
    workers: int | None = None,
    scheduler: str | None = None,
    retries: int = 1,
    progress: bool = False,
    command: str | None = None,
    log: Callable[[str], None] = lambda s: None,
    wait: bool = False,
    traces: str | None = None,
    mcap: bool = False,
    mcap_trials: str | None = None,
    mcap_compression: str = "zstd",
) -> StudyRun:
    """Run (or resume) a study into the run directory ``out`` and build its report.

    Parameters
    ----------
    study : str
        CLI name (``"flexion"``) or ``"module:attribute"`` reference of a :class:`Study`.
    out : path-like
        Run directory; an existing one from the same study and arguments is resumed.
    quick : bool
        Use the study's small grid.
    seed : int
        Study seed; each trial's generator is ``SeedSequence(seed, spawn_key=coords)`` (with the
        study's ``paired_axes`` set to 0 in ``coords``).
    options : mapping, optional
        Overrides of the study's declared options (unknown keys are an error).
    executor : {"inprocess", "pool", "dask"}
    workers : int, optional
        Pool size or LocalCluster workers (default: one per core).
    scheduler : str, optional
        Address of a running Dask scheduler (``executor="dask"``); ``None`` starts a LocalCluster.
    retries : int
        How many times a failed trial is retried before it is recorded as failed.
    progress : bool
        Show a progress bar (trials done / total, ETA).
    wait : bool
        If another process holds the run directory's lock, wait for it instead of refusing.
    traces : str, optional
        Trials whose per-tick trace is written to ``traces/<trial_id>.parquet``: ``"all"``, ``"first"``,
        ``"none"`` or indices in the study's trial order like ``"0,3-5"`` (:func:`parse_trial_selection`).
    mcap : bool
        Also write ``mcap/<trial_id>.mcap`` (:mod:`trocar.io.mcap`) for the trials of ``mcap_trials``
        (default all); their traces are written too.
    mcap_compression : {"zstd", "lz4", "none"}

    Raises
    ------
    RunDirectoryError
        ``out`` cannot be used as a run directory, or another process is writing it.
    MissingExtraError
        The study needs an optional dependency that is not installed (``Study.requires``).
    """
    if executor not in EXECUTORS:
        raise ValidationError(f"Expected executor in {EXECUTORS}, got {executor!r}")
    if scheduler is not None and executor != "dask":
        raise ValidationError(f"Expected executor 'dask' with a scheduler address, got executor {executor!r}")
    if retries < 0:
        raise ValidationError(f"Expected retries >= 0, got {retries}")
    ref = study_reference(study)
    st = get_study(ref)
    opts = dict(st.options)
    for key, value in (options or {}).items():
        if key not in st.options:
            allowed = ", ".join(st.options) or "none"
            raise ValidationError(f"Expected an option of study {st.name!r} ({allowed}), got {key!r}")
        opts[key] = value
    check_study_options(st, opts, set(options or {}))
    grid = st.grid(quick, **opts)
    trials = expand_grid(grid, opts, st.paired_axes)
    axes = list(grid.keys())
    workers = int(workers or os.cpu_count() or 1)

    require_study_extras(st)
    if executor == "dask":
        require("distributed", "Dask executors")
    if mcap_trials is not None and not mcap:
        raise ValidationError(f"Expected --mcap with --mcap-trials {mcap_trials!r}, got --mcap-trials alone")
    trace_idx = set(parse_trial_selection(traces, len(trials), "--traces")) if traces is not None else set()
    mcap_idx = set(parse_trial_selection(mcap_trials or "all", len(trials), "--mcap-trials")) if mcap else set()
    trace_idx |= mcap_idx
    if trace_idx and not st.trace_columns:
        raise ValidationError(
            f"Expected a study with per-tick traces for --traces/--mcap, got {st.name!r}, which declares none"
        )
    if mcap:
        from trocar.io.mcap import COMPRESSIONS, require_mcap_extra

        if mcap_compression not in COMPRESSIONS:
            raise ValidationError(f"Expected --mcap-compression in {COMPRESSIONS}, got {mcap_compression!r}")
        require_mcap_extra("foxglove", "--mcap")
        require_mcap_extra("mcap", "--mcap")
    command = command or shlex.join(["trocar", *sys.argv[1:]])
    # the lock comes first: no other process reads or writes the journal until this run is finished
    lock = RunDirectoryLock(out, wait=wait, command=command)
    try:
        out = lock.path
        header = _journal_header(ref, seed, quick, opts, len(trials))
        journal_path = out / JOURNAL
        previous = _read_journal(journal_path, header)
        finished = {tid: e for tid, e in previous.items() if e["status"] == "ok"}
        # a finished trial newly asked for its trace runs again for it (the journal keeps its record)
        retrace = {
            t.trial_id
            for t in trials
            if t.trial_id in finished
            and t.index in trace_idx
            and not (out / "traces" / f"{t.trial_id}.parquet").exists()
        }
        todo = [t for t in trials if t.trial_id not in finished or t.trial_id in retrace]
        old_manifest = _old_manifest(out)
        config = {
            "study": st.name,
            "reference": ref,
            "quick": quick,
            "options": opts,
            "executor": executor,
            "workers": workers,
            "scheduler": scheduler,
            "retries": retries,
            "grid": {a: list(v) for a, v in grid.items()},
        }
        run = RunDirectory(out, command=command, config=config, seed=seed, lock=lock)
        _carry_over_outputs(run, old_manifest, {t.trial_id for t in trials if t.trial_id in finished})
        # one entry per trial: the journal is rewritten with the header and the finished trials only (failed
        # trials of the previous run are run again and appended once)
        _write_journal(journal_path, header, [finished[t.trial_id] for t in trials if t.trial_id in finished])
    except BaseException:
        lock.release()
        raise
    if finished:
        log(f"resuming {out}: {len(finished)} of {len(trials)} trials already done")

    entries: dict[str, dict] = dict(finished)
    journal = journal_path.open("a")
    bar = _Progress(progress, f"{st.name}", len(trials) + len(retrace), len(finished))

    by_id = {t.trial_id: t for t in trials}

    def store_trace(trial: Trial, trace) -> None:
        meta = {
            "index": trial.index,
            "study": st.name,
            "params": to_jsonable(trial.params),
            "columns": dict(st.trace_columns),
            "run": _run_metadata(run.manifest),
        }
        run.write_trace(trial.trial_id, trace, meta)
        if trial.index in mcap_idx:
            _write_mcap(run, trace, {"trial_id": trial.trial_id, **meta}, mcap_compression)

    def on_result(trial: Trial, result: dict) -> None:
        trace = result.pop("trace", None)
        if trial.trial_id in retrace:  # run again only for its trace: the journal already has its record
            if not result["ok"]:
                log(f"{trial.trial_id}: re-run for its trace failed: {result.get('error')}")
            elif trace is not None:
                store_trace(trial, trace)
            bar.advance(ok=True)
            return
        entry = {
            "kind": "trial",
            "trial_id": trial.trial_id,
            "status": "ok" if result["ok"] else "failed",
            "record": result.get("record"),
            "error": result.get("error"),
            "traceback": result.get("traceback"),
            "attempts": result.get("attempts", 1),
            "duration_s": result.get("duration_s"),
        }
        journal.write(json.dumps(to_jsonable(entry)) + "\n")
        journal.flush()
        entries[trial.trial_id] = entry
        # after the journal: a run killed while writing the trace or the MCAP resumes without re-running the trial
        if trace is not None and result["ok"]:
            store_trace(trial, trace)
        bar.advance(ok=result["ok"])

    t0 = time.perf_counter()
    cluster_info = None
    status = "interrupted"
    trace_for = (lambda t: t.index in trace_idx) if trace_idx else (lambda t: False)  # noqa: E731
    try:
        # MCAP files of finished trials that are missing or were cut: written again from their stored traces
        if mcap_idx:
            _refresh_mcap(
                run,
                [by_id[tid] for tid in finished if by_id[tid].index in mcap_idx and tid not in retrace],
                mcap_compression,
                log,
            )
        with bar:
            if executor == "inprocess":
                run_in_process(
                    todo,
                    ref,
                    seed,
                    timeout_s=st.trial_timeout_s,
                    retries=retries,
                    on_result=on_result,
                    trace_for=trace_for,
                )
            elif executor == "pool":
                run_in_pool(
                    todo,
                    ref,
                    seed,
                    workers=workers,
                    timeout_s=st.trial_timeout_s,
                    retries=retries,
                    on_result=on_result,
                    trace_for=trace_for,
                )
            else:
                cluster_info = run_on_dask(
                    todo,
                    ref,
                    seed,
                    scheduler=scheduler,
                    local_workers=workers,
                    timeout_s=st.trial_timeout_s,
                    retries=retries,
                    on_result=on_result,
                    log=log,
                    trace_for=trace_for,
                )
        status = "ok"
    finally:
        journal.close()
        if status != "ok":
            run.finish(status, trials_done=len(entries), trials_total=len(trials))
    try:
        return _finish_run(st, run, out, trials, axes, entries, finished, cluster_info, t0)
    finally:
        run.close()


def _old_manifest(out: Path) -> dict:
    """The manifest a previous run left in ``out`` (empty if none or unreadable)."""
    try:
        return json.loads((out / "manifest.json").read_text())
    except (OSError, ValueError):
        return {}


def _carry_over_outputs(run: RunDirectory, old: dict, finished: set) -> None:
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


def _refresh_mcap(run: RunDirectory, trials: list, compression: str, log: Callable[[str], None]) -> None:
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


def _finish_run(st: Study, run: RunDirectory, out: Path, trials, axes, entries, finished, cluster_info, t0) -> StudyRun:
    """Records, summary, manifest and report of a run whose trials are all done (or failed)."""
    rows_all = [_row(t, axes, entries[t.trial_id]) for t in trials]
    table = _table_from_rows(rows_all)
    run.write_table("records", table)
    ok_rows = rows_from_table(table)
    failed = len(trials) - len(ok_rows)
    summary = dict(st.summarize(ok_rows)) if ok_rows else {}
    summary["trials"] = {"total": len(trials), "failed": failed}
    run.write_summary(summary)

    run.manifest["config"]["cluster"] = cluster_info
    run.finish(
        "ok" if failed == 0 else "ok_with_failures",
        release=False,
        trials_total=len(trials),
        trials_failed=failed,
        trials_resumed=len(finished),
        run_time_s=time.perf_counter() - t0,
    )
    report_path, content = write_report(out, st, ok_rows, summary, [r for r in rows_all if r["status"] != "ok"], run)
    run.finish("ok" if failed == 0 else "ok_with_failures")
    first_error = next(
        (entries[t.trial_id].get("error") for t in trials if entries[t.trial_id]["status"] != "ok"), None
    )
    return StudyRun(
        out=out,
        summary=summary,
        rows=ok_rows,
        total=len(trials),
        failed=failed,
        resumed=len(finished),
        report=report_path,
        tables=list(content.tables),
        first_error=first_error,
    )


class _Progress:
    """A rich progress bar (done / total, elapsed, ETA), or nothing when disabled."""

    def __init__(self, enabled: bool, title: str, total: int, done: int):
        self.enabled = enabled
        self.failed = 0
        if enabled:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._progress = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[failed]} failed"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                transient=False,
            )
            self._task = self._progress.add_task(title, total=total, completed=done, failed=0)

    def __enter__(self):
        if self.enabled:
            self._progress.start()
        return self

    def __exit__(self, *exc):
        if self.enabled:
            self._progress.stop()
        return False

    def advance(self, ok: bool) -> None:
        if not ok:
            self.failed += 1
        if self.enabled:
            self._progress.update(self._task, advance=1, failed=self.failed)
