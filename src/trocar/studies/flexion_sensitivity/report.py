"""The report of the flexion-sensitivity study, built from the stored records and the summary alone."""

from __future__ import annotations

import json
import math

import numpy as np

from trocar.runner import ReportContent, ReportFigure, ReportTable
from trocar.sim.flexion.plant import BenchConfig
from trocar.studies import flexion as fx
from trocar.studies._common import pyplot
from trocar.studies.flexion.report import CONTROLLER_COLORS
from trocar.studies.flexion_sensitivity.trial import (
    BASELINE,
    CONTROLLERS,
    LABEL,
    ORDER,
    PAPER,
    SHORT,
    cell_overrides,
    value_text,
)

# ------------------------------------------------------------------------------------------------ report


def _pair_text(s: dict) -> str:
    if "pairs" not in s:
        return "n/a"
    held = [k for k, v in s["pairs"].items() if v["supported"]]
    rev = [k.replace("<", ">") for k, v in s["pairs"].items() if v["reversed"]]
    return (", ".join(held) or "none") + ("; reversed: " + ", ".join(rev) if rev else "")


def _cell_row(cid: str, s: dict) -> list:
    return (
        [cid]
        + [None if s.get(f"{SHORT[c]}_mean_mm") is None else round(s[f"{SHORT[c]}_mean_mm"], 2) for c in ORDER]
        + [
            f"{round(s.get('order_fraction', 0.0) * s['subjects'])}/{s['subjects']}"
            if "order_fraction" in s
            else "n/a",
            _pair_text(s),
            None if s.get("max_flexion_mm") is None else round(s["max_flexion_mm"], 1),
            None if s.get("max_tip_force_n") is None else round(s["max_tip_force_n"], 2),
        ]
    )


COLUMNS = [
    "cell",
    "FT mm",
    "ST mm",
    "FC mm",
    "SC mm",
    "subjects in paper's order",
    "orderings with support (Holm p < 0.05)",
    "max flexion mm",
    "max tip force N",
]


def report(rows: list[dict], summary: dict) -> ReportContent:
    """Tables of the sweeps and maps, the maps as figures, the stick-slip trace; from stored records only."""
    plt = pyplot()

    content = ReportContent()
    cells = summary.get("cells", {})
    content.tables.extend(_sweep_tables(summary, cells))
    content.tables.extend(_map_tables(summary, cells))
    content.notes.extend(_notes(summary, cells))
    for name, m in summary.get("maps", {}).items():
        content.figures.append(_map_figure(plt, name, m, cells))
    sweeps = {k: ids for k, ids in summary.get("sweeps", {}).items() if len(ids) > 1}
    if sweeps:
        content.figures.append(_sweeps_figure(plt, sweeps, cells))
    stick_slip = _stick_slip_figure(plt, rows)
    if stick_slip is not None:
        content.figures.append(stick_slip)
    return content


# ------------------------------------------------------------------------------------------------ tables


def _sweep_tables(summary: dict, cells: dict) -> list[ReportTable]:
    """One table per one-at-a-time sweep of more than one cell."""
    return [
        ReportTable(f"One at a time: {LABEL[k]}", COLUMNS, [_cell_row(i, cells[i]) for i in ids])
        for k, ids in summary.get("sweeps", {}).items()
        if len(ids) > 1
    ]


def _map_tables(summary: dict, cells: dict) -> list[ReportTable]:
    """One table per map, its cells row by row."""
    tables = []
    for name, m in summary.get("maps", {}).items():
        ids = [i for row in m["cells"] for i in row]
        tables.append(
            ReportTable(
                f"Map {name}: {LABEL[m['rows'][0]]} x {LABEL[m['columns'][0]]}",
                COLUMNS,
                [_cell_row(i, cells[i]) for i in ids],
            )
        )
    return tables


# ------------------------------------------------------------------------------------------------ notes


