"""``report.html`` of a ``trocar live`` run, from its stored files alone (:func:`write_live_report`).

It reads ``manifest.json`` (how the run ended, its start-up ``stages``, the executor's ``timing``),
``summary.json`` (absent when the run was killed: its numbers are then recomputed from the table) and the
per-update table (``ticks.parquet``, or the ``ticks.arrows`` stream a killed run left), and writes
``figures/*.png`` and a self-contained page in the study reports' style (:func:`trocar.runner._report.page_head`,
:func:`~trocar.runner._report.table_html`): a headline table, the true tip's incursion against each wall (each
row naming its wall), the surface feed's counts; the depth beyond the walls over time with the events marked,
the tip against its goal, latency and lateness histograms, the start-up stages. What is missing (no true tip, no
surface, no summary, a cut stream) is said on the page, never raised.
"""

from __future__ import annotations

import base64
import html
import io
import json
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trocar.runner._report import page_head, table_html
from trocar.runner._rundir import read_json, to_jsonable

#: The depth columns of the per-update table: column, label, what the wall is.
_WALLS = (
    ("depth_beyond_enforced_wall_m", "enforced", "the wall the run enforced"),
    ("depth_beyond_true_wall_m", "true", "the bench's true wall: 6 mm beneath the true surface (WallTrueToTracker)"),
    ("depth_beyond_wall_m", "nominal", "the nominal wall: the bench's fixed wall 6 mm beneath the resting surface"),
)
_SUMMARY_KEY = {"enforced": "incursion_enforced", "true": "incursion_true", "nominal": "incursion"}
_COLORS = {"enforced": "tab:red", "true": "tab:green", "nominal": "tab:gray"}
_AXES = ("x", "y", "z")


def is_live_run(manifest: dict) -> bool:
    """Whether ``manifest`` (a run directory's ``manifest.json``) is that of a ``trocar live`` run."""
    words = str(manifest.get("command") or "").split()
    return len(words) >= 2 and words[0].endswith("trocar") and words[1] == "live"


@dataclass
class _Run:
    """What the report is built from: the stored files as read, and what was missing or damaged."""

    path: Path
    manifest: dict
    summary: dict | None
    cols: dict[str, np.ndarray]
    table_source: str
    missing: list[str] = field(default_factory=list)

    @property
    def n(self) -> int:
        return len(self.cols.get("t_s", ()))

    def col(self, name: str) -> np.ndarray | None:
        """A float column (``None`` where the table has no such column)."""
        v = self.cols.get(name)
        return None if v is None else np.asarray(v, dtype=float)

    def finite(self, name: str) -> bool:
        v = self.col(name)
        return v is not None and bool(np.isfinite(v).any())

    def wall_kind(self) -> str:
        """What the enforced wall was: ``"tracked"`` (beneath the stereo-tracked surface) or ``"nominal"``."""
        return "tracked" if self.manifest.get("config", {}).get("wall") == "tracked" else "nominal"


def _read_json(path: Path, missing: list[str], what: str) -> dict | None:
    if not path.is_file():
        missing.append(f"no {path.name}: {what}")
        return None
    try:
        data = read_json(path)
    except (OSError, ValueError) as exc:
        missing.append(f"{path.name} unreadable ({type(exc).__name__}: {exc}): {what}")
        return None
    return data if isinstance(data, dict) else None


