"""The ``home`` verb (registered here on a local app exactly as the lead registers it)."""

import json

import pytest
import typer
from typer.testing import CliRunner

from trocar.calibration.homing import HomingError
from trocar.cli._home import home
from trocar.errors import ValidationError

app = typer.Typer()
app.command("home")(home)


@app.callback()
def _root() -> None:
    """test app"""


runner = CliRunner()


def test_emulated_homing_prints_json_and_writes_the_log(tmp_path):
    r = runner.invoke(
        app,
        [
            "home",
            "--emulate",
            "--sheath",
            "half-sine",
            "--contact",
            "53.9",
            "--json",
            "--out",
            str(tmp_path),
            "--seed",
            "4",
        ],
    )
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(out) == {"home_deg", "contact_deg", "method"} and out["method"] == "improved"
    assert abs(out["home_deg"] - 180.0) < 0.3
    assert out["contact_deg"][0] > out["home_deg"] > out["contact_deg"][1]
    log = tmp_path / "homing_log.csv"
    assert log.read_text().startswith("time_s,present_position,present_current,goal_position\n")

    # re-analysis of the recorded log: the replay with the same method gives the same home, the
    # procedure-independent analyser agrees with it within 0.1 deg
    r2 = runner.invoke(
        app, ["home", "--log", str(log), "--json", "--goal-current", "1.5", "--out", str(tmp_path / "re")]
    )
    assert r2.exit_code == 0, r2.output
    again = json.loads(r2.stdout.strip())
    assert again["replay"]["home_deg"] == pytest.approx(out["home_deg"], abs=1e-3)
    assert again["method"] == "log-analysis" and abs(again["home_deg"] - out["home_deg"]) <= 0.1
    assert abs(again["replay"]["difference_deg"]) <= 0.1
    assert json.loads((tmp_path / "re" / "summary.json").read_text())["replay_agrees"] is True


def test_bad_arguments():
    r = runner.invoke(app, ["home", "--emulate", "--sheath", "loop"])
    assert r.exit_code == 2 and "--sheath" in r.output
    r = runner.invoke(app, ["home", "--emulate", "--contact", "50"])
    assert r.exit_code == 2 and "52.7" in r.output
    r = runner.invoke(app, ["home", "--emulate", "--method", "fast"])
    assert r.exit_code == 2 and "baseline, improved" in r.output
    r = runner.invoke(app, ["home"])
    assert isinstance(r.exception, ValidationError) and "exactly one of --port, --emulate, --log" in str(r.exception)


def test_bad_log_file(tmp_path):
    p = tmp_path / "x.csv"
    p.write_text("a,b\n1,2\n")
    r = runner.invoke(app, ["home", "--log", str(p), "--out", str(tmp_path / "o")])
    assert isinstance(r.exception, ValidationError) and "header" in str(r.exception)


def test_truncated_log_is_a_homing_failure(tmp_path):
    from trocar.calibration.homing import TooFewSamplesError

    p = tmp_path / "short.csv"
    p.write_text("time_s,present_position,present_current,goal_position\n0.0,2048,0,2048\n0.005,2050,100,4000\n")
    r = runner.invoke(app, ["home", "--log", str(p), "--out", str(tmp_path / "o")])
    assert isinstance(r.exception, TooFewSamplesError) and "log has 2 samples" in str(r.exception)
    assert isinstance(r.exception, HomingError)


def test_missing_port_is_a_clear_bus_error(tmp_path):
    from trocar.hardware.driver import DynamixelCommError

    r = runner.invoke(app, ["home", "--port", "/dev/ttyNOPE9", "--out", str(tmp_path)])
    assert isinstance(r.exception, DynamixelCommError) and "cannot open port /dev/ttyNOPE9" in str(r.exception)


def test_log_replay_uses_the_recorded_method_and_contact_current(tmp_path):
    """A baseline run on the sine sheath (I_c = 1.8 A) replays to the same home without
    repeating --method or --goal-current: they are read from the run's summary.json."""
    import json

    from trocar.cli import main

    run_dir, replay_dir = tmp_path / "run", tmp_path / "replay"
    assert (
        main(
            [
                "home",
                "--emulate",
                "--sheath",
                "sine",
                "--contact",
                "53.9",
                "--method",
                "baseline",
                "--out",
                str(run_dir),
                "--json",
            ]
        )
        == 0
    )
    recorded = json.loads((run_dir / "summary.json").read_text())
    assert recorded["method"] == "baseline" and recorded["contact_current_a"] == pytest.approx(1.8)
    assert main(["home", "--log", str(run_dir / "homing_log.csv"), "--out", str(replay_dir)]) == 0
    replayed = json.loads((replay_dir / "summary.json").read_text())
    assert replayed["replay_method"] == "baseline" and replayed["method"] == "log-analysis"
    assert replayed["replay_home_deg"] == pytest.approx(recorded["home_deg"], abs=1e-9)


