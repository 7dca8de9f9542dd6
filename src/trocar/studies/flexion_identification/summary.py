"""The fit of the flexion-identification study: a chi-square over the grid, profiled over each parameter.

Per cell, the statistic of the two fitted numbers (``FIT_TARGETS``) is

``chi2 = sum_k (m_k - M_k)^2 / (S_k^2 / N + s_k^2 / n)``,

the squared difference of the cell's mean over its ``n`` subjects (``m_k``, SD ``s_k``) and the paper's mean over
its ``N = 10`` subjects (``M_k``, SD ``S_k``), in units of the standard error of that difference (two
independent sample means). The best cell minimises it; the **profile** of a parameter is, at each of its grid
values, the smallest chi2 over the other two; its 1 sigma (2 sigma) set is the values whose profile is within
1 (4) of the minimum (the Delta chi2 of one parameter). With two numbers and three parameters the fit has no
degrees of freedom left: ``chi2_min`` is the residual, not a goodness-of-fit test, and the regions say which
cells the two numbers cannot tell apart, not a confidence region with coverage.

Also per cell (reported, never fitted): the z of each number in the paper's SD (``(m - M) / S``; the flexion
study's acceptance is |z| <= 3 for depth and <= 1.5 for time in region) and the held-out areas.
"""

from __future__ import annotations

import math

import numpy as np

from trocar.studies.flexion_identification.trial import FIT_TARGETS, HELD_OUT, PAPER, PARAMETERS

ACCEPT_Z = {"max_depth_mm": 3.0, "time_in_region_pct": 1.5}
"""The flexion study's acceptance of its default (issue 33): within 3 (depth) and 1.5 (time) of the paper's SDs."""


def cell_key(row: dict) -> tuple[float, ...]:
    """The cell of a record: its three parameters, in :data:`PARAMETERS` order."""
    return tuple(float(row[k]) for k in PARAMETERS)


def cell_statistics(rows: list[dict], metrics=FIT_TARGETS + HELD_OUT) -> dict:
    """Per cell: ``n`` and each metric's mean and SD over the subjects (SD NaN for one subject)."""
    by: dict = {}
    for r in rows:
        by.setdefault(cell_key(r), []).append(r)
    out = {}
    for key, rs in by.items():
        s = {"n": len(rs)}
        for m in metrics:
            v = np.array([float(r[m]) for r in rs])
            s[f"{m}_mean"] = float(v.mean())
            s[f"{m}_sd"] = float(v.std(ddof=1)) if v.size > 1 else math.nan
        out[key] = s
    return out


def chi_square(stats: dict, paper: dict, n_paper: int, targets=FIT_TARGETS) -> float:
    """The chi2 of one cell's means against the paper's (module docstring); ``stats`` from :func:`cell_statistics`,
    ``paper[k] = (mean, SD)``."""
    total = 0.0
    for k in targets:
        m_paper, s_paper = paper[k]
        sd = stats[f"{k}_sd"]
        var = s_paper**2 / n_paper + (sd**2 / stats["n"] if math.isfinite(sd) else 0.0)
        total += (stats[f"{k}_mean"] - m_paper) ** 2 / var
    return float(total)


def profile(chi2: dict, parameter_index: int) -> dict:
    """``value -> min chi2`` over the cells with that value of parameter ``parameter_index``."""
    out: dict = {}
    for key, c in chi2.items():
        v = key[parameter_index]
        out[v] = min(out.get(v, math.inf), c)
    return dict(sorted(out.items()))


def within(prof: dict, chi2_min: float, delta: float) -> list[float]:
    """The grid values of a profile within ``delta`` of ``chi2_min``."""
    return [v for v, c in prof.items() if c <= chi2_min + delta]


def fit_grid(stats: dict, paper: dict, n_paper: int, targets=FIT_TARGETS, names=PARAMETERS) -> dict:
    """The chi2 of every cell, the best cell, each parameter's profile and its 1/2-sigma sets (module docstring)."""
    chi2 = {key: chi_square(s, paper, n_paper, targets) for key, s in stats.items()}
    best = min(chi2, key=lambda k: (chi2[k], k))
    cmin = chi2[best]
    profiles = {}
    for i, name in enumerate(names):
        p = profile(chi2, i)
        profiles[name] = {
            "values": list(p),
            "chi2": [p[v] for v in p],
            "within_1_sigma": within(p, cmin, 1.0),
            "within_2_sigma": within(p, cmin, 4.0),
        }
    return {"chi2": chi2, "best": best, "chi2_min": cmin, "profiles": profiles}


def _z(stats: dict, k: str) -> float:
    m, s = PAPER["straight_calculate"][k]
    return (stats[f"{k}_mean"] - m) / s


def summarize(rows: list[dict]) -> dict:
    """The best cell, its residual, the profiles and regions, the held-out areas there, and every cell's line."""
    stats = cell_statistics(rows)
    if not stats:
        return {}
    fit = fit_grid(stats, PAPER["straight_calculate"], PAPER["subjects"])
    best = fit["best"]
    b = stats[best]

    def cell_line(key):
        s = stats[key]
        line = {**dict(zip(PARAMETERS, key)), "n": s["n"], "chi2": fit["chi2"][key]}
        for k in FIT_TARGETS + HELD_OUT:
            line[f"{k}_mean"], line[f"{k}_sd"] = s[f"{k}_mean"], s[f"{k}_sd"] if math.isfinite(s[f"{k}_sd"]) else None
            line[f"{k}_z_paper_sd"] = _z(s, k)
        line["accepted"] = all(abs(_z(s, k)) <= ACCEPT_Z[k] for k in FIT_TARGETS)
        return line

    lines = [cell_line(k) for k in sorted(stats, key=lambda k: (fit["chi2"][k], k))]
    d1 = {k for k, c in fit["chi2"].items() if c <= fit["chi2_min"] + 1.0}
    d2 = {k for k, c in fit["chi2"].items() if c <= fit["chi2_min"] + 4.0}
    return {
        "best": dict(zip(PARAMETERS, best)),
        "chi2_min": fit["chi2_min"],
        "best_cell": cell_line(best),
        "residual_z_paper_sd": {k: _z(b, k) for k in FIT_TARGETS},
        "held_out_z_paper_sd": {k: _z(b, k) for k in HELD_OUT},
        "profiles": fit["profiles"],
        "cells_within_1_sigma": [dict(zip(PARAMETERS, k)) for k in sorted(d1)],
        "cells_within_2_sigma": [dict(zip(PARAMETERS, k)) for k in sorted(d2)],
        "cells_accepted": [dict(zip(PARAMETERS, k)) for k in sorted(stats) if cell_line(k)["accepted"]],
        "cells": lines,
        "subjects_per_cell": int(min(s["n"] for s in stats.values())),
        "rod_not_converged": int(sum(int(r.get("rod_not_converged", 0)) for r in rows)),
    }
