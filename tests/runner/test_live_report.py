"""The report of a ``trocar live`` run (``runner.write_live_report``, ``trocar report DIR``): built from a real short
``trocar live --bench-sim`` run (and a ``--wall tracked`` one), from a run killed while it streamed (only
``ticks.arrows``, no summary), and from a run without the true tip; the page is parsed (``html.parser``), its
figures exist as valid PNGs, its headline numbers are summary.json's and its incursion rows name their wall."""

from __future__ import annotations

import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import zlib
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from trocar.cli import main
from trocar.runner import write_live_report

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
WALL_NAMES = {"enforced wall", "true wall", "nominal wall"}


class _Page(HTMLParser):
    """The parts of a report page the tests check: tables per section id, images, captions, list items, headings."""

    def __init__(self, text: str):
        super().__init__()
        self.tables: dict[str, list[list[list[str]]]] = {}
        self.images: list[str] = []
        self.captions: list[str] = []
        self.items: list[str] = []
        self.headings: list[str] = []
        self._section, self._cell, self._text = "", None, None
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "section":
            self._section = a.get("id", "")
        elif tag == "table":
            self.tables.setdefault(self._section, []).append([])
        elif tag == "tr":
            self.tables[self._section][-1].append([])
        elif tag in ("td", "th"):
            self._cell = []
        elif tag == "img":
            self.images.append(a.get("src", ""))
        elif tag in ("figcaption", "li", "h2", "h3"):
            self._text = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.tables[self._section][-1][-1].append("".join(self._cell).strip())
            self._cell = None
        elif tag == "section":
            self._section = ""
        elif tag in ("figcaption", "li", "h2", "h3") and self._text is not None:
            text = "".join(self._text).strip()
            {"figcaption": self.captions, "li": self.items}.get(tag, self.headings).append(text)
            self._text = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)
        if self._text is not None:
            self._text.append(data)

    def rows(self, section: str) -> list[list[str]]:
        """The body rows of the first table in ``section`` (its header row left out)."""
        return self.tables[section][0][1:]

    def value(self, quantity: str) -> str:
        return {r[0]: r[1] for r in self.rows("headline")}[quantity]


def _valid_png(data: bytes) -> bool:
    """A PNG signature, an IHDR chunk with a non-zero size and a matching CRC, and an IEND chunk at the end."""
    if not data.startswith(PNG_SIGNATURE) or not data.endswith(b"IEND\xaeB`\x82"):
        return False
    length, kind = struct.unpack(">I4s", data[8:16])
    w, h = struct.unpack(">II", data[16:24])
    (crc,) = struct.unpack(">I", data[16 + length : 20 + length])
    return kind == b"IHDR" and w > 0 and h > 0 and crc == zlib.crc32(data[12 : 16 + length])


def _check_figures(page: _Page, out: Path) -> list[str]:
    """Every figure the page references exists in figures/ as a valid PNG, the same bytes as the embedded image."""
    import base64

    names = []
    for src, caption in zip(page.images, page.captions, strict=True):
        ref = caption[caption.rindex("(figures/") + 1 : -1]
        assert ref.endswith(".png"), caption
        data = (out / ref).read_bytes()
        assert _valid_png(data), ref
        assert base64.b64decode(src.split(",", 1)[1]) == data, ref
        names.append(Path(ref).stem)
    assert sorted(p.stem for p in (out / "figures").glob("*.png")) == sorted(names)
    return names


def _close(cell: str, value: float, rel: float = 1e-3) -> bool:
    return abs(float(cell) - value) <= rel * max(abs(value), 1e-9)


def _check_headline(page: _Page, summary: dict) -> None:
    """The headline table's numbers are summary.json's (to the 4 significant digits the page prints)."""
    assert int(page.value("updates")) == summary["updates"]
    assert _close(page.value("update rate (Hz)"), summary["update_rate_hz"])
    assert _close(page.value("duration (s)"), summary["duration_s"])
    lat = summary["latency_rx_to_servo_ms"]
    assert _close(page.value("receipt -> servo_cp latency median (ms)"), lat["median"])
    assert _close(page.value("receipt -> servo_cp latency p99 (ms)"), lat["p99"])
    for key, quantity in (("fallbacks", "fallbacks"), ("safety_events", "safety events")):
        want = ", ".join(f"{k}: {v}" for k, v in summary[key].items()) or "none"
        assert page.value(quantity) == want
    assert page.value("how it ended").startswith("ok: " + summary["ended"])


def _check_incursion(page: _Page, summary: dict) -> dict[str, list[str]]:
    """One row per wall the summary has an incursion against, naming the wall, with the summary's numbers."""
    rows = {r[0]: r for r in page.rows("incursion")}
    keys = {"enforced wall": "incursion_enforced", "true wall": "incursion_true", "nominal wall": "incursion"}
    assert set(rows) == {name for name, key in keys.items() if key in summary} and set(rows) <= WALL_NAMES
    for name, row in rows.items():
        inc = summary[keys[name]]
        assert "wall" in row[1] and len(row[1]) > 12  # what the wall is, in words
        assert _close(row[2], inc["max_depth_mm"]) and _close(row[3], inc["time_in_region_pct"])
        assert int(row[4]) == inc["samples"]
    return rows


