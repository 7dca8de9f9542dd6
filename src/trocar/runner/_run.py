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

The steps of :func:`run_study`: the arguments checked into a plan (:func:`_plan_run`), the run directory
locked and opened against its journal (:func:`_open_run`; the journal in :mod:`trocar.runner._journal`), the
trials run with each result journalled and its trace / MCAP file written (:func:`_run_trials`; the outputs in
:mod:`trocar.runner._outputs`), then the records, summary and report (:func:`_finish_run`).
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
from trocar.runner._journal import JOURNAL, journal_entry, journal_header, read_journal, write_journal
from trocar.runner._outputs import TraceWriter, carry_over_outputs, old_manifest, refresh_mcap
from trocar.runner._progress import TrialProgress
from trocar.runner._registry import get_study, study_reference
from trocar.runner._report import write_report
from trocar.runner._rundir import RunDirectory, RunDirectoryLock, rows_from_table, to_jsonable
from trocar.runner._study import Study

EXECUTORS = ("inprocess", "pool", "dask")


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


def require_study_extras(st: Study) -> None:
    """Raise :class:`~trocar.errors.MissingExtraError` (one line naming the extra) if an optional module the
    study's trials need is not installed."""
    for module in st.requires:
        if not available(module):
            raise missing_extra(module, f"the {st.name} study")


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


@dataclass(frozen=True)
class _Plan:
    """A run's arguments, checked: the study, its options and trials, the executor, the outputs asked for."""

    ref: str
    st: Study
    opts: dict
    grid: dict
    trials: list
    axes: list
    seed: int
    quick: bool
    executor: str
    workers: int
    scheduler: str | None
    retries: int
    trace_idx: set  # trial indices whose trace is written (those of mcap_idx included)
    mcap_idx: set  # trial indices whose MCAP file is written
    mcap_compression: str


def _check_executor(executor: str, scheduler: str | None, retries: int) -> None:
    """Refuse an unknown executor, a scheduler address without ``executor="dask"``, a negative ``retries``."""
    if executor not in EXECUTORS:
        raise ValidationError(f"Expected executor in {EXECUTORS}, got {executor!r}")
    if scheduler is not None and executor != "dask":
        raise ValidationError(f"Expected executor 'dask' with a scheduler address, got executor {executor!r}")
    if retries < 0:
        raise ValidationError(f"Expected retries >= 0, got {retries}")


def _study_options(st: Study, options: Mapping[str, Any] | None) -> dict:
    """The study's declared options with ``options`` over them (an undeclared key is refused), checked."""
    opts = dict(st.options)
    for key, value in (options or {}).items():
        if key not in st.options:
            allowed = ", ".join(st.options) or "none"
            raise ValidationError(f"Expected an option of study {st.name!r} ({allowed}), got {key!r}")
        opts[key] = value
    check_study_options(st, opts, set(options or {}))
    return opts


def _output_selection(
    st: Study, n: int, traces: str | None, mcap: bool, mcap_trials: str | None, mcap_compression: str
) -> tuple[set, set]:
    """The trial indices whose trace and whose MCAP file are written (every MCAP trial gets its trace too);
    refuses ``--mcap-trials`` without ``--mcap``, traces of a study that declares none, an unknown compression
    and a missing MCAP extra."""
    if mcap_trials is not None and not mcap:
        raise ValidationError(f"Expected --mcap with --mcap-trials {mcap_trials!r}, got --mcap-trials alone")
    trace_idx = set(parse_trial_selection(traces, n, "--traces")) if traces is not None else set()
    mcap_idx = set(parse_trial_selection(mcap_trials or "all", n, "--mcap-trials")) if mcap else set()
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
    return trace_idx, mcap_idx


