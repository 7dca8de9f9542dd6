"""Report tables and figures say what they show: no spread where one subject cannot give one, figure axes
fitted to the data (flexion Fig. 9)."""

from __future__ import annotations

import json
from pathlib import Path

from trocar.studies._common import pyplot
from trocar.studies.flexion import CONTROLLERS, HIST_BIN_MM, HIST_BINS
from trocar.studies.flexion.report import _fig9_depth_histogram, _incursions_table, headline

GOLDEN = Path(__file__).parents[1] / "golden"


def _hist_rows(depth_bins: dict[str, list[float]]) -> list[dict]:
    rows = []
    for c, seconds in depth_bins.items():
        rec = {"controller": c, **{f"hist_{k:02d}_s": 0.0 for k in range(HIST_BINS)}}
        for k, s in enumerate(seconds):
            rec[f"hist_{k:02d}_s"] = s
        rows.append(rec)
    return rows


def test_fig9_depth_axis_ends_at_the_deepest_bin_with_time_in_it():
    plt = pyplot()
    # every controller under 1 mm: time in the first two 0.5 mm bins only
    rows = _hist_rows({c: [2.0, 0.5 if c == "straight_calculate" else 0.0] for c in CONTROLLERS})
    fig = _fig9_depth_histogram(plt, rows, list(CONTROLLERS))
    lo, hi = fig.figure.axes[0].get_xlim()
    assert 2 * HIST_BIN_MM <= hi <= 2 * HIST_BIN_MM * 1.05 and -0.05 < lo <= 0.0
    # a deep controller widens it to its bin; nothing at all still shows the first bin
    rows = _hist_rows({"straight_calculate": [1.0] + [0.0] * 10 + [0.2], "flex_track": [3.0]})
    hi = _fig9_depth_histogram(plt, rows, ["straight_calculate", "flex_track"]).figure.axes[0].get_xlim()[1]
    assert 12 * HIST_BIN_MM <= hi <= 12 * HIST_BIN_MM * 1.05
    hi = _fig9_depth_histogram(plt, _hist_rows({"flex_track": []}), ["flex_track"]).figure.axes[0].get_xlim()[1]
    assert HIST_BIN_MM <= hi <= HIST_BIN_MM * 1.05
    plt.close("all")


def test_flexion_tables_and_headline_print_no_spread_for_one_subject():
    summary = json.loads((GOLDEN / "flexion.json").read_text())
    two = _incursions_table(summary, list(CONTROLLERS))
    assert all(" +- " in row[3] for row in two.rows)  # two subjects: mean +- sd
    for c in CONTROLLERS:
        summary[c]["subjects"] = 1
        summary[c]["max_depth_mm_sd"] = 0.0
    one = _incursions_table(summary, list(CONTROLLERS))
    assert all(row[3].endswith("(n = 1)") and "+-" not in row[3] for row in one.rows)
    assert all("+- 0.00" not in str(ours) for _, ours, _ in headline(summary, _paper()))


def _paper():
    from trocar.studies.flexion import STUDY

    return STUDY.paper
