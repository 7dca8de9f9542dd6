"""Where does Beasley & Howe's ordering appear? The flexion study over the bench's unknowns (sections II-F, III).

The paper's result (Flex-Track < Straight-Track < Flex-Calculate < Straight-Calculate in max incursion depth,
9 of 10 subjects) does not appear on our default bench. The bench has parameters the paper does not give
(``docs/flexion-study.md``, parameter table); this study shows how the answer moves with each of them:

- **one-at-a-time sweeps** from the default bench (the paper's horizontal rod, ``c = 3``, ``r_tear`` one
  diameter, an 8 Hz inner loop, no tracker latency, a frictionless port, the noise as a 3-D rms): rod
  inclination 0/15/30 deg; the silicone's lateral stiffness factor ``c`` 1.5-12 (tip forces about 0.1-1 N);
  its tearing distance ``r_tear`` 1.19-4.76 mm; the inner-loop bandwidth 4-16 Hz; the tracker latency 0-4
  periods (0-27.8 ms); Coulomb port friction 0-0.3; the noise per axis;
- **pairwise 3x3 maps** of the pairs that matter most: inclination x ``c``, ``c`` x ``r_tear``, inclination x
  latency, ``c`` x inner-loop bandwidth.

Every cell runs the same subjects (``subjects`` x ``trial_s`` with each of the four controllers) with
*common random numbers* (``paired_axes = ("cell", "controller")``: a subject's path draws and sensor noise
are the same in every cell and for every controller), so differences between controllers and between cells
are paired. Per cell (:func:`summarize`): the four mean max depths, the fraction of subjects in the paper's
order, and for each of the six pairs of controllers a paired t-test over subjects (two-sided), Holm-corrected
over the six pairs: an ordering "holds with support" when its adjusted p < 0.05 and the mean difference has
the paper's sign. (With 6 subjects a signed-rank test cannot reach p < 0.05 after Holm over 6 pairs: its
smallest two-sided p is 1/32.)

One cell's trials (port friction 0.3, subject 0) and the matching frictionless ones return a short trace
in their records (wrist deflection, stick/slip, tip depth, port normal force), from which the report draws
the stick-slip figure; every figure is built from the stored records alone.

``--quick``: 2 subjects x 6 s, the inclination x ``c`` map and the sweeps' extreme values (14 cells).
"""

from __future__ import annotations

import json
import math

import numpy as np

from trocar.runner import ReportContent, ReportFigure, ReportTable, Study
from trocar.sim.flexion.bench import BenchConfig
from trocar.studies import flexion as fx
from trocar.studies.flexion import trial as fx_trial

__all__ = ["STUDY", "grid", "trial", "summarize", "report", "cell_id", "cell_overrides", "BASELINE", "SWEEPS", "MAPS", "holm"]

BASELINE = {
    "rod_inclination_deg": 0.0,
    "lateral_stiffness_factor": 3.0,
    "tear_distance_mm": 2.38,
    "wrist_bandwidth_hz": 8.0,
    "tracker_latency_ms": 0.0,
    "port_friction": 0.0,
    "noise_axes": "3d",
}
"""The default bench of the flexion study (its options), the centre of every sweep."""

PERIOD_MS = 1000.0 / 144.0
SWEEPS = {
    "rod_inclination_deg": (0.0, 15.0, 30.0),
    "lateral_stiffness_factor": (1.5, 3.0, 6.0, 12.0),
    "tear_distance_mm": (1.19, 2.38, 4.76),
    "wrist_bandwidth_hz": (4.0, 8.0, 16.0),
    "tracker_latency_ms": (0.0, round(PERIOD_MS, 3), round(2 * PERIOD_MS, 3), round(4 * PERIOD_MS, 3)),
    "port_friction": (0.0, 0.1, 0.3),
    "noise_axes": ("3d", "per_axis"),
}
"""One-at-a-time sweeps (full mode): each value with the other parameters at :data:`BASELINE`."""

