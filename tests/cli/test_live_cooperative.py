"""The cooperative scenario end to end over loopback: bench-sim's arm (trocar.bench.serve_cooperative_bench) and the
live loop (trocar.bench.run_cooperative_live), as library calls (the bench in a thread) and through the CLI
(``trocar live --bench-sim --scenario cooperative``: two processes)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from trocar.bench import check_fixture, run_cooperative_live, serve_cooperative_bench
from trocar.errors import ValidationError
from trocar.io.igtl import CrtkDevices, IgtlRobot
from trocar.sim.cooperative import HandleModel, make_cooperative_arm


class _Bench:
    """serve_cooperative_bench in a thread on a free loopback port; its summary once stopped."""

    def __init__(self, **kw):
        self.port: list[int] = []
        self.stop = threading.Event()
        self.summary: dict = {}
        self.thread = threading.Thread(target=self._run, kwargs=kw, daemon=True)
        self.thread.start()
        t_end = time.monotonic() + 20.0
        while not self.port and time.monotonic() < t_end:
            time.sleep(0.01)
        assert self.port, "the cooperative bench did not listen within 20 s"

    def _run(self, **kw):
        self.summary.update(
            serve_cooperative_bench(
                "127.0.0.1:0", on_listening=self.port.append, stop_event=self.stop, handle_signals=False, **kw
            )
        )

    @property
    def address(self) -> str:
        return f"igtl://127.0.0.1:{self.port[0]}"

    def close(self) -> dict:
        self.stop.set()
        self.thread.join(10.0)
        return self.summary


class _BenchProcess:
    """serve_cooperative_bench in a process of its own (a thread would share the live loop's interpreter lock):
    its port, then its summary as JSON when SIGTERM ends it."""

    def __init__(self, **kw):
        code = (
            "import json; from trocar.bench import serve_cooperative_bench; "
            f"s = serve_cooperative_bench('127.0.0.1:0', on_listening=lambda p: print(p, flush=True), **{kw!r}); "
            "print(json.dumps(s), flush=True)"
        )
        self.proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
        self.address = f"igtl://127.0.0.1:{int(self.proc.stdout.readline())}"

    def close(self) -> dict:
        self.proc.terminate()
        out, _ = self.proc.communicate(timeout=20)
        return json.loads(out.strip().splitlines()[-1])


def test_live_alignment_against_the_bench_tares_and_measures(tmp_path):
    # real-time on both sides where granted, as the CLI's default (--rt): without it a loaded 2-core machine slows
    # the loop (measured: 189 of 250 ticks, the alignment half done in 2.5 s)
    bench = _BenchProcess(task="alignment", grip_delay_s=0.2, rt=True)
    try:
        res = run_cooperative_live(
            bench.address, fixture="alignment", duration_s=2.5, out=tmp_path / "run", peer_timeout_s=0.5, rt=True
        )
    finally:
        served = bench.close()
    assert served["ended"] == "SIGTERM"
    assert res.exit_code == 0, res.summary["reason"]
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["reason"] == "duration"
    # the tare found the bench's bias (50 readings of 0.01 N noise), which the bench never said
    np.testing.assert_allclose(s["tare"]["bias_sensor"][:3], HandleModel().bias_sensor[:3], atol=0.01)
    m = s["measure"]
    assert m["task"] == "alignment" and m["unit"] == "deg"
    # it starts 20-30 deg off the normal; the fixture brings it within a few degrees in 2 s (1 deg in process; a
    # third of the start here, for a loaded machine without SCHED_FIFO)
    assert m["max_error"] > 15.0 and m["final_error"] < m["max_error"] / 3
    assert s["deadman_ticks"] > 150 and s["moving_ticks_without_deadman"] == 0
    assert s["timing"]["ticks"] >= 200  # 100 Hz for 2.5 s, a loaded machine's skips allowed
    assert served["counts"]["servo_cv"] >= 200 and served["counts"]["refused"] == 0
    import pyarrow.parquet as pq

    ticks = pq.read_table(tmp_path / "run" / "ticks.parquet").to_pydict()
    assert len(ticks["t_s"]) == s["ticks"] and sum(ticks["deadman"]) == s["deadman_ticks"]
    moving = [any(ticks[f"v_world_{a}_m_s"][i] != 0.0 for a in "xyz") for i in range(len(ticks["t_s"]))]
    assert not any(m and not d for m, d in zip(moving, ticks["deadman"]))  # never a twist without the deadman


@pytest.mark.parametrize(("task", "fixture"), [("targeting", "targeting"), ("surface_following", "free")])
def test_every_fixture_ends_on_its_duration_with_its_measure(tmp_path, task, fixture):
    bench = _BenchProcess(task=task, grip_delay_s=0.1, rt=True)
    try:
        res = run_cooperative_live(
            bench.address, fixture=fixture, duration_s=1.5, out=tmp_path / "run", peer_timeout_s=0.5, rt=True
        )
    finally:
        bench.close()
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert res.exit_code == 0 and s["reason"] == "duration", s["reason"]
    assert s["fixture"] == fixture and s["measure"]["task"] == task and s["measure"]["unit"] == "mm"
    assert np.isfinite(s["measure"]["mean_error"]) and s["measure"]["samples"] > 100


def _robot(address: str) -> IgtlRobot:
    dev = CrtkDevices.namespace("arm", ["measured_cp", "measured_cf", "servo_cv"])
    return IgtlRobot(address, devices=dev, pumped=True, peer_timeout_s=0.5, connect_timeout_s=5.0).connect()


def _command_for(robot: IgtlRobot, seconds: float, v, *, then_silent_s: float = 0.0) -> None:
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        robot.servo_cv(v, np.zeros(3))
        time.sleep(0.01)
    t_end = time.monotonic() + then_silent_s
    while time.monotonic() < t_end:
        robot.update()
        time.sleep(0.01)


@pytest.mark.parametrize("grip", [False, True])
def test_no_motion_without_the_deadman(grip):
    # the operator grips (and holds the enable) 0.1 s after the ENABLE, or never; the client commands 10 mm/s
    bench = _Bench(task="targeting", seed=2, grip_delay_s=0.1 if grip else 60.0)
    p0 = make_cooperative_arm("targeting", "plane", 2).scene.p0
    robot = _robot(bench.address)
    try:
        robot.enable()
        _command_for(robot, 0.2, np.zeros(3))  # past the grip
        _command_for(robot, 0.5, np.array([0.01, 0.0, 0.0]))
    finally:
        robot.disable()
        robot.close()
        served = bench.close()
    moved = np.asarray(served["p_tip_final_world_m"]) - p0
    if grip:
        assert 0.002 < moved[0] < 0.008 and served["counts"]["moving_ticks"] > 20
    else:
        np.testing.assert_array_equal(moved, 0.0)
        assert served["counts"]["moving_ticks"] == 0 and served["counts"]["servo_cv"] > 20


def test_the_bench_stops_when_servo_cv_falls_silent():
    bench = _Bench(task="targeting", seed=2, grip_delay_s=0.0, command_timeout_s=0.1)
    p0 = make_cooperative_arm("targeting", "plane", 2).scene.p0
    robot = _robot(bench.address)
    try:
        robot.enable()
        _command_for(robot, 0.3, np.array([0.01, 0.0, 0.0]), then_silent_s=0.6)
        # silent for 0.6 s: the arm moved for the 0.3 s of commands and at most the 0.1 s watchdog more
        moved = robot.measured_cp().T_world_tool[0, 3] - p0[0]
    finally:
        robot.disable()
        robot.close()
        served = bench.close()
    assert 0.0015 < moved < 0.0045
    assert served["counts"]["watchdog_stops"] >= 1


def test_bad_fixture_names_the_allowed_values(tmp_path):
    with pytest.raises(ValidationError, match="free, surface_following, alignment, targeting.*'gentle'"):
        check_fixture("gentle")
    with pytest.raises(ValidationError, match="--fixture"):
        run_cooperative_live("igtl://127.0.0.1:1", fixture="gentle", out=tmp_path / "r")
    with pytest.raises(ValidationError, match="task in"):
        serve_cooperative_bench("127.0.0.1:0", task="suturing")


def test_cli_bench_sim_and_live_alignment(tmp_path):
    """``trocar live --bench-sim --scenario cooperative --fixture alignment``: bench-sim in a child process; a new
    user's first run (an empty numba cache, the default options but the fixture and a short duration)."""
    out = tmp_path / "cli"
    cmd = [sys.executable, "-m", "trocar", "live", "--bench-sim", "--scenario", "cooperative"]
    cmd += ["--fixture", "alignment", "--duration", "2", "--out", str(out)]
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=180, env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["reason"] == "duration" and s["measure"]["unit"] == "deg"
    assert s["measure"]["max_error"] > 15.0 and np.isfinite(s["measure"]["mean_error"])


def test_cli_two_terminals_bench_sim_then_live_targeting(tmp_path):
    """``trocar bench-sim --scenario cooperative --task targeting`` and ``trocar live --scenario cooperative --fixture
    targeting --robot igtl://...``: two processes, as in two terminals; live ends on its duration with exit 0."""
    bench = subprocess.Popen(
        [sys.executable, "-m", "trocar", "bench-sim", "--scenario", "cooperative", "--task", "targeting"]
        + ["--serve", "127.0.0.1:0", "--duration", "60"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = ""
        while "serving on" not in line:
            line = bench.stdout.readline()
            assert line, f"bench-sim ended before serving: {bench.stderr.read()[-2000:]}"
        address = line.strip().rsplit(" ", 1)[-1]
        out = tmp_path / "two"
        cmd = [sys.executable, "-m", "trocar", "live", "--scenario", "cooperative", "--fixture", "targeting"]
        cmd += ["--robot", f"igtl://{address}", "--duration", "2", "--out", str(out), "--robot-timeout", "0.5"]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    finally:
        bench.terminate()
        bench.communicate(timeout=30)
    assert p.returncode == 0, p.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["reason"] == "duration" and s["measure"]["task"] == "targeting" and s["measure"]["unit"] == "mm"


def test_no_bench_is_a_failed_start_with_exit_1(tmp_path):
    import socket

    with socket.socket() as sock:  # a port nothing listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    t0 = time.monotonic()
    res = run_cooperative_live(f"igtl://127.0.0.1:{port}", out=tmp_path / "r", connect_timeout_s=1.0)
    assert res.exit_code == 1 and time.monotonic() - t0 < 10.0
    assert "CooperativeInfo" in res.summary["reason"]
    manifest = json.loads((tmp_path / "r" / "manifest.json").read_text())
    assert manifest["status"] == "failed"


def test_sigterm_stops_the_arm_and_exits_143(tmp_path):
    bench = _BenchProcess(task="alignment", grip_delay_s=0.1, rt=True)
    out = tmp_path / "sig"
    cmd = [sys.executable, "-m", "trocar", "live", "--scenario", "cooperative", "--fixture", "alignment"]
    cmd += ["--robot", bench.address, "--duration", "30", "--out", str(out), "--robot-timeout", "0.5"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t_end = time.monotonic() + 60.0
        while time.monotonic() < t_end and not (out / "manifest.json").exists():
            time.sleep(0.1)
        time.sleep(4.0)  # connected, tared, running
        p.terminate()
        p.communicate(timeout=30)
    finally:
        served = bench.close()
    assert p.returncode == 143
    s = json.loads((out / "summary.json").read_text())
    assert s["reason"] == "terminated (SIGTERM)"
    assert [st["stage"] for st in s["stages"]][-2:] == ["running", "stopping"]
    # the arm is left without a holder (released by the DISABLE or the closed connection): it cannot move
    assert served["authority"]["holder"] is None and served["counts"]["servo_cv"] > 0


def test_a_lost_arm_is_a_fault_with_exit_3(tmp_path):
    bench = _BenchProcess(task="alignment", grip_delay_s=0.1, rt=True)
    killer = threading.Timer(2.5, bench.proc.kill)  # SIGKILL: the connection closes mid-run
    killer.start()
    try:
        res = run_cooperative_live(bench.address, fixture="alignment", duration_s=20.0, out=tmp_path / "r", rt=True)
    finally:
        killer.cancel()
        bench.proc.kill()
        bench.proc.wait(10)
    assert res.exit_code == 3, res.summary["reason"]
    assert "igtl://127.0.0.1" in res.summary["reason"]  # the robot named
    assert res.summary["timing"]["duration_s"] < 5.0  # stopped at once, not at the duration
    assert json.loads((tmp_path / "r" / "manifest.json").read_text())["status"] == "fault"


def test_cli_bad_fixture_exits_2_naming_the_values(tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "trocar", "live", "--scenario", "cooperative", "--fixture", "gentle"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2
    assert "gentle" in p.stderr and "alignment" in p.stderr
