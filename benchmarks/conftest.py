"""Shared benchmark helpers: record each benchmark's timings and print ours-vs-reference ratios beside their goals.

Usage in a benchmark::

    def test_ours(benchmark, ratios):
        benchmark(fn)
        ratios.record("rigid jacobian + step", "ours", benchmark, goal=1.5)

``goal`` is the speed-up ``reference median / ours median`` the benchmark aims at (any of the group's records may
give it). At the end of the run a table prints, per group, the median and p99 of each role, the ratio and its goal
("met" or "MISSED"). A ratio measured by hand (two timed loops in one test) prints the same way through
``ratios.report(name, ratio, goal)``, and ``ratios.interleaved`` measures one (ours and the reference alternated,
least CPU time). Goals are printed, not asserted: the machine is shared and noisy, so a ratio is read in one run
beside the others, not gated on (and ``pytest benchmarks`` passes with a goal missed, saying so).
"""

from __future__ import annotations

import time

import numpy as np
import pytest


def goal_line(name: str, ratio: float, goal: float, *, lower_is_better: bool = False, unit: str = "x") -> str:
    """``"<name>: x<ratio> (goal x<goal>: met)"``; ``lower_is_better`` for a cost ratio (ours / reference <= goal)."""
    met = ratio <= goal if lower_is_better else ratio >= goal
    sign = "<=" if lower_is_better else ">="
    return f"{name}: {unit}{ratio:.2f} (goal {sign} {unit}{goal:g}: {'met' if met else 'MISSED'})"


class _Ratios:
    def __init__(self):
        self.rows: dict[str, dict[str, tuple[float, float]]] = {}
        self.goals: dict[str, float] = {}
        self.lines: list[str] = []

    def record(self, group: str, role: str, benchmark, goal: float | None = None) -> tuple[float, float]:
        if goal is not None:
            self.goals[group] = goal
        if benchmark.stats is None:  # --benchmark-disable: each function ran once, untimed
            return float("nan"), float("nan")
        data = np.asarray(benchmark.stats.stats.data, dtype=float)
        median, p99 = float(np.median(data)), float(np.percentile(data, 99))
        self.rows.setdefault(group, {})[role] = (median, p99)
        return median, p99

    def interleaved(self, name: str, ours, reference, goal: float, *, rounds: int, repeat: int = 1) -> str:
        """Time ``ours`` and ``reference`` alternately ``rounds`` times each (``repeat`` calls per timing) in this
        process's CPU time (``time.process_time``: what another process takes from the cores is not counted) and
        report ``min(reference) / min(ours)`` beside ``goal`` (a speed-up). On a shared, loaded machine the minimum
        of alternated timings moves far less than two medians taken in turn; both are printed."""
        ours(), reference()  # warm (numba's cache, first-call allocations)
        t_ours = t_ref = float("inf")
        for _ in range(rounds):
            for f, which in ((ours, 0), (reference, 1)):
                t0 = time.process_time()
                for _ in range(repeat):
                    f()
                dt = (time.process_time() - t0) / repeat
                if which == 0:
                    t_ours = min(t_ours, dt)
                else:
                    t_ref = min(t_ref, dt)
        label = (
            f"{name} (interleaved, CPU time, min of {rounds}: ours {_fmt(t_ours)}, reference {_fmt(t_ref)}); speed-up"
        )
        return self.report(label, t_ref / t_ours, goal)

    def report(self, name: str, ratio: float, goal: float, *, lower_is_better: bool = False) -> str:
        """A ratio measured by hand: its :func:`goal_line`, kept for the end-of-run table and returned to print."""
        text = goal_line(name, ratio, goal, lower_is_better=lower_is_better)
        self.lines.append(text)
        return text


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
    if not _RATIOS.rows and not _RATIOS.lines:
        return
    tr = terminalreporter
    tr.section("trocar: ours vs reference (median, p99; speed-up = reference / ours)")
    for group, roles in _RATIOS.rows.items():
        parts = [f"{role}: median {_fmt(m)}, p99 {_fmt(p)}" for role, (m, p) in roles.items()]
        line = f"{group}: " + "; ".join(parts)
        if "ours" in roles and "reference" in roles:
            ratio = roles["reference"][0] / roles["ours"][0]
            goal = _RATIOS.goals.get(group)
            line += "; " + (goal_line("speed-up", ratio, goal) if goal is not None else f"speed-up x{ratio:.2f}")
        tr.write_line(line)
    for text in _RATIOS.lines:
        tr.write_line(text)
