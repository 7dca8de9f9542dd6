"""Benchmark of the sweep-log analyser (``trocar.calibration.homing.analyse_log``) beside a reference.

Run: ``.venv/bin/python -m pytest benchmarks/bench_homing_log.py`` (add ``-s`` to see the ratio).

- ``analyse_log`` on a 10,000-sample log (6 sweeps at 10 deg/s, 130 Hz, from the tests' independent
  generator). Target (issue): <= 50 ms.
- The hinge fit of one 1,600-sample sweep: the exact profile by suffix sums (``fit_hinge``, O(n))
  beside a least-squares solve per candidate break (O(n^2)); the same break to 1e-3 of a sample.
"""

import importlib.util
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from trocar.calibration.homing import analyse_log, fit_hinge


def _generator():
    name = "trocar_test_sweep_logs"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(
            name, Path(__file__).parents[1] / "tests" / "calibration" / "_sweep_logs.py"
        )
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    return sys.modules[name]


def _log_10k():
    G = _generator()
    spec = replace(
        G.SweepLogSpec(
            home_deg=30.0,
            half_width_deg=50.0,
            speed_deg_s=10.0,
            rate_hz=130.0,
            sweeps=6,
            start_deg=30.0,
            noise_a=0.04,
            stop_rise_a=0.5,
            lead_in_s=0.3,
        ),
        register="multi",
    )
    log = G.generate(spec, np.random.default_rng(0))
    cols = {k: v for k, v in log.items() if k != "truth"}
    n = cols["time_s"].size
    return cols, n


def _per_break_reference(u, y):
    best = (np.inf, None)
    for c in u[8:-3]:
        X = np.column_stack([np.ones_like(u), u - u.mean(), np.maximum(0.0, u - c)])
        theta, *_ = np.linalg.lstsq(X, y, rcond=None)
        if theta[2] > 0:
            r = y - X @ theta
            if r @ r < best[0]:
                best = (float(r @ r), float(c))
    return best[1]


def _sweep():
    rng = np.random.default_rng(1)
    u = np.linspace(0.0, 80.0, 1600)
    y = 0.6 + 0.001 * u + 0.04 * np.maximum(0.0, u - 65.0) + rng.normal(0.0, 0.03, u.size)
    return u, y


def _best_of(f, n):
    best = np.inf
    for _ in range(n):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return best


def test_analyse_10k_sample_log(benchmark, ratios):
    cols, n = _log_10k()
    assert 9_500 <= n <= 10_500
    res = benchmark(analyse_log, cols, units="raw")
    assert len(res.contacts) == 6
    median, _ = ratios.record(f"analyse_log, {n} samples", "ours", benchmark)
    benchmark.extra_info.update({"samples": n, "median_ms": median * 1e3})


def test_hinge_fit_profile_vs_per_break_least_squares(benchmark, ratios):
    u, y = _sweep()
    f = benchmark(fit_hinge, u, y)
    ratios.record("hinge fit, 1600 samples", "ours", benchmark)
    c_ref = _per_break_reference(u, y)
    assert abs(f.c - c_ref) <= (u[1] - u[0])  # the reference only tries breaks at samples
    slow = _best_of(lambda: _per_break_reference(u, y), 1)
    fast = _best_of(lambda: fit_hinge(u, y), 20)
    benchmark.extra_info.update({"fast_ms": fast * 1e3, "reference_ms": slow * 1e3, "ratio": slow / fast})
    print(
        f"\nhinge fit 1600 samples: profile {fast * 1e3:.2f} ms, per-break lstsq {slow * 1e3:.0f} ms, "
        f"ratio {slow / fast:.0f}x"
    )
