"""The summary of the homing study: aggregates of the stored trial records (Reproduction of Yi's home-position study
(report section 5, Table 1, Fig. 5.1-5.12))."""

from __future__ import annotations

import numpy as np

from trocar.sim.homing.bench import (
    CONTACT_ANGLES_DEG,
)
from trocar.studies.homing.trial import METHOD_NAMES, SHEATHS, configuration_key


def _stats(errs: list[float]) -> dict:
    a = np.asarray(errs, dtype=float)
    if a.size == 0:
        return {"mean_abs_error_deg": None, "std_error_deg": None}
    return {"mean_abs_error_deg": float(np.mean(np.abs(a))), "std_error_deg": float(np.std(a))}


def summarize(rows: list[dict]) -> dict:
    """``{"baseline": M, "improved": M}``; M has the overall and per-configuration statistics."""
    out = {}
    for m in METHOD_NAMES:
        errs = [r[f"{m}_error_deg"] for r in rows if not r.get(f"{m}_failed") and r.get(f"{m}_error_deg") is not None]
        fails = sum(1 for r in rows if r.get(f"{m}_failed"))
        per = {}
        for sh in SHEATHS:
            for ca in CONTACT_ANGLES_DEG:
                e = [
                    r[f"{m}_error_deg"]
                    for r in rows
                    if r["sheath"] == sh
                    and abs(float(r["contact_deg"]) - ca) < 1e-6
                    and not r.get(f"{m}_failed")
                    and r.get(f"{m}_error_deg") is not None
                ]
                if e:
                    per[configuration_key(sh, ca)] = _stats(e)
        durs = [r[f"{m}_duration_s"] for r in rows if r.get(f"{m}_duration_s") is not None]
        out[m] = {
            **_stats(errs),
            "failures": int(fails),
            "per_configuration": per,
            "max_duration_s": float(max(durs)) if durs else None,
        }
    return out
