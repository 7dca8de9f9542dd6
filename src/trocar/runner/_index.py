"""``index.html`` of ``trocar reproduce all``: the page people read first.

One section per study: its description, a link to its ``report.html``, its trial counts and its headline
numbers beside the paper's (:meth:`trocar.runner.Study.headlines`: ours from the study's ``summary.json``, the
paper's from ``Study.paper``), styled like the reports. Everything is read back from the run directories, so
the index can be rebuilt from stored runs alone (:func:`write_index`).
"""

from __future__ import annotations

import html
from collections.abc import Mapping, Sequence
from pathlib import Path

from trocar.runner._report import page_head, table_html
from trocar.runner._rundir import read_json

_INTRO = (
    "Each study's headline numbers from its summary.json, beside the paper's where the paper reports that number "
    "('—': the paper has no such number). Follow a study's name for its report: every table, "
    "figure and note, the failed trials and the manifest."
)


def _study_section(base: Path, name: str) -> str:
    """The section of one study: heading with the report's link, description, trials, headline table."""
    from trocar.runner._registry import get_study

    run = base / name
    link = f"<a href='{html.escape(name)}/report.html'>{html.escape(name)}</a>"
    if not (run / "summary.json").is_file():
        return f"<section><h2>{link}</h2><p class='bad'>No summary.json in {html.escape(str(run))}.</p></section>"
    summary = read_json(run / "summary.json")
    manifest = read_json(run / "manifest.json") if (run / "manifest.json").is_file() else {}
    config = manifest.get("config", {})
    trials = summary.get("trials", {})
    parts = [f"<section><h2>{link}</h2>"]
    try:
        study = get_study(config.get("reference") or name)
    except Exception as exc:  # noqa: BLE001 - a study renamed or gone since the run: say so, list the rest
        parts.append(f"<p class='bad'>Study not found: {html.escape(str(exc))}</p>")
        study = None
    if study is not None:
        parts.append(f"<p>{html.escape(study.description)}</p>")
    cls = " class='bad'" if trials.get("failed") else ""
    wall = manifest.get("wall_time_s")
    parts.append(
        f"<p{cls}>Trials: {trials.get('total', '?')} total, {trials.get('failed', '?')} failed"
        + (f"; {float(wall):.0f} s" if isinstance(wall, int | float) else "")
        + (" (quick grid)" if config.get("quick") else "")
        + ".</p>"
    )
    if study is not None:
        parts.append(_headline_html(study, summary))
    parts.append("</section>")
    return "".join(parts)


def _headline_html(study, summary: dict) -> str:
    """The headline table of one study, or one line saying why there is none."""
    try:
        rows = study.headlines(summary)
    except Exception as exc:  # noqa: BLE001 - the index must list every study; the failure is shown, not hidden
        return (
            f"<p class='bad'>Headline numbers unavailable: {html.escape(type(exc).__name__)}: "
            f"{html.escape(str(exc))}</p>"
        )
    if not rows:
        return "<p class='note'>No headline numbers (no successful trial).</p>"
    has_paper = any(theirs is not None for _, _, theirs in rows)
    columns = ["measure", "ours", "paper"] if has_paper else ["measure", "ours"]
    cells = [[label, ours, theirs] if has_paper else [label, ours] for label, ours, theirs in rows]
    return table_html("", columns, cells)


def render_index(base: Path, names: Sequence[str], skipped: Mapping[str, str] | None = None) -> str:
    """The index page as a string.

    Parameters
    ----------
    base : pathlib.Path
        The directory holding one run directory per study (``base/<name>/``).
    names : sequence of str
        The studies, in the order to show them.
    skipped : mapping of str -> str, optional
        Studies that did not run, with the reason (a missing extra).

    Returns
    -------
    str
        A self-contained HTML page.
    """
    parts = [
        page_head("trocar — studies"),
        "<h1>trocar reproduce all</h1>",
        f"<p class='note'>{html.escape(_INTRO)}</p>",
    ]
    parts += [_study_section(Path(base), name) for name in names]
    for name, why in (skipped or {}).items():
        parts.append(
            f"<section><h2>{html.escape(name)}</h2><p class='bad'>Skipped: "
            f"{html.escape(str(why or 'not run'))}</p></section>"
        )
    parts.append("</body></html>")
    return "\n".join(parts)


def write_index(base, names: Sequence[str] | None = None, skipped: Mapping[str, str] | None = None) -> Path:
    """Write ``base/index.html`` from the run directories under ``base``.

    Parameters
    ----------
    base : str or pathlib.Path
        The directory ``trocar reproduce all --out`` wrote (one run directory per study).
    names : sequence of str, optional
        The studies to list, in order; default: every subdirectory with a ``manifest.json``, sorted.
    skipped : mapping of str -> str, optional
        Studies that did not run, with the reason, listed last.

    Returns
    -------
    pathlib.Path
        The path of the page written.
    """
    base = Path(base)
    if names is None:
        names = sorted(p.name for p in base.iterdir() if (p / "manifest.json").is_file())
    path = base / "index.html"
    path.write_text(render_index(base, list(names), skipped))
    return path