QUICK_SWEEPS = {
    "tear_distance_mm": (2.38, 4.76),
    "wrist_bandwidth_hz": (4.0, 8.0),
    "tracker_latency_ms": (0.0, round(4 * PERIOD_MS, 3)),
    "port_friction": (0.0, 0.3),
    "noise_axes": ("3d", "per_axis"),
}

MAPS = {
    "inclination_x_stiffness": ("rod_inclination_deg", (0.0, 15.0, 30.0), "lateral_stiffness_factor", (3.0, 6.0, 12.0)),
    "stiffness_x_tearing": ("lateral_stiffness_factor", (3.0, 6.0, 12.0), "tear_distance_mm", (1.19, 2.38, 4.76)),
    "inclination_x_latency": ("rod_inclination_deg", (0.0, 15.0, 30.0), "tracker_latency_ms", (0.0, round(2 * PERIOD_MS, 3), round(4 * PERIOD_MS, 3))),
    "stiffness_x_bandwidth": ("lateral_stiffness_factor", (3.0, 6.0, 12.0), "wrist_bandwidth_hz", (4.0, 8.0, 16.0)),
}
"""Pairwise 3x3 maps (full mode): ``name -> (row parameter, values, column parameter, values)``."""

QUICK_MAPS = {"inclination_x_stiffness": MAPS["inclination_x_stiffness"]}

LABEL = {
    "rod_inclination_deg": "rod inclination (deg)",
    "lateral_stiffness_factor": "silicone lateral stiffness factor c",
    "tear_distance_mm": "tearing distance r_tear (mm)",
    "wrist_bandwidth_hz": "inner-loop bandwidth (Hz)",
    "tracker_latency_ms": "tracker latency (ms)",
    "port_friction": "port friction coefficient",
    "noise_axes": "tracker noise convention",
}

TRACE_FRICTION = 0.3  # the stick-slip trace: the port-friction cell with this coefficient, and the baseline
TRACE_WINDOW_S = 3.0

OPTIONS = {"subjects": 6, "trial_duration_s": 20.0, "population_seed": 0, "sensor_model": "ideal"}
"""``sensor_model``: the flexion study's tracker error model for every cell (``"ideal"``: the paper's rms noise;
``"realistic"``: plus static field distortion, mounting and registration errors, ``p_w`` from the robot)."""
CONTROLLERS = fx.CONTROLLERS
ORDER = fx.ORDER_EXPECTED  # increasing max depth in the paper
SHORT = {"flex_track": "FT", "straight_track": "ST", "flex_calculate": "FC", "straight_calculate": "SC"}
PAIRS = tuple((ORDER[i], ORDER[j]) for i in range(4) for j in range(i + 1, 4))  # the paper: first < second
ALPHA = 0.05

PAPER = {
    "order": "Flex-Track < Straight-Track < Flex-Calculate < Straight-Calculate (max depth)",
    "ordering_consistent_subjects": "9 of 10",
    "max_depth_mm": fx.PAPER["max_depth_mm"],
}


# ------------------------------------------------------------------------------------------------ cells


def _fmt_value(v) -> str:
    return v if isinstance(v, str) else f"{float(v):g}"


def cell_id(overrides: dict) -> str:
    """A cell's name from its departures from :data:`BASELINE` (``"baseline"`` for none), sorted by parameter."""
    diff = {k: v for k, v in overrides.items() if BASELINE[k] != v}
    if not diff:
        return "baseline"
    return ";".join(f"{k}={_fmt_value(diff[k])}" for k in sorted(diff))


def cell_overrides(cid: str) -> dict:
    """The full parameter set of a cell named by :func:`cell_id` (the baseline plus its departures)."""
    out = dict(BASELINE)
    if cid == "baseline":
        return out
    for part in cid.split(";"):
        k, _, v = part.partition("=")
        if k not in BASELINE:
            raise ValueError(f"Expected a cell parameter among {tuple(BASELINE)}, got {k!r} in cell {cid!r}")
        out[k] = v if isinstance(BASELINE[k], str) else float(v)
    return out


