"""Servo-tick cost of FlexibleShaft.fit + jacobian beside the solve_bvp reference elastica.

Run: ``.venv/bin/python -m pytest benchmarks/bench_flexible.py -s``. Targets (set when the model was written): fit + jacobian
median < 20 us and p99 < 50 us on the 2-core machine. pytest-benchmark reports the median; the p99
comes from a separate loop of single-call timings (printed, and stored in ``extra_info``).
"""

import time

import numpy as np
import pytest

from trocar.geometry import matrix_from_euler_xyz
from trocar.instruments import FlexibleShaft, flexural_rigidity
from trocar.instruments.elastica import elastica_measurements, linear_port_force_for_deflection, solve_elastica

L = 0.6
EI = flexural_rigidity(193e9, 2.38e-3)
A = 0.7 * L
F = linear_port_force_for_deflection(L, EI, A, 0.015)
SOL = solve_elastica(L, EI, A, F)
M = elastica_measurements(SOL, np.array([0.1, -0.05, 0.3]), matrix_from_euler_xyz([0.3, -0.4, 1.2]))
RESULTS: dict[str, float] = {}


def percentiles_us(fn, n=20000, warmup=500):
    for _ in range(warmup):
        fn()
    t = np.empty(n)
    clock = time.perf_counter_ns
    for i in range(n):
        t0 = clock()
        fn()
        t[i] = clock() - t0
    return float(np.median(t)) / 1e3, float(np.percentile(t, 99)) / 1e3


@pytest.mark.parametrize("mode", ["p_port", "p_tip", "p_tip+port_prior"])
@pytest.mark.parametrize("correction", ["arclength", "cantilever"])
def test_fit_plus_jacobian(benchmark, mode, correction):
    shaft = FlexibleShaft(L, EI, length_correction=correction)
    if mode == "p_tip+port_prior":  # Flex-Track's fit: the known port as a prior on a (docs/flexion-model.md)
        ref = dict(p_tip=M.p_tip, p_port=M.p_port, port_sigma_m=0.0075, tangent_noise_rad=0.00056)
    else:
        ref = {mode: getattr(M, mode)}

    def tick():
        return shaft.jacobian(shaft.fit(M.p_wrist, M.wrist_direction, M.tip_direction, **ref))

    tick()  # load the numba kernels before timing
    J = benchmark(tick)
    assert J.shape == (3, 3)
    med, p99 = percentiles_us(tick)
    benchmark.extra_info.update(median_us=med, p99_us=p99)
    RESULTS[f"{correction}/{mode}"] = med
    print(f"\nfit+jacobian {correction:10s} {mode}: median {med:.2f} us, p99 {p99:.2f} us (targets 20 / 50 us)")


def test_reference_elastica_solve_bvp(benchmark):
    sol = benchmark.pedantic(solve_elastica, args=(L, EI, A, F), rounds=15, iterations=1, warmup_rounds=1)
    assert sol.chord_length < L
    t = []
    for _ in range(15):
        t0 = time.perf_counter_ns()
        solve_elastica(L, EI, A, F)
        t.append(time.perf_counter_ns() - t0)
    med = float(np.median(t)) / 1e3
    RESULTS["reference"] = med
    print(f"\nreference elastica (solve_bvp): median {med / 1e3:.2f} ms")
    for key, val in RESULTS.items():
        if key != "reference":
            print(f"speed ratio reference / fit+jacobian ({key}): {med / val:.0f}x")
