"""The streamed per-tick table (``TableStream``): rows reach ``<name>.arrows`` in batches as they are appended,
``close`` writes the final ``<name>.parquet`` (the same schema as a trace's table), a stream cut by a kill reads
back to its last complete batch, and a run directory whose holder was killed is marked ``crashed`` by the next
opener, with its streamed table converted and nothing deleted."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from trocar.errors import RunDirectoryError, ValidationError
from trocar.runner import (
    RunDirectory,
    RunDirectoryLock,
    TableStream,
    Trace,
    read_table_stream,
    recover_run_directory,
)

COLUMNS = ("t_s", "p_tip_world", "state", "hold", "count")
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def _row(i):
    return (i * 1e-3, np.array([i, 2.0 * i, -1.0]), "ok" if i % 2 else "hold", bool(i % 3 == 0), i)


def _trace_table(rows):
    """What today's ``RunDirectory.write_table(name, trace.columns)`` writes for these rows."""
    arrays = {name: [r[k] for r in rows] for k, name in enumerate(COLUMNS)}
    arrays["p_tip_world"] = np.array(arrays["p_tip_world"]).reshape(-1, 3)
    arrays["state"] = np.array(arrays["state"], dtype=object)
    trace = Trace.from_arrays({}, arrays)
    return pa.table({k: np.asarray(v) for k, v in trace.columns.items()})


def test_close_writes_the_parquet_of_a_trace_and_removes_the_stream(tmp_path):
    rows = [_row(i) for i in range(1000)]
    st = TableStream(tmp_path, "ticks", COLUMNS, interval_s=0.05)
    for r in rows[:600]:
        st.append(r)
    assert st.flush() == 600 and st.batches == 1
    for r in rows[600:]:
        st.append(r)
    got = read_table_stream(tmp_path / "ticks.arrows")
    assert not got.complete and len(got) >= 600  # still open: no end-of-stream marker yet
    path = st.close()
    table = pq.read_table(path)
    want = _trace_table(rows)
    assert table.schema.equals(want.schema, check_metadata=True) and table.equals(want)
    assert not (tmp_path / "ticks.arrows").exists() and st.rows == rows


def test_close_with_the_callers_table_in_a_run_directory(tmp_path):
    run = RunDirectory(tmp_path / "run", command="t", config={}, seed=0)
    st = TableStream(run, "ticks", COLUMNS)
    assert "ticks.arrows" in json.loads((run.path / "manifest.json").read_text())["files"]
    for i in range(10):
        st.append(_row(i))
    final = {"t_s": np.arange(10) * 1e-3, "derived": np.ones(10)}
    st.close(final)
    assert pq.read_table(run.path / "ticks.parquet").column_names == ["t_s", "derived"]
    assert "ticks.parquet" in run.manifest["files"] and "ticks.arrows" not in run.manifest["files"]
    run.finish("ok")


def test_keep_rows_false_drops_written_rows_and_still_closes_complete(tmp_path):
    st = TableStream(tmp_path, "t", COLUMNS, keep_rows=False)
    for i in range(300):
        st.append(_row(i))
        if i % 100 == 99:
            st.flush()
    assert len(st.rows) == 0 and len(st) == 300
    table = pq.read_table(st.close())
    assert table.column("count").to_pylist() == list(range(300))


def test_a_stream_cut_inside_a_batch_reads_back_to_its_last_complete_batch(tmp_path):
    st = TableStream(tmp_path, "t", COLUMNS)
    sizes = []
    for b in range(4):
        for i in range(100):
            st.append(_row(100 * b + i))
        st.flush()
        sizes.append(os.path.getsize(st.path))
    data = st.path.read_bytes()
    cut = tmp_path / "cut.arrows"
    cut.write_bytes(data[: sizes[2] + 50])  # inside the fourth batch
    got = read_table_stream(cut)
    assert not got.complete and got.batches == 3 and got.table.column("count").to_pylist() == list(range(300))
    cut.write_bytes(data[: sizes[1]])  # exactly between two batches
    got = read_table_stream(cut)
    assert not got.complete and len(got) == 200 and got.cut_reason
    cut.write_bytes(b"")
    got = read_table_stream(cut)
    assert len(got) == 0 and "0 bytes" in got.cut_reason
    cut.write_bytes(data[:20])  # inside the schema
    assert len(read_table_stream(cut)) == 0
    st.close()


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"name": "../x"}, "name"),
        ({"columns": ()}, "columns"),
        ({"columns": ("a", "a")}, "columns"),
        ({"interval_s": 2.0}, r"interval_s in \(0, 1\]"),
    ],
)
def test_bad_arguments_name_themselves(tmp_path, kw, needle):
    args = {"name": "t", "columns": COLUMNS, **kw}
    with pytest.raises(ValidationError, match=needle):
        TableStream(tmp_path, args.pop("name"), args.pop("columns"), **args)