def _notes(summary: dict, cells: dict) -> list[str]:
    """The default bench's result, the cells where the paper's orderings hold, and the test behind them."""
    notes = []
    if "baseline" in cells:
        b = cells["baseline"]
        notes.append(
            "Default bench (the flexion study's: "
            f"{', '.join(f'{k} = {value_text(v)}' for k, v in BASELINE.items())}): max depth FT "
            f"{b['FT_mean_mm']:.2f}, ST {b['ST_mean_mm']:.2f}, FC {b['FC_mean_mm']:.2f}, SC {b['SC_mean_mm']:.2f} mm; "
            f"subjects in the paper's order {_cell_row('baseline', b)[5]}; orderings with support: {_pair_text(b)}."
        )
    notes.append(
        "Cells where Flex-Track beats Straight-Track with support: "
        + (", ".join(summary.get("cells_with_ft_beating_st", [])) or "none")
        + ". Cells where the paper's full order holds with support (FT<ST, ST<FC, FC<SC): "
        + (", ".join(summary.get("cells_with_full_order", [])) or "none")
        + "."
    )
    notes.append(
        "Paired t-tests over subjects (common random numbers across cells and controllers), Holm-corrected over the "
        "six controller pairs of each cell, alpha 0.05; the paper: "
        + PAPER["order"]
        + " in "
        + PAPER["ordering_consistent_subjects"]
        + " subjects."
    )
    return notes


# ------------------------------------------------------------------------------------------------ figures


def _map_figure(plt, name: str, m: dict, cells: dict) -> ReportFigure:
    """A map as two heat maps: Flex-Track minus Straight-Track (left), the fraction of subjects in the paper's
    order (right); the cells with support marked."""
    rname, rv = m["rows"]
    cname, cv = m["columns"]
    ids = m["cells"]
    diff = np.array([[cells[i]["FT_mean_mm"] - cells[i]["ST_mean_mm"] for i in row] for row in ids])
    frac = np.array([[cells[i].get("order_fraction", np.nan) for i in row] for row in ids])
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.4))
    lim = max(0.05, float(np.nanmax(np.abs(diff))))
    im = axes[0].imshow(diff, cmap="RdBu_r", vmin=-lim, vmax=lim, origin="lower")
    fig.colorbar(im, ax=axes[0], label="FT - ST mean max depth (mm)")
    im2 = axes[1].imshow(frac, cmap="viridis", vmin=0.0, vmax=1.0, origin="lower")
    fig.colorbar(im2, ax=axes[1], label="fraction of subjects in the paper's order")
    for a in range(len(rv)):
        for b in range(len(cv)):
            s = cells[ids[a][b]]
            mark = "*" if s.get("ft_beats_st") else ("x" if s.get("pairs", {}).get("FT<ST", {}).get("reversed") else "")
            axes[0].text(b, a, f"{diff[a, b]:+.2f}{mark}", ha="center", va="center", fontsize=8)
            axes[1].text(
                b,
                a,
                f"{frac[a, b]:.2f}" + ("*" if s.get("full_order_supported") else ""),
                ha="center",
                va="center",
                fontsize=8,
                color="w",
            )
    for ax, title in (
        (axes[0], "Flex-Track minus Straight-Track (* FT<ST, x FT>ST with support)"),
        (axes[1], "paper's full order (* with support)"),
    ):
        ax.set_xticks(range(len(cv)), [value_text(v) for v in cv])
        ax.set_yticks(range(len(rv)), [value_text(v) for v in rv])
        ax.set_xlabel(LABEL[cname])
        ax.set_ylabel(LABEL[rname])
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return ReportFigure(
        f"map_{name}",
        f"Map {name}: where Flex-Track beats Straight-Track (left) and where the paper's full order appears (right).",
        fig,
    )


def _sweeps_figure(plt, sweeps: dict, cells: dict) -> ReportFigure:
    """The one-at-a-time sweeps, one panel each: mean max depth per controller along the swept value."""
    ncol = min(4, len(sweeps))
    nrow = int(math.ceil(len(sweeps) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.3 * ncol, 3.2 * nrow), squeeze=False)
    for ax in axes.flat[len(sweeps) :]:
        ax.set_visible(False)
    for ax, (k, ids) in zip(axes.flat, sweeps.items()):
        xs = list(range(len(ids)))
        for c in CONTROLLERS:
            ax.plot(
                xs, [cells[i][f"{SHORT[c]}_mean_mm"] for i in ids], "o-", color=CONTROLLER_COLORS[c], label=SHORT[c]
            )
        ax.set_xticks(xs, [value_text(cell_overrides(i)[k]) for i in ids], fontsize=7)
        ax.set_xlabel(LABEL[k], fontsize=8)
        ax.set_ylabel("mean max depth (mm)", fontsize=8)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    return ReportFigure(
        "sweeps",
        "One-at-a-time sweeps from the default bench: mean max depth beyond the wall per controller.",
        fig,
    )


