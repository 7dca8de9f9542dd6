"""What the component contract costs the haptic benches: each diagram beside the single numba
kernel it replaced (the kernels stay as the references of the equality tests).

Run: ``.venv/bin/python -m pytest benchmarks/bench_haptic_diagram.py -s`` (prints the ratios: the least CPU
time of repeated runs).

- The offset-circle tracking test (21 s simulated: 21,001 control periods of 20 plant substeps,
  421 tracker samples): ``simulate_tracking`` (trajectory source, PIDs, plant with one numba call
  per period, tracker, recorders) vs ``simulate_tracking_kernel``.
- The virtual wall at 1 N/mm (4.5 s simulated, 4,501 periods): ``simulate_wall`` vs
  ``simulate_wall_kernel``.

Each first checks that both give the same trajectories (bitwise, except the tracker's samples to
rounding), so the times compare equal work. Goal (issue 31): each diagram within 3x its kernel's time, with the
executor stepping every block at every period. Printed beside the goal, not asserted (2 shared cores).
"""

import time

import numpy as np

from trocar.sim.haptic.tracking import (
    TrackingConfig,
    simulate_tracking,
    simulate_tracking_kernel,
)
from trocar.sim.haptic.wall import WallConfig, simulate_wall, simulate_wall_kernel

GOAL = 3.0  # the diagram's time over its kernel's


def _best_of(f, n):
    """The least CPU time of ``n`` runs (``time.process_time``: what other processes take from the cores of a shared
    machine is not counted)."""
    best = np.inf
    for _ in range(n):
        t0 = time.process_time()
        f()
        best = min(best, time.process_time() - t0)
    return best


def test_tracking_diagram_vs_kernel(benchmark, ratios):
    cfg = TrackingConfig()
    a = simulate_tracking_kernel(cfg, np.random.default_rng(0))
    b = benchmark.pedantic(
        simulate_tracking, setup=lambda: ((cfg, np.random.default_rng(0)), {}), rounds=3, iterations=1
    )
    assert np.array_equal(a.q_enc, b.q_enc) and np.array_equal(a.tau_nm, b.tau_nm)
    assert np.max(np.abs(a.p_tracker - b.p_tracker)) < 1e-15
    t_kernel = _best_of(lambda: simulate_tracking_kernel(cfg, np.random.default_rng(0)), 5)
    t_diagram = _best_of(lambda: simulate_tracking(cfg, np.random.default_rng(0)), 3)
    line = ratios.report(
        f"haptic tracking, 21,001 periods: diagram {t_diagram * 1e3:.0f} ms ({t_diagram / 21001 * 1e6:.1f} us per "
        f"period), kernel {t_kernel * 1e3:.0f} ms; diagram / kernel",
        t_diagram / t_kernel,
        GOAL,
        lower_is_better=True,
    )
    print("\n" + line)


def test_wall_diagram_vs_kernel(benchmark, ratios):
    cfg = WallConfig()
    a = simulate_wall_kernel(cfg)
    b = benchmark.pedantic(simulate_wall, args=(cfg,), rounds=3, iterations=1)
    assert np.array_equal(a.penetration_m, b.penetration_m) and np.array_equal(a.work_j, b.work_j)
    t_kernel = _best_of(lambda: simulate_wall_kernel(cfg), 5)
    t_diagram = _best_of(lambda: simulate_wall(cfg), 3)
    line = ratios.report(
        f"haptic wall, 4,501 periods: diagram {t_diagram * 1e3:.0f} ms ({t_diagram / 4501 * 1e6:.1f} us per period), "
        f"kernel {t_kernel * 1e3:.0f} ms; diagram / kernel",
        t_diagram / t_kernel,
        GOAL,
        lower_is_better=True,
    )
    print("\n" + line)