def test_a_row_of_the_wrong_length_stops_the_stream_not_the_caller(tmp_path):
    st = TableStream(tmp_path, "t", COLUMNS)
    st.append((1.0, 2.0))
    assert st.flush() == 0 and "Expected rows of 5 values" in st.error
    st.append(_row(1))  # the caller's loop goes on
    with pytest.raises(RunDirectoryError, match="stopped"):
        st.close({"t_s": [1.0]})
    assert (tmp_path / "t.parquet").exists()  # the final table was still written


# -- a run killed while it streams -------------------------------------------------------------------------------

_CHILD = """
import sys, time
import numpy as np
from trocar.runner import RunDirectory, TableStream
run = RunDirectory(sys.argv[1], command="child", config={}, seed=0)
st = TableStream(run, "ticks", ("t_s", "p_world", "state", "ok"))
t0 = time.monotonic()
i = 0
while True:
    t = time.monotonic() - t0
    st.append((t, np.array([t, 0.0, 1.0]), "running", True))
    if i == 0:
        print("started", flush=True)
    i += 1
    time.sleep(1 / 500)
"""


def _killed_child(out, run_s):
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(out)], stdout=subprocess.PIPE, text=True, env=ENV)
    assert proc.stdout.readline().strip() == "started"
    time.sleep(run_s)
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    return proc


def test_a_sigkilled_run_keeps_its_rows_and_the_next_opener_marks_it_crashed(tmp_path):
    out = tmp_path / "run"
    _killed_child(out, 5.0)
    assert json.loads((out / "manifest.json").read_text())["status"] == "running"
    got = read_table_stream(out / "ticks.arrows")
    t = np.asarray(got.table.column("t_s"))
    assert not got.complete and t[-1] - t[0] >= 4.0, (t[0], t[-1])  # at most 1 s lost (0.5 s batches)
    # the next verb that takes the directory
    lock = RunDirectoryLock(out, command="next")
    m = json.loads((out / "manifest.json").read_text())
    assert lock.found_status == "crashed" and m["status"] == "crashed"
    assert m["crashed"]["holder"].startswith("pid ") and "child" in m["crashed"]["holder"]
    assert m["crashed"]["streams"]["ticks.arrows"]["rows"] == len(got) and "ticks.parquet" in m["files"]
    table = pq.read_table(out / "ticks.parquet")
    assert table.num_rows == len(got) and table.column_names == [
        "t_s",
        "p_world_x",
        "p_world_y",
        "p_world_z",
        "state",
        "ok",
    ]
    assert (out / "ticks.arrows").exists()  # nothing deleted
    lock.release()
    # a new run in the directory records what it found
    run = RunDirectory(out, command="again", config={}, seed=0)
    assert run.manifest["previous_run"]["status"] == "crashed"
    run.finish("ok")


def test_recover_run_directory_leaves_a_live_holder_alone_and_marks_a_dead_one(tmp_path):
    out = tmp_path / "run"
    assert recover_run_directory(out) is None and not out.exists()  # nothing created where there is no run
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(out)], stdout=subprocess.PIPE, text=True, env=ENV)
    try:
        assert proc.stdout.readline().strip() == "started"
        before = (out / "manifest.json").read_bytes()
        assert recover_run_directory(out) == "running"
        assert (out / "manifest.json").read_bytes() == before and "child" in (out / ".lock").read_text()
        time.sleep(1.2)  # a batch or two on disk
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    assert recover_run_directory(out) == "crashed"
    assert json.loads((out / "manifest.json").read_text())["status"] == "crashed"
    assert (out / ".lock").read_text() == "" and (out / "ticks.parquet").exists()
    assert recover_run_directory(out) == "crashed"  # idempotent
    with RunDirectoryLock(out) as lock:
        assert lock.found_status == "crashed"


def test_a_finished_run_is_not_marked_and_a_released_lock_is_not_a_crash_record(tmp_path):
    run = RunDirectory(tmp_path / "r", command="t", config={}, seed=0)
    run.finish("ok")
    assert recover_run_directory(tmp_path / "r") == "ok"
    assert "crashed" not in json.loads((tmp_path / "r" / "manifest.json").read_text())


def test_the_rows_of_a_stream_read_back_as_they_were_appended(tmp_path):
    st = TableStream(tmp_path, "t", COLUMNS)
    rows = [_row(i) for i in range(50)]
    for r in rows:
        st.append(r)
    st.flush()
    back = read_table_stream(st.path).rows()
    assert len(back) == 50 and all(
        a[0] == b[0] and np.array_equal(a[1], b[1]) and a[2:] == b[2:] for a, b in zip(back, rows)
    )
    st.close()
