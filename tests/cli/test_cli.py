"""The trocar command: demo run directory, reproduce --list, bad arguments (exit 2, one line)."""

import json
import subprocess
import sys

import pyarrow.parquet as pq
import pytest

from trocar.cli import main


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "trocar", *args], capture_output=True, text=True, timeout=300)


def test_demo_writes_the_run_directory(tmp_path):
    out = tmp_path / "d"
    proc = run_cli("demo", "--out", str(out), "--seed", "3")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["max_tip_error_m"] < 1e-4 and summary["converged_within_0_1_mm"] is True
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["seed"] == 3 and manifest["status"] == "ok" and manifest["versions"]["numpy"]
    assert manifest["finished_at"] and manifest["wall_time_s"] > 0
    targets = pq.read_table(out / "targets.parquet").to_pylist()
    assert len(targets) == 4 and max(r["final_tip_error_mm"] for r in targets) < 0.1
    assert (out / "figures" / "tip_error.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "final tip error (mm)" in proc.stdout


@pytest.mark.parametrize(
    "args, needle",
    [
        (["demo", "--seed", "-1"], "--seed"),
        (["demo", "--dwell", "0.01"], "--dwell"),
        (["demo", "--bogus"], "--bogus"),
        (["frobnicate"], "frobnicate"),
        (["reproduce", "no-such-study"], "available studies"),
        (
            ["reproduce", "--scheduler", "tcp://127.0.0.1:1", "--cluster", "local", "x"],
            "at most one of --scheduler and --cluster",
        ),
        (["report", "/nonexistent/dir"], "run directory"),
    ],
)
def test_bad_arguments_exit_2_with_one_clear_line(args, needle, capsys):
    code = main(args)
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith("trocar: error:")
    assert needle in err


def test_help_lists_the_verbs():
    proc = run_cli("--help")
    assert proc.returncode == 0
    for verb in ("demo", "reproduce", "report"):
        assert verb in proc.stdout


def test_reproduce_list_has_one_study_a_line_name_first():
    proc = run_cli("reproduce", "--list")
    assert proc.returncode == 0
    from trocar.runner import available_studies

    names = list(available_studies())
    lines = [l for l in proc.stdout.splitlines() if l.strip()]
    assert [l.split("\t")[0] for l in lines] == names
    assert all(len(l.split("\t")) == 2 and l.split("\t")[1] for l in lines)


def test_reproduce_a_user_study_by_reference_and_rebuild_its_report(tmp_path):
    out = tmp_path / "u"
    proc = run_cli("reproduce", "trocar.runner._selftest:NOOP", "--out", str(out), "--option", "n=5", "--no-progress")
    assert proc.returncode == 0, proc.stderr
    assert json.loads((out / "summary.json").read_text())["count"] == 5
    (out / "report.html").unlink()
    proc = run_cli("report", str(out))
    assert proc.returncode == 0 and (out / "report.html").exists()


def test_version_prints_the_installed_version_and_exits_0(capsys, monkeypatch):
    import importlib.metadata

    import trocar
    from trocar.cli import version_string

    proc = run_cli("--version")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == f"trocar {importlib.metadata.version('trocar')}\n" and proc.stderr == ""
    assert main(["--version"]) == 0 and capsys.readouterr().out.strip() == version_string()

    def not_installed(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "version", not_installed)  # a source tree on sys.path, not installed
    assert version_string() == f"trocar {trocar.__version__}"
    monkeypatch.delattr(trocar, "__version__")
    assert version_string() == "trocar unknown"