def _read_ticks(path: Path, missing: list[str]) -> tuple[dict[str, np.ndarray], str]:
    """The per-update table's columns from ``ticks.parquet``, else from the ``ticks.arrows`` stream."""
    from trocar.runner._table_stream import read_table_stream

    table, source = None, ""
    try:
        if (path / "ticks.parquet").is_file():
            import pyarrow.parquet as pq

            table, source = pq.read_table(path / "ticks.parquet"), "ticks.parquet"
        elif (path / "ticks.arrows").is_file():
            got = read_table_stream(path / "ticks.arrows")
            table = got.table
            source = "ticks.arrows (" + ("complete" if got.complete else f"cut: {got.cut_reason}") + ")"
            if not got.complete:
                missing.append(f"the stream ticks.arrows was cut ({got.cut_reason}): its rows up to the last batch")
        else:
            missing.append("no ticks.parquet nor ticks.arrows: no per-update table, so no figures from it")
    except Exception as exc:  # noqa: BLE001 - a damaged table is said in the report, not raised
        missing.append(f"the per-update table is unreadable ({type(exc).__name__}: {exc})")
        table = None
    if table is None:
        return {}, source
    cols = {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
    if "t_s" not in cols:
        missing.append(f"{source} has no t_s column: no figures over time")
        return {}, source
    return cols, source


def _load(path: Path) -> _Run:
    missing: list[str] = []
    manifest = _read_json(path / "manifest.json", missing, "no command, stages nor timing") or {}
    summary = _read_json(
        path / "summary.json", missing, "numbers below recomputed from the per-update table (a killed run writes none)"
    )
    cols, source = _read_ticks(path, missing)
    run = _Run(path, manifest, summary, cols, source, missing)
    if run.n and not run.finite("p_tip_true_world_x"):
        missing.append("no true tip (the bench streamed no TipTrueToTracker): depth beyond the walls unknown")
    elif run.n and not run.finite("depth_beyond_true_wall_m"):
        missing.append("no true wall (the bench streamed no WallTrueToTracker): incursion against the truth unknown")
    if run.n and "depth_beyond_wall_m" not in cols:
        same = " (with --wall known the enforced wall is the nominal one)" if run.wall_kind() == "nominal" else ""
        missing.append(f"no depth beyond the nominal wall (derived when the run closes its table, not streamed){same}")
    return run


# -- numbers ---------------------------------------------------------------------------------------------------


def _counts(values) -> dict[str, int]:
    return dict(Counter(str(v) for v in values if v is not None and str(v) not in ("", "None", "nan")))


def _count_text(counts: dict | None) -> str:
    if counts is None:
        return "—"
    return ", ".join(f"{k}: {v}" for k, v in counts.items()) if counts else "none"


def _from_table(run: _Run) -> dict:
    """The summary's headline numbers recomputed from the table (a killed run has no summary.json)."""
    t = run.col("t_s")
    lat = run.col("latency_ms")
    lat = lat[np.isfinite(lat)] if lat is not None else np.zeros(0)
    dur = float(t[-1] - t[0]) if run.n > 1 else 0.0
    out = {
        "ended": run.manifest.get("reason"),
        "duration_s": float(t[-1]) if run.n else None,
        "updates": run.n,
        "update_rate_hz": (run.n - 1) / dur if dur > 0 else None,
        "fallbacks": _counts(run.cols.get("fallback", ())),
        "safety_events": _counts(run.cols.get("safety_event", ())),
        "safety_state_final": str(run.cols["safety_state"][-1]) if run.n and "safety_state" in run.cols else None,
        "latency_rx_to_servo_ms": {
            "median": float(np.median(lat)) if lat.size else None,
            "p99": float(np.percentile(lat, 99)) if lat.size else None,
            "max": float(lat.max()) if lat.size else None,
        },
    }
    for col, kind, _ in _WALLS:
        d = run.col(col)
        d = d[np.isfinite(d)] if d is not None else np.zeros(0)
        if d.size:
            out[_SUMMARY_KEY[kind]] = {
                "max_depth_mm": 1e3 * max(float(d.max()), 0.0),
                "time_in_region_pct": 100.0 * float(np.mean(d > 0)),
                "samples": int(d.size),
            }
    return out


def _headline_rows(run: _Run, s: dict) -> list[list[Any]]:
    m, timing = run.manifest, run.manifest.get("timing") or {}
    lat = s.get("latency_rx_to_servo_ms") or {}
    reason = s.get("ended") or m.get("reason")
    status = str(m.get("status", "?"))
    ended = status if not reason else (str(reason) if str(reason).startswith(status) else f"{status}: {reason}")
    if m.get("exit_code") is not None:
        ended += f" (exit {m['exit_code']})"
    rows = [
        ["how it ended", ended],
        ["controller", s.get("controller") or m.get("config", {}).get("controller")],
        ["wall enforced", run.wall_kind()],
        ["duration (s)", s.get("duration_s")],
        ["updates", s.get("updates")],
        ["update rate (Hz)", s.get("update_rate_hz")],
        ["servo_cp sent / failed", f"{s.get('servo_sent', '—')} / {s.get('servo_failed', '—')}"],
        ["receipt -> servo_cp latency median (ms)", lat.get("median")],
        ["receipt -> servo_cp latency p99 (ms)", lat.get("p99")],
        ["receipt -> servo_cp latency max (ms)", lat.get("max")],
        ["tick lateness median / p99 / max (ms)", _lateness_text(timing)],
        ["fallbacks", _count_text(s.get("fallbacks"))],
        ["safety events", _count_text(s.get("safety_events"))],
        ["final safety state / robot state", f"{s.get('safety_state_final')} / {s.get('robot_state_final', '—')}"],
    ]
    if m.get("crashed"):
        rows.append(
            ["crash record", f"detected {m['crashed'].get('detected_at')}, holder {m['crashed'].get('holder')}"]
        )
    return rows


def _lateness_text(timing: dict) -> str:
    keys = ("lateness_median_ms", "lateness_p99_ms", "lateness_max_ms")
    if not all(isinstance(timing.get(k), int | float) for k in keys):
        return "—"
    return " / ".join(f"{timing[k]:.3g}" for k in keys)


def _incursion_rows(run: _Run, s: dict) -> list[list[Any]]:
    """One row per wall with an incursion: its name, what it is, max depth, time beyond, samples."""
    rows = []
    for _, kind, what in _WALLS:
        inc = s.get(_SUMMARY_KEY[kind])
        if not inc:
            continue
        if kind == "enforced":
            what = f"{what}: " + (
                "6 mm beneath the stereo-tracked surface (--wall tracked)"
                if run.wall_kind() == "tracked"
                else "the nominal wall (--wall known)"
            )
        rows.append([f"{kind} wall", what, inc.get("max_depth_mm"), inc.get("time_in_region_pct"), inc.get("samples")])
    return rows


def _surface_rows(surface: dict) -> list[list[Any]]:
    """The surface feed's counts, one a row (a nested dict's entries as ``"<key> <entry>"``)."""
    items = [(k, v.items() if isinstance(v, dict) else [("", v)]) for k, v in surface.items()]
    return [[f"{k} {kk}".strip(), vv] for k, sub in items for kk, vv in sub]


# -- figures ---------------------------------------------------------------------------------------------------


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _event_rows(run: _Run) -> list[tuple[str, np.ndarray]]:
    """The marks of the time axis: each safety event and fallback kind, late ticks, conservative updates, a tip
    whose status is not OK, a safety state other than ENABLED; ``(label, times)``, only the ones that happened."""
    t = run.col("t_s")
    marks: list[tuple[str, np.ndarray]] = []
    kinds = (("safety_event", "safety: ", ""), ("fallback", "fallback: ", ""))
    for col, prefix, usual in (*kinds, ("safety_state", "state ", "ENABLED"), ("tip_status", "tip ", "OK")):
        v = np.asarray(run.cols.get(col, np.zeros(0)), dtype=object).astype(str)
        marks += [(prefix + kind, t[v == kind]) for kind in sorted(set(v) - {usual, "", "None", "nan"})]
    if "conservative" in run.cols:
        c = np.asarray(run.cols["conservative"], dtype=bool)
        if c.any():
            marks.append(("conservative wall", t[c]))
    late = [e.get("t_s") for e in (run.manifest.get("timing") or {}).get("late_ticks") or []]
    late = np.array([x for x in late if isinstance(x, int | float)], dtype=float)
    if late.size:
        marks.append(("tick late > 2 ms", late))
    return marks


def _time_span(t: np.ndarray) -> tuple[float, float]:
    """The time axis fitted to the rows, 1 % of margin on each side (a mark at the first update stays visible)."""
    lo, hi = float(t[0]), float(t[-1]) if t[-1] > t[0] else float(t[0]) + 1.0
    return lo - 0.01 * (hi - lo), hi + 0.01 * (hi - lo)


def _fig_depth(plt, run: _Run):
    """The true tip's depth beyond each wall over time (mm; > 0: beyond), the events marked beneath."""
    t = run.col("t_s")
    marks = _event_rows(run)
    fig, (ax, ev) = plt.subplots(
        2, 1, figsize=(9, 4.2 + 0.22 * len(marks)), sharex=True, height_ratios=(3, 0.4 + 0.25 * max(len(marks), 1))
    )
    drawn = 0
    for col, kind, _ in _WALLS:
        if run.finite(col):
            label = f"{kind} wall" + (f" ({run.wall_kind()})" if kind == "enforced" else "")
            ax.plot(t, 1e3 * run.col(col), lw=0.9, color=_COLORS[kind], label=label, alpha=0.85)
            drawn += 1
    if run.manifest.get("status") not in (None, "ok"):  # the last update of a run that ended otherwise
        ax.axvline(float(t[-1]), color="tab:red", ls="--", lw=1, label=f"last update ({run.manifest['status']})")
    if drawn:
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel("true tip beyond the wall (mm)")
        ax.legend(loc="best", fontsize=8)
    else:
        ax.text(
            0.5, 0.5, "no true tip in the table: depth beyond the walls unknown", ha="center", transform=ax.transAxes
        )
        ax.set_yticks([])
    for i, (_, times) in enumerate(marks):
        ev.plot(times, np.full(times.size, i), "|", ms=9, mew=1.2)
    ev.set_yticks(range(len(marks)), [m[0] for m in marks], fontsize=7)
    ev.set_ylim(-0.7, max(len(marks), 1) - 0.3)
    if not marks:
        ev.text(0.5, 0.3, "no safety events, fallbacks or late ticks", ha="center", transform=ev.transAxes, fontsize=8)
    ev.set_xlabel("time since the loop's clock started (s)")
    ax.set_xlim(*_time_span(t))
    caption = (
        "Depth of the true tip beyond each wall over time (positive: beyond it, in the forbidden region); beneath, "
        "one mark per update with a safety event, a fallback of the controller, a conservative tracked wall, and "
        "the ticks later than 2 ms (the manifest's late_ticks)."
    )
    return fig, caption


def _fig_tip(plt, run: _Run):
    """The tip against its goal: per axis (measured, true, desired, the master), then the distance to the goal."""
    t = run.col("t_s")
    series = [("master (before the wall)", "p_master_world", "0.6"), ("desired", "p_tip_desired_world", "k")]
    series += [("true", "p_tip_true_world", "tab:green"), ("measured", "p_tip_measured_world", "tab:blue")]
    fig, axes = plt.subplots(4, 1, figsize=(9, 8.5), sharex=True)
    for ax, a in zip(axes[:3], _AXES, strict=True):
        for label, name, color in series:
            if run.finite(f"{name}_{a}"):
                ls = "--" if label == "desired" else "-"
                ax.plot(t, 1e3 * run.col(f"{name}_{a}"), ls, color=color, lw=0.8, label=label)
        ax.set_ylabel(f"{a} (mm)")
    axes[0].legend(loc="best", fontsize=8, ncol=4)
    goal = _xyz(run, "p_tip_desired_world")
    for label, name, color in series[2:]:
        p = _xyz(run, name)
        if p is not None and goal is not None and np.isfinite(p).any():
            axes[3].plot(t, 1e3 * np.linalg.norm(p - goal, axis=1), color=color, lw=0.8, label=f"|{label} - desired|")
    axes[3].set_ylabel("to the goal (mm)")
    axes[3].set_xlabel("time since the loop's clock started (s)")
    if axes[3].lines:
        axes[3].legend(loc="best", fontsize=8)
    axes[3].set_xlim(*_time_span(t))
    caption = (
        "The tip against its goal in the world frame: the measured (tracker) and true tips, the desired tip (the "
        "master's projected onto the wall) and the master per axis; at the bottom, each tip's distance to the "
        "desired tip."
    )
    return fig, caption


def _xyz(run: _Run, name: str) -> np.ndarray | None:
    cols = [run.col(f"{name}_{a}") for a in _AXES]
    return None if any(c is None for c in cols) else np.column_stack(cols)


def _fig_latency(plt, run: _Run):
    """Histogram of the receipt -> ``servo_cp`` latency of every update, median and p99 marked."""
    lat = run.col("latency_ms")
    lat = lat[np.isfinite(lat)] if lat is not None else np.zeros(0)
    if not lat.size:
        return None, "no latency_ms column or no servo_cp sent: no latency histogram"
    fig, ax = plt.subplots(figsize=(7, 3.6))
    lo, hi = float(lat.min()), float(lat.max())
    ax.hist(lat, bins=np.linspace(lo, hi if hi > lo else lo + 1e-3, 61), color="tab:blue")
    for q, ls in ((50, "--"), (99, ":")):
        ax.axvline(float(np.percentile(lat, q)), color="k", ls=ls, lw=1, label=f"p{q} {np.percentile(lat, q):.3g} ms")
    ax.set_yscale("log")
    ax.set_xlim(lo - 0.02 * (hi - lo), hi + 0.02 * (hi - lo) + 1e-6)
    ax.set_xlabel("tracker message received -> servo_cp sent (ms)")
    ax.set_ylabel("updates (log)")
    ax.legend(fontsize=8)
    return fig, f"Receipt -> servo_cp latency of the {lat.size} updates with one (ticks' latency_ms), log count."


def _fig_lateness(plt, run: _Run):
    """The tick lateness as stored: the quantiles of every tick, and a histogram of the ticks later than 2 ms."""
    timing = run.manifest.get("timing") or {}
    qs = [(k, timing.get(f"lateness_{k}_ms")) for k in ("median", "p99", "p999", "max")]
    qs = [(k, float(v)) for k, v in qs if isinstance(v, int | float)]
    if not qs:
        return None, "no timing in the manifest (a run that did not end normally): no lateness"
    late = [e.get("lateness_ms") for e in timing.get("late_ticks") or []]
    late = np.array([x for x in late if isinstance(x, int | float)], dtype=float)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.4), width_ratios=(1, 1.6))
    bars = a1.bar([k.replace("p999", "p99.9") for k, _ in qs], [v for _, v in qs], color="tab:purple")
    a1.bar_label(bars, [f"{v:.3g}" for _, v in qs], fontsize=7)
    a1.margins(y=0.12)
    a1.set_ylabel("lateness (ms)")
    a1.set_title(f"every tick ({timing.get('ticks', '?')} ticks)", fontsize=9)
    if late.size:
        lo, hi = float(late.min()), float(late.max())
        a2.hist(late, bins=np.linspace(lo, hi if hi > lo else lo + 0.1, 31), color="tab:purple")
        a2.set_xlim(lo - 0.02 * (hi - lo) - 0.01, hi + 0.02 * (hi - lo) + 0.01)
        a2.set_xlabel("lateness (ms)")
        a2.set_ylabel("ticks")
    else:
        a2.text(0.5, 0.5, "no tick later than 2 ms", ha="center", transform=a2.transAxes)
        a2.set_yticks([])
    a2.set_title(f"the ticks later than 2 ms ({late.size} stored, at most 200)", fontsize=9)
    caption = (
        "Tick lateness (tick start minus its nominal instant). The run stores only its quantiles over every tick "
        "(left) and the ticks later than 2 ms, the first 200 (right, the manifest's late_ticks), not every tick: "
        "a histogram of all ticks cannot be drawn from the stored files."
    )
    return fig, caption


