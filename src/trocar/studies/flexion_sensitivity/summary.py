"""The summary of the flexion-sensitivity study: aggregates of the stored trial records (Where does Beasley & Howe's
ordering appear? The flexion study over the bench's unknowns (sections II-F, III))."""

from __future__ import annotations

import math

import numpy as np

from trocar.studies.flexion_sensitivity.trial import (
    ALPHA,
    BASELINE,
    CONTROLLERS,
    MAPS,
    ORDER,
    PAIRS,
    SHORT,
    SWEEPS,
    cell_id,
)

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
    out["order_fraction"] = float(
        np.mean([all(D[a][i] < D[b][i] for a, b in zip(ORDER, ORDER[1:])) for i in range(len(subs))])
    )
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
    out["sweeps"] = {
        k: [cell_id({**BASELINE, k: v}) for v in vals if cell_id({**BASELINE, k: v}) in cells]
        for k, vals in SWEEPS.items()
    }
    out["maps"] = {}
    for name, (r, rv, c, cv) in MAPS.items():
        ids = [[cell_id({**BASELINE, r: a, c: b}) for b in cv] for a in rv]
        if all(i in cells for row in ids for i in row):
            out["maps"][name] = {"rows": [r, list(rv)], "columns": [c, list(cv)], "cells": ids}
    out["default_cell"] = "baseline"
    out["cells_with_full_order"] = sorted(cid for cid, s in out["cells"].items() if s.get("full_order_supported"))
    out["cells_with_ft_beating_st"] = sorted(cid for cid, s in out["cells"].items() if s.get("ft_beats_st"))
    return out
