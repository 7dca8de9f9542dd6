"""Per-tick traces through the runner: the Trace contract, Parquet, selections, executors, resume, MCAP."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.runner import Trace, TrialOutput, read_trace, run_study, write_trace
from trocar.runner._run import parse_trial_selection

HERE = Path(__file__).resolve().parent
TOY = "trocar_trace_toy:STUDY"


@pytest.fixture(autouse=True)
def toy_on_path(monkeypatch):
    """The toy study importable here and in worker processes (forkserver and Dask inherit PYTHONPATH)."""
    monkeypatch.syspath_prepend(str(HERE))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(HERE), *filter(None, [os.environ.get("PYTHONPATH")])]))


def journal(out):
    return [json.loads(x) for x in (Path(out) / "trials.jsonl").read_text().splitlines()]


def test_trial_selection_all_first_none_lists_and_errors():
    assert parse_trial_selection("all", 4) == [0, 1, 2, 3]
    assert parse_trial_selection("first", 4) == [0] and parse_trial_selection("none", 4) == []
    assert parse_trial_selection("0,3-5,1", 8) == [0, 1, 3, 4, 5]
    assert parse_trial_selection(" 2 ", 3) == [2]
    for bad in ("8", "2-1", "a", "1,,2", "-1", "0-9"):
        with pytest.raises(ValidationError, match=r"--mcap-trials .*0\.\.7"):
            parse_trial_selection(bad, 8)


def test_the_trace_contract_refuses_ragged_or_untyped_columns():
    with pytest.raises(ValueError, match="rows"):
        Trace({"t_s": np.zeros(3), "a": np.zeros(2)}, {})
    with pytest.raises(ValueError, match="t_s"):
        Trace({"a": np.zeros(3)}, {})
    with pytest.raises(ValueError, match="kind"):
        Trace({"t_s": np.zeros(2), "o": np.array([{}, {}], dtype=object)}, {})
    with pytest.raises(ValueError, match="1-D"):
        Trace({"t_s": np.zeros((2, 2))}, {})
    tr = Trace.from_arrays(
        {"a": 1},
        {
            "t_s": [0.0, 1.0],
            "p": np.ones((2, 3)),
            "s": np.array(["x", None], dtype=object),
            "skip": None,
            "k": np.array([1, 2], dtype=np.int32),
        },
    )
    assert (
        list(tr.columns) == ["t_s", "p_x", "p_y", "p_z", "s", "k"]
        and tr.columns["s"].tolist() == ["x", "None"]
        and tr.columns["k"].dtype == np.int64
    )


def test_parquet_traces_round_trip_exactly_with_scene_and_meta(tmp_path):
    import trocar_trace_toy as toy

    tr = toy.toy_trace(3, np.random.default_rng(5), 200)
    path = write_trace(tmp_path / "traces" / "3.parquet", tr, {"trial_id": "3", "params": {"i": 3}})
    back, meta = read_trace(path)
    assert back.scene == tr.scene and meta == {"trial_id": "3", "params": {"i": 3}}
    assert list(back.columns) == list(tr.columns)
    for k, v in tr.columns.items():
        w = back.columns[k]
        assert w.dtype.kind == v.dtype.kind, k
        if v.dtype.kind == "f":
            assert np.array_equal(w, v, equal_nan=True), k  # Parquet float64 is lossless
        else:
            assert w.tolist() == v.tolist(), k
    assert not list(tmp_path.glob("traces/*.tmp*"))  # written atomically


def test_camera_frames_are_stored_beside_the_trace(tmp_path):
    rng = np.random.default_rng(0)
    frames = {
        "t_s": np.arange(4) / 30.0,
        "left": rng.integers(0, 255, (4, 3, 5), dtype=np.uint8),
        "surface_world": rng.normal(size=(4, 2, 2, 3)),
    }
    tr = Trace({"t_s": np.arange(10) / 144.0}, {"a": 1}, frames)
    path = write_trace(tmp_path / "t" / "1.parquet", tr)
    assert (tmp_path / "t" / "1.frames.npz").exists()
    back, _ = read_trace(path)
    assert set(back.frames) == set(frames) and all(
        np.array_equal(back.frames[k], v) and back.frames[k].dtype == v.dtype for k, v in frames.items()
    )
    write_trace(path, Trace(tr.columns, tr.scene))  # the same trial without frames: the old frames file goes
    assert not (tmp_path / "t" / "1.frames.npz").exists() and read_trace(path)[0].frames is None
    with pytest.raises(ValueError, match="frames"):
        Trace({"t_s": np.zeros(2)}, {}, {"t_s": np.zeros(3), "left": np.zeros((2, 4))})


def test_runner_writes_the_traces_asked_for_and_the_records_do_not_change(tmp_path):
    plain = run_study(TOY, tmp_path / "plain", executor="inprocess")
    traced = run_study(TOY, tmp_path / "traced", executor="inprocess", traces="0,2-3")
    assert sorted(p.stem for p in (tmp_path / "traced" / "traces").glob("*.parquet")) == ["0", "2", "3"]
    assert not (tmp_path / "plain" / "traces").exists()
    strip = lambda rows: [{k: v for k, v in r.items() if k != "duration_s"} for r in rows]
    assert strip(plain.rows) == strip(traced.rows)
    # the stored trace is the trial's own: re-run it alone
    import trocar_trace_toy as toy

    from trocar.runner import trial_rng

    out = toy.STUDY.trial({"i": 2, **toy.STUDY.options}, trial_rng(0, (2,)), trace=True)
    assert isinstance(out, TrialOutput)
    back, meta = read_trace(tmp_path / "traced" / "traces" / "2.parquet")
    assert (
        meta["index"] == 2
        and meta["study"] == "trace-toy"
        and meta["columns"] == toy.COLUMNS
        and meta["run"]["seed"] == 0
    )
    for k, v in out.trace.columns.items():
        assert (
            np.array_equal(back.columns[k], v, equal_nan=True)
            if v.dtype.kind == "f"
            else back.columns[k].tolist() == v.tolist()
        )
    manifest = json.loads((tmp_path / "traced" / "manifest.json").read_text())
    assert {"traces/0.parquet", "traces/2.parquet", "traces/3.parquet"} <= set(manifest["files"])


def test_traces_through_the_pool_and_dask_equal_the_in_process_ones(tmp_path):
    run_study(TOY, tmp_path / "a", executor="inprocess", traces="all")
    run_study(TOY, tmp_path / "b", executor="pool", workers=2, traces="all")
    pytest.importorskip("distributed", reason="dask.distributed not installed (pip install 'trocar[cluster]')")
    run_study(TOY, tmp_path / "c", executor="dask", workers=1, traces="1")
    for other, ids in (("b", ["0", "1", "2", "3"]), ("c", ["1"])):
        for tid in ids:
            ta, ma = read_trace(tmp_path / "a" / "traces" / f"{tid}.parquet")
            tb, mb = read_trace(tmp_path / other / "traces" / f"{tid}.parquet")
            assert list(ta.columns) == list(tb.columns) and ta.scene == tb.scene and ma["params"] == mb["params"]
            for k, v in ta.columns.items():  # the same machine and code: the same bits (NaN where NaN)
                assert np.array_equal(v, tb.columns[k], equal_nan=v.dtype.kind == "f"), (other, tid, k)


def test_a_study_without_traces_or_a_bad_selection_is_refused_before_any_trial(tmp_path):
    with pytest.raises(ValidationError, match="declares none"):
        run_study("trocar.runner._selftest:NOOP", tmp_path / "n", executor="inprocess", traces="all")
    with pytest.raises(ValidationError, match="--traces"):
        run_study(TOY, tmp_path / "x", executor="inprocess", traces="9")
    with pytest.raises(ValidationError, match="--mcap with --mcap-trials"):
        run_study(TOY, tmp_path / "x", executor="inprocess", mcap_trials="first")
    assert not (tmp_path / "x" / "trials.jsonl").exists() and not (tmp_path / "n" / "trials.jsonl").exists()


def test_resume_keeps_finished_trials_and_reruns_one_only_for_a_missing_trace(tmp_path):
    out = tmp_path / "r"
    run_study(TOY, out, executor="inprocess", traces="0", options={"fail": [3]}, retries=0)
    first = journal(out)
    t0 = (out / "traces" / "0.parquet").stat().st_mtime_ns
    # same arguments (so a resume), now asking for traces of 0 and 1: 1 runs again for its trace, 3 (failed) runs again
    res = run_study(TOY, out, executor="inprocess", traces="0-1", options={"fail": [3]}, retries=0)
    assert res.resumed == 3
    second = journal(out)
    assert [e for e in second if e.get("trial_id") in ("0", "1", "2")] == [
        e for e in first if e.get("trial_id") in ("0", "1", "2")
    ]
    assert (out / "traces" / "0.parquet").stat().st_mtime_ns == t0  # kept
    assert (out / "traces" / "1.parquet").exists()
    manifest = json.loads((out / "manifest.json").read_text())
    assert {"traces/0.parquet", "traces/1.parquet"} <= set(manifest["files"])
