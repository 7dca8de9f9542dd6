"""The report of the flexion study, built from the stored records and the summary alone."""

from __future__ import annotations

import math

import numpy as np

from trocar.runner import (
    ReportContent,
    ReportFigure,
    ReportTable,
)
from trocar.studies._common import pyplot
from trocar.studies.flexion.summary import records_by_subject
from trocar.studies.flexion.trial import (
    BENCHES,
    CONTROLLERS,
    FIG8_WINDOW_S,
    HIST_BIN_MM,
    HIST_BINS,
    LABELS,
    PAPER,
    bench_parameters,
    fig8_path,
    wrist_source,
)

# ------------------------------------------------------------------------------------------------ report


def _fmt(mean, sd=None, digits=1):
    if mean is None:
        return "n/a"
    return f"{mean:.{digits}f}" + (f" +- {sd:.{digits}f}" if sd is not None else "")


def _spread(s: dict, mean_key: str, sd_key: str, digits: int = 1) -> str:
    """One controller's ``mean +- sd`` over its subjects, or ``mean (n = 1)`` when one subject leaves the spread
    unestimated (the summary then stores sd 0)."""
    n = int(s.get("subjects", 0) or 0)
    if n < 2:
        return _fmt(s[mean_key], None, digits) + f" (n = {n})"
    return _fmt(s[mean_key], s.get(sd_key), digits)


#: One colour per controller, the same in every figure of the flexion studies.
CONTROLLER_COLORS = {
    "straight_calculate": "tab:red",
    "straight_track": "tab:orange",
    "flex_calculate": "tab:blue",
    "flex_track": "tab:green",
}


#: Fig. 12 and 13: (measure, figure name, caption).
_PER_SUBJECT_FIGURES = (
    ("time_in_region_pct", "fig12_time_per_subject", "Time in the forbidden region per subject (cf. Fig. 12)."),
    (
        "max_depth_mm",
        "fig13_depth_per_subject",
        "Maximum depth per subject, subjects ordered by Straight-Calculate (cf. Fig. 13).",
    ),
)


def report(rows: list[dict], summary: dict) -> ReportContent:
    """Tables beside the paper, Fig. 8/9/10/12/13 analogues, and notes on where we disagree."""
    plt = pyplot()

    content = ReportContent()
    ctrls = [c for c in CONTROLLERS if c in summary]
    content.tables.append(_incursions_table(summary, ctrls, _identified_bench(rows)))
    content.tables.append(_reduction_table(summary))
    unavailable = summary.get("anova_unavailable")
    if unavailable:
        content.notes.append(f"The repeated-measures ANOVA was not computed: {unavailable}.")
    content.tables.append(_anova_table(summary))
    if all("max_depth_tracked_mm_mean" in summary[c] for c in ctrls):
        content.tables.append(_tracked_table(summary, ctrls))
    content.tables.append(_fallbacks_table(summary, ctrls))

    by = records_by_subject(rows)
    content.figures.append(_fig9_depth_histogram(plt, rows, ctrls))
    content.figures.append(_fig10_max_depth(plt, rows, ctrls))
    # Fig. 12-13: per subject, ordered by Straight-Calculate max depth
    subs = sorted(by, key=lambda s: by[s]["straight_calculate"]["max_depth_mm"]) if by else []
    for key, name, caption in _PER_SUBJECT_FIGURES:
        content.figures.append(_per_subject_figure(plt, by, subs, ctrls, key, name, caption))
    fig8 = _fig8_trajectories(plt, by, subs, ctrls)
    if fig8 is not None:
        content.figures.append(fig8)

    content.notes.extend(_notes(rows, summary))
    return content


# ------------------------------------------------------------------------------------------------ tables


#: the role of each arm on the identified bench: Straight-Calculate's depth and time were fitted, the rest predicted
ROLES = {
    "straight_calculate": "fitted: depth, time; areas held out",
    "straight_track": "prediction",
    "flex_calculate": "prediction",
    "flex_track": "prediction",
}


def _identified_bench(rows: list[dict]) -> bool:
    """True when every trial ran the identified bench (:data:`BENCHES`) with none of its three values overridden."""
    return bool(rows) and all(bench_parameters({"bench": "identified"}) == _row_bench(r) for r in rows)


def _row_bench(r: dict) -> dict:
    """The three unknowns a record ran with (older records without them: the bench they name)."""
    if all(r.get(k) is not None for k in BENCHES["identified"]):
        return {k: float(r[k]) for k in BENCHES["identified"]}
    return bench_parameters({"bench": r.get("bench") or "horizontal"})


