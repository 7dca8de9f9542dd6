"""The report of the image-guided study, built from the stored records and the summary alone."""

from __future__ import annotations

from trocar.runner import ReportContent, ReportFigure, ReportTable
from trocar.sim.image_guided.bench import FIXTURE_SOURCES, IG_CONTROLLERS
from trocar.sim.image_guided.scene import SURFACE_KINDS
from trocar.studies._common import fmt, pyplot
from trocar.studies.image_guided.trial import LABELS, PAPER, SHORT, config_key

# ------------------------------------------------------------------------------------------------ report


def _f(v, d=2):
    return fmt(v, d, missing="n/a")


def _mean_sd(v: dict, key: str, d: int = 2) -> str:
    """``mean +- sd`` over the subjects of one configuration; ``mean (n = 1)`` when a single subject leaves the
    spread unestimated (the quick grid)."""
    n = int(v.get("subjects", 0) or 0)
    if n < 2:
        return f"{_f(v[f'{key}_mean'], d)} (n = {n})"
    return f"{_f(v[f'{key}_mean'], d)} +- {_f(v[f'{key}_sd'], d)}"


def report(rows: list[dict], summary: dict) -> ReportContent:
    """The study's report: the incursions per configuration, where Flex-Fused's incursion comes from, the goal
    (tables), the max depth per configuration (figure) and the notes on the tool tracker and the goal."""
    plt = pyplot()
    content = ReportContent()
    content.tables.append(_incursions_table(summary))
    content.tables.append(_decomposition_table(summary))
    content.tables.append(_goal_table(summary))
    content.figures.append(_max_depth_figure(plt, summary))
    content.notes.extend(_notes(rows, summary))
    return content


def _incursions_table(summary: dict) -> ReportTable:
    """Depth, time and area beyond the true wall per surface x fixture x controller, with the wall and tip
    errors and the decomposition at the deepest sample."""
    trs = []
    for s in SURFACE_KINDS:
        for f in FIXTURE_SOURCES:
            for c in IG_CONTROLLERS:
                v = summary.get(config_key(s, f, c))
                if v is None:
                    continue
                trs.append(
                    [
                        s,
                        f,
                        LABELS[c],
                        _mean_sd(v, "max_depth_mm"),
                        _f(v["time_in_region_pct"], 0),
                        _f(v["area_projection_mm2"], 0),
                        _f(v["wall_error_rms_mm"]),
                        _f(v.get("wall_error_mean_mm")),
                        _f(v["tip_error_rms_mm"]),
                        _f(v["at_max_wall_error_mm"]),
                        _f(v["at_max_tip_error_mm"]),
                        _f(v["at_max_control_mm"]),
                        _f(v["conservative_pct"], 1),
                    ]
                )
    return ReportTable(
        "Incursions beyond the true (moving) wall per configuration (ours; mean over subjects, max depth +- sd)",
        [
            "surface",
            "fixture from",
            "controller",
            "max depth mm",
            "time in region %",
            "area projections mm^2",
            "wall error rms mm",
            "wall error mean mm",
            "tip error rms mm",
            "at max: wall error mm",
            "at max: tip error mm",
            "at max: control residual mm",
            "conservative %",
        ],
        trs,
        note="Wall error (how much deeper the wall in use is than the true wall at the true tip; negative: "
        "shallower, the reach the fixture's anticipation costs) over the samples in tracking mode (conservative "
        "samples excluded: their wall is deliberately shallower). At the deepest sample of each trial: depth = wall "
        "error + tip error + control residual (exact). Paper (static plane, Beasley & Howe): Flex-Track "
        f"{PAPER['flex_track_max_depth_mm']} mm, Straight-Calculate {PAPER['straight_calculate_max_depth_mm']} mm.",
    )


def _decomposition_table(summary: dict) -> ReportTable:
    """Flex-Fused's max depth split into the controller's model, the tip estimate and the surface tracking."""
    dec = summary.get("decomposition", {})
    drows = [
        [s, _f(dec[s]["model_mm"]), _f(dec[s]["tip_mm"]), _f(dec[s]["surface_tracking_mm"]), _f(dec[s]["total_mm"])]
        for s in SURFACE_KINDS
        if s in dec
    ]
    return ReportTable(
        "Where the Flex-Fused incursion comes from (max depth, mm; configuration differences)",
        [
            "surface",
            "model (Flex-oracle, true surface)",
            "tip (Flex-Fused - oracle, true surface)",
            "surface tracking (tracked - true surface)",
            "total (Flex-Fused, tracked)",
        ],
        drows,
        note="Differences of means over the same subjects and seeds; a negative entry means the source did not add "
        "depth.",
    )


