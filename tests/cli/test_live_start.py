"""A new user's first live runs, as they meet them: an empty numba cache, default options, both processes on one
machine; the staged start (docs/live.md, "Quick start"), ``--bench-sim``, a SIGKILL mid-run, the small refusals.

These runs set ``NUMBA_CACHE_DIR`` to a new folder for the processes they start, so the session's cache warm-up
(``conftest.py``) does not hide the cold start; the timeouts are live's defaults.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from tests.cli.test_live import Proc, _free_port


def _env(cache: Path | None) -> dict:
    env = dict(os.environ)
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = str(cache)
    return env


def _check_started_clean(out: Path) -> dict:
    """The run ended on its duration: its stages in order, and no safety hold or stale wrist in the first
    second after it was armed (the start-up backlog superseded, each peer's first sample awaited)."""
    import pyarrow.parquet as pq

    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "ok" and manifest["reason"] == "duration", manifest.get("error")
    stages = [s["stage"] for s in manifest["stages"]]
    assert stages == ["connecting", "warming", "waiting", "armed", "running", "stopping"], stages
    times = [s["t_s"] for s in manifest["stages"]]
    assert times == sorted(times)
    ticks = pq.read_table(out / "ticks.parquet").to_pydict()
    t = np.asarray(ticks["t_s"])
    first = t < 1.0
    assert first.sum() > 100, first.sum()  # the loop ran from the first second on (144 Hz)
    events = set(np.asarray(ticks["safety_event"])[first]) | set(np.asarray(ticks["fallback"])[first])
    assert not events & {"hold_nonfinite", "hold_stale", "wrist_stale", "wrist_invalid"}, events
    assert not (out / "ticks.arrows").exists()  # the streamed table closed into ticks.parquet
    return manifest


def test_first_runs_on_an_empty_numba_cache_then_warm_with_default_options(tmp_path, procs):
    # the two-terminal quick start: bench-sim, then live at once (it waits for the bench to listen: bench-sim
    # warms first, 10-30 s on an empty cache), with the default options (real-time where the OS grants it)
    cache = tmp_path / "numba-cache"
    env = _env(cache)
    port = _free_port()
    bench = Proc("bench-sim", "--serve", f"127.0.0.1:{port}", "--duration", "170", env=env)
    procs.append(bench)
    out = tmp_path / "cold"
    live = Proc("live", "--tracker", f"igtl://127.0.0.1:{port}", "--duration", "4", "--out", str(out), env=env)
    procs.append(live)
    code, stdout, stderr = live.finish(timeout_s=160)
    assert code == 0, stdout + stderr
    assert "live: duration after 4.0" in stdout
    assert "compiling" in stderr and "first run only" in stderr  # the status line says why it takes long
    assert "live: waiting" in stderr and "live: armed" in stderr
    manifest = _check_started_clean(out)
    assert manifest["config"]["robot"] is None  # the bench's own robot, by default
    # the same cache, now warm: a second start against the same bench
    out2 = tmp_path / "warm"
    live2 = Proc("live", "--tracker", f"igtl://127.0.0.1:{port}", "--duration", "3", "--out", str(out2), env=env)
    procs.append(live2)
    code, stdout, stderr = live2.finish(timeout_s=60)
    assert code == 0, stdout + stderr
    assert "compiling" not in stderr
    _check_started_clean(out2)


def test_bench_sim_one_command_ends_both_on_ctrl_c_and_kill_keeps_the_record(tmp_path, procs):
    # trocar live --bench-sim: the bench as a child on a free loopback port; SIGINT (Ctrl-C) ends live (exit 130,
    # robot disabled) and its child; then a SIGKILL mid-run keeps what was streamed and the next verb marks it
    from trocar.runner import read_table_stream

    out = tmp_path / "one"
    live = Proc("live", "--bench-sim", "--duration", "60", "--out", str(out))
    procs.append(live)
    assert live.wait_err("live: running", timeout_s=120), "".join(live.err_lines)
    time.sleep(1.5)
    live.proc.send_signal(signal.SIGINT)
    code, stdout, stderr = live.finish(timeout_s=30)
    assert code == 130, stdout + stderr
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "interrupted" and manifest["reason"] == "interrupted (SIGINT)"
    assert manifest["bench_sim"]["exit_code"] is not None  # the child was ended, not left behind
    with pytest.raises(ProcessLookupError):
        os.kill(manifest["bench_sim"]["pid"], 0)
    assert [s["stage"] for s in manifest["stages"]][-1] == "stopping"

    out2 = tmp_path / "killed"
    live = Proc("live", "--bench-sim", "--duration", "60", "--out", str(out2))
    procs.append(live)
    assert live.wait_err("live: running", timeout_s=120), "".join(live.err_lines)
    time.sleep(5.0)
    live.proc.kill()
    live.proc.wait(10)
    streamed = read_table_stream(out2 / "ticks.arrows")
    t = np.asarray(streamed.table.column("t_s").to_pylist())
    assert t.size and t.max() - t.min() >= 4.0, (t.size, t.max() if t.size else None)  # at most 1 s lost
    assert json.loads((out2 / "manifest.json").read_text())["status"] == "running"  # as the kill left it
    # the next verb on the directory (a rerun on the same --out) marks it crashed, keeps it and refuses it
    rerun = subprocess.run(
        [sys.executable, "-m", "trocar", "live", "--bench-sim", "--out", str(out2), "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert rerun.returncode == 2, rerun.stdout + rerun.stderr
    assert "holds one, status 'crashed'" in rerun.stderr and "--force" in rerun.stderr
    manifest = json.loads((out2 / "manifest.json").read_text())
    assert manifest["status"] == "crashed"
    assert (out2 / "ticks.parquet").exists()  # the stream converted, nothing deleted
    time.sleep(0.5)  # the killed live's child got SIGTERM from the kernel (PR_SET_PDEATHSIG)


def test_a_refused_tracker_says_nothing_listens_in_one_line_without_the_geometry_hint(tmp_path):
    port = _free_port()
    r = subprocess.run(
        [sys.executable, "-m", "trocar", "live", "--tracker", f"igtl://127.0.0.1:{port}", "--out", str(tmp_path / "r")]
        + ["--connect-timeout", "0.5", "--no-status"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 1, r.stdout + r.stderr
    err = [line for line in r.stderr.splitlines() if line.startswith("trocar: error")]
    assert len(err) == 1, r.stderr
    assert "ECONNREFUSED" in err[0] and "nothing listens" in err[0] and "--geometry" not in err[0]
    manifest = json.loads((tmp_path / "r" / "manifest.json").read_text())
    assert manifest["status"] == "failed" and [s["stage"] for s in manifest["stages"]] == ["connecting"]


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--bench-sim", "--tracker", "igtl://127.0.0.1:5"], "no --tracker with --bench-sim"),
        (["--surface", "breathing", "--tracker", "igtl://127.0.0.1:5"], "only with --bench-sim"),
        (["--bench-sim", "--bench-args", "--serve 5"], "without --serve"),
        (["--bench-sim", "--surface", "wavy"], "--surface"),
        ([], "--tracker"),
        (["--tracker", "igtl://127.0.0.1:5", "--geometry", "g.json"], "--robot"),
        (["--tracker", "igtl://127.0.0.1:5", "--robot", "usb"], "--robot sim, igtl://"),
        (["--tracker", "igtl://127.0.0.1:5", "--robot-authority", "some"], "--robot-authority"),
    ],
)
def test_bad_start_arguments_exit_2_naming_the_option(tmp_path, capsys, args, needle):
    from trocar.cli import main

    if "g.json" in args:
        (tmp_path / "g.json").write_text("{}")
        args = [a.replace("g.json", str(tmp_path / "g.json")) for a in args]
    assert main(["live", *args, "--out", str(tmp_path / "o")]) == 2
    assert needle in capsys.readouterr().err


def test_an_out_holding_a_run_is_refused_unless_force_and_the_default_is_new_each_run(tmp_path, monkeypatch):
    from trocar.cli._live_args import out_directory as _out_directory
    from trocar.errors import ValidationError
    from trocar.runner import RunDirectory

    run = RunDirectory(tmp_path / "r", command="trocar live", config={}, seed=0)
    run.finish("ok")
    with pytest.raises(ValidationError, match="status 'ok'.*--force"):
        _out_directory(tmp_path / "r", force=False)
    assert _out_directory(tmp_path / "r", force=True) == tmp_path / "r"
    assert _out_directory(tmp_path / "new", force=False) == tmp_path / "new"
    monkeypatch.chdir(tmp_path)
    a = _out_directory(None, force=False)
    a.mkdir(parents=True)
    b = _out_directory(None, force=False)
    assert a.parent == b.parent == Path("runs/live") and a != b