def _plan_run(
    study: str,
    *,
    quick: bool,
    seed: int,
    options: Mapping[str, Any] | None,
    executor: str,
    workers: int | None,
    scheduler: str | None,
    retries: int,
    traces: str | None,
    mcap: bool,
    mcap_trials: str | None,
    mcap_compression: str,
) -> _Plan:
    """Check :func:`run_study`'s arguments (before anything is written) and expand the study's grid."""
    _check_executor(executor, scheduler, retries)
    ref = study_reference(study)
    st = get_study(ref)
    opts = _study_options(st, options)
    grid = st.grid(quick, **opts)
    trials = expand_grid(grid, opts, st.paired_axes)
    require_study_extras(st)
    if executor == "dask":
        require("distributed", "Dask executors")
    trace_idx, mcap_idx = _output_selection(st, len(trials), traces, mcap, mcap_trials, mcap_compression)
    return _Plan(
        ref=ref,
        st=st,
        opts=opts,
        grid=grid,
        trials=trials,
        axes=list(grid.keys()),
        seed=seed,
        quick=quick,
        executor=executor,
        workers=int(workers or os.cpu_count() or 1),
        scheduler=scheduler,
        retries=retries,
        trace_idx=trace_idx,
        mcap_idx=mcap_idx,
        mcap_compression=mcap_compression,
    )


def _run_config(plan: _Plan) -> dict:
    """The manifest's ``config``: the study, its options and grid, the executor."""
    return {
        "study": plan.st.name,
        "reference": plan.ref,
        "quick": plan.quick,
        "options": plan.opts,
        "executor": plan.executor,
        "workers": plan.workers,
        "scheduler": plan.scheduler,
        "retries": plan.retries,
        "grid": {a: list(v) for a, v in plan.grid.items()},
    }


@dataclass(frozen=True)
class _OpenRun:
    """A run directory opened under its lock, and what its journal says is left to do."""

    out: Path
    run: RunDirectory
    journal_path: Path
    finished: dict  # trial_id -> journal entry of the trials a previous run finished (status ok)
    retrace: set  # finished trials run again for their trace only (the journal keeps their record)
    todo: list  # the trials to run, in the study's order


def _open_run(plan: _Plan, lock: RunDirectoryLock, command: str) -> _OpenRun:
    """In the locked directory: the previous run's finished trials from its journal, the trials to run, the run
    directory started (their traces and MCAP entries kept) and the journal rewritten with the finished ones."""
    out = lock.path
    trials = plan.trials
    header = journal_header(plan.ref, plan.seed, plan.quick, plan.opts, len(trials))
    journal_path = out / JOURNAL
    previous = read_journal(journal_path, header)
    finished = {tid: e for tid, e in previous.items() if e["status"] == "ok"}
    # a finished trial newly asked for its trace runs again for it (the journal keeps its record)
    retrace = {
        t.trial_id
        for t in trials
        if t.trial_id in finished
        and t.index in plan.trace_idx
        and not (out / "traces" / f"{t.trial_id}.parquet").exists()
    }
    todo = [t for t in trials if t.trial_id not in finished or t.trial_id in retrace]
    old = old_manifest(out)
    run = RunDirectory(out, command=command, config=_run_config(plan), seed=plan.seed, lock=lock)
    carry_over_outputs(run, old, {t.trial_id for t in trials if t.trial_id in finished})
    # one entry per trial: the journal is rewritten with the header and the finished trials only (failed
    # trials of the previous run are run again and appended once)
    write_journal(journal_path, header, [finished[t.trial_id] for t in trials if t.trial_id in finished])
    return _OpenRun(out, run, journal_path, finished, retrace, todo)


class _ResultSink:
    """The executors' ``on_result``: a trial's journal line (appended and flushed), then its trace and MCAP file,
    then the progress bar. A finished trial run again for its trace only writes the trace."""

    def __init__(self, journal, entries: dict, retrace: set, write_trace: TraceWriter, bar: TrialProgress, log):
        self.journal, self.entries, self.retrace = journal, entries, retrace
        self.write_trace, self.bar, self.log = write_trace, bar, log

    def __call__(self, trial: Trial, result: dict) -> None:
        trace = result.pop("trace", None)
        if trial.trial_id in self.retrace:  # run again only for its trace: the journal already has its record
            if not result["ok"]:
                self.log(f"{trial.trial_id}: re-run for its trace failed: {result.get('error')}")
            elif trace is not None:
                self.write_trace(trial, trace)
            self.bar.advance(ok=True)
            return
        entry = journal_entry(trial, result)
        self.journal.write(json.dumps(to_jsonable(entry)) + "\n")
        self.journal.flush()
        self.entries[trial.trial_id] = entry
        # after the journal: a run killed while writing the trace or the MCAP resumes without re-running the trial
        if trace is not None and result["ok"]:
            self.write_trace(trial, trace)
        self.bar.advance(ok=result["ok"])


