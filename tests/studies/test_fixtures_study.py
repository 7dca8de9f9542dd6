"""The fixtures study (Hager et al. V-B): contract, quick grid, summary shape, report."""

import itertools
import json

import numpy as np
import pytest

from trocar.runner import ReportContent, Study
from trocar.studies import fixtures as S


@pytest.fixture(scope="module")
def quick_rows():
    g = S.grid(True, **S.OPTIONS)
    keys = list(g)
    rows = []
    for combo in itertools.product(*[g[k] for k in keys]):
        params = {**dict(zip(keys, combo)), **S.OPTIONS}
        idx = [g[k].index(v) for k, v in zip(keys, combo)]
        rows.append({**params, **S.STUDY.trial(params, np.random.default_rng([11, *idx]))})
    return rows


def test_study_contract():
    assert isinstance(S.STUDY, Study)
    assert S.STUDY.name == "fixtures"
    g = S.grid(True)
    assert g["task"] == ["surface_following", "alignment", "targeting"]
    assert g["surface"] == ["plane", "concave"]
    assert g["fixture"] == [True, False]
    assert len(g["repeat"]) == 2
    assert len(S.grid(False, repeats=7)["repeat"]) == 7
    assert S.STUDY.paper["offset_mm"] == 3.0


def test_trial_record_is_flat_and_reproducible():
    params = {"task": "targeting", "surface": "concave", "fixture": True, "repeat": 0, **S.OPTIONS}
    a = S.STUDY.trial(params, np.random.default_rng(3))
    b = S.STUDY.trial(params, np.random.default_rng(3))
    assert a == b
    assert all(isinstance(v, (int, float, bool, str, type(None))) for v in a.values())
    assert a["unit"] == "mm" and a["final_error"] < a["max_error"]
    assert len(a["trace_error"].split(",")) == 81  # 8 s at 10 Hz


def test_summary_shape_and_fixture_reduces_error(quick_rows):
    summary = S.summarize(quick_rows)
    json.dumps(summary)  # JSON-serialisable
    assert set(summary) == {"surface_following", "alignment", "targeting"}
    for task, by_surface in summary.items():
        assert set(by_surface) == {"plane", "concave"}
        unit = "deg" if task == "alignment" else "mm"
        for by_cond in by_surface.values():
            assert set(by_cond) == {"fixture", "free"}
            for R in by_cond.values():
                assert {f"mean_error_{unit}", f"final_error_{unit}", "settling_time_s"} <= set(R)
                assert R["n"] == 2
        # pooled over both surfaces (2 repeats each), the hard fixture reduces the mean task error
        fixture = sum(by_surface[s]["fixture"][f"mean_error_{unit}"] for s in by_surface)
        free = sum(by_surface[s]["free"][f"mean_error_{unit}"] for s in by_surface)
        assert fixture < free, task
    sf = summary["surface_following"]["plane"]["fixture"]
    assert 1.5 < sf["mean_distance_mm"] < 4.5


def test_report_has_tables_beside_the_paper_and_fig19(quick_rows):
    summary = S.summarize(quick_rows)
    summary["trials"] = {"total": 24, "failed": 0}  # the runner adds this key before report()
    rep = S.STUDY.report(quick_rows, summary)
    assert isinstance(rep, ReportContent)
    assert len(rep.tables[0].rows) == 12
    assert any("3 +- 2" in str(cell) for row in rep.tables[1].rows for cell in row)
    fig = rep.figures[0].figure
    assert len(fig.axes) == 6
    assert rep.figures[0].name == "fig19_error_vs_time"