def _fig_stages(plt, stages: list[dict], end_s: float | None):
    """The start-up stages as a timeline: each from its start to the next one's (the last to the run's end)."""
    starts = [float(s.get("t_s") or 0.0) for s in stages]
    ends = starts[1:] + [max(end_s or starts[-1], starts[-1])]
    fig, ax = plt.subplots(figsize=(9, 0.6 + 0.32 * len(stages)))
    for i, (a, b) in enumerate(zip(starts, ends, strict=True)):
        ax.broken_barh([(a, max(b - a, 1e-3))], (i - 0.35, 0.7), color=f"C{i % 10}")
        ax.text(b, i, f" {b - a:.2f} s", va="center", fontsize=7)
    ax.set_yticks(range(len(stages)), [str(s.get("stage")) for s in stages], fontsize=8)
    ax.invert_yaxis()
    ax.set_xlim(0.0, max(ends) * 1.08 + 1e-3)
    ax.set_xlabel("time since the run started (s)")
    return fig, "The start-up stages, each from its start to the next (manifest's stages; the last to the run's end)."


# -- the page --------------------------------------------------------------------------------------------------


def _figures(run: _Run) -> tuple[list[tuple[str, str, Callable]], list[str]]:
    """The figures to draw (name, title, builder) and the notes of those that cannot be drawn."""
    todo, notes = [], []
    if run.n:
        todo += [("depth_beyond_wall", "Depth beyond the wall", _fig_depth)]
        todo += [("tip_vs_goal", "The tip against its goal", _fig_tip)]
        todo += [("latency_histogram", "Receipt -> servo_cp latency", _fig_latency)]
    else:
        notes.append("no per-update rows: no depth, tip, or latency figures")
    todo.append(("lateness_histogram", "Tick lateness", _fig_lateness))
    stages = [s for s in run.manifest.get("stages") or [] if isinstance(s, dict)]
    if stages:
        end = run.manifest.get("wall_time_s")
        todo.append(("stages", "Start-up stages", lambda plt, _r: _fig_stages(plt, stages, end)))
    return todo, notes