def _goal_table(summary: dict) -> ReportTable:
    """The fused, tracked bench's depth against the ideal static one's (target ratio 1.5)."""
    g = summary.get("goal", {})
    return ReportTable(
        "Goal: the fused, tracked bench within 1.5x of the ideal static one",
        [
            "reference: static plane, true, Flex-Track mm",
            "breathing, tracked, Flex-Fused mm",
            "ratio",
            "target",
            "met",
        ],
        [
            [
                _f(g.get("reference_static_true_flex_track_mm")),
                _f(g.get("breathing_tracked_flex_fused_mm")),
                _f(g.get("ratio")),
                "<= 1.5",
                str(g.get("met")),
            ]
        ],
    )


def _max_depth_figure(plt, summary: dict) -> ReportFigure:
    """Bars of the mean max depth per surface x controller, one per fixture source."""
    fig, ax = plt.subplots(figsize=(10, 4))
    x = 0
    ticks = []
    colors = {"true": "tab:blue", "tracked": "tab:orange"}
    labelled = set()
    for s in SURFACE_KINDS:
        for c in IG_CONTROLLERS:
            for j, f in enumerate(FIXTURE_SOURCES):
                v = summary.get(config_key(s, f, c))
                if v is not None:
                    ax.bar(
                        x + 0.4 * j,
                        v["max_depth_mm_mean"],
                        width=0.4,
                        color=colors[f],
                        label=None if f in labelled else f"fixture from {f} surface",
                    )
                    labelled.add(f)
            ticks.append((x + 0.2, f"{s[:6]}\n{SHORT[c]}"))
            x += 1
        x += 0.5
    ax.set_xticks([t for t, _ in ticks], [n for _, n in ticks], fontsize=7)
    ax.set_ylabel("max depth beyond the true wall (mm)")
    ax.legend()
    return ReportFigure(
        "max_depth",
        "Max incursion depth per configuration (mean over subjects). SC/ST/FC/FT: Straight/Flex x Calculate/Track, "
        "FF: Flex-Fused, FO: Flex-oracle.",
        fig,
    )


def _notes(rows: list[dict], summary: dict) -> list[str]:
    """The tool tracker and surface in use (from the records) and, when the summary has it, the goal's verdict."""
    g = summary.get("goal", {})
    vm = str(rows[0].get("vision_model", "rendered")) if rows else "rendered"
    notes = [
        (
            "Tool tracker: the stereo colour tracker on the rod rendered into the endoscope frames (green marker "
            "sleeve, 640 x 480 crops; docs/image-guided-vision.md), one frame late, fused at its capture time. "
            if vm == "rendered"
            else "Tool tracker: the measurement model (true tip + 0.19 mm 3-D rms noise, 9.1 % rejected frames). "
        )
        + "Surface: rendered at 30 Hz at 160 x 120 px and tracked by the B-spline tracker; the tracked wall lags by "
        "the frame hold plus one frame of latency (linear prediction by default). The wall anticipates a rising "
        "surface by the loop's lag (43 ms; option fixture_lead_ms, fixture_lead_mode): its price is reach, the 'wall "
        "error mean' column (negative = shallower than the true wall). Trials are paired across surface, fixture and "
        "controller (common random numbers). See docs/image-guided.md."
    ]
    if g.get("ratio") is not None:
        notes.append(
            f"Goal: Flex-Fused on the tracked breathing surface reaches {_f(g['ratio'])}x the static, perfectly known "
            f"plane's Flex-Track depth (target 1.5x): {'met' if g['met'] else 'not met'}."
        )
    return notes


# ------------------------------------------------------------------------------------------------ headline


def headline(summary: dict, paper) -> list[tuple]:
    """``index.html``'s numbers (``Study.headline``): the goal's ratio, Flex-Fused on the tracked breathing surface,
    and the static, truly known plane beside Beasley & Howe's static-plane depths (the only numbers with a paper
    behind them; the integrated study itself has none)."""
    out = []
    g = summary.get("goal", {})
    if g.get("ratio") is not None:
        out.append(
            (
                "goal: Flex-Fused tracked breathing / Flex-Track static, max depth (target <= "
                f"{g.get('target_ratio', 1.5):g})",
                f"{_f(g['ratio'])} ({'met' if g.get('met') else 'not met'})",
                None,
            )
        )
    rows = (
        ("breathing/tracked/flex_fused", "max depth, Flex-Fused, tracked breathing surface (mm)", None),
        (
            "static/true/flex_track",
            "max depth, Flex-Track, static plane known exactly (mm)",
            paper.get("flex_track_max_depth_mm"),
        ),
        (
            "static/true/straight_calculate",
            "max depth, Straight-Calculate, static plane known exactly (mm)",
            paper.get("straight_calculate_max_depth_mm"),
        ),
    )
    out += [(label, _mean_sd(summary[key], "max_depth_mm"), theirs) for key, label, theirs in rows if key in summary]
    return out
