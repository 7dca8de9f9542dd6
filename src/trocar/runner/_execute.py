"""Executors that run a study's trials: in-process, a local process pool, or Dask distributed.

Every executor calls :func:`execute_trial` with the same arguments, so a trial's record does
not depend on where it ran. A failed trial (exception, timeout, dead worker) is retried
``retries`` times, then reported with its error and traceback. Results are handed to
``on_result(trial, result)`` as they arrive, in completion order.

``trace_for(trial) -> bool`` says which trials return their per-tick :class:`~trocar.runner.Trace` too
(``result["trace"]``; the study's ``trial(params, rng, trace=True)``); only that flag travels to the
worker, and the trace comes back pickled with the result (a dict of numpy arrays: raw buffers).
"""

from __future__ import annotations

import collections
import math
import multiprocessing as mp
import os
import queue as _queue
import signal
import threading
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from multiprocessing.connection import wait as wait_connections
from typing import Any

import numpy as np

from trocar._optional import require
from trocar.errors import StudyError, ValidationError
from trocar.runner._grid import Trial, trial_rng
from trocar.runner._registry import get_study
from trocar.runner._study import Trace, TrialOutput

TrialResult = dict[str, Any]
OnResult = Callable[[Trial, TrialResult], None]
TraceFor = Callable[[Trial], bool]


def _no_trace(trial: Trial) -> bool:
    return False


_SCALARS = (bool, int, float, str, type(None))
_study_cache: dict[str, Any] = {}


def _flat_record(record: Any) -> dict[str, Any]:
    if not isinstance(record, dict):
        raise StudyError(f"Expected the trial to return a dict record, got {type(record).__name__}")
    out = {}
    for key, value in record.items():
        if not isinstance(key, str):
            raise StudyError(f"Expected record keys to be str, got {key!r}")
        if isinstance(value, np.generic):
            value = value.item()
        if not isinstance(value, _SCALARS):
            raise StudyError(
                f"Expected record field {key!r} to be a scalar (records are flat rows), got {type(value).__name__}"
            )
        out[key] = value
    return out


def _traced(study, params: dict, rng: np.random.Generator) -> tuple[Any, Trace]:
    """``trial(params, rng, trace=True)``, checked: a :class:`TrialOutput` with a :class:`Trace`."""
    if not study.trace_columns:
        raise StudyError(
            f"Expected a study that declares trace_columns to trace its trials, got study {study.name!r} without"
        )
    out = study.trial(params, rng, trace=True)
    if not isinstance(out, TrialOutput) or not isinstance(out.trace, Trace):
        raise StudyError(
            f"Expected trial(params, rng, trace=True) of study {study.name!r} to return a TrialOutput with a Trace, "
            f"got {type(out).__name__}"
        )
    return out.record, out.trace


def execute_trial(study_ref: str, seed: int, coords: tuple[int, ...], params: dict, trace: bool = False) -> TrialResult:
    """Run one trial and return ``{"ok", "record" | "error", "traceback", "duration_s"}`` (plus ``"trace"``,
    a :class:`~trocar.runner.Trace`, when ``trace``).

    Exceptions of the trial become a failed result; ``BaseException`` (timeouts, interrupts)
    propagates to the executor.
    """
    study = _study_cache.get(study_ref)
    if study is None:
        study = _study_cache[study_ref] = get_study(study_ref)
    t0 = time.perf_counter()
    try:
        if trace:
            raw, tr = _traced(study, dict(params), trial_rng(seed, coords))
            return {"ok": True, "record": _flat_record(raw), "trace": tr, "duration_s": time.perf_counter() - t0}
        record = _flat_record(study.trial(dict(params), trial_rng(seed, coords)))
        return {"ok": True, "record": record, "duration_s": time.perf_counter() - t0}
    except Exception as exc:  # a trial's failure is data, not a crash of the study
        return {
            "ok": False,
            "error": f"{type(exc).__name__}: {exc}",
            "traceback": traceback.format_exc(),
            "duration_s": time.perf_counter() - t0,
        }


def _failure(error: str, duration_s: float) -> TrialResult:
    return {"ok": False, "error": error, "traceback": "", "duration_s": duration_s}