def _draw(run: _Run, out: Path) -> tuple[list[tuple[str, str, str, bytes]], list[str]]:
    """Draw and save every figure (``figures/<name>.png``); ``(name, title, caption, png)`` and the notes of those
    that could not be drawn (a figure that fails is a note on the page, never a traceback)."""
    plt = _pyplot()
    todo, notes = _figures(run)
    (out / "figures").mkdir(exist_ok=True)
    done = []
    for name, title, build in todo:
        fig = None
        try:
            fig, caption = build(plt, run)
            if fig is None:
                notes.append(caption)
                continue
            buf = io.BytesIO()
            fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
            png = buf.getvalue()
            (out / "figures" / f"{name}.png").write_bytes(png)
            done.append((name, title, caption, png))
        except Exception as exc:  # noqa: BLE001 - one figure's failure must not cost the rest of the report
            notes.append(f"figure {name} could not be drawn: {type(exc).__name__}: {exc}")
        finally:
            if fig is not None:
                plt.close(fig)
    return done, notes


def _stage_rows(stages: list[dict], end_s: float | None) -> list[list[Any]]:
    starts = [s.get("t_s") for s in stages]
    rows = []
    for i, s in enumerate(stages):
        nxt = starts[i + 1] if i + 1 < len(stages) else end_s
        a = s.get("t_s")
        took = nxt - a if isinstance(a, int | float) and isinstance(nxt, int | float) else None
        rows.append([s.get("stage"), a, took, s.get("at"), s.get("detail") or ""])
    return rows


