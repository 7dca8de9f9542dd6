"""The study runner: executors agree bit for bit, failures are retried and recorded, timeouts,
resume after an interruption, report rebuild."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from trocar.errors import StudyError, ValidationError
from trocar.runner import expand_grid, rebuild_report, run_study, trial_rng
from trocar.runner._execute import execute_trial

CPU = "trocar.runner._selftest:CPU"
FLAKY = "trocar.runner._selftest:FLAKY"


def records(out):
    t = pq.read_table(Path(out) / "records.parquet").to_pylist()
    return [{k: v for k, v in r.items() if k not in ("duration_s",)} for r in t]


def test_grid_is_row_major_and_rngs_depend_only_on_seed_and_coords():
    trials = expand_grid({"a": [1, 2], "b": ["x", "y", "z"]}, {"opt": 3})
    assert [t.trial_id for t in trials] == ["0-0", "0-1", "0-2", "1-0", "1-1", "1-2"]
    assert trials[4].params == {"a": 2, "b": "y", "opt": 3}
    assert trial_rng(5, (1, 2)).random() == trial_rng(5, (1, 2)).random()
    assert trial_rng(5, (1, 2)).random() != trial_rng(5, (2, 1)).random()
    assert trial_rng(5, (1, 2)).random() != trial_rng(6, (1, 2)).random()
    with pytest.raises(StudyError, match="at least one value"):
        expand_grid({"a": []})
    with pytest.raises(StudyError, match="distinct from option"):
        expand_grid({"a": [1]}, {"a": 2})
    with pytest.raises(StudyError, match="bool, int, float, str or None"):
        expand_grid({"a": [[1, 2]]})


def test_a_single_trial_rerun_alone_gives_the_same_record(tmp_path):
    run = run_study(CPU, tmp_path / "r", executor="inprocess", options={"n": 4, "work": 50}, seed=11)
    row = run.rows[2]
    again = execute_trial(CPU, 11, (2,), {"i": 2, "n": 4, "work": 50})
    assert again["ok"] and again["record"]["eigenvalue"] == row["eigenvalue"] and again["record"]["draw"] == row["draw"]


def test_in_process_pool_and_dask_local_cluster_agree_bit_for_bit(tmp_path):
    opts = {"n": 12, "work": 200}
    a = run_study(CPU, tmp_path / "inproc", executor="inprocess", options=opts, seed=4)
    b = run_study(CPU, tmp_path / "pool", executor="pool", workers=2, options=opts, seed=4)
    c = run_study(
        CPU, tmp_path / "dask", executor="dask", workers=2, options=opts, seed=4
    )  # a real distributed.LocalCluster
    assert a.summary == b.summary == c.summary
    for col in ("eigenvalue", "draw"):
        va = [r[col] for r in records(tmp_path / "inproc")]
        assert va == [r[col] for r in records(tmp_path / "pool")] == [r[col] for r in records(tmp_path / "dask")]
    s_in = json.loads((tmp_path / "inproc" / "summary.json").read_text())
    s_dask = json.loads((tmp_path / "dask" / "summary.json").read_text())
    assert s_in == s_dask
    manifest = json.loads((tmp_path / "dask" / "manifest.json").read_text())
    assert manifest["config"]["executor"] == "dask" and manifest["config"]["cluster"]["workers"] == 2


@pytest.mark.parametrize("executor", ["inprocess", "pool", "dask"])
def test_a_failing_trial_is_retried_once_then_recorded_and_the_study_finishes(tmp_path, executor):
    run = run_study(FLAKY, tmp_path / "f", executor=executor, workers=2, options={"n": 5, "fail": [3]})
    assert run.failed == 1 and run.total == 5 and run.summary["count"] == 4
    rows = {r["trial_id"]: r for r in records(tmp_path / "f")}
    assert rows["3"]["status"] == "failed" and rows["3"]["attempts"] == 2
    assert "RuntimeError: trial 3 fails by design" in rows["3"]["error"]
    assert "Traceback" in rows["3"]["traceback"]
    assert rows["0"]["status"] == "ok" and rows["0"]["attempts"] == 1
    assert run.summary["trials"] == {"total": 5, "failed": 1}
    assert "Failed trials" in (tmp_path / "f" / "report.html").read_text()


def test_a_transient_failure_succeeds_on_retry(tmp_path):
    markers = tmp_path / "markers"
    markers.mkdir()
    run = run_study(FLAKY, tmp_path / "t", executor="pool", workers=2, options={"n": 4, "fail_once_dir": str(markers)})
    assert run.failed == 0
    assert all(r["attempts"] == 2 for r in records(tmp_path / "t"))


@pytest.mark.parametrize("executor", ["inprocess", "pool"])
def test_a_hanging_trial_times_out_and_the_rest_complete(tmp_path, executor):
    t0 = time.perf_counter()
    run = run_study(FLAKY, tmp_path / "h", executor=executor, workers=2, retries=0, options={"n": 4, "hang": [1]})
    assert time.perf_counter() - t0 < 30
    rows = {r["trial_id"]: r for r in records(tmp_path / "h")}
    assert rows["1"]["status"] == "failed" and "TrialTimeout" in rows["1"]["error"]
    assert [rows[k]["status"] for k in ("0", "2", "3")] == ["ok"] * 3
    assert run.failed == 1


def test_interrupted_run_resumes_from_the_records_on_disk(tmp_path):
    out = tmp_path / "resume"
    cmd = [
        sys.executable,
        "-m",
        "trocar",
        "reproduce",
        FLAKY,
        "--out",
        str(out),
        "--in-process",
        "--option",
        "n=12",
        "--option",
        "sleep_s=0.25",
        "--seed",
        "2",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    journal = out / "trials.jsonl"
    deadline = time.time() + 60
    while time.time() < deadline:
        if journal.exists() and len(journal.read_text().splitlines()) >= 4:  # header + 3 trials
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_before = len(journal.read_text().splitlines()) - 1
    assert 3 <= done_before < 12
    assert not (out / "records.parquet").exists()
    run = run_study(FLAKY, out, executor="inprocess", options={"n": 12, "sleep_s": 0.25}, seed=2)
    assert run.resumed == done_before and run.total == 12 and run.failed == 0
    fresh = run_study(FLAKY, tmp_path / "fresh", executor="pool", options={"n": 12, "sleep_s": 0.0}, seed=2)
    assert [r["draw"] for r in run.rows] == [r["draw"] for r in fresh.rows]


def test_resume_refuses_a_directory_of_another_run(tmp_path):
    run_study(CPU, tmp_path / "x", executor="inprocess", options={"n": 2, "work": 10}, seed=1)
    with pytest.raises(ValueError, match="same study and arguments"):
        run_study(CPU, tmp_path / "x", executor="inprocess", options={"n": 2, "work": 10}, seed=2)


def test_report_rebuilds_from_records_alone(tmp_path):
    run = run_study(CPU, tmp_path / "rep", executor="inprocess", options={"n": 3, "work": 10})
    (tmp_path / "rep" / "report.html").unlink()
    (tmp_path / "rep" / "summary.json").unlink()
    path, _ = rebuild_report(tmp_path / "rep")
    page = path.read_text()
    assert "<h1>trocar reproduce selftest-cpu</h1>" in page and "Manifest" in page
    assert json.loads((tmp_path / "rep" / "summary.json").read_text()) == json.loads(json.dumps(run.summary))


def test_bad_options_and_executor(tmp_path):
    with pytest.raises(ValueError, match="option of study 'selftest-cpu'"):
        run_study(CPU, tmp_path / "b", options={"nope": 1})
    with pytest.raises(ValueError, match="executor in"):
        run_study(CPU, tmp_path / "b", executor="threads")
    with pytest.raises(ValueError, match="Unknown study 'nope'; available studies"):
        run_study("nope", tmp_path / "b")


def test_paired_axes_share_random_numbers_and_the_rest_do_not():
    trials = expand_grid({"controller": ["x", "y"], "subject": [0, 1, 2]}, paired_axes=("controller",))
    by = {(t.params["controller"], t.params["subject"]): t for t in trials}
    assert [t.coords for t in trials][:2] == [(0, 0), (0, 1)]
    assert by["y", 2].rng_coords == (0, 2) and by["y", 2].coords == (1, 2)
    draw = {k: trial_rng(3, t.rng_coords).random() for k, t in by.items()}
    assert draw["x", 1] == draw["y", 1]
    assert draw["x", 1] != draw["x", 2]
    assert expand_grid({"a": [1, 2]})[1].rng_coords == (1,)  # unpaired: the trial's own coordinates
    with pytest.raises(StudyError, match=r"paired axes among the grid's axes \('a',\), got 'b'"):
        expand_grid({"a": [1]}, paired_axes=("b",))


def test_a_study_with_paired_axes_gives_equal_draws_across_the_treatment_through_the_pool(tmp_path):
    run_study("trocar.runner._selftest:PAIRED", tmp_path / "p", executor="pool", workers=2, seed=4)
    rows = records(tmp_path / "p")
    draws = {(r["treatment"], r["i"]): r["draw"] for r in rows}
    assert len(draws) == 6
    assert all(draws["a", i] == draws["b", i] for i in range(3))
    assert len({draws["a", i] for i in range(3)}) == 3


def test_bad_option_values_are_refused_before_any_trial(tmp_path):
    """A number option given a string, and the study's own check, both stop the run before a trial runs."""
    with pytest.raises(
        ValidationError,
        match=r"Expected option work of study 'selftest-cpu' to be a number \(default 2000\), got 'lots'",
    ):
        run_study(CPU, tmp_path / "a", executor="inprocess", options={"work": "lots"})
    assert not (tmp_path / "a").exists()
    from trocar.runner._run import check_study_options
    from trocar.runner._selftest import PAIRED

    with pytest.raises(ValidationError, match=r"Bad option of study 'selftest-paired': Expected n >= 1, got 0"):
        check_study_options(PAIRED, {"n": 0}, {"n"})
    check_study_options(PAIRED, {"n": 2}, {"n"})


