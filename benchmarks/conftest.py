"""Shared benchmark helpers: record each benchmark's timings and print ours-vs-reference ratios.

Usage in a benchmark::

    def test_ours(benchmark, ratios):
        benchmark(fn)
        ratios.record("rigid jacobian + step", "ours", benchmark)

At the end of the run a table prints, per group, the median and p99 of each role and the
ratio ``reference median / ours median``.
"""

from __future__ import annotations

import numpy as np
import pytest


class _Ratios:
    def __init__(self):
        self.rows: dict[str, dict[str, tuple[float, float]]] = {}

    def record(self, group: str, role: str, benchmark) -> tuple[float, float]:
        if benchmark.stats is None:  # --benchmark-disable: each function ran once, untimed
            return float("nan"), float("nan")
        data = np.asarray(benchmark.stats.stats.data, dtype=float)
        median, p99 = float(np.median(data)), float(np.percentile(data, 99))
        self.rows.setdefault(group, {})[role] = (median, p99)
        return median, p99


_RATIOS = _Ratios()


@pytest.fixture(scope="session")
def ratios() -> _Ratios:
    return _RATIOS


def _fmt(seconds: float) -> str:
    for unit, scale in (("s", 1.0), ("ms", 1e-3), ("us", 1e-6)):
        if seconds >= scale:
            return f"{seconds / scale:.3g} {unit}"
    return f"{seconds / 1e-9:.3g} ns"


def pytest_terminal_summary(terminalreporter):
    if not _RATIOS.rows:
        return
    tr = terminalreporter
    tr.section("trocar: ours vs reference (median, p99)")
    for group, roles in _RATIOS.rows.items():
        parts = [f"{role}: median {_fmt(m)}, p99 {_fmt(p)}" for role, (m, p) in roles.items()]
        line = f"{group}: " + "; ".join(parts)
        if "ours" in roles and "reference" in roles:
            line += f"; speed-up x{roles['reference'][0] / roles['ours'][0]:.1f}"
        tr.write_line(line)