def _fig_html(name: str, title: str, caption: str, png: bytes) -> str:
    b64 = base64.b64encode(png).decode("ascii")
    return (
        f"<h3>{html.escape(title)}</h3><figure><img alt='{html.escape(name)}' src='data:image/png;base64,{b64}'>"
        f"<figcaption>{html.escape(caption)} (figures/{html.escape(name)}.png)</figcaption></figure>"
    )


def _render(run: _Run, figures: list[tuple[str, str, str, bytes]], notes: list[str]) -> str:
    """The report page of ``run`` as a string."""
    m = run.manifest
    s = run.summary if run.summary is not None else _from_table(run)
    origin = "from summary.json" if run.summary is not None else f"recomputed from {run.table_source or 'no table'}"
    parts = [page_head(f"trocar live — {run.path.name}")]
    parts.append(f"<h1>trocar live: {html.escape(run.path.name)}</h1>")
    parts.append(f"<p><code>{html.escape(str(m.get('command') or '(no command in the manifest)'))}</code></p>")
    parts.append(
        f"<p>Started {html.escape(str(m.get('started_at') or '—'))}, "
        f"finished {html.escape(str(m.get('finished_at') or '—'))}; "
        f"per-update table: {html.escape(run.table_source or 'none')} ({run.n} rows).</p>"
    )
    if run.missing or notes:
        items = "".join(f"<li>{html.escape(x)}</li>" for x in run.missing + notes)
        parts.append(f"<h2 class='bad'>Missing from this run</h2><ul class='bad'>{items}</ul>")
    parts.append(_headline_html(run, s, origin))
    if figures:
        parts.append("<h2>Figures</h2>" + "".join(_fig_html(*f) for f in figures))
    stages = [x for x in m.get("stages") or [] if isinstance(x, dict)]
    if stages:
        stage_cols = ["stage", "start (s)", "took (s)", "at (UTC)", "detail"]
        rows = _stage_rows(stages, m.get("wall_time_s"))
        table = table_html("", stage_cols, rows, note="Times since the run started.")
        parts.append(f"<h2>Start-up stages</h2><section id='stages'>{table}</section>")
    if run.summary is not None:
        dump = html.escape(json.dumps(to_jsonable(run.summary), indent=2))
        parts.append(f"<h2>Summary (summary.json)</h2><pre>{dump}</pre>")
    parts.append("<h2>Manifest</h2>" + table_html("", ["item", "value"], _manifest_rows(m)))
    parts.append("</body></html>")
    return "\n".join(parts)