def test_an_empty_numba_cache_is_told_from_one_that_holds_a_trocar_kernel(tmp_path, monkeypatch):
    from trocar.runner._execute import cold_numba_cache

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert cold_numba_cache()
    (tmp_path / "other" / "__pycache__").mkdir(parents=True)
    (tmp_path / "other" / "__pycache__" / "k.nbi").write_bytes(b"")  # another package's kernel
    assert cold_numba_cache()
    (tmp_path / "src_trocar_sim" / "trocar").mkdir(parents=True)
    (tmp_path / "src_trocar_sim" / "trocar" / "rod.solve-1.py311.nbi").write_bytes(b"")
    assert not cold_numba_cache()


@pytest.mark.parametrize("cold", [True, False])
def test_on_a_cold_numba_cache_the_pool_runs_its_first_trial_alone(tmp_path, monkeypatch, cold):
    """Cold: the first trial (here one that hangs until its timeout) runs before any other is dispatched, so its
    result comes first; warm: every worker starts at once and the others finish before it times out."""
    import trocar.runner._execute as ex
    from trocar.runner import expand_grid

    monkeypatch.setattr(ex, "cold_numba_cache", lambda: cold)
    order: list[str] = []
    trials = expand_grid({"i": [0, 1, 2, 3]}, {"n": 4, "fail": [], "hang": [0], "sleep_s": 0.05, "fail_once_dir": ""})
    ex.run_in_pool(
        trials, FLAKY, 0, workers=2, timeout_s=2.0, retries=0, on_result=lambda tr, r: order.append(tr.trial_id)
    )
    assert sorted(order) == ["0", "1", "2", "3"]
    assert (order[0] == "0") is cold, order