def _cells(quick: bool) -> list[str]:
    sweeps, maps = (QUICK_SWEEPS, QUICK_MAPS) if quick else (SWEEPS, MAPS)
    ids: list[str] = []
    for _, (r, rv, c, cv) in maps.items():
        for a in rv:
            for b in cv:
                ids.append(cell_id({**BASELINE, r: a, c: b}))
    for k, vals in sweeps.items():
        for v in vals:
            ids.append(cell_id({**BASELINE, k: v}))
    seen: list[str] = []
    for i in ids:
        if i not in seen:
            seen.append(i)
    return seen


def grid(quick: bool, **options) -> dict:
    """Cells x subjects x controllers (quick: 14 cells x 2 subjects x 6 s)."""
    n = 2 if quick else int(options.get("subjects", OPTIONS["subjects"]))
    if n < 2:
        raise ValueError(f"Expected subjects >= 2 (paired tests), got {n}")
    trial_s = 6.0 if quick else float(options.get("trial_duration_s", OPTIONS["trial_duration_s"]))
    return {"cell": _cells(quick), "subject": list(range(n)), "controller": list(CONTROLLERS), "trial_s": [trial_s]}


def check_options(params: dict) -> None:
    """Option values checked before any trial runs."""
    n = fx_trial._number(params, "subjects", OPTIONS["subjects"], int)
    if n < 2:
        raise ValueError(f"Expected subjects >= 2 (paired tests), got {n}")
    if not fx_trial._number(params, "trial_duration_s", OPTIONS["trial_duration_s"]) > 0.0:
        raise ValueError(f"Expected trial_duration_s > 0 (s), got {params.get('trial_duration_s')!r}")
    fx_trial._number(params, "population_seed", 0, int)
    if params.get("sensor_model", "ideal") not in fx.SENSOR_MODELS:
        raise ValueError(f"Expected sensor_model in {fx.SENSOR_MODELS}, got {params.get('sensor_model')!r}")


# ------------------------------------------------------------------------------------------------ trial


def _is_trace_trial(cid: str, subject: int) -> bool:
    return int(subject) == 0 and cid in ("baseline", cell_id({**BASELINE, "port_friction": TRACE_FRICTION}))


def trial(params: dict, rng: np.random.Generator) -> dict:
    """One subject x one controller on the bench of one cell."""
    cid = str(params["cell"])
    bench = cell_overrides(cid)
    p = {**fx.OPTIONS, **bench, "subject": int(params["subject"]), "controller": params["controller"], "trial_s": float(params["trial_s"]),
         "population_seed": int(params.get("population_seed", 0)), "sensor_model": params.get("sensor_model", "ideal")}  # fmt: skip
    log, geo, cfg, traits = fx.run_trial_log(p, rng)
    m = fx.trial_metrics(log.t_s, log.p_tip_true, log.depth_beyond_wall_m, geo)
    rec = {
        "max_depth_mm": m["max_depth_mm"],
        "time_in_region_pct": m["time_in_region_pct"],
        "area_projection_mm2": m["area_projection_mm2"],
        "rms_tip_error_mm": 1e3 * float(np.sqrt(np.mean(np.sum((log.p_tip_true - log.p_tip_desired) ** 2, axis=1)))),
        "max_flexion_mm": 1e3 * log.max_flexion_m,
        "max_tip_force_n": log.max_tip_force_n,
        "port_stick_pct": 100.0 * float(np.mean(log.port_sticking)) if log.port_sticking is not None and len(log.port_sticking) else 0.0,
        "max_wrist_deflection_um": 1e6 * float(np.max(np.abs(log.wrist_deflection_m))) if log.wrist_deflection_m is not None and len(log.wrist_deflection_m) else 0.0,
        "fallbacks": int(sum(log.fallbacks.values())),
        "safety_events": int(sum(v for k, v in log.safety_events.items() if k != "speed_limited")),
        "rod_not_converged": int(log.rod_not_converged),
        "trace": None,
    }
    if _is_trace_trial(cid, params["subject"]):
        t0 = 0.4 * float(params["trial_s"])
        sel = (log.t_s >= t0) & (log.t_s < t0 + TRACE_WINDOW_S)
        depth = geo.depth  # depth beneath the surface of the true tip
        rec["trace"] = json.dumps({
            "t_s": [round(float(x), 4) for x in log.t_s[sel]],
            "wrist_deflection_um": [round(1e6 * float(x), 3) for x in log.wrist_deflection_m[sel]],
            "sticking": [int(x) for x in log.port_sticking[sel]],
            "normal_force_n": [round(float(x), 5) for x in log.port_normal_force_n[sel]],
            "tip_depth_mm": [round(1e3 * depth(p_), 4) for p_ in log.p_tip_true[sel]],
        })  # fmt: skip
    return rec


