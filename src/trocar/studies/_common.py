"""Helpers shared by the studies' summaries and reports: number formatting, simple statistics,
and matplotlib with the file-only Agg backend."""

from __future__ import annotations

import math

import numpy as np


def pyplot():
    """``matplotlib.pyplot`` with the non-interactive Agg backend (reports write figures to files,
    never to a screen; the backend is selected before ``pyplot`` is first used)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def fmt(x, nd: int = 2, missing: str = "-") -> str:
    """``x`` with ``nd`` decimals; ``missing`` for ``None`` or a non-finite float."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return missing
    return f"{x:.{nd}f}"


def finite_values(rows, key: str) -> np.ndarray:
    """The finite values of ``key`` over the records (as floats)."""
    v = np.array([float(r[key]) for r in rows], dtype=float)
    return v[np.isfinite(v)]


def mean_or_none(rows, key: str) -> float | None:
    """Mean of the finite values of ``key`` over the records; ``None`` when there is none."""
    v = finite_values(rows, key)
    return float(v.mean()) if v.size else None


def sd_or_zero(rows, key: str) -> float:
    """Sample standard deviation (ddof 1) of ``key`` over the records; 0 for fewer than two."""
    v = np.array([float(r[key]) for r in rows], dtype=float)
    return float(v.std(ddof=1)) if v.size > 1 else 0.0