def _execute(plan: _Plan, todo: list, on_result: _ResultSink, log: Callable[[str], None]) -> dict | None:
    """Run ``todo`` on the plan's executor, each result handed to ``on_result``; the Dask cluster's
    description (``None`` for the in-process and pool executors)."""
    trace_idx = plan.trace_idx
    trace_for = (lambda t: t.index in trace_idx) if trace_idx else (lambda t: False)  # noqa: E731
    common = dict(timeout_s=plan.st.trial_timeout_s, retries=plan.retries, on_result=on_result, trace_for=trace_for)
    if plan.executor == "inprocess":
        run_in_process(todo, plan.ref, plan.seed, **common)
        return None
    if plan.executor == "pool":
        run_in_pool(todo, plan.ref, plan.seed, workers=plan.workers, **common)
        return None
    return run_on_dask(
        todo, plan.ref, plan.seed, scheduler=plan.scheduler, local_workers=plan.workers, log=log, **common
    )


def _run_trials(
    plan: _Plan, opened: _OpenRun, progress: bool, log: Callable[[str], None]
) -> tuple[dict, dict | None, float]:
    """Run the trials left to do: MCAP files of finished trials refreshed first, then each result journalled and
    its outputs written as it arrives. Returns the journal entries of every finished trial, the cluster's
    description and the start (``time.perf_counter``); on an error or an interruption the run directory is
    finished as ``interrupted`` and the exception goes on."""
    run, finished, retrace, trials = opened.run, opened.finished, opened.retrace, plan.trials
    entries: dict[str, dict] = dict(finished)
    journal = opened.journal_path.open("a")
    bar = TrialProgress(progress, f"{plan.st.name}", len(trials) + len(retrace), len(finished))
    write_trace = TraceWriter(run, plan.st, plan.mcap_idx, plan.mcap_compression)
    on_result = _ResultSink(journal, entries, retrace, write_trace, bar, log)
    by_id = {t.trial_id: t for t in trials}
    t0 = time.perf_counter()
    cluster_info = None
    status = "interrupted"
    try:
        # MCAP files of finished trials that are missing or were cut: written again from their stored traces
        if plan.mcap_idx:
            refresh_mcap(
                run,
                [by_id[tid] for tid in finished if by_id[tid].index in plan.mcap_idx and tid not in retrace],
                plan.mcap_compression,
                log,
            )
        with bar:
            cluster_info = _execute(plan, opened.todo, on_result, log)
        status = "ok"
    finally:
        journal.close()
        if status != "ok":
            run.finish(status, trials_done=len(entries), trials_total=len(trials))
    return entries, cluster_info, t0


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
    plan = _plan_run(
        study,
        quick=quick,
        seed=seed,
        options=options,
        executor=executor,
        workers=workers,
        scheduler=scheduler,
        retries=retries,
        traces=traces,
        mcap=mcap,
        mcap_trials=mcap_trials,
        mcap_compression=mcap_compression,
    )
    command = command or shlex.join(["trocar", *sys.argv[1:]])
    # the lock comes first: no other process reads or writes the journal until this run is finished
    lock = RunDirectoryLock(out, wait=wait, command=command)
    try:
        opened = _open_run(plan, lock, command)
    except BaseException:
        lock.release()
        raise
    if opened.finished:
        log(f"resuming {opened.out}: {len(opened.finished)} of {len(plan.trials)} trials already done")
    entries, cluster_info, t0 = _run_trials(plan, opened, progress, log)
    try:
        return _finish_run(
            plan.st, opened.run, opened.out, plan.trials, plan.axes, entries, opened.finished, cluster_info, t0
        )
    finally:
        opened.run.close()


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
