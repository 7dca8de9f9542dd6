"""``trocar export`` and ``trocar reproduce --traces/--mcap``: exit codes and one-line errors."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from trocar.cli import main

TOY_DIR = Path(__file__).resolve().parents[1] / "runner"
TOY = "trocar_trace_toy:STUDY"


@pytest.fixture(autouse=True)
def toy_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(TOY_DIR))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(TOY_DIR), *filter(None, [os.environ.get("PYTHONPATH")])]))


def test_bad_arguments_exit_2_with_one_line(tmp_path, capsys):
    assert main(["export", str(tmp_path / "nope"), "--mcap"]) == 2
    assert "RUN_DIR" in capsys.readouterr().err
    assert main(["export", str(tmp_path)]) == 2
    assert "--mcap" in capsys.readouterr().err
    assert (
        main(
            ["reproduce", TOY, "--out", str(tmp_path / "a"), "--mcap-trials", "first", "--in-process", "--no-progress"]
        )
        == 2
    )
    assert "--mcap with --mcap-trials" in capsys.readouterr().err
    assert (
        main(["reproduce", TOY, "--out", str(tmp_path / "a"), "--traces", "0,9", "--in-process", "--no-progress"]) == 2
    )
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--traces" in err and "0..3" in err
    assert (
        main(
            [
                "reproduce",
                "trocar.runner._selftest:NOOP",
                "--out",
                str(tmp_path / "b"),
                "--traces",
                "all",
                "--in-process",
                "--no-progress",
            ]
        )
        == 2
    )
    assert "declares none" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "a"), "--mcap"]) == 2  # nothing was run: no manifest
    capsys.readouterr()


def test_reproduce_mcap_then_export_and_check(tmp_path, capsys):
    pytest.importorskip("foxglove", reason="foxglove-sdk not installed (pip install 'trocar[mcap]')")
    out = tmp_path / "run"
    assert (
        main(["reproduce", TOY, "--out", str(out), "--mcap", "--mcap-trials", "1-2", "--in-process", "--no-progress"])
        == 0
    )
    assert sorted(p.name for p in (out / "mcap").glob("*")) == ["1.mcap", "2.mcap"]
    capsys.readouterr()
    assert main(["export", str(out), "--check"]) == 0
    assert capsys.readouterr().out.count("complete") == 2
    data = (out / "mcap" / "2.mcap").read_bytes()
    (out / "mcap" / "2.mcap").write_bytes(data[: len(data) // 3])
    assert main(["export", str(out), "--check"]) == 1
    assert "cut" in capsys.readouterr().out
    assert main(["export", str(out), "--mcap", "--mcap-trials", "2"]) == 0
    assert "was cut" in capsys.readouterr().out
    assert (out / "mcap" / "2.mcap").read_bytes() == data
    m = json.loads((out / "manifest.json").read_text())
    assert m["mcap"]["2"]["status"] == "complete" and m["status"] == "ok"


def test_a_missing_mcap_extra_is_one_line_and_exit_2_before_any_trial(tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "foxglove", None)  # import foxglove -> ImportError, as on a core install
    out = tmp_path / "run"
    assert main(["reproduce", TOY, "--out", str(out), "--mcap", "--in-process", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'trocar[mcap]'" in err and "foxglove-sdk" in err
    assert not (out / "trials.jsonl").exists()
    assert (
        main(["reproduce", TOY, "--out", str(out), "--traces", "first", "--in-process", "--no-progress"]) == 0
    )  # traces need no extra
    assert (out / "traces" / "0.parquet").exists()
    capsys.readouterr()
    assert main(["export", str(out), "--mcap"]) == 2
    assert "pip install 'trocar[mcap]'" in capsys.readouterr().err
