"""--mcap through the runner: files per trial, the manifest's account, export from traces alone, cuts, resume."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

pytest.importorskip("foxglove", reason="foxglove-sdk not installed (pip install 'trocar[mcap]')")
pytest.importorskip("mcap_protobuf", reason="mcap-protobuf-support not installed (pip install 'trocar[mcap]')")

from trocar.io.mcap import expected_counts, read_mcap
from trocar.runner import export_run_mcap, mcap_entries, read_trace, run_study

HERE = Path(__file__).resolve().parent
TOY = "trocar_trace_toy:STUDY"


@pytest.fixture(autouse=True)
def toy_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(HERE))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(HERE), *filter(None, [os.environ.get("PYTHONPATH")])]))


def manifest(out):
    return json.loads((Path(out) / "manifest.json").read_text())


def test_mcap_per_trial_matches_its_trace_and_export_rebuilds_the_same_bytes(tmp_path):
    out = tmp_path / "m"
    run_study(TOY, out, executor="pool", workers=2, mcap=True, mcap_trials="0,2")
    assert sorted(p.name for p in (out / "mcap").glob("*.mcap")) == ["0.mcap", "2.mcap"]
    assert sorted(p.stem for p in (out / "traces").glob("*.parquet")) == ["0", "2"]  # --mcap stores the traces too
    m = manifest(out)
    for tid in ("0", "2"):
        e = m["mcap"][tid]
        trace, meta = read_trace(out / "traces" / f"{tid}.parquet")
        c = read_mcap(out / "mcap" / f"{tid}.mcap")
        counts = {t: len(v) for t, v in c.by_topic().items()}
        assert (
            e["status"] == "complete"
            and e["topics"] == counts == expected_counts(trace)
            and e["messages"] == len(c.messages)
        )
        assert json.loads(c.metadata["trocar.trial"]["params"])["i"] == int(tid)
        assert json.loads(c.metadata["trocar.run"]["seed"]) == 0 and "command" in c.metadata["trocar.run"]
        assert f"mcap/{tid}.mcap" in m["files"]
    original = {p.name: p.read_bytes() for p in (out / "mcap").glob("*.mcap")}
    for p in (out / "mcap").glob("*.mcap"):
        p.unlink()
    done = export_run_mcap(out)
    assert [d["trial_id"] for d in done] == ["0", "2"] and all(d["was"] == "missing" for d in done)
    assert {
        p.name: p.read_bytes() for p in (out / "mcap").glob("*.mcap")
    } == original  # byte for byte, from the traces alone


def test_a_run_killed_while_writing_an_mcap_says_so_and_resume_writes_it_again(tmp_path, monkeypatch):
    import trocar.runner._mcap as ex

    out = tmp_path / "k"
    real = ex.write_trace_mcap
    calls = {"n": 0}

    def killed_midway(path, trace, **kw):
        calls["n"] += 1
        counts = real(path, trace, chunk_size=4096, **{k: v for k, v in kw.items() if k != "chunk_size"})
        if calls["n"] == 2:  # the state a SIGKILL leaves: the file stops mid-chunk, the manifest says "writing"
            data = Path(path).read_bytes()
            Path(path).write_bytes(data[: len(data) // 2])
            raise KeyboardInterrupt
        return counts

    monkeypatch.setattr(ex, "write_trace_mcap", killed_midway)
    with pytest.raises(KeyboardInterrupt):
        run_study(TOY, out, executor="inprocess", mcap=True, options={"ticks": 800})
    m = manifest(out)
    assert (
        m["status"] == "interrupted"
        and m["mcap"]["0"]["status"] == "complete"
        and m["mcap"]["1"]["status"] == "writing"
    )
    entries = mcap_entries(out)
    assert (
        entries["0"]["state"] == "complete" and entries["1"]["state"] == "cut" and entries["1"]["readable_messages"] > 0
    )
    assert read_mcap(out / "mcap" / "1.mcap").complete is False
    monkeypatch.setattr(ex, "write_trace_mcap", real)
    before0 = (out / "mcap" / "0.mcap").read_bytes()
    res = run_study(TOY, out, executor="inprocess", mcap=True, options={"ticks": 800})
    assert res.resumed == 2  # trial 1's record was journaled before its MCAP: it does not run again
    m = manifest(out)
    assert all(m["mcap"][t]["status"] == "complete" for t in "0123")
    assert m["mcap"]["1"].get("rewritten_after_cut") is True
    assert (out / "mcap" / "0.mcap").read_bytes() == before0  # a finished trial's complete file is kept
    assert all(e["state"] == "complete" for e in mcap_entries(out).values())
