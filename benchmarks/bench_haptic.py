"""Benchmarks of the haptic-interface hot paths, each beside a plain per-pose reference.

Run: ``.venv/bin/python -m pytest benchmarks/bench_haptic.py`` (add ``-s`` to see the ratios).

- Condition-number map over the full 1 deg grid of Table 1 (121 x 121 = 14,641 poses):
  closed-form singular values vs ``np.linalg.cond`` of the 3x3 block per pose.
  Target: < 10 ms, >= 50x.
- Torque scan (eq. (19)-(20)) at 1 deg for five roll angles (73,205 poses): closed form vs a
  per-pose ``|J3|^T m``. Target: < 50 ms, >= 50x.
"""

import time

import numpy as np

from trocar.devices.haptic import (
    TABLE1_WORKSPACE,
    condition_number_map,
    rotation_jacobian,
    torque_scan,
    torque_scan_loop,
)


def _cond_loop():
    Q1, Q2 = TABLE1_WORKSPACE.grid(1.0)
    out = np.empty(Q1.shape)
    for i in range(Q1.shape[0]):
        for j in range(Q1.shape[1]):
            J = rotation_jacobian(np.array([Q1[i, j], Q2[i, j], 0.0]))
            out[i, j] = np.linalg.cond(J)
    return out


def _best_of(f, n):
    best = np.inf
    for _ in range(n):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return best


def test_condition_map_fast(benchmark):
    cm = benchmark(condition_number_map, TABLE1_WORKSPACE, 1.0)
    assert cm.kappa.size == 14641


def test_condition_map_reference_loop(benchmark):
    out = benchmark.pedantic(_cond_loop, rounds=2, iterations=1)
    assert out.shape == (121, 121)


def test_condition_map_ratio(benchmark, ratios):
    fast = _best_of(lambda: condition_number_map(TABLE1_WORKSPACE, 1.0), 20)
    t0 = time.perf_counter()
    ref_out = _cond_loop()
    slow = time.perf_counter() - t0
    # closed form: ~1e-9 relative where two singular values coincide (q2 = 0), ~1e-15 elsewhere
    assert np.max(np.abs(condition_number_map().kappa / ref_out - 1)) < 1e-8
    ratio = slow / fast
    benchmark.extra_info.update({"fast_ms": fast * 1e3, "loop_ms": slow * 1e3, "ratio": ratio})
    name = f"condition map, 14,641 poses: closed form {fast * 1e3:.2f} ms, per-pose np.linalg.cond {slow * 1e3:.0f} ms"
    print("\n" + ratios.report(name + "; speed-up", ratio, 50.0))
    benchmark.pedantic(lambda: None, rounds=1)


def test_torque_scan_fast(benchmark):
    scan = benchmark(torque_scan)
    assert scan.tau_nm.shape == (5, 121, 121, 3)


def test_torque_scan_ratio(benchmark, ratios):
    fast = _best_of(torque_scan, 10)
    t0 = time.perf_counter()
    ref = torque_scan_loop()
    slow = time.perf_counter() - t0
    assert np.max(np.abs(torque_scan().tau_nm - ref)) < 1e-12
    ratio = slow / fast
    benchmark.extra_info.update({"fast_ms": fast * 1e3, "loop_ms": slow * 1e3, "ratio": ratio})
    name = f"torque scan, 5 x 14,641 poses: closed form {fast * 1e3:.2f} ms, per-pose loop {slow * 1e3:.0f} ms"
    print("\n" + ratios.report(name + "; speed-up", ratio, 50.0))
    benchmark.pedantic(lambda: None, rounds=1)
