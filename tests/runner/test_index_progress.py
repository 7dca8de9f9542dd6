"""What ``trocar reproduce`` shows people: ``index.html`` (headline numbers beside the paper's, links, the
reports' style), the report's results heading, piped progress lines and piped tables that are never cut."""

from __future__ import annotations

import html.parser
import io
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from trocar.runner import ReportContent, ReportTable, Study, get_study, write_index
from trocar.runner._progress import TrialProgress, progress_line
from trocar.runner._report import render_html

GOLDEN = Path(__file__).parents[1] / "golden"
VOID = {"meta", "br", "img", "hr", "link", "input"}


class _Page(html.parser.HTMLParser):
    """Checks that every element is closed in order; collects links, headings and table cells."""

    def __init__(self):
        super().__init__()
        self.stack: list[str] = []
        self.errors: list[str] = []
        self.links: list[str] = []
        self.cells: list[str] = []
        self.h2: list[str] = []
        self._text: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        if tag == "a":
            self.links.append(dict(attrs).get("href"))
        if tag in ("td", "th", "h2"):
            self._text = []
        if tag not in VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes {self.stack[-1] if self.stack else 'nothing'}")
            return
        self.stack.pop()
        if tag in ("td", "th", "h2") and self._text is not None:
            (self.h2 if tag == "h2" else self.cells).append("".join(self._text).strip())
            self._text = None

    def handle_data(self, data):
        if self._text is not None:
            self._text.append(data)


def _parse(text: str) -> _Page:
    page = _Page()
    page.feed(text)
    page.close()
    assert not page.errors, page.errors[:5]
    assert page.stack == [], f"unclosed: {page.stack}"
    return page


def _stored_run(base: Path, name: str, summary: dict, *, failed: int = 0) -> None:
    """A run directory as ``trocar reproduce all`` leaves it, reduced to what the index reads."""
    run = base / name
    run.mkdir(parents=True)
    total = summary.get("trials", {}).get("total", 4)
    (run / "summary.json").write_text(json.dumps({**summary, "trials": {"total": total, "failed": failed}}))
    (run / "manifest.json").write_text(
        json.dumps({"config": {"reference": name, "quick": True}, "seed": 0, "wall_time_s": 12.5})
    )
    (run / "report.html").write_text("<!doctype html><html><body>report</body></html>")


def test_index_from_stored_summaries_shows_headlines_beside_the_papers_and_links(tmp_path):
    flexion = json.loads((GOLDEN / "flexion.json").read_text())
    haptic = json.loads((GOLDEN / "haptic.json").read_text())
    _stored_run(tmp_path, "flexion", flexion)
    _stored_run(tmp_path, "haptic", haptic, failed=1)
    path = write_index(tmp_path, ["flexion", "haptic"], skipped={"vision-tool": "pip install 'trocar[vision]'"})
    text = path.read_text()
    page = _parse(text)
    assert page.links == ["flexion/report.html", "haptic/report.html"]
    for link in page.links:
        assert (tmp_path / link).is_file()
    assert page.h2 == ["flexion", "haptic", "vision-tool"]
    assert "<style>" in text and "border-collapse" in text  # the reports' style sheet
    cells = page.cells
    # flexion: Flex-Track's max depth, ours (mean +- sd of the stored summary) next to the paper's 1.0 +- 0.5
    ft = flexion["flex_track"]
    i = cells.index("max depth, Flex-Track (mm)")
    assert cells[i + 1] == f"{ft['max_depth_mm_mean']:.2f} +- {ft['max_depth_mm_sd']:.2f}"
    assert cells[i + 2] == get_study("flexion").paper["max_depth_mm"]["flex_track"] == "1.0 +- 0.5"
    # haptic: the condition number beside "about 2", the pitch torque beside 8.4 N m
    i = cells.index("max condition number, +-60 deg square, q3 = 0")
    assert cells[i + 1] == f"{haptic['max_condition_number']:.4g}"
    assert cells[i + 2].startswith("about 2")
    i = cells.index("required torque, pitch (N m)")
    assert cells[i + 1:i + 3] == [f"{haptic['required_torque_nm']['pitch']:.4g}", "8.4"]  # fmt: skip
    assert f"Trials: {flexion['trials']['total']} total, 0 failed; 12 s (quick grid)." in text
    assert re.search(r"<p class='bad'>Trials: \d+ total, 1 failed; 12 s \(quick grid\)\.</p>", text)  # haptic
    assert "Skipped: pip install &#x27;trocar[vision]&#x27;" in text


def test_index_headlines_of_every_snapshotted_study_come_from_its_summary_and_paper(tmp_path):
    names = sorted(p.stem for p in GOLDEN.glob("*.json"))
    assert len(names) >= 7
    for name in names:
        summary = json.loads((GOLDEN / f"{name}.json").read_text())
        study = get_study(name)
        rows = study.headlines(summary)
        assert rows, name
        assert all(isinstance(label, str) and label for label, _, _ in rows), name
        assert all(ours is not None for _, ours, _ in rows), name
        # a paper value is one the study keeps (in Study.paper), never one of ours
        papers = json.dumps(study.paper)
        for label, _, theirs in rows:
            if theirs is not None and name != "homing":  # homing: the mean of the report's own averages
                numbers = re.findall(r"\d+(?:\.\d+)?", str(theirs))  # "2.8 / 1.8": two of the paper's numbers
                assert str(theirs) in papers or all(x in papers for x in numbers), (name, label, theirs)
        _stored_run(tmp_path, name, summary)
    page = _parse(write_index(tmp_path).read_text())  # every stored run, sorted
    assert page.links == [f"{n}/report.html" for n in names]
    assert "Headline numbers unavailable" not in "".join(page.cells)