def test_a_failed_run_finishes_its_manifest(tmp_path):
    import json

    from trocar.cli import main

    code = main(["home", "--port", "/dev/ttyNOPE9", "--out", str(tmp_path / "f")])
    assert code == 1
    manifest = json.loads((tmp_path / "f" / "manifest.json").read_text())
    assert manifest["status"] == "failed" and "ttyNOPE9" in manifest["error"]


def test_cli_choices_match_the_model_constants():
    from trocar.cli._home import _CONTACTS, _SHEATHS
    from trocar.instruments.tendon import SHEATH_SHAPES
    from trocar.sim.homing.bench import CONTACT_ANGLES_DEG

    assert _SHEATHS == SHEATH_SHAPES and _CONTACTS == CONTACT_ANGLES_DEG


# ------------------------------------------------------------------ --log: any recorded sweep log (analyse_log)
def _generator():
    import importlib.util
    import sys
    from pathlib import Path

    name = "trocar_test_sweep_logs"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(
            name, Path(__file__).parents[1] / "calibration" / "_sweep_logs.py"
        )
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    return sys.modules[name]


def _write_csv(path, log, names=None, drop=()):
    names = names or {}
    keys = [
        k
        for k in ("time_s", "present_position", "present_current", "goal_position")
        if k not in drop and log.get(k) is not None
    ]
    lines = [",".join(names.get(k, k) for k in keys)]
    for row in zip(*(log[k] for k in keys)):
        lines.append(
            ",".join(
                f"{v:.6f}"
                if isinstance(v, float) and not float(v).is_integer()
                else str(int(v))
                if float(v).is_integer()
                else str(v)
                for v in row
            )
        )
    path.write_text("\n".join(lines) + "\n")
    return path


def _issue_log(tmp_path, **changes):
    """The issue's first log: trocar's CSV format, raw registers, 0.5 s at rest before the sweeps."""
    from dataclasses import replace

    import numpy as np

    G = _generator()
    spec = replace(
        G.SweepLogSpec(
            home_deg=180.0,
            half_width_deg=53.3,
            level_a=(0.62, 0.7),
            stiffness_nm_per_rad=(3.0, 2.6),
            speed_deg_s=12.0,
            rate_hz=200.0,
            sweeps=6,
            start_deg=190.0,
            stop_rise_a=0.45,
            lead_in_s=0.5,
            rest_current_a=0.14,
        ),
        **changes,
    )
    log = G.generate(spec, np.random.default_rng(21))
    return log, spec


