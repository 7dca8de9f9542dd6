"""Run directories are safe to share and to get wrong: an OS lock per directory (a second process is
refused with the holder's pid, or waits with --wait; a killed holder leaves no lock), one journal entry per
trial, and one clear line for an unusable --out."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from trocar.errors import RunDirectoryError
from trocar.runner import RunDirectory, RunDirectoryLock

NOOP = "trocar.runner._selftest:NOOP"
FLAKY = "trocar.runner._selftest:FLAKY"
ENV = {**os.environ, "MPLBACKEND": "Agg"}


def _trocar(*args, timeout=180):
    return subprocess.run(
        [sys.executable, "-m", "trocar", *args], capture_output=True, text=True, timeout=timeout, env=ENV
    )


def _holder(path, hold_s=60.0):
    """A process holding the lock of ``path``; returns once the lock is held."""
    code = (
        "import sys, time\nfrom trocar.runner import RunDirectoryLock\n"
        f"lock = RunDirectoryLock({str(path)!r}, command='holder')\nprint('locked', flush=True)\ntime.sleep({hold_s})\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=ENV)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def _journal_ids(path):
    lines = (path / "trials.jsonl").read_text().splitlines()
    return [json.loads(line)["trial_id"] for line in lines[1:]]


def test_a_second_lock_in_the_same_process_is_refused_and_release_frees_it(tmp_path):
    lock = RunDirectoryLock(tmp_path / "run", command="first")
    with pytest.raises(RunDirectoryError, match=rf"in use by pid {os.getpid()} \(first"):
        RunDirectoryLock(tmp_path / "run")
    lock.release()
    with RunDirectoryLock(tmp_path / "run") as again:
        assert again.held
    assert not again.held


def test_run_directory_holds_the_lock_until_finish(tmp_path):
    run = RunDirectory(tmp_path / "run", command="x", config={}, seed=0)
    with pytest.raises(RunDirectoryError, match="in use"):
        RunDirectory(tmp_path / "run", command="y", config={}, seed=0)
    run.finish()
    RunDirectory(tmp_path / "run", command="y", config={}, seed=0).finish()


def test_another_process_is_refused_naming_the_holder_and_a_killed_holder_leaves_no_lock(tmp_path):
    out = tmp_path / "run"
    holder = _holder(out)
    try:
        proc = _trocar("reproduce", NOOP, "--in-process", "--out", str(out))
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and f"pid {holder.pid}" in lines[0] and "--wait" in lines[0], proc.stderr
        assert not (out / "trials.jsonl").exists()  # nothing was written by the refused run
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=30)
    proc = _trocar("reproduce", NOOP, "--in-process", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert sorted(_journal_ids(out)) == sorted(set(_journal_ids(out))) and len(_journal_ids(out)) == 10


def test_wait_waits_for_the_holder(tmp_path):
    out = tmp_path / "run"
    holder = _holder(out, hold_s=1.0)
    t0 = time.monotonic()
    proc = _trocar("reproduce", NOOP, "--in-process", "--wait", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert holder.wait(timeout=30) == 0
    assert time.monotonic() - t0 >= 0.5  # it did wait (the holder held the lock for 1 s after starting)
    assert len(_journal_ids(out)) == 10


def test_two_runs_started_together_never_write_a_trial_twice(tmp_path):
    out = tmp_path / "run"
    args = ["reproduce", FLAKY, "--in-process", "--option", "sleep_s=0.2", "--option", "n=6", "--out", str(out)]
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "trocar", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV
        )
        for _ in range(2)
    ]
    results = [(p.wait(timeout=180), p.stderr.read()) for p in procs]
    codes = sorted(c for c, _ in results)
    assert codes in ([0, 0], [0, 2]), results  # the second either was refused or ran after the first finished
    ids = _journal_ids(out)
    assert len(ids) == len(set(ids)) == 6
    refused = [e for c, e in results if c == 2]
    assert all("in use by pid" in e for e in refused), refused


def test_a_resumed_run_keeps_one_journal_entry_per_trial(tmp_path):
    out = tmp_path / "run"
    args = ["reproduce", FLAKY, "--in-process", "--option", "n=4", "--option", "fail=[2]", "--out", str(out)]
    assert _trocar(*args).returncode == 1
    assert _trocar(*args).returncode == 1  # trial 2 fails again, is retried once and journalled once
    ids = _journal_ids(out)
    assert sorted(ids) == sorted(set(ids)) and len(ids) == 4


def test_a_study_whose_every_trial_failed_exits_1_with_the_first_error(tmp_path):
    proc = _trocar(
        "reproduce",
        FLAKY,
        "--in-process",
        "--option",
        "n=3",
        "--option",
        "fail=[0,1,2]",
        "--out",
        str(tmp_path / "run"),
    )
    assert proc.returncode == 1
    assert "all 3 trials failed; first error: RuntimeError: trial 0 fails by design" in proc.stderr, proc.stderr


@pytest.mark.parametrize("verb", [["demo"], ["reproduce", NOOP, "--in-process"]])
def test_an_unusable_out_is_one_line_and_exit_2(verb, tmp_path):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    for out, needle in (("/proc/trocar-test/x", "/proc/trocar-test/x"), (str(a_file), "existing file")):
        proc = _trocar(*verb, "--out", out)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1 and needle in lines[0], proc.stderr
        assert "Traceback" not in proc.stderr
