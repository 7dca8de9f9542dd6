"""``report.html``: a self-contained page per run directory.

It holds the study's tables (headed "Results beside the paper" when one has a column of the paper's
numbers, else "Results"), its figures embedded as PNG, its notes, the failed trials, the summary and
the manifest (versions, seed, command, wall time).
:func:`rebuild_report` recomputes summary and report from ``records.parquet`` alone.
"""

from __future__ import annotations

import base64
import html
import io
import json
import re
from pathlib import Path
from typing import Any

from trocar.runner._rundir import RunDirectory, RunDirectoryLock, load_rows, read_json, to_jsonable, write_json
from trocar.runner._study import ReportContent, Study

_CSS = (
    "\n"
    "body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:2em auto;max-width:1100px;color:#222;"
    "line-height:1.4}\n"
    "h1{font-size:1.6em;margin-bottom:.2em} "
    "h2{font-size:1.25em;border-bottom:1px solid #ddd;padding-bottom:.2em;margin-top:1.6em}\n"
    "table{border-collapse:collapse;margin:.6em 0 1em 0;font-size:.92em} "
    "th,td{border:1px solid #ccc;padding:.25em .6em;text-align:right}\n"
    "th{background:#f2f4f7} td:first-child,th:first-child{text-align:left}\n"
    ".note{color:#555;font-size:.9em} figure{margin:1em 0} figcaption{color:#444;font-size:.9em}\n"
    "img{max-width:100%;border:1px solid #eee} pre{background:#f7f7f7;padding:.6em;overflow-x:auto;font-size:.85em}\n"
    ".bad{color:#a00} section{margin-bottom:1.4em} section table{min-width:32em}\n"
)


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        if value != value:
            return "n/a"
        return f"{value:.4g}" if abs(value) < 1e5 else f"{value:.3e}"
    if value is None:
        return "—"
    return str(value)


def page_head(title: str) -> str:
    """The start of a trocar page up to its ``<body>``: charset, ``title`` and the reports' style sheet."""
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<style>{_CSS}</style></head><body>"
    )


def table_html(title: str, columns: list[str], rows: list[list[Any]], note: str = "") -> str:
    """A table as the reports show it: an ``<h3>`` title (none when empty), header, cells (numbers to 4
    significant digits, ``None`` as "—", NaN as "n/a") and a note under it."""
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in columns)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(v))}</td>" for v in r) + "</tr>" for r in rows)
    note_html = f'<p class="note">{html.escape(note)}</p>' if note else ""
    title_html = f"<h3>{html.escape(title)}</h3>" if title else ""
    return f"{title_html}<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>{note_html}"


#: A column of the source's own numbers: its name starts with "paper" or "report" (Yi's text is a report),
#: bare or in brackets ("(paper)", "paper [mm]", "report mean err"); not "paper's order" (our count).
_PAPER_COLUMN = re.compile(r"\(?(paper|report)(?!')\b")


def _has_paper_column(tables) -> bool:
    """Whether any of ``tables`` has a column of the source paper's numbers (:data:`_PAPER_COLUMN`)."""
    return any(_PAPER_COLUMN.match(str(c).strip().lower()) for t in tables for c in t.columns)