def _stick_slip_figure(plt, rows: list[dict]) -> ReportFigure | None:
    """The stored trace of a trial with port friction (Straight-Track if there is one): the wrist's axial
    deflection while the rod sticks, the friction limit, and the tip depth beside the frictionless trial of the
    same subject; ``None`` without such a trace."""
    traces = [r for r in rows if r.get("trace")]
    fric = [r for r in traces if r["cell"] != "baseline"]
    if not fric:
        return None
    r0 = next((r for r in fric if r["controller"] == "straight_track"), fric[0])
    base = next((r for r in traces if r["cell"] == "baseline" and r["controller"] == r0["controller"]), None)
    tr = json.loads(r0["trace"])
    t = np.array(tr["t_s"])
    fig, axes = plt.subplots(3, 1, figsize=(8, 6.5), sharex=True)
    stick = np.array(tr["sticking"], dtype=bool)
    axes[0].plot(t, tr["wrist_deflection_um"], "k-", lw=0.8)
    axes[0].fill_between(
        t,
        0,
        1,
        where=stick,
        transform=axes[0].get_xaxis_transform(),
        color="tab:blue",
        alpha=0.15,
        label="rod stuck in the port",
    )
    axes[0].set_ylabel("wrist - servo (um)\nalong the rod")
    axes[0].legend(fontsize=7, loc="upper right")
    mu = cell_overrides(r0["cell"])["port_friction"]
    axes[1].plot(t, mu * np.array(tr["normal_force_n"]), "tab:purple", lw=0.8)
    axes[1].set_ylabel("friction limit\nmu N (N)")
    axes[2].plot(t, tr["tip_depth_mm"], "tab:orange", lw=0.9, label=f"port friction {mu:g}")
    if base is not None:
        tb = json.loads(base["trace"])
        axes[2].plot(tb["t_s"], tb["tip_depth_mm"], "k--", lw=0.7, label="frictionless (same subject, same noise)")
    axes[2].axhline(1e3 * BenchConfig.wall_depth_m, color="r", lw=0.8, label="virtual wall")
    axes[2].set_ylabel("true tip depth (mm)")
    axes[2].set_xlabel("time (s)")
    axes[2].legend(fontsize=7)
    return ReportFigure(
        "stick_slip_trace",
        f"Stick-slip in the port ({fx.LABELS[r0['controller']]}, subject {r0['subject']}, cell {r0['cell']}): the rod "
        "sticks while the servo's spring stays below mu N, then slips; the tip depth beside the frictionless run.",
        fig,
    )


# ------------------------------------------------------------------------------------------------ headline


def headline(summary: dict, paper) -> list[tuple]:
    """``index.html``'s numbers (``Study.headline``): the default bench's max depth per controller beside Beasley &
    Howe's, its subjects in the paper's order, and the cells where the paper's full order holds with support."""
    cells = summary.get("cells", {})
    out = []
    b = cells.get(summary.get("default_cell", "baseline"))
    if b is not None:
        out += [
            (
                f"default bench: max depth, {fx.LABELS[c]} (mm)",
                f"{b[f'{SHORT[c]}_mean_mm']:.2f}",
                paper["max_depth_mm"][c],
            )
            for c in ORDER
            if b.get(f"{SHORT[c]}_mean_mm") is not None
        ]
        if b.get("order_fraction") is not None:
            n = b["subjects"]
            out.append(
                (
                    "default bench: subjects in the order FT < ST < FC < SC",
                    f"{round(b['order_fraction'] * n)} of {n}",
                    paper.get("ordering_consistent_subjects"),
                )
            )
    out.append(
        (
            "cells where the full order holds with support (Holm p < 0.05)",
            f"{len(summary.get('cells_with_full_order', []))} of {len(cells)}",
            None,
        )
    )
    return out
