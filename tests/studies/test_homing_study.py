"""The homing study: grid, trial, summary schema, report; improved better than baseline."""

import itertools

import numpy as np
import pytest

from trocar.studies import homing as H


@pytest.fixture(scope="module")
def quick_rows():
    g = H.grid(quick=True)
    assert (
        g["sheath"] == ["straight", "half-sine", "sine"]
        and g["contact_deg"] == [52.7, 53.3, 53.9]
        and g["trial"] == [0, 1]
    )
    rows = []
    for k, (sh, ca, tr) in enumerate(itertools.product(g["sheath"], g["contact_deg"], [0])):
        p = {"sheath": sh, "contact_deg": ca, "trial": tr, **H.STUDY.options}
        rows.append({**p, **H.STUDY.trial(p, np.random.default_rng([1, k]))})
    return rows


def test_full_grid_is_3x3x6():
    g = H.grid(quick=False)
    assert len(g["sheath"]) * len(g["contact_deg"]) * len(g["trial"]) == 54


def test_trial_is_reproducible():
    p = {"sheath": "sine", "contact_deg": 52.7, "trial": 1, **H.STUDY.options}
    a = H.STUDY.trial(p, np.random.default_rng(5))
    b = H.STUDY.trial(p, np.random.default_rng(5))
    assert a["improved_error_deg"] == b["improved_error_deg"] and a["baseline_error_deg"] == b["baseline_error_deg"]


def test_summary_schema_and_goals(quick_rows):
    s = H.summarize(quick_rows)
    assert set(s) == {"baseline", "improved"}
    for m in s.values():
        assert {"mean_abs_error_deg", "std_error_deg", "failures", "per_configuration"} <= set(m)
        assert "sine/52.7" in m["per_configuration"] and len(m["per_configuration"]) == 9
    assert s["improved"]["failures"] == 0
    assert all(v["mean_abs_error_deg"] < 0.3 for v in s["improved"]["per_configuration"].values())
    assert s["improved"]["mean_abs_error_deg"] < s["baseline"]["mean_abs_error_deg"]
    assert s["improved"]["max_duration_s"] < 20.0


def test_report_has_table_beside_the_paper_and_figures(quick_rows):
    s = H.summarize(quick_rows)
    rep = H.STUDY.report(quick_rows, s)
    t = rep.tables[0]
    assert "report mean err" in t.columns and len(t.rows) == 9
    assert t.rows[0][2] == "3.00" and t.rows[3][2] == "4.13"
    assert {f.name for f in rep.figures} == {"current_traces", "error_vs_configuration", "log_analysis"}
    assert H.STUDY.name == "homing" and H.STUDY.paper["average_error_deg"]["sine/53.9"] == 1.14
