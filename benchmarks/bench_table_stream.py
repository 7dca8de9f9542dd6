"""The streamed per-tick table's cost in the control loop (``TableStream.append``) beside a plain ``list.append``
(the reference: what ``trocar live`` did before, holding every row in memory), and the background thread's cost
per batch (the time it holds the GIL turning rows into one Arrow record batch).

Target: ``append`` well under 5 us per call (a 1 kHz loop's budget is 1 ms).

Run: ``.venv/bin/python -m pytest benchmarks/bench_table_stream.py -q -s``
"""

import numpy as np
import pytest

from trocar.bench import LIVE_COLUMNS  # trocar live's ticks table
from trocar.runner import TableStream
from trocar.runner._table_stream import _batch


def _row(t=0.0):
    v = np.array([t, 1.0, 2.0])
    return (t, t, t, float("nan"), v, v, v, v, v, v, v, "none", "ok", "", False, "ok", 1.5, False)


@pytest.fixture
def stream(tmp_path):
    # the table's first 18 columns (7 of them 3-vectors), which _row fills; bounded memory over the benchmark's rounds
    st = TableStream(tmp_path, "ticks", LIVE_COLUMNS[:18], keep_rows=False)
    yield st
    st.close()


def test_append_streamed(benchmark, ratios, stream):
    row = _row()
    benchmark.pedantic(stream.append, args=(row,), rounds=200_000, iterations=1, warmup_rounds=1000)
    median, p99 = ratios.record("ticks row append (18 columns)", "ours", benchmark)
    print(f"\nTableStream.append: median {median * 1e9:.0f} ns, p99 {p99 * 1e9:.0f} ns (target << 5 us)")


def test_append_list_reference(benchmark, ratios):
    rows = []
    row = _row()
    benchmark.pedantic(rows.append, args=(row,), rounds=200_000, iterations=1, warmup_rounds=1000)
    ratios.record("ticks row append (18 columns)", "reference", benchmark)


@pytest.mark.parametrize("n", [72, 500])
def test_background_batch(benchmark, ratios, stream, n):
    """One batch as the thread writes it: 72 rows (0.5 s at 144 Hz) or 500 (0.5 s at 1 kHz)."""
    stream.append(_row())
    stream.flush()  # the kinds and the schema
    rows = [_row(i * 1e-3) for i in range(n)]
    benchmark(lambda: _batch(rows, stream._kinds, stream._schema).serialize())
    median, _ = ratios.record(f"ticks batch of {n} rows (background thread)", "ours", benchmark)
    print(f"\nbatch of {n} rows: {median * 1e3:.2f} ms ({median / n * 1e6:.2f} us per row)")