#: The measures of the paper's Section III table, each ours beside the paper's: (the summary's mean key, its sd key,
#: decimals, the key of :data:`PAPER`).
_INCURSION_MEASURES = (
    ("time_in_region_pct", "time_in_region_pct_sd", 0, "time_in_region_pct"),
    ("max_depth_mm_mean", "max_depth_mm_sd", 2, "max_depth_mm"),
    ("area_trapezoid_mm2", "area_trapezoid_mm2_sd", 0, "area_trapezoid_mm2"),
    ("area_projection_mm2", "area_projection_mm2_sd", 0, "area_projection_mm2"),
)


def _incursions_table(summary: dict, ctrls: list[str], identified: bool = False) -> ReportTable:
    """The paper's Section III table: time in region, max depth and the two damaged areas, ours beside theirs
    (on the identified bench each arm's label says whether it was fitted or is a prediction)."""
    main_rows = []
    for c in ctrls:
        row = [f"{LABELS[c]} ({ROLES[c]})" if identified else LABELS[c]]
        for mean_key, sd_key, digits, paper_key in _INCURSION_MEASURES:
            row += [_spread(summary[c], mean_key, sd_key, digits), PAPER[paper_key][c]]
        main_rows.append(row)
    return ReportTable(
        "Forbidden-region incursions per controller (mean +- sd over subjects): ours vs Beasley & Howe",
        [
            "controller",
            "time in region % (ours)",
            "(paper)",
            "max depth mm (ours)",
            "(paper)",
            "area trapezoid mm^2 (ours)",
            "(paper)",
            "area projections mm^2 (ours)",
            "(paper)",
        ],
        main_rows,
        note="Ours: simulated bench and synthetic subjects, true tip at 144 Hz. Paper: Section III.",
    )


def _reduction_table(summary: dict) -> ReportTable:
    """Reductions of max depth and damaged outline against Straight-Calculate, ours beside the paper's."""
    red_rows = []
    for c in ("flex_calculate", "straight_track", "flex_track"):
        if c in summary:
            r = summary[c]["reduction_vs_straight_calculate_pct"]
            ra = summary[c].get("reduction_projection_area_vs_straight_calculate_pct")
            red_rows.append(
                [
                    LABELS[c],
                    _fmt(r, None, 0),
                    PAPER["reduction_max_depth_pct"][c],
                    _fmt(ra, None, 0),
                    PAPER["reduction_damaged_outline_pct"][c],
                ]
            )
    return ReportTable(
        "Reduction vs Straight-Calculate",
        ["controller", "max depth % (ours)", "(paper)", "damaged outline % (ours)", "(paper)"],
        red_rows,
    )


def _anova_table(summary: dict) -> ReportTable:
    """The repeated-measures ANOVA's p per measure and the subjects in the paper's order."""
    ap = summary.get("anova_p", {})
    unavailable = summary.get("anova_unavailable")
    return ReportTable(
        "Repeated-measures ANOVA (controller within subjects) and ordering",
        ["measure", "p (ours)", "paper"],
        [
            [
                k,
                ("not computed (statsmodels missing)" if unavailable else "n/a") if v is None else f"{v:.3g}",
                PAPER["anova_p"],
            ]
            for k, v in ap.items()
        ]
        + [
            [
                "subjects with order FT < ST < FC < SC in max depth",
                f"{summary.get('ordering_consistent_subjects')} of {summary.get('subjects_complete')}",
                PAPER["ordering_consistent_subjects"],
            ],
            [
                "... in time in region",
                f"{summary.get('ordering_consistent_subjects_time')} of {summary.get('subjects_complete')}",
                PAPER["ordering_consistent_subjects"],
            ],
        ],
    )


def _tracked_table(summary: dict, ctrls: list[str]) -> ReportTable:
    """The paper's own metric (the tracked tip, registered frame) beside the true tip's."""
    return ReportTable(
        "The paper's metric: incursions as the tip tracker recorded them (registered frame) vs the true tip",
        [
            "controller",
            "max depth mm, tracked (ours)",
            "max depth mm, true (ours)",
            "(paper, tracked)",
            "time %, tracked (ours)",
            "time %, true (ours)",
            "(paper, tracked)",
        ],
        [
            [
                LABELS[c],
                _spread(summary[c], "max_depth_tracked_mm_mean", "max_depth_tracked_mm_sd", 2),
                _spread(summary[c], "max_depth_mm_mean", "max_depth_mm_sd", 2),
                PAPER["max_depth_mm"][c],
                _fmt(summary[c]["time_in_region_tracked_pct"], None, 0),
                _fmt(summary[c]["time_in_region_pct"], None, 0),
                PAPER["time_in_region_pct"][c],
            ]
            for c in ctrls
        ],
        note="Subjects with the paper's order in tracked max depth: "
        f"{summary.get('ordering_consistent_subjects_tracked')} of {summary.get('subjects_complete')}.",
    )