def test_index_default_headline_and_a_failing_hook_are_shown_not_hidden(tmp_path):
    def broken(summary, paper):
        return [("x", summary["missing"], None)]

    plain = Study("plain", "d", lambda quick: {}, lambda p, r: {}, lambda rows: {}, paper={"rate_hz": 30})
    assert plain.headlines({"trials": {"total": 1}, "label": "a", "error_mm": 0.5, "rate_hz": 29.9}) == [
        ("rate hz", 29.9, 30),
        ("error mm", 0.5, None),
    ]
    assert plain.headlines({"trials": {"total": 3, "failed": 3}}) == []
    with pytest.raises(KeyError):
        Study("b", "d", lambda quick: {}, lambda p, r: {}, lambda rows: {}, headline=broken).headlines({"a": 1})


def test_results_heading_says_beside_the_paper_only_with_a_paper_column():
    study = get_study("image-guided")
    summary = json.loads((GOLDEN / "image-guided.json").read_text())
    for key, v in summary.items():  # the snapshot has no wall_error_* (regenerate.is_timing_key: 'wall')
        if "/" in key:
            for col in ("wall_error_rms_mm", "wall_error_mean_mm", "at_max_wall_error_mm"):
                v.setdefault(col, 0.0)
    content = study.report([], summary)
    page = render_html(study, content, summary, {"config": {"quick": True}}, [], [])
    assert "beside the paper" not in page and "<h2>Results</h2>" in page
    assert "+- 0.00" not in page and "(n = 1)" in page  # one subject per configuration in the quick grid
    with_paper = ReportContent(tables=[ReportTable("t", ["quantity", "ours", "(paper)"], [["a", 1, 2]])])
    assert "<h2>Results beside the paper</h2>" in render_html(study, with_paper, {}, {}, [], [])
    ours_only = ReportContent(tables=[ReportTable("t", ["cell", "subjects in paper's order"], [["a", 1]])])
    assert "<h2>Results</h2>" in render_html(study, ours_only, {}, {}, [], [])


def test_progress_lines_when_not_a_terminal():
    out = io.StringIO()
    with TrialProgress(True, "toy", 20, 0, stream=out, interval_s=1e9, heartbeat_s=1e9) as bar:
        assert bar.mode == "lines"
        for k in range(20):
            bar.advance(ok=k != 3)
    lines = out.getvalue().splitlines()
    # the start, one line per tenth (every 2 trials), and no second line for the last
    assert len(lines) == 11
    assert lines[0] == "toy: 0/20 trials, 0 failed, elapsed 0:00:00, ETA ?"
    assert re.fullmatch(r"toy: 2/20 trials, 0 failed, elapsed 0:00:00, ETA 0:00:00", lines[1])
    assert lines[-1].startswith("toy: 20/20 trials, 1 failed, elapsed ")
    silent = io.StringIO()
    with TrialProgress(False, "toy", 3, 0, stream=silent) as bar:
        bar.advance(ok=True)
    assert silent.getvalue() == ""
    assert progress_line("s", 5, 10, 0, 3725.0, 60.4) == "s: 5/10 trials, 0 failed, elapsed 1:02:05, ETA 0:01:00"


def test_progress_heartbeat_while_a_trial_runs_long():
    import time

    out = io.StringIO()
    with TrialProgress(True, "slow", 2, 1, stream=out, heartbeat_s=0.2):  # one trial resumed, one running
        time.sleep(1.5)
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("slow: 1/2 trials") and len(lines) >= 3
    assert all(line.startswith("slow: 1/2 trials, 0 failed, elapsed") for line in lines)


def test_piped_reproduce_prints_progress_lines_and_whole_tables(tmp_path):
    out = tmp_path / "haptic"
    proc = subprocess.run(
        [sys.executable, "-m", "trocar", "reproduce", "haptic", "--quick", "--out", str(out), "--workers", "1"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("haptic: ")]
    assert len(lines) >= 3, proc.stderr
    assert re.fullmatch(r"haptic: 0/(\d+) trials, 0 failed, elapsed \d:\d\d:\d\d, ETA \?", lines[0])
    total = int(re.match(r"haptic: 0/(\d+)", lines[0]).group(1))
    assert re.fullmatch(rf"haptic: {total}/{total} trials, 0 failed, elapsed \d:\d\d:\d\d, ETA 0:00:00", lines[-1])
    assert "…" not in proc.stdout  # no header or cell cut with an ellipsis
    # the run it left is indexed with its headline numbers
    page = _parse(write_index(tmp_path).read_text())
    assert page.links == ["haptic/report.html"]
    assert "singular points in the workspace" in page.cells


def test_print_table_piped_wraps_long_cells_instead_of_cutting_them(capsys):
    from trocar.cli._common import print_table

    long_cell = "no significant improvement over free motion (noise, resolution)"
    print_table("t", ["status", "breathing surface tracked [mm]"], [[long_cell, "1.25"]])
    text = capsys.readouterr().out
    assert "…" not in text and "status" in text and "breathing surface tracked [mm]" in text
    assert long_cell in text  # natural width: one line
    wide = [f"column {i} with a long header" for i in range(12)]
    print_table("wide", wide, [["x" * 40] * 12])
    text = capsys.readouterr().out
    assert "…" not in text
    assert max(len(line) for line in text.splitlines()) <= 200
    assert sum(line.count("x") for line in text.splitlines()) == 12 * 40  # every x, folded onto more lines