# ------------------------------------------------------------------------------------------------ summary


def holm(pvalues) -> list[float]:
    """Holm's step-down adjusted p-values (NaN stays NaN and is not counted)."""
    p = [float(x) for x in pvalues]
    idx = [i for i, x in enumerate(p) if math.isfinite(x)]
    m = len(idx)
    order = sorted(idx, key=lambda i: p[i])
    out = [math.nan] * len(p)
    run = 0.0
    for rank, i in enumerate(order):
        run = max(run, min(1.0, (m - rank) * p[i]))
        out[i] = run
    return out


def _paired_p(d: np.ndarray) -> float:
    """Two-sided paired t-test p of differences ``d`` (NaN when undefined: fewer than 2 or no spread)."""
    if d.size < 2:
        return math.nan
    sd = float(np.std(d, ddof=1))
    if not sd > 0.0:
        return math.nan
    from scipy import stats

    t = float(np.mean(d)) / (sd / math.sqrt(d.size))
    return float(2.0 * stats.t.sf(abs(t), d.size - 1))


def cell_summary(rows: list[dict]) -> dict:
    """Means, the paper's-order fraction and Holm-corrected paired orderings of one cell's rows."""
    by: dict = {}
    for r in rows:
        by.setdefault(int(r["subject"]), {})[r["controller"]] = float(r["max_depth_mm"])
    subs = sorted(s for s, v in by.items() if all(c in v for c in CONTROLLERS))
    out: dict = {"subjects": len(subs)}
    for c in CONTROLLERS:
        vals = [float(r["max_depth_mm"]) for r in rows if r["controller"] == c]
        out[f"{SHORT[c]}_mean_mm"] = float(np.mean(vals)) if vals else None
    for key in ("max_flexion_mm", "max_tip_force_n", "port_stick_pct", "max_wrist_deflection_um"):
        out[key] = float(np.mean([float(r[key]) for r in rows])) if rows else None
    if not subs:
        return out
    D = {c: np.array([by[s][c] for s in subs]) for c in CONTROLLERS}
    out["order_fraction"] = float(np.mean([all(D[a][i] < D[b][i] for a, b in zip(ORDER, ORDER[1:])) for i in range(len(subs))]))
    ps = [_paired_p(D[a] - D[b]) for a, b in PAIRS]
    adj = holm(ps)
    pairs = {}
    for (a, b), p, pa in zip(PAIRS, ps, adj):
        diff = float(np.mean(D[a] - D[b]))
        pairs[f"{SHORT[a]}<{SHORT[b]}"] = {
            "mean_diff_mm": diff,
            "p": p if math.isfinite(p) else None,
            "p_holm": pa if math.isfinite(pa) else None,
            "supported": bool(math.isfinite(pa) and pa < ALPHA and diff < 0.0),
            "reversed": bool(math.isfinite(pa) and pa < ALPHA and diff > 0.0),
            "subjects_in_order": int(np.sum(D[a] < D[b])),
        }
    out["pairs"] = pairs
    out["ft_beats_st"] = pairs["FT<ST"]["supported"]
    out["full_order_supported"] = all(pairs[f"{SHORT[a]}<{SHORT[b]}"]["supported"] for a, b in zip(ORDER, ORDER[1:]))
    return out