def _fallbacks_table(summary: dict, ctrls: list[str]) -> ReportTable:
    """Fallbacks, holds and safety faults per controller, summed over subjects."""
    fb_rows = [
        [
            LABELS[c],
            summary[c]["fallback_tip_invalid"],
            summary[c]["fallback_fit_failed"],
            summary[c]["controller_holds"],
            summary[c]["safety_faults"],
        ]
        for c in ctrls
    ]
    return ReportTable(
        "Fallbacks and safety events (updates, summed over subjects)",
        ["controller", "tip invalid -> Straight-Calculate", "fit failed -> Straight", "holds", "safety faults"],
        fb_rows,
    )


# ------------------------------------------------------------------------------------------------ figures


def _fig9_depth_histogram(plt, rows: list[dict], ctrls: list[str]) -> ReportFigure:
    """Fig. 9: the mean time per trial at each incursion depth, one bar series per controller; the depth axis
    spans the bins that hold any time (plus a margin), not the whole stored range."""
    fig, ax = plt.subplots(figsize=(7, 4))
    edges = np.arange(HIST_BINS) * HIST_BIN_MM
    width = HIST_BIN_MM / (len(ctrls) + 1)
    used = 1  # bins up to the deepest one with time in it, over all controllers (at least one)
    for i, c in enumerate(ctrls):
        rs = [r for r in rows if r["controller"] == c]
        h = np.mean([[r[f"hist_{k:02d}_s"] for k in range(HIST_BINS)] for r in rs], axis=0)
        ax.bar(edges + i * width, h, width=width, align="edge", label=LABELS[c], color=CONTROLLER_COLORS[c])
        nonzero = np.flatnonzero(h > 0.0)
        used = max(used, int(nonzero[-1]) + 1 if nonzero.size else 0)
    top_mm = used * HIST_BIN_MM
    ax.set_xlim(-0.03 * top_mm, 1.03 * top_mm)
    ax.set_xticks(np.arange(used + 1) * HIST_BIN_MM)
    ax.set_xlabel("incursion depth beyond the wall (mm)")
    ax.set_ylabel("mean time per trial (s)")
    ax.legend()
    return ReportFigure(
        "fig9_depth_histogram",
        f"Average time spent at incursion depths (cf. the paper's Fig. 9): {HIST_BIN_MM:g} mm bins, one bar per "
        f"controller side by side within each bin; the axis ends at the deepest bin with time in it.",
        fig,
    )