def render_html(
    study: Study,
    content: ReportContent,
    summary: dict,
    manifest: dict,
    figures_png: list[tuple[str, str, bytes]],
    failed_rows: list[dict],
) -> str:
    """The report page as a string (figures given as ``(name, caption, png_bytes)``)."""
    parts = [page_head(f"trocar — {study.name}")]
    parts.append(f"<h1>trocar reproduce {html.escape(study.name)}</h1><p>{html.escape(study.description)}</p>")
    trials = summary.get("trials", {})
    cls = "bad" if trials.get("failed") else ""
    parts.append(
        f"<p class='{cls}'>Trials: {trials.get('total', '?')} total, {trials.get('failed', '?')} failed. Seed "
        f"{manifest.get('seed')}; quick = {manifest.get('config', {}).get('quick')}.</p>"
    )
    if content.tables:
        # "beside the paper" only where a table has the paper's column (a study with no paper: "Results")
        parts.append("<h2>Results beside the paper</h2>" if _has_paper_column(content.tables) else "<h2>Results</h2>")
        for t in content.tables:
            parts.append(table_html(t.title, t.columns, t.rows, t.note))
    if content.notes:
        parts.append("<h2>Notes</h2><ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in content.notes) + "</ul>")
    if figures_png:
        parts.append("<h2>Figures</h2>")
        for name, caption, png in figures_png:
            b64 = base64.b64encode(png).decode("ascii")
            parts.append(
                f"<figure><img alt='{html.escape(name)}' "
                f"src='data:image/png;base64,{b64}'><figcaption>{html.escape(caption)}</figcaption></figure>"
            )
    if failed_rows:
        parts.append("<h2 class='bad'>Failed trials</h2>")
        parts.append(
            table_html(
                "",
                ["trial", "attempts", "error"],
                [[r.get("trial_id"), r.get("attempts"), r.get("error")] for r in failed_rows],
            )
        )
    parts.append(
        "<h2>Summary (summary.json)</h2><pre>" + html.escape(json.dumps(to_jsonable(summary), indent=2)) + "</pre>"
    )
    versions = manifest.get("versions", {})
    rows = [
        ["command", manifest.get("command")],
        ["seed", manifest.get("seed")],
        ["started", manifest.get("started_at")],
        ["finished", manifest.get("finished_at")],
        ["wall time (s)", manifest.get("wall_time_s")],
        ["executor", manifest.get("config", {}).get("executor")],
    ]
    rows += [[k, v] for k, v in versions.items() if v]
    parts.append("<h2>Manifest</h2>" + table_html("", ["item", "value"], rows))
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(
    out: Path, study: Study, rows: list[dict], summary: dict, failed_rows: list[dict], run: RunDirectory | None = None
) -> tuple[Path, ReportContent]:
    """Build the study's report content, save its figures as PNG and write ``report.html``;
    return its path and the content (tables, notes)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    content = study.report(rows, summary) if (study.report is not None and rows) else ReportContent()
    figures_png = []
    (out / "figures").mkdir(exist_ok=True)
    for fig in content.figures:
        buf = io.BytesIO()
        fig.figure.savefig(buf, format="png", dpi=100, bbox_inches="tight")
        plt.close(fig.figure)
        png = buf.getvalue()
        (out / "figures" / f"{fig.name}.png").write_bytes(png)
        if run is not None:
            run.register_file(f"figures/{fig.name}.png")
        figures_png.append((fig.name, fig.caption, png))
    manifest = read_json(out / "manifest.json") if (out / "manifest.json").exists() else {}
    if run is not None:
        manifest = run.manifest
    page = render_html(study, content, summary, manifest, figures_png, failed_rows)
    path = out / "report.html"
    path.write_text(page)
    if run is not None:
        run.register_file("report.html")
    return path, content


def rebuild_report(out, *, wait: bool = False) -> tuple[Path, ReportContent]:
    """Recompute ``summary.json`` and ``report.html`` of a run directory from its stored records.

    Holds the directory's lock while it writes (``wait``: wait for another process instead of refusing).
    """
    from trocar.errors import ValidationError
    from trocar.runner._registry import get_study

    out = Path(out)
    if not (out / "manifest.json").exists():
        raise ValidationError(f"Expected a run directory with manifest.json, got {str(out)!r}")
    with RunDirectoryLock(out, wait=wait, command="trocar report"):
        manifest = read_json(out / "manifest.json")
        ref = manifest.get("config", {}).get("reference")
        if not ref:
            raise ValidationError(f"Expected a study run directory (its manifest names no study), got {str(out)!r}")
        study = get_study(ref)
        rows, failed = load_rows(out)
        summary = dict(study.summarize(rows)) if rows else {}
        summary["trials"] = {"total": len(rows) + len(failed), "failed": len(failed)}
        write_json(out / "summary.json", summary)
        return write_report(out, study, rows, summary, failed)