def summarize(rows: list[dict]) -> dict:
    """Per cell: :func:`cell_summary`; plus the cells of each sweep and map, and the default bench's cell."""
    cells: dict = {}
    for r in rows:
        cells.setdefault(str(r["cell"]), []).append(r)
    out = {"cells": {cid: cell_summary(rs) for cid, rs in cells.items()}}
    out["sweeps"] = {k: [cell_id({**BASELINE, k: v}) for v in vals if cell_id({**BASELINE, k: v}) in cells] for k, vals in SWEEPS.items()}
    out["maps"] = {}
    for name, (r, rv, c, cv) in MAPS.items():
        ids = [[cell_id({**BASELINE, r: a, c: b}) for b in cv] for a in rv]
        if all(i in cells for row in ids for i in row):
            out["maps"][name] = {"rows": [r, list(rv)], "columns": [c, list(cv)], "cells": ids}
    out["default_cell"] = "baseline"
    out["cells_with_full_order"] = sorted(cid for cid, s in out["cells"].items() if s.get("full_order_supported"))
    out["cells_with_ft_beating_st"] = sorted(cid for cid, s in out["cells"].items() if s.get("ft_beats_st"))
    return out


# ------------------------------------------------------------------------------------------------ report


def _pair_text(s: dict) -> str:
    if "pairs" not in s:
        return "n/a"
    held = [k for k, v in s["pairs"].items() if v["supported"]]
    rev = [k.replace("<", ">") for k, v in s["pairs"].items() if v["reversed"]]
    return (", ".join(held) or "none") + ("; reversed: " + ", ".join(rev) if rev else "")


def _cell_row(cid: str, s: dict) -> list:
    return [cid] + [None if s.get(f"{SHORT[c]}_mean_mm") is None else round(s[f"{SHORT[c]}_mean_mm"], 2) for c in ORDER] + [
        f"{round(s.get('order_fraction', 0.0) * s['subjects'])}/{s['subjects']}" if "order_fraction" in s else "n/a",
        _pair_text(s),
        None if s.get("max_flexion_mm") is None else round(s["max_flexion_mm"], 1),
        None if s.get("max_tip_force_n") is None else round(s["max_tip_force_n"], 2),
    ]


COLUMNS = ["cell", "FT mm", "ST mm", "FC mm", "SC mm", "subjects in paper's order", "orderings with support (Holm p < 0.05)", "max flexion mm", "max tip force N"]