def _headline_html(run: _Run, s: dict, origin: str) -> str:
    """The headline section: how the run went, the incursion against each wall, the surface feed's counts."""
    parts = ["<h2>Headline</h2><section id='headline'>"]
    parts.append(table_html("", ["quantity", "value"], _headline_rows(run, s), note=f"Numbers {origin}."))
    parts.append("</section><section id='incursion'>")
    inc = _incursion_rows(run, s)
    cols = ["wall", "which wall", "max depth (mm)", "time beyond (%)", "samples"]
    note = "The true tip's depth beyond each wall (positive: beyond), over the updates where both are known."
    parts.append(
        table_html("Incursion of the true tip", cols, inc, note=note)
        if inc
        else "<h3>Incursion of the true tip</h3><p class='note'>No true tip: the incursion is unknown.</p>"
    )
    parts.append("</section>")
    if isinstance(s.get("surface"), dict):
        rows = _surface_rows(s["surface"])
        parts.append(
            f"<section id='surface'>{table_html('Tracked surface (--wall tracked)', ['count', 'value'], rows)}"
        )
        parts.append("</section>")
    elif run.wall_kind() == "tracked":
        parts.append("<h3>Tracked surface</h3><p class='note'>No surface counts (no summary.json).</p>")
    else:
        parts.append("<p class='note'>No tracked surface: the run enforced the nominal wall (--wall known).</p>")
    return "".join(parts)