@dataclass
class _Attempts:
    """Retry bookkeeping shared by the executors."""

    retries: int
    on_result: OnResult

    def finish(self, trial: Trial, attempt: int, result: TrialResult, requeue: Callable[[Trial, int], None]) -> None:
        if not result["ok"] and attempt <= self.retries:
            requeue(trial, attempt + 1)
            return
        result["attempts"] = attempt
        self.on_result(trial, result)


# ----------------------------------------------------------------------------- in-process


class _TrialTimeout(BaseException):
    """Raised inside an in-process trial by the interval timer (a BaseException, so a trial's
    own ``except Exception`` cannot swallow it)."""


def run_in_process(
    trials: Iterable[Trial],
    study_ref: str,
    seed: int,
    *,
    timeout_s: float,
    retries: int,
    on_result: OnResult,
    trace_for: TraceFor = _no_trace,
) -> None:
    """Run trials one after another in this process.

    The per-trial timeout uses ``SIGALRM`` and so applies only in the main thread, and only
    where Python code runs (a long C call finishes first).
    """
    attempts = _Attempts(retries, on_result)
    queue = collections.deque((t, 1) for t in trials)
    use_alarm = threading.current_thread() is threading.main_thread() and hasattr(signal, "setitimer")

    def on_alarm(signum, frame):
        raise _TrialTimeout()

    previous = signal.signal(signal.SIGALRM, on_alarm) if use_alarm else None
    try:
        while queue:
            trial, attempt = queue.popleft()
            t0 = time.perf_counter()
            try:
                if use_alarm:
                    signal.setitimer(signal.ITIMER_REAL, timeout_s)
                result = execute_trial(study_ref, seed, trial.rng_coords, trial.params, trace_for(trial))
            except _TrialTimeout:
                result = _failure(f"TrialTimeout: trial exceeded {timeout_s:g} s", time.perf_counter() - t0)
            finally:
                if use_alarm:
                    signal.setitimer(signal.ITIMER_REAL, 0)
            attempts.finish(trial, attempt, result, lambda tr, a: queue.appendleft((tr, a)))
    finally:
        if use_alarm:
            signal.signal(signal.SIGALRM, previous)


# ----------------------------------------------------------------------------- one compile per machine


def cold_numba_cache() -> bool:
    """True when numba's on-disk cache holds no compiled kernel of trocar yet (a new machine, a new clone, or an
    empty ``NUMBA_CACHE_DIR``): where numba keeps it, ``NUMBA_CACHE_DIR`` if set, else the ``__pycache__`` folders
    beside trocar's modules and the user-wide ``~/.cache/numba`` (numba's fallback for a read-only install).

    Then a pool or a local Dask cluster runs its first trial alone (:func:`run_in_pool`, :func:`run_on_dask`): that
    trial's worker compiles the kernels it calls, exactly the specialisations the study runs, and writes them to the
    cache; the other workers start after it and load them instead of compiling the same kernels again, each in its
    own process. A warm cache starts every worker at once, as before."""
    import trocar

    env = os.environ.get("NUMBA_CACHE_DIR")
    roots = [env] if env else [os.path.dirname(trocar.__file__), os.path.expanduser("~/.cache/numba")]
    for root in roots:
        for dirpath, _, files in os.walk(root):
            if "trocar" in dirpath and any(f.endswith(".nbi") for f in files):
                return False
    return True


# ----------------------------------------------------------------------------- process pool


