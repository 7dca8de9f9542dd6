"""Small studies that exercise the runner itself (tests, benchmarks, ``trocar reproduce
trocar.runner._selftest:NOOP``). Not listed among the paper reproductions."""

from __future__ import annotations

import os
import time

import numpy as np

from trocar.runner._study import ReportContent, ReportTable, Study


def _grid(quick: bool, n: int = 10, **_) -> dict:
    return {"i": list(range(n))}


def _paired_grid(quick: bool, n: int = 3, **_) -> dict:
    return {"treatment": ["a", "b"], "i": list(range(n))}


def _noop_trial(params: dict, rng: np.random.Generator) -> dict:
    return {"value": int(params["i"])}


def _cpu_trial(params: dict, rng: np.random.Generator) -> dict:
    """CPU-bound work that does not release the GIL much: power iterations on small matrices."""
    work = int(params.get("work", 2000))
    A = rng.standard_normal((8, 8))
    A = A @ A.T
    x = rng.standard_normal(8)
    for _ in range(work):
        x = A @ x
        x /= np.sqrt(x @ x)
    return {"eigenvalue": float(x @ A @ x), "draw": float(rng.standard_normal())}


def _flaky_trial(params: dict, rng: np.random.Generator) -> dict:
    """Raises for ``i`` in ``fail``, sleeps forever for ``i`` in ``hang``, sleeps ``sleep_s`` otherwise;
    with ``fail_once_dir`` set, fails the first attempt of every trial (a marker file per trial)."""
    i = int(params["i"])
    if i in params.get("fail", []):
        raise RuntimeError(f"trial {i} fails by design")
    if i in params.get("hang", []):
        while True:
            time.sleep(0.05)
    marker_dir = params.get("fail_once_dir")
    if marker_dir:
        marker = os.path.join(marker_dir, f"attempt-{i}")
        if not os.path.exists(marker):
            open(marker, "w").close()
            raise RuntimeError(f"trial {i} fails on its first attempt")
    time.sleep(float(params.get("sleep_s", 0.0)))
    return {"value": i, "draw": float(rng.standard_normal())}


def _summarize(rows: list[dict]) -> dict:
    vals = [r.get("value", r.get("eigenvalue")) for r in rows]
    draws = [r["draw"] for r in rows if r.get("draw") is not None]
    return {
        "count": len(rows),
        "total": float(np.sum(vals)) if vals else 0.0,
        "draw_sum": float(np.sum(draws)) if draws else 0.0,
    }


def _report(rows: list[dict], summary: dict) -> ReportContent:
    return ReportContent(tables=[ReportTable("Self-test", ["metric", "value"], [[k, v] for k, v in summary.items()])])


NOOP = Study(
    "selftest-noop",
    "No-op trials (runner overhead).",
    _grid,
    _noop_trial,
    _summarize,
    _report,
    options={"n": 10},
    trial_timeout_s=60,
)
CPU = Study(
    "selftest-cpu",
    "CPU-bound trials (executor speed-up).",
    _grid,
    _cpu_trial,
    _summarize,
    _report,
    options={"n": 10, "work": 2000},
    trial_timeout_s=120,
)
FLAKY = Study(
    "selftest-flaky",
    "Trials that fail, hang or sleep (retry, timeout, resume).",
    _grid,
    _flaky_trial,
    _summarize,
    _report,
    options={"n": 10, "fail": [], "hang": [], "sleep_s": 0.0, "fail_once_dir": ""},
    trial_timeout_s=2.0,
)


def _check_n(options: dict) -> None:
    if int(options.get("n", 1)) < 1:
        raise ValueError(f"Expected n >= 1, got {options['n']!r}")


PAIRED = Study(
    "selftest-paired",
    "Trials sharing random numbers along the treatment axis (common random numbers).",
    _paired_grid,
    _flaky_trial,
    _summarize,
    _report,
    options={"n": 3},
    trial_timeout_s=60,
    paired_axes=("treatment",),
    check_options=_check_n,
)