def _manifest_rows(m: dict) -> list[list[Any]]:
    timing = m.get("timing") or {}
    rt = timing.get("rt_options") or {}
    rows = [[k, m.get(k)] for k in ("command", "status", "reason", "exit_code", "started_at", "finished_at")]
    rows.append(["wall time (s)", m.get("wall_time_s")])
    rows += [[f"timing {k}", v] for k, v in timing.items() if isinstance(v, int | float) and not isinstance(v, bool)]
    rows += [[f"rt {k}", "applied" if (v or {}).get("applied") else "not applied"] for k, v in rt.items()]
    rows += [[k, v] for k, v in (m.get("versions") or {}).items() if v]
    return rows


def write_live_report(run_dir, *, run=None) -> Path:
    """Write ``report.html`` and ``figures/*.png`` of the ``trocar live`` run in ``run_dir`` from its stored files.

    Parameters
    ----------
    run_dir : path-like
        The run directory: ``manifest.json``, ``summary.json`` and ``ticks.parquet`` (or the ``ticks.arrows`` a
        killed run left); any of them may be missing, the page says what is.
    run : RunDirectory, optional
        The run's writer, when the run itself calls this: the files written are registered in its manifest
        (saved). Without it the manifest is not touched.

    Returns
    -------
    pathlib.Path
        The path of ``report.html``.

    Notes
    -----
    It takes no lock (a caller that must keep others out holds the directory's :class:`RunDirectoryLock`).
    Matplotlib runs on the Agg backend; every figure is closed.
    """
    out = Path(run_dir)
    data = _load(out)
    figures, notes = _draw(data, out)
    path = out / "report.html"
    tmp = path.with_name(f"report.html.tmp-{id(data)}")
    tmp.write_text(_render(data, figures, notes))
    tmp.replace(path)
    if run is not None:
        for name, *_ in figures:
            run.register_file(f"figures/{name}.png")
        run.register_file("report.html")
        run.save_manifest()
    return path