def _fig10_max_depth(plt, rows: list[dict], ctrls: list[str]) -> ReportFigure:
    """Fig. 10: max depth per controller, the mean with one standard error and the subjects' min/max."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for i, c in enumerate(ctrls):
        md = np.array([r["max_depth_mm"] for r in rows if r["controller"] == c])
        se = md.std(ddof=1) / math.sqrt(len(md)) if len(md) > 1 else 0.0
        ax.bar(i, md.mean(), yerr=se, color=CONTROLLER_COLORS[c], capsize=4)
        ax.plot([i, i], [md.min(), md.max()], "ko", mfc="none")
    ax.set_xticks(range(len(ctrls)), [LABELS[c] for c in ctrls], rotation=15)
    ax.set_ylabel("max incursion depth (mm)")
    return ReportFigure(
        "fig10_max_depth",
        "Maximum incursion depth per controller: mean, one standard error, min/max (cf. Fig. 10).",
        fig,
    )


def _per_subject_figure(plt, by: dict, subs: list, ctrls: list[str], key: str, name: str, caption: str) -> ReportFigure:
    """Fig. 12 / 13: one measure per subject (subjects in the order ``subs``), one line per controller."""
    fig, ax = plt.subplots(figsize=(7, 4))
    for c in ctrls:
        ax.plot(range(len(subs)), [by[s][c][key] for s in subs], "o-", color=CONTROLLER_COLORS[c], label=LABELS[c])
    ax.set_xticks(range(len(subs)), [str(s) for s in subs])
    ax.set_xlabel("subject")
    ax.set_ylabel("time in region (%)" if key == "time_in_region_pct" else "max depth (mm)")
    ax.legend(fontsize=8)
    return ReportFigure(name, caption, fig)


def _fig8_trajectories(plt, by: dict, subs: list, ctrls: list[str]) -> ReportFigure | None:
    """Fig. 8: the stored tip paths (first ``FIG8_WINDOW_S`` of each trial) of the subject with the median
    Straight-Calculate depth; ``None`` when the records hold no paths (an older run)."""
    if not subs:
        return None
    med = subs[len(subs) // 2]
    paths = {c: fig8_path(by[med][c]) for c in ctrls}
    paths = {c: p for c, p in paths.items() if p is not None}
    if not paths:
        return None
    fig, ax = plt.subplots(figsize=(8, 4))
    for c, (vertical_mm, height_mm) in paths.items():
        ax.plot(vertical_mm, height_mm, color=CONTROLLER_COLORS[c], lw=0.8, label=LABELS[c])
    ax.axhline(0.0, color="k", lw=1)
    ax.set_xlabel("vertical position in the surface (mm)")
    ax.set_ylabel("height above the wall (mm)")
    ax.legend(fontsize=8)
    window_s = min(FIG8_WINDOW_S, min(float(by[med][c].get("trial_s", FIG8_WINDOW_S)) for c in paths))
    return ReportFigure(
        "fig8_trajectories",
        f"Tip trajectories projected into the vertical plane, subject {med} (median), the first {window_s:g} s of "
        f"each controller's trial as stored in its record (cf. Fig. 8).",
        fig,
    )


# ------------------------------------------------------------------------------------------------ notes


def _notes(rows: list[dict], summary: dict) -> list[str]:
    """The notes, in order: our reductions and ordering beside the paper's, the sensor set-up, the realistic
    sensor model's caveat, and where we disagree with the paper."""
    notes = [_bench_note(rows)] + _reduction_notes(summary)
    models = sorted({str(r.get("sensor_model") or "ideal") for r in rows})
    notes.append(_sensor_note(rows, summary, models))
    if "realistic" in models:
        notes.append(
            "With the realistic sensor model (docs/flexion-study.md, section 6): every static error is within "
            "published accuracy of 6-DOF EM trackers of the paper's era, drawn once per set-up; the numbers above are "
            "what the bench gives, not tuned. Flex-Track fitted from the tip (eq. (9)) is the most sensitive to "
            "orientation errors (the slope-fitted port moves by centimetres for a few mrad), so it falls behind "
            "Straight-Track; the tracked controllers' true tips sit off the wall by the tracked tip's static error, "
            "which the tracker's own record (the paper's metric) cannot see."
        )
    notes.append(_disagreement_note(summary))
    return notes


def _bench_note(rows: list[dict]) -> str:
    """Which bench the trials ran (the three unknowns) and, on the identified one, how it was identified."""
    sets = sorted({tuple(_row_bench(r).items()) for r in rows})
    text = "Bench (the paper's three unstated parameters): " + "; ".join(
        ", ".join(f"{k} = {v:g}" for k, v in s) for s in sets
    )
    names = sorted({str(r.get("bench") or "horizontal") for r in rows})
    text += (
        " (option bench = "
        f"{', '.join(names)}{', overridden' if not _identified_bench(rows) and 'identified' in names else ''})."
    )
    if _identified_bench(rows):
        text += (
            " These were identified from the paper's control arm alone: Straight-Calculate's mean max depth and mean "
            f"time in region (paper: {PAPER['max_depth_mm']['straight_calculate']} mm, "
            f"{PAPER['time_in_region_pct']['straight_calculate']} %), a chi-square over a grid of the three with the "
            "study's own trial noise (`trocar reproduce flexion-identification --seed 0`; docs/flexion-study.md, "
            "section 4b), its two areas held out. Straight-Calculate's depth and time here are therefore fitted, not "
            "results; the three enhanced arms (their ordering, reductions and ANOVA) are predictions: no number of "
            "theirs entered the fit."
        )
    return text


