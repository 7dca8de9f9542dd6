"""``--scenario haptic`` end to end over loopback: ``trocar bench-sim --scenario haptic`` and ``trocar live
--scenario haptic`` as two processes with their default options (live ends on its 6 s duration, exit 0, the task
measure in summary.json), live starting the bench as its child (``--bench-sim``), and a bad ``--scenario``."""

import json
import os
import signal
import subprocess
import sys

import pytest

from trocar.cli import main


def _bench(env=None):
    proc = subprocess.Popen(
        [sys.executable, "-m", "trocar", "bench-sim", "--scenario", "haptic", "--serve", "0"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = proc.stdout.readline()
    if "serving on" not in line:
        out, err = proc.communicate(timeout=30)
        raise AssertionError(f"bench-sim did not start: {line!r} {out!r} {err!r}")
    return proc, line.strip().rsplit(" ", 1)[-1]


def _check_summary(s: dict) -> None:
    assert s["scenario"] == "haptic" and s["reason"] == "duration"
    assert 5.9 <= s["duration_s"] <= 6.1
    assert s["samples"] > 2000  # measured_js rendered as they came (1 kHz when the machine lets it)
    assert s["counts"]["send_failed"] == 0 and s["counts"]["rendered"] == s["samples"]
    # the hand pushed 10 mm past the 5 mm offset wall: the wall held it to a few mm (the study: 2.9 mm)
    assert 1.5 < s["max_penetration_mm"] < 6.0
    assert s["passivity"]["energy_min_mj"] <= 0.0 <= s["render_ms"]["median"]


def test_bench_sim_and_live_haptic_two_processes_default_options(tmp_path):
    """A new user's first run: both processes on one empty numba cache, default options."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    bench, address = _bench(env)
    try:
        out = tmp_path / "run"
        live = subprocess.run(
            [
                sys.executable,
                "-m",
                "trocar",
                "live",
                "--scenario",
                "haptic",
                "--robot",
                f"igtl://{address}",
                "--out",
                str(out),
            ],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert live.returncode == 0, live.stderr[-2000:]
        assert "live (haptic): duration after" in live.stdout
        _check_summary(json.loads((out / "summary.json").read_text()))
        manifest = json.loads((out / "manifest.json").read_text())
        assert manifest["status"] == "ok" and manifest["exit_code"] == 0
        assert (out / "ticks.parquet").exists()
    finally:
        if bench.poll() is None:
            bench.send_signal(signal.SIGTERM)
        bout, berr = bench.communicate(timeout=30)
    assert bench.returncode == 0, berr[-2000:]
    line = bout.strip().splitlines()[-1]
    assert line.startswith("bench-sim (haptic): stopped (SIGTERM)")
    assert " 0 servo_jf_unauthorised" in line and " 0 servo_jf_refused" in line
    assert "torque_timeout" in berr  # the controller gone (live ended): the bench zeroed the torques itself


def test_live_bench_sim_haptic_child_joins_the_round_trip_and_truth(tmp_path):
    out = tmp_path / "run"
    live = subprocess.run(
        [sys.executable, "-m", "trocar", "live", "--scenario", "haptic", "--bench-sim", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert live.returncode == 0, live.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    _check_summary(s)
    b = s["bench"]
    assert b["counts"]["servo_jf_accepted"] >= s["samples"] - 5
    assert b["round_trip_ms"]["n"] > 2000 and 0.0 < b["round_trip_ms"]["median"] < 20.0
    assert 1.5 < b["truth"]["max_penetration_mm"] < 6.0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["bench_sim"]["exit_code"] == 0


@pytest.mark.parametrize("verb", ["bench-sim", "live"])
def test_bad_scenario_names_the_allowed_values(verb, capsys):
    assert main([verb, "--scenario", "surgical"]) == 2
    err = capsys.readouterr().err
    assert "--scenario" in err and "'flexion', 'haptic', 'cooperative'" in err and "'surgical'" in err


@pytest.mark.parametrize(
    "args, needle",
    [
        (["bench-sim", "--scenario", "haptic", "--surface", "breathing"], "--surface only with --scenario flexion"),
        (["live", "--scenario", "haptic", "--bench-sim", "--wall", "tracked"], "--wall only with --scenario flexion"),
        (["live", "--scenario", "haptic", "--robot", "sim"], "Expected --robot igtl://HOST:PORT"),
    ],
)
def test_flexion_only_options_refused_with_haptic(args, needle, capsys):
    assert main(args) == 2
    assert needle in capsys.readouterr().err