def report(rows: list[dict], summary: dict) -> ReportContent:
    """Tables of the sweeps and maps, the maps as figures, the stick-slip trace; from stored records only."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    content = ReportContent()
    cells = summary.get("cells", {})
    for k, ids in summary.get("sweeps", {}).items():
        if len(ids) > 1:
            content.tables.append(ReportTable(f"One at a time: {LABEL[k]}", COLUMNS, [_cell_row(i, cells[i]) for i in ids]))
    for name, m in summary.get("maps", {}).items():
        ids = [i for row in m["cells"] for i in row]
        content.tables.append(ReportTable(f"Map {name}: {LABEL[m['rows'][0]]} x {LABEL[m['columns'][0]]}", COLUMNS, [_cell_row(i, cells[i]) for i in ids]))
    if "baseline" in cells:
        b = cells["baseline"]
        content.notes.append(
            f"Default bench (the paper's horizontal rod): max depth FT {b['FT_mean_mm']:.2f}, ST {b['ST_mean_mm']:.2f}, FC {b['FC_mean_mm']:.2f}, "
            f"SC {b['SC_mean_mm']:.2f} mm; subjects in the paper's order {_cell_row('baseline', b)[5]}; orderings with support: {_pair_text(b)}."
        )
    content.notes.append(
        "Cells where Flex-Track beats Straight-Track with support: " + (", ".join(summary.get("cells_with_ft_beating_st", [])) or "none")
        + ". Cells where the paper's full order holds with support (FT<ST, ST<FC, FC<SC): " + (", ".join(summary.get("cells_with_full_order", [])) or "none") + "."
    )
    content.notes.append(
        "Paired t-tests over subjects (common random numbers across cells and controllers), Holm-corrected over the six "
        "controller pairs of each cell, alpha 0.05; the paper: " + PAPER["order"] + " in " + PAPER["ordering_consistent_subjects"] + " subjects."
    )

    for name, m in summary.get("maps", {}).items():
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
                axes[1].text(b, a, f"{frac[a, b]:.2f}" + ("*" if s.get("full_order_supported") else ""), ha="center", va="center", fontsize=8, color="w")
        for ax, title in ((axes[0], "Flex-Track minus Straight-Track (* FT<ST, x FT>ST with support)"), (axes[1], "paper's full order (* with support)")):
            ax.set_xticks(range(len(cv)), [_fmt_value(v) for v in cv])
            ax.set_yticks(range(len(rv)), [_fmt_value(v) for v in rv])
            ax.set_xlabel(LABEL[cname])
            ax.set_ylabel(LABEL[rname])
            ax.set_title(title, fontsize=9)
        fig.tight_layout()
        content.figures.append(ReportFigure(f"map_{name}", f"Map {name}: where Flex-Track beats Straight-Track (left) and where the paper's full order appears (right).", fig))

    sweeps = {k: ids for k, ids in summary.get("sweeps", {}).items() if len(ids) > 1}
    if sweeps:
        ncol = min(4, len(sweeps))
        nrow = int(math.ceil(len(sweeps) / ncol))
        fig, axes = plt.subplots(nrow, ncol, figsize=(3.3 * ncol, 3.2 * nrow), squeeze=False)
        colors = {"straight_calculate": "tab:red", "straight_track": "tab:orange", "flex_calculate": "tab:blue", "flex_track": "tab:green"}
        for ax in axes.flat[len(sweeps):]:
            ax.set_visible(False)
        for ax, (k, ids) in zip(axes.flat, sweeps.items()):
            xs = list(range(len(ids)))
            for c in CONTROLLERS:
                ax.plot(xs, [cells[i][f"{SHORT[c]}_mean_mm"] for i in ids], "o-", color=colors[c], label=SHORT[c])
            ax.set_xticks(xs, [_fmt_value(cell_overrides(i)[k]) for i in ids], fontsize=7)
            ax.set_xlabel(LABEL[k], fontsize=8)
            ax.set_ylabel("mean max depth (mm)", fontsize=8)
        axes[0][0].legend(fontsize=7)
        fig.tight_layout()
        content.figures.append(ReportFigure("sweeps", "One-at-a-time sweeps from the default bench: mean max depth beyond the wall per controller.", fig))

    traces = [r for r in rows if r.get("trace")]
    fric = [r for r in traces if r["cell"] != "baseline"]
    if fric:
        r0 = next((r for r in fric if r["controller"] == "straight_track"), fric[0])
        base = next((r for r in traces if r["cell"] == "baseline" and r["controller"] == r0["controller"]), None)
        tr = json.loads(r0["trace"])
        t = np.array(tr["t_s"])
        fig, axes = plt.subplots(3, 1, figsize=(8, 6.5), sharex=True)
        stick = np.array(tr["sticking"], dtype=bool)
        axes[0].plot(t, tr["wrist_deflection_um"], "k-", lw=0.8)
        axes[0].fill_between(t, 0, 1, where=stick, transform=axes[0].get_xaxis_transform(), color="tab:blue", alpha=0.15, label="rod stuck in the port")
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
        content.figures.append(ReportFigure("stick_slip_trace", f"Stick-slip in the port ({fx.LABELS[r0['controller']]}, subject {r0['subject']}, cell {r0['cell']}): the rod sticks while the servo's spring stays below mu N, then slips; the tip depth beside the frictionless run.", fig))
    return content


STUDY = Study(
    name="flexion-sensitivity",
    description="Beasley & Howe's controller ordering over the bench's unknowns: one-at-a-time sweeps and 3x3 maps, paired trials, Holm-corrected orderings",
    grid=grid,
    trial=trial,
    summarize=summarize,
    report=report,
    options=OPTIONS,
    paper=PAPER,
    trial_timeout_s=300.0,
    paired_axes=("cell", "controller"),
    check_options=check_options,
)