def _live(out: Path, *extra: str, duration: float = 3.0) -> Path:
    """A real ``trocar live --bench-sim`` run of ``duration`` s into ``out`` (exit 0). These tests are about the
    report, not the loop: a run that faults on the loaded shared machine is tried once more (``--force``), with
    the first one's last lines kept in the failure message if the second fails too."""
    args = [sys.executable, "-m", "trocar", "live", "--bench-sim", "--duration", str(duration), *extra]
    errors = []
    for _ in range(2):
        proc = subprocess.run(
            [*args, "--no-status", "--force", "--out", str(out)], capture_output=True, text=True, env=ENV, timeout=240
        )
        if proc.returncode == 0:
            return out
        errors.append(f"exit {proc.returncode}: {proc.stderr[-1500:]}")
    raise AssertionError("\n---\n".join(errors))


@pytest.fixture(scope="module")
def known_run(tmp_path_factory) -> Path:
    return _live(tmp_path_factory.mktemp("live") / "known")


@pytest.fixture(scope="module")
def tracked_run(tmp_path_factory) -> Path:
    return _live(tmp_path_factory.mktemp("live") / "tracked", "--surface", "breathing", "--wall", "tracked")


def _page(out: Path) -> _Page:
    return _Page((out / "report.html").read_text())


def test_a_live_run_gets_a_report_with_its_figures_headline_and_walls(known_run, tmp_path):
    import matplotlib.pyplot as plt

    out = tmp_path / "run"
    shutil.copytree(known_run, out)
    for old in [out / "report.html", *(out / "figures").glob("*")]:  # what the run itself wrote, if it did
        old.unlink(missing_ok=True)
    manifest_before = (out / "manifest.json").read_bytes()
    figures_before = set(plt.get_fignums())  # another test's may be open
    path = write_live_report(out)
    assert path == out / "report.html" and set(plt.get_fignums()) == figures_before  # every figure closed
    page = _page(out)
    summary = json.loads((out / "summary.json").read_text())
    names = _check_figures(page, out)
    assert names == ["depth_beyond_wall", "tip_vs_goal", "latency_histogram", "lateness_histogram", "stages"]
    _check_headline(page, summary)
    rows = _check_incursion(page, summary)
    assert set(rows) == WALL_NAMES and "--wall known" in rows["enforced wall"][1]
    assert page.value("wall enforced") == "nominal" and "surface" not in page.tables
    assert "Missing from this run" not in page.headings
    stages = [(r[0], float(r[1])) for r in page.rows("stages")]
    want = json.loads((out / "manifest.json").read_text())["stages"]
    assert (
        [name for name, _ in stages]
        == [s["stage"] for s in want]
        == ["connecting", "warming", "waiting", "armed", "running", "stopping"]
    )
    assert all(_close(str(t), s["t_s"]) for (_, t), s in zip(stages, want, strict=True))
    assert any("late_ticks" in c and "not every tick" in c for c in page.captions)  # lateness: what is stored
    assert (out / "manifest.json").read_bytes() == manifest_before  # without run=, the manifest is not touched


def test_trocar_report_on_a_live_directory_exits_0_and_writes_the_report(known_run, tmp_path, capsys):
    out = tmp_path / "run"
    shutil.copytree(known_run, out)
    assert main(["report", str(out)]) == 0
    assert capsys.readouterr().out.strip() == f"report: {out / 'report.html'}"
    page = _page(out)
    _check_figures(page, out)
    _check_headline(page, json.loads((out / "summary.json").read_text()))


def test_trocar_report_on_a_directory_that_is_neither_says_so_in_one_line(tmp_path, capsys):
    (tmp_path / "manifest.json").write_text(json.dumps({"command": "trocar demo", "config": {}}))
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "'trocar reproduce' or 'trocar live'" in err and "trocar demo" in err


