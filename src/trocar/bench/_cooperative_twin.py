"""The cooperative loop beside its in-process twin (``docs/live.md``, "Cooperative guidance"): the same operator and
seed in process (:func:`trocar.sim.cooperative.run_cooperative_twin`) and over the wire (bench-sim's arm in a
process of its own, :func:`~trocar.bench.run_cooperative_live` in this one), the task measure of each, their
ratio and the live loop's timing."""

from __future__ import annotations

import subprocess
import sys

from trocar.bench._cooperative_live import check_fixture, run_cooperative_live
from trocar.sim.cooperative import TASKS, run_cooperative_twin

GRIP_DELAY_S = 0.5  # the bench's default: the operator grips this long after the ENABLE


def compare_cooperative_twin(
    task: str, fixture: str, out, *, seed: int = 0, rt: bool = True, peer_timeout_s: float = 0.5
) -> dict:
    """One row of the twin table: ``task`` on the plane phantom with ``fixture`` (free or the task's), ``seed``.

    The wire's run lasts the task's duration plus the grip delay, so both measure the task's duration from the
    grip. ``rt``: ``SCHED_FIFO`` on both sides where granted. The run directory of the live side is ``out``.

    Returns
    -------
    dict
        ``task``, ``fixture``, ``unit``, ``in_process`` and ``wire`` (mean error, the study's measure), their
        ``ratio`` (wire / in process), both final errors, the live loop's exit code and timing.
    """
    if task not in TASKS:
        raise ValueError(f"Expected task in {TASKS}, got {task!r}")
    check_fixture(fixture)
    twin = run_cooperative_twin(task, fixture, seed=seed)["measure"]
    code = (
        "from trocar.bench import serve_cooperative_bench; "
        f"serve_cooperative_bench('127.0.0.1:0', task={task!r}, seed={int(seed)}, rt={bool(rt)}, "
        f"grip_delay_s={GRIP_DELAY_S}, on_listening=lambda p: print(p, flush=True))"
    )
    bench = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        port = int(bench.stdout.readline())
        res = run_cooperative_live(
            f"igtl://127.0.0.1:{port}",
            fixture=fixture,
            duration_s=twin["duration_s"] + GRIP_DELAY_S,
            out=out,
            force=True,
            rt=rt,
            peer_timeout_s=peer_timeout_s,
        )
    finally:
        bench.terminate()
        bench.wait(20)
    wire, t = res.summary.get("measure") or {}, res.summary.get("timing") or {}
    return {
        "task": task,
        "fixture": fixture,
        "unit": twin["unit"],
        "in_process": twin["mean_error"],
        "wire": wire.get("mean_error"),
        "ratio": None if not wire else wire["mean_error"] / twin["mean_error"],
        "in_process_final": twin["final_error"],
        "wire_final": wire.get("final_error"),
        "exit_code": res.exit_code,
        "ticks": t.get("ticks"),
        "lateness_median_ms": t.get("lateness_median_ms"),
        "lateness_p99_ms": t.get("lateness_p99_ms"),
        "overruns": t.get("overruns"),
        "compute_p99_ms": t.get("compute_p99_ms"),
        "sched_fifo": ((t.get("rt_options") or {}).get("sched_fifo") or {}).get("applied"),
    }