def _worker_main(conn) -> None:
    """Loop of a pool worker: receive a task, run it, send the result, until told to stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops us
    while True:
        try:
            task = conn.recv()
        except EOFError:
            return
        if task is None:
            return
        task_id, study_ref, seed, coords, params, trace = task
        conn.send((task_id, execute_trial(study_ref, seed, coords, params, trace)))


class _PoolWorker:
    def __init__(self, ctx):
        self.conn, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=_worker_main, args=(child,), daemon=True)
        self.proc.start()
        child.close()
        self.task: tuple[int, Trial, int] | None = None
        self.deadline = math.inf
        self.started = 0.0

    def kill(self) -> None:
        try:
            self.conn.close()
        finally:
            if self.proc.is_alive():
                self.proc.kill()
            self.proc.join(timeout=5)

    def stop(self) -> None:
        try:
            self.conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        self.proc.join(timeout=2)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(timeout=5)
        self.conn.close()


def _pool_context():
    """A forkserver context (no fork of a threaded parent) whose workers run BLAS single-threaded."""
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["numpy", "trocar.runner._execute"])
    return ctx


def run_in_pool(
    trials: Iterable[Trial],
    study_ref: str,
    seed: int,
    *,
    workers: int,
    timeout_s: float,
    retries: int,
    on_result: OnResult,
    trace_for: TraceFor = _no_trace,
) -> None:
    """Run trials on ``workers`` local processes; a trial past ``timeout_s`` has its worker killed and replaced.
    On a cold numba cache the first trial runs alone (:func:`cold_numba_cache`: the kernels compiled once)."""
    if workers < 1:
        raise ValidationError(f"Expected --workers >= 1, got {workers}")
    attempts = _Attempts(retries, on_result)
    queue = collections.deque((t, 1) for t in trials)
    saved = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    os.environ.update({k: "1" for k in saved})  # inherited by the forkserver when it starts
    ctx = _pool_context()
    pool: list[_PoolWorker] = []
    next_id = 0
    alone = cold_numba_cache() and workers > 1 and len(queue) > 1  # the first trial alone until it returns
    try:
        for _ in range(min(workers, max(1, len(queue)))):
            pool.append(_PoolWorker(ctx))  # appended one by one: a failed start leaves the others to clean up
        for k, v in saved.items():  # the parent keeps its own environment
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        requeue = lambda tr, a: queue.appendleft((tr, a))  # noqa: E731
        while queue or any(w.task for w in pool):
            for w in pool:
                if w.task is None and queue and not (alone and next_id > 0):
                    trial, attempt = queue.popleft()
                    w.task = (next_id, trial, attempt)
                    w.started = time.perf_counter()
                    w.deadline = w.started + timeout_s
                    w.conn.send((next_id, study_ref, seed, trial.rng_coords, trial.params, trace_for(trial)))
                    next_id += 1
            busy = [w for w in pool if w.task is not None]
            if not busy:
                continue
            wait_s = max(0.0, min(w.deadline for w in busy) - time.perf_counter())
            ready = set(wait_connections([w.conn for w in busy], timeout=min(wait_s, 1.0)))
            now = time.perf_counter()
            for i, w in enumerate(pool):
                if w.task is None:
                    continue
                task_id, trial, attempt = w.task
                result = None
                replace = False
                if w.conn in ready:
                    try:
                        got_id, result = w.conn.recv()
                        if got_id != task_id:  # cannot happen with one task in flight per worker
                            raise StudyError(f"worker returned task {got_id}, expected {task_id}")
                    except (EOFError, OSError):
                        code = w.proc.exitcode if not w.proc.is_alive() else None
                        result = _failure(
                            f"WorkerDied: the worker process exited (exit code {code}) during the trial",
                            now - w.started,
                        )
                        replace = True
                elif now >= w.deadline:
                    result = _failure(
                        f"TrialTimeout: trial exceeded {timeout_s:g} s; its worker was killed", now - w.started
                    )
                    replace = True
                if result is None:
                    continue
                if replace:
                    w.kill()
                    pool[i] = w = _PoolWorker(ctx)
                w.task, w.deadline = None, math.inf
                alone = False
                attempts.finish(trial, attempt, result, requeue)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        for w in pool:
            if w.task is None:
                w.stop()
            else:
                w.kill()


# ----------------------------------------------------------------------------- Dask


def _gather_batch(client, futures: list) -> dict:
    """Results of finished futures in one round trip; if that fails (a result lost with its
    worker), future by future, leaving out the ones that fail (recorded as failed trials)."""
    if not futures:
        return {}
    try:
        return dict(zip(futures, client.gather(futures)))
    except Exception:  # noqa: BLE001 - fall back to per-future gathering
        out = {}
        for fut in futures:
            try:
                out[fut] = fut.result()
            except Exception:  # noqa: BLE001 - reported through fut.exception() by the caller
                pass
        return out


def run_on_dask(
    trials: Iterable[Trial],
    study_ref: str,
    seed: int,
    *,
    scheduler: str | None,
    local_workers: int,
    timeout_s: float,
    retries: int,
    on_result: OnResult,
    log: Callable[[str], None] = lambda s: None,
    trace_for: TraceFor = _no_trace,
) -> dict[str, Any]:
    """Run trials on a Dask cluster: ``scheduler`` (``tcp://host:port``) or, if ``None``, a new
    ``distributed.LocalCluster`` with ``local_workers`` single-threaded worker processes.

    At most two trials per worker thread are in flight (one running, one queued behind it,
    so workers never idle waiting for the client), so a trial is declared timed out
    ``2 * timeout_s`` after its submission; a timed-out trial is cancelled (its worker thread
    may run on until the trial returns). Workers must have the same trocar installed. On a cold numba cache a local
    cluster runs its first trial alone (:func:`cold_numba_cache`: the kernels compiled once, then loaded by the
    other workers). Returns a description of the cluster for the manifest.
    """
    distributed = require("distributed", "Dask executors")
    Client, LocalCluster = distributed.Client, distributed.LocalCluster
    import logging

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(
            n_workers=local_workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )
        try:
            client = Client(cluster)
        except BaseException:
            cluster.close()
            raise
    else:
        try:
            client = Client(scheduler, timeout="10s")
        except OSError as exc:
            raise StudyError(f"Could not connect to the Dask scheduler at {scheduler!r}: {exc}") from exc
    try:
        nthreads = max(1, sum(client.nthreads().values()))
        info = {"scheduler": client.scheduler.address, "workers": len(client.nthreads()), "threads": nthreads}
        log(f"Dask scheduler {info['scheduler']}: {info['workers']} workers, {nthreads} threads")
        attempts = _Attempts(retries, on_result)
        queue = collections.deque((t, 1) for t in trials)
        inflight: dict[Any, tuple[Trial, int, float]] = {}
        finished: _queue.SimpleQueue = _queue.SimpleQueue()  # futures, pushed by Dask's callback thread
        requeue = lambda tr, a: queue.appendleft((tr, a))  # noqa: E731
        alone = cluster is not None and cold_numba_cache() and nthreads > 1 and len(queue) > 1
        while queue or inflight:
            while queue and len(inflight) < (1 if alone else 2 * nthreads):
                trial, attempt = queue.popleft()
                fut = client.submit(
                    execute_trial, study_ref, seed, trial.rng_coords, trial.params, trace_for(trial), pure=False
                )
                inflight[fut] = (trial, attempt, time.perf_counter())
                fut.add_done_callback(finished.put)
            try:
                done = [finished.get(timeout=0.5)]
                while not finished.empty():
                    done.append(finished.get_nowait())
            except _queue.Empty:  # nothing finished within 0.5 s: look for timeouts
                done = []
            now = time.perf_counter()
            done = [f for f in done if f in inflight]  # not those cancelled after a timeout
            ok = [f for f in done if f.status == "finished"]
            gathered = _gather_batch(client, ok)
            alone = alone and not done
            for fut in done:
                trial, attempt, t0 = inflight.pop(fut)
                if fut in gathered:
                    result = gathered[fut]
                else:  # worker lost, deserialisation, cancelled by the scheduler, ...
                    try:
                        exc = fut.exception() or RuntimeError("result lost")
                    except Exception as err:  # noqa: BLE001 - the error is the data here
                        exc = err
                    result = _failure(f"{type(exc).__name__}: {exc}", now - t0)
                attempts.finish(trial, attempt, result, requeue)
            for fut, (trial, attempt, t0) in list(inflight.items()):
                if now - t0 > 2 * timeout_s and not fut.done():
                    del inflight[fut]
                    fut.cancel()
                    result = _failure(
                        f"TrialTimeout: trial not done {2 * timeout_s:g} s after submission to Dask (2 x "
                        f"{timeout_s:g} s); cancelled",
                        now - t0,
                    )
                    attempts.finish(trial, attempt, result, requeue)
        return info
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