def test_a_tracked_wall_run_reports_the_surface_and_all_three_walls(tracked_run, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(tracked_run, out)
    write_live_report(out)
    page = _page(out)
    summary = json.loads((out / "summary.json").read_text())
    _check_figures(page, out)
    _check_headline(page, summary)
    rows = _check_incursion(page, summary)
    assert set(rows) == WALL_NAMES and "stereo-tracked" in rows["enforced wall"][1]
    assert "WallTrueToTracker" in rows["true wall"][1] and "fixed" in rows["nominal wall"][1]
    surface = {r[0]: r[1] for r in page.rows("surface")}
    assert (
        int(surface["updates"]) == summary["surface"]["updates"] and int(surface["lost"]) == summary["surface"]["lost"]
    )
    assert page.value("wall enforced") == "tracked"


# -- a run killed while it streamed, a run without the truth -----------------------------------------------------

_CHILD = """
import sys, time
import numpy as np
import pyarrow.parquet as pq
from trocar.bench import LIVE_COLUMNS as COLUMNS
from trocar.runner import RunDirectory, TableStream
src, out = sys.argv[1], sys.argv[2]
t = pq.read_table(src).to_pydict()
run = RunDirectory(out, command="trocar live --bench-sim --duration 3", config={"wall": "known"}, seed=0)
run.manifest["stages"] = [{"stage": "connecting", "t_s": 0.0, "at": "", "detail": ""}]
run.save_manifest()
st = TableStream(run, "ticks", COLUMNS, interval_s=0.1)
for i in range(len(t["t_s"])):
    st.append(tuple(
        np.array([t[f"{c}_{a}"][i] for a in "xyz"]) if c.startswith(("p_", "n_")) else t[c][i] for c in COLUMNS
    ))
time.sleep(0.6)  # every row in a batch on disk
print("written", flush=True)
time.sleep(60)
"""


@pytest.fixture
def killed_run(known_run, tmp_path) -> Path:
    """A ``trocar live`` run directory whose holder was SIGKILLed while it streamed: status ``running``, only
    ``ticks.arrows`` (the known run's rows), no summary.json, no timing."""
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(known_run / "ticks.parquet"), str(out)],
        stdout=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    try:
        assert proc.stdout.readline().strip() == "written"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    assert not (out / "ticks.parquet").exists() and not (out / "summary.json").exists()
    return out


def test_a_killed_run_gets_a_report_from_its_stream_that_says_what_is_missing(killed_run, known_run):
    out = killed_run
    write_live_report(out)  # no recovery: read from ticks.arrows as it is
    page = _page(out)
    assert "Missing from this run" in page.headings
    assert any("no summary.json" in x for x in page.items) and any("nominal wall" in x for x in page.items)
    n = pq.read_metadata(known_run / "ticks.parquet").num_rows
    assert int(page.value("updates")) == n  # recomputed from the stream's rows
    assert page.value("how it ended").startswith("running")
    names = _check_figures(page, out)
    assert {"depth_beyond_wall", "tip_vs_goal", "latency_histogram", "stages"} <= set(names)
    assert "lateness_histogram" not in names and any("no timing" in x for x in page.items)
    rows = {r[0]: r for r in page.rows("incursion")}
    assert set(rows) == {"enforced wall", "true wall"}  # the nominal wall's depth is derived at close: not streamed
    known = json.loads((known_run / "summary.json").read_text())
    assert _close(rows["true wall"][2], known["incursion_true"]["max_depth_mm"])
    # trocar report: the dead holder's run is recovered (crashed, the stream converted) and reported
    assert main(["report", str(out)]) == 0
    assert json.loads((out / "manifest.json").read_text())["status"] == "crashed"
    page = _page(out)
    assert page.value("how it ended").startswith("crashed") and "crash record" in {r[0] for r in page.rows("headline")}
    assert int(page.value("updates")) == n and (out / "ticks.parquet").exists()


def test_a_run_without_the_true_tip_says_so_and_still_draws_what_it_has(known_run, tmp_path):
    out = tmp_path / "notruth"
    shutil.copytree(known_run, out)
    table = pq.read_table(out / "ticks.parquet")
    nan = pa.array(np.full(table.num_rows, np.nan))
    for name in table.column_names:
        if name.startswith(("p_tip_true_world_", "depth_beyond_")):
            table = table.set_column(table.column_names.index(name), name, nan)
    pq.write_table(table, out / "ticks.parquet")
    summary = json.loads((out / "summary.json").read_text())
    for key in ("incursion", "incursion_enforced", "incursion_true"):
        summary.pop(key)
    summary["truth_available"] = False
    (out / "summary.json").write_text(json.dumps(summary))
    write_live_report(out)
    page = _page(out)
    assert any("no true tip" in x for x in page.items)
    assert "incursion" not in page.tables and "Incursion of the true tip" in page.headings
    _check_headline(page, summary)
    assert len(_check_figures(page, out)) == 5


def test_with_its_run_directory_the_report_and_figures_are_registered_in_the_manifest(known_run, tmp_path):
    from trocar.runner import RunDirectory

    run = RunDirectory(tmp_path / "run", command="trocar live --bench-sim --duration 3", config={}, seed=0)
    for name in ("ticks.parquet", "summary.json"):
        shutil.copy(known_run / name, run.path / name)
        run.register_file(name)
    run.finish("ok", release=False, reason="duration", exit_code=0)
    try:
        write_live_report(run.path, run=run)
    finally:
        run.close()
    files = json.loads((run.path / "manifest.json").read_text())["files"]
    assert "report.html" in files and "figures/depth_beyond_wall.png" in files
    assert all((run.path / f).is_file() for f in files)