def test_log_with_a_rest_lead_in_is_analysed_and_the_replay_refusal_reported(tmp_path):
    from trocar.cli import main

    log, spec = _issue_log(tmp_path)
    p = _write_csv(tmp_path / "lead_in.csv", log)
    out = tmp_path / "run"
    assert main(["home", "--log", str(p), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert abs(_generator().home_error_deg(summary["home_deg"], log["truth"])) <= 0.3
    assert summary["replay_home_deg"] is None and "ContactBeforeMovementError" in summary["replay_note"]
    assert (out / "figures" / "log_analysis.png").stat().st_size > 10_000
    assert len(summary["contacts"]) == 6 and summary["home_uncertainty_deg"] > 0


def test_log_table_is_printed(tmp_path):
    log, _ = _issue_log(tmp_path, sweeps=2)
    p = _write_csv(tmp_path / "a.csv", log)
    r = runner.invoke(app, ["home", "--log", str(p), "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    lines = r.stdout.splitlines()
    assert lines[0].split()[:4] == ["sweep", "wall", "onset", "deg"]
    assert [ln.split()[1] for ln in lines[1:3]] == ["+", "-"]
    assert any(ln.startswith("home ") and "k = 3" in ln for ln in lines)
    assert any(ln.startswith("replay: not a log of trocar's state machine") for ln in lines)


def test_foreign_log_with_other_columns_si_units_and_no_time(tmp_path):
    from dataclasses import replace

    import numpy as np

    G = _generator()
    spec = replace(
        G.SweepLogSpec(
            home_deg=-20.0,
            speed_deg_s=20.0,
            rate_hz=50.0,
            sweeps=4,
            start_deg=-10.0,
            register="si",
            noise_a=0.04,
            current_sign=-1,
            goal=False,
        )
    )
    log = G.generate(spec, np.random.default_rng(5))
    names = {"time_s": "t", "present_position": "angle_deg", "present_current": "amps"}
    p = _write_csv(tmp_path / "rig.csv", log, names=names)
    r = runner.invoke(
        app,
        [
            "home",
            "--log",
            str(p),
            "--columns",
            "time_s=t,present_position=angle_deg,present_current=amps",
            "--units",
            "si",
            "--json",
            "--out",
            str(tmp_path / "o1"),
        ],
    )
    assert r.exit_code == 0, r.output
    got = json.loads(r.stdout.strip())
    assert abs(got["home_deg"] - (-20.0)) <= 0.3 and got["replay"] is None and got["method"] == "log-analysis"
    # the same log without its time column, with --sample-period, and the current sign given
    p2 = _write_csv(tmp_path / "rig2.csv", log, names=names, drop=("time_s",))
    r2 = runner.invoke(
        app,
        [
            "home",
            "--log",
            str(p2),
            "--columns",
            "present_position=angle_deg,present_current=amps",
            "--units",
            "si",
            "--sample-period",
            "0.02",
            "--current-sign",
            "-1",
            "--json",
            "--out",
            str(tmp_path / "o2"),
        ],
    )
    assert r2.exit_code == 0, r2.output
    assert json.loads(r2.stdout.strip())["home_deg"] == pytest.approx(got["home_deg"], abs=0.05)


def _errors_log(tmp_path, kind):
    """A raw trocar-format log broken in one way."""
    import numpy as np

    log, spec = _issue_log(tmp_path, sweeps=2, lead_in_s=0.0)
    log = {k: (None if v is None or k == "truth" else np.array(v, dtype=float)) for k, v in log.items()}
    q = log["present_position"]
    turn = int(np.argmax(q))
    if kind == "one wall":
        log = {k: (None if v is None else v[: turn + 3]) for k, v in log.items()}
    elif kind == "no contact":
        stop = turn + int(np.nonzero(q[turn:] < q[turn] - 60 / 0.0879)[0][0])
        log = {k: (None if v is None else v[:stop]) for k, v in log.items()}
    elif kind == "time":
        log["time_s"][100] = log["time_s"][99]
    elif kind == "jump":
        q[200] += 900
    elif kind == "blocked":
        n = 300
        log = {
            "time_s": np.arange(n) * 0.005,
            "present_position": np.full(n, 2048.0),
            "present_current": np.full(n, 357.0),
            "goal_position": np.full(n, 4000.0),
        }
    return _write_csv(tmp_path / f"{kind.replace(' ', '_')}.csv", log)


@pytest.mark.parametrize(
    "kind, message",
    [
        ("one wall", "only one wall reached: the log has no sweep toward -"),
        ("no contact", "no contact toward -"),
        ("time", "timestamps do not increase at sample 100"),
        ("jump", "corrupted position register"),
        ("blocked", "blocked before moving"),
    ],
)
def test_log_failures_exit_1_with_one_line(tmp_path, capsys, kind, message):
    from trocar.cli import main

    p = _errors_log(tmp_path, kind)
    assert main(["home", "--log", str(p), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("trocar: error: ") and message in err[0]
    manifest = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert manifest["status"] == "failed"


def test_inconsistent_sweeps_exit_1(tmp_path, capsys):
    from trocar.cli import main

    log, _ = _issue_log(tmp_path, sweeps=4, lead_in_s=0.0)
    p = _write_csv(tmp_path / "ok.csv", log)
    assert main(["home", "--log", str(p), "--out", str(tmp_path / "o0")]) == 0
    capsys.readouterr()
    import numpy as np

    q = np.array(log["present_position"], dtype=float)
    t = np.asarray(log["time_s"])
    # from the third sweep on, every position reads 40 ticks (3.5 deg) higher, as if the coupling had slipped:
    # a ramp over 100 samples (0.035 deg per sample, within the motion the rate allows)
    from trocar.calibration.homing import analyse_log

    first = analyse_log({"time_s": t, "position": q, "current": np.asarray(log["present_current"])}, units="raw")
    k = first.sweeps[2].start
    ramp = np.round(np.clip((np.arange(q.size) - k) / 100.0, 0.0, 1.0) * 40.0)
    log2 = dict(log, present_position=q + ramp, truth=None)
    p2 = _write_csv(tmp_path / "shifted.csv", {kk: v for kk, v in log2.items() if kk != "truth"})
    assert main(["home", "--log", str(p2), "--out", str(tmp_path / "o1")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "disagree by" in err[0] and "tolerance 1.0 deg" in err[0]


@pytest.mark.parametrize(
    "args, name",
    [
        (["--units", "kelvin"], "--units"),
        (["--columns", "time=t"], "--columns"),
        (["--columns", "present_position=angle"], "angle"),
        (["--current-sign", "up"], "--current-sign"),
        (["--sample-period", "-1"], "--sample-period"),
        (["--no-load-current", "3"], "--no-load-current"),
    ],
)
def test_log_bad_arguments_exit_2_naming_the_option(tmp_path, capsys, args, name):
    from trocar.cli import main

    log, _ = _issue_log(tmp_path, sweeps=2)
    p = _write_csv(tmp_path / "a.csv", log)
    assert main(["home", "--log", str(p), "--out", str(tmp_path / "o"), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and name in err[0]


def test_log_without_time_needs_the_sample_period(tmp_path, capsys):
    from trocar.cli import main

    log, _ = _issue_log(tmp_path, sweeps=2)
    p = _write_csv(tmp_path / "a.csv", log, drop=("time_s",))
    assert main(["home", "--log", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "--sample-period" in err and "time_s" in err


def test_log_units_match_the_analyser():
    from trocar.calibration.homing import UNITS
    from trocar.cli._home import _LOG_COLUMNS, _UNITS
    from trocar.hardware.homing_run import LOG_HEADER

    assert _UNITS == UNITS and _LOG_COLUMNS == LOG_HEADER


def test_sigterm_stops_trocar_home_with_torque_off_a_failed_manifest_and_the_log(tmp_path):
    """``trocar home --emulate`` in its own process, stopped by SIGTERM mid-sweep: exit 1 with one line
    naming the signal, the manifest says failed, the log of the samples so far is written."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    trocar = Path(sys.executable).with_name("trocar")
    out = tmp_path / "run"
    p = subprocess.Popen(
        [str(trocar), "home", "--emulate", "--sheath", "sine", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "MPLBACKEND": "Agg"},
    )
    deadline = time.monotonic() + 60.0

    def driver_open() -> bool:  # the driver has the emulator's pseudo-terminal open: the sweeps are starting
        try:
            return any(os.readlink(f).startswith("/dev/pts/") for f in Path(f"/proc/{p.pid}/fd").iterdir())
        except OSError:
            return False

    while not ((out / "manifest.json").exists() and driver_open()) and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.02)
    time.sleep(0.5)  # into the sweeps (on this bed the emulated homing takes about 2.5 s after the manifest)
    p.send_signal(signal.SIGTERM)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 1, (stdout, stderr)
    assert "SIGTERM" in stderr and "torque switched off" in stderr and len(stderr.strip().splitlines()) == 1
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "failed" and "HomingInterrupted" in manifest["error"]
    rows = (out / "homing_log.csv").read_text().splitlines()
    assert rows[0] == "time_s,present_position,present_current,goal_position" and len(rows) >= 2


def test_sigterm_while_trocar_home_starts_still_ends_the_run_as_failed(tmp_path):
    """SIGTERM as soon as the run directory exists (before the servo is reached): exit 1, the manifest says
    failed; the handler is installed before the run directory is created, so the signal cannot kill the process
    with the run left 'running'."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    trocar = Path(sys.executable).with_name("trocar")
    out = tmp_path / "run"
    p = subprocess.Popen(
        [str(trocar), "home", "--emulate", "--sheath", "sine", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "MPLBACKEND": "Agg"},
    )
    deadline = time.monotonic() + 60.0
    while not (out / "manifest.json").exists() and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.002)
    p.send_signal(signal.SIGTERM)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 1, (p.returncode, stdout, stderr)
    assert "SIGTERM" in stderr and len(stderr.strip().splitlines()) == 1
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "failed" and "HomingInterrupted" in manifest["error"]
