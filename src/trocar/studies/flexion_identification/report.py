"""The report of the flexion-identification study, built from the stored records and the summary alone."""

from __future__ import annotations

from trocar.runner import ReportContent, ReportFigure, ReportTable
from trocar.studies._common import pyplot
from trocar.studies.flexion_identification.trial import FIT_TARGETS, HELD_OUT, PAPER, PARAMETERS

LABEL = {
    "rod_inclination_deg": "rod inclination psi (deg; > 0 down to the dish, < 0 up to it)",
    "lateral_stiffness_factor": "silicone lateral stiffness factor c",
    "tear_distance_mm": "tearing distance r_tear (mm)",
    "max_depth_mm": "max depth (mm)",
    "time_in_region_pct": "time in region (%)",
    "area_trapezoid_mm2": "area, trapezoid (mm^2)",
    "area_projection_mm2": "area, projection (mm^2)",
}

TOP_CELLS = 15


def _r(x, nd=2):
    return None if x is None else round(float(x), nd)


def _ms(line: dict, k: str) -> str:
    sd = line.get(f"{k}_sd")
    return f"{line[f'{k}_mean']:.2f}" + ("" if sd is None else f" +- {sd:.2f}")


def _paper(k: str) -> str:
    m, s = PAPER["straight_calculate"][k]
    return f"{m:g} +- {s:g}"


def report(rows: list[dict], summary: dict) -> ReportContent:
    """The identified cell with its residual and held-out check, the profiles, the best cells, a profile figure."""
    content = ReportContent()
    if not summary:
        content.notes.append("No successful trial: nothing to fit.")
        return content
    best = summary["best_cell"]
    content.tables.append(
        ReportTable(
            "Straight-Calculate at the identified cell beside the paper (fitted: depth, time; held out: the areas)",
            [
                "number",
                "used in the fit",
                "ours (mean +- SD over subjects)",
                "paper (mean +- SD, 10 subjects)",
                "z (paper SDs)",
            ],
            [
                [
                    LABEL[k],
                    "yes" if k in FIT_TARGETS else "no (check)",
                    _ms(best, k),
                    _paper(k),
                    _r(best[f"{k}_z_paper_sd"]),
                ]
                for k in FIT_TARGETS + HELD_OUT
            ],
            note=f"identified: {', '.join(f'{k} = {best[k]:g}' for k in PARAMETERS)}; chi2_min = "
            f"{summary['chi2_min']:.2f} ({summary['subjects_per_cell']} subjects per cell)",
        )
    )
    for k in PARAMETERS:
        p = summary["profiles"][k]
        content.tables.append(
            ReportTable(
                f"Profile: {LABEL[k]}",
                ["value", "min chi2 over the other two", "Delta chi2", "within 1 sigma", "within 2 sigma"],
                [
                    [v, _r(c), _r(c - summary["chi2_min"]), v in p["within_1_sigma"], v in p["within_2_sigma"]]
                    for v, c in zip(p["values"], p["chi2"])
                ],
            )
        )
    cols = list(PARAMETERS) + ["chi2"] + [LABEL[k] for k in FIT_TARGETS + HELD_OUT] + ["accepted (|z| <= 3, 1.5)"]
    content.tables.append(
        ReportTable(
            f"The {TOP_CELLS} best cells",
            cols,
            [
                [ln[k] for k in PARAMETERS]
                + [_r(ln["chi2"])]
                + [_ms(ln, k) for k in FIT_TARGETS + HELD_OUT]
                + [ln["accepted"]]
                for ln in summary["cells"][:TOP_CELLS]
            ],
        )
    )
    content.notes.extend(_notes(summary))
    content.figures.append(_profile_figure(pyplot(), summary))
    return content


def _notes(summary: dict) -> list[str]:
    z = summary["residual_z_paper_sd"]
    h = summary["held_out_z_paper_sd"]
    return [
        f"Cells within 1 sigma (Delta chi2 <= 1): {len(summary['cells_within_1_sigma'])}; within 2 sigma (<= 4): "
        f"{len(summary['cells_within_2_sigma'])}; inside the flexion study's acceptance (|z| <= 3 depth, <= 1.5 time): "
        f"{len(summary['cells_accepted'])} of {len(summary['cells'])}.",
        f"Residual at the best cell, in the paper's SDs: depth {z['max_depth_mm']:+.2f}, time in region "
        f"{z['time_in_region_pct']:+.2f}; held out: trapezoid {h['area_trapezoid_mm2']:+.2f}, projection "
        f"{h['area_projection_mm2']:+.2f}.",
        f"Rod solves that missed their tolerance: {summary['rod_not_converged']}.",
    ]


def _profile_figure(plt, summary: dict) -> ReportFigure:
    fig, axes = plt.subplots(1, len(PARAMETERS), figsize=(11, 3.4), sharey=True)
    for ax, k in zip(axes, PARAMETERS):
        p = summary["profiles"][k]
        ax.plot(p["values"], [c - summary["chi2_min"] for c in p["chi2"]], "o-", color="C0")
        for d, ls in ((1.0, "--"), (4.0, ":")):
            ax.axhline(d, color="0.5", ls=ls, lw=0.8)
        ax.set_xlabel(LABEL[k], fontsize=8)
        ax.set_yscale("symlog", linthresh=1.0)
    axes[0].set_ylabel("Delta chi2 (profile)")
    fig.tight_layout()
    return ReportFigure(
        "profiles",
        "Profile Delta chi2 of each parameter (the smallest over the other two at each value); dashed 1 sigma, dotted "
        "2 sigma",
        fig,
    )


def headline(summary: dict, paper) -> list[tuple]:
    """The identified set and Straight-Calculate's fitted numbers there, beside the paper's."""
    if not summary:
        return []
    b = summary["best_cell"]
    return [
        ("identified rod inclination (deg)", b["rod_inclination_deg"], None),
        ("identified lateral stiffness factor c", b["lateral_stiffness_factor"], None),
        ("identified tearing distance (mm)", b["tear_distance_mm"], None),
        ("Straight-Calculate max depth (mm)", round(b["max_depth_mm_mean"], 2), _paper("max_depth_mm")),
        ("Straight-Calculate time in region (%)", round(b["time_in_region_pct_mean"], 1), _paper("time_in_region_pct")),
        ("chi2 at the best cell", round(summary["chi2_min"], 2), None),
    ]