def _reduction_notes(summary: dict) -> list[str]:
    """Our max-depth reductions and ordering count beside the paper's (none without both ends of the order)."""
    notes = []
    if "straight_calculate" in summary and "flex_track" in summary:
        reds = {
            c: summary[c]["reduction_vs_straight_calculate_pct"]
            for c in ("flex_calculate", "straight_track", "flex_track")
            if c in summary
        }
        notes.append(
            "Max-depth reductions vs Straight-Calculate, ours (paper): "
            + ", ".join(
                f"{LABELS[c]} {_fmt(v, None, 0)} % ({PAPER['reduction_max_depth_pct'][c]} %)" for c, v in reds.items()
            )
            + "."
        )
        notes.append(
            "Subjects with the paper's ordering (FT < ST < FC < SC) in max depth: "
            f"{summary['ordering_consistent_subjects']} of {summary['subjects_complete']} (paper: 9 of 10)."
        )
    return notes


def _sensor_note(rows: list[dict], summary: dict, models: list[str]) -> str:
    """The sensor model and the source of eq. (1)'s ``p_w``, the static EM errors, and the rod solves that
    missed their tolerance."""
    wsrc = sorted({wrist_source(r) for r in rows})
    sens = f"Sensor model: {', '.join(models)}; p_w of eq. (1) from: {', '.join(wsrc)}."
    if "registration_fre_mm" in summary:
        sens += (
            " Static EM errors (field distortion, mounting, registration estimated from fiducials, sensor seed(s) "
            f"{', '.join(sorted({str(r.get('sensor_seed', 0)) for r in rows}))}): registration FRE "
            f"{summary['registration_fre_mm']:.2f} mm; static error of the tracked tip at the surface centre "
            f"{summary['static_tip_error_mm']:.2f} mm ({summary['static_tip_error_depth_mm']:+.2f} mm along the "
            "depth: a tracked controller that converges puts the true tip that much "
            f"{'deeper' if summary['static_tip_error_depth_mm'] < 0 else 'shallower'} than the wall)."
        )
    nc = sum(int(r.get("rod_not_converged", 0) or 0) for r in rows)
    if nc:
        sens += (
            f" {nc} rod solve(s) missed their tolerance in {sum(1 for r in rows if r.get('rod_not_converged'))} "
            "trial(s); such a tick can hold a one-tick jump of the tip that sets that trial's max depth "
            "(docs/flexion-study.md, section 6)."
        )
    return sens


def _disagreement_note(summary: dict) -> str:
    """Where we disagree with the paper and why we believe it does."""
    return (
        "Where we disagree with the paper and why we believe it does (docs/flexion-study.md): (1) with the ideal "
        "sensor model our Flex-Calculate is about as good as the tracked controllers, not between them, because our "
        "simulated EM sensors have only the paper's rms noise (no field distortion, mounting misalignment or "
        "registration error, the factors the paper names for Flex-Calculate) and the port-based fit is well "
        "conditioned; (2) our Flex-Track is not better than Straight-Track: both converge on the tracked tip and what "
        "limits them is the tip lagging the subject while the silicone holds it, which neither Jacobian models, and "
        "the slope-fitted port (eq. (9)) makes the flexion Jacobian noisy; (3) the tracked controllers spend "
        + " and ".join(
            f"{_fmt(summary[c]['time_in_region_pct'], None, 0)} % ({LABELS[c]})"
            for c in ("straight_track", "flex_track")
            if c in summary
        )
        + " of the time beyond the wall, not 11-32 %, because the subjects press beyond it, the fixture puts the "
        "desired tip on the wall, and a converged controller leaves the true tip on either side of it (tracker noise "
        "0.13 mm)."
    )


# ------------------------------------------------------------------------------------------------ headline


def headline(summary: dict, paper) -> list[tuple]:
    """``index.html``'s numbers (``Study.headline``): max depth and time in region per controller and the subjects
    in the paper's order, ours (mean +- sd over subjects) beside Beasley & Howe's Section III."""
    ctrls = [c for c in CONTROLLERS if c in summary]
    out = [
        (
            f"max depth, {LABELS[c]} (mm)",
            _spread(summary[c], "max_depth_mm_mean", "max_depth_mm_sd", 2),
            paper["max_depth_mm"][c],
        )
        for c in ctrls
    ]
    out += [
        (
            f"time in region, {LABELS[c]} (%)",
            _spread(summary[c], "time_in_region_pct", "time_in_region_pct_sd", 0),
            paper["time_in_region_pct"][c],
        )
        for c in ctrls
    ]
    if "ordering_consistent_subjects" in summary:
        out.append(
            (
                "subjects in the order FT < ST < FC < SC (max depth)",
                f"{summary['ordering_consistent_subjects']} of {summary.get('subjects_complete')}",
                paper["ordering_consistent_subjects"],
            )
        )
    return out
