"""The vision-tool study (Hager et al. IV-C, V): contract, quick run through the runner, goals."""

import json

import numpy as np
import pytest

from trocar.runner import Study, run_study
from trocar.studies import vision_tool as S


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("vision_tool")
    return run_study("vision-tool", out, quick=True, seed=0, executor="inprocess"), out


def test_study_contract():
    assert isinstance(S.STUDY, Study) and S.STUDY.name == "vision-tool"
    g = S.grid(True)
    assert g == {"sequence": ["retina", "tissue"], "length_s": [4.0], "repeat": [0]}
    full = S.grid(False, repeats=5)
    assert full["length_s"] == [10.0] and len(full["repeat"]) == 5
    assert S.STUDY.paper["offset_mm"] == 5.0


def test_quick_run_summary_and_goals(quick_run):
    run, out = quick_run
    assert run.failed == 0 and run.total == 2
    summary = json.loads((out / "summary.json").read_text())
    for src in ("vision", "kinematics", "fused"):
        assert set(summary[src]) == {"tip_error_px_median", "tip_error_mm_rms"}
    # goals of the issue
    assert summary["fused"]["tip_error_px_median"] < 1.0
    assert summary["fused"]["tip_error_mm_rms"] < 0.5
    assert 4.5 < summary["kinematics"]["tip_error_mm_rms"] < 5.5  # the 5 mm offset shows
    assert summary["kinematics"]["tip_error_px_median"] > 30
    assert abs(summary["offset_estimate_mm"] - 5.0) < 0.3
    assert summary["fused_max_error_in_dropouts_mm"] < 2.0
    assert 0.0 < summary["rejected_frame_pct"] < 30.0
    assert set(summary["by_sequence"]) == {"retina", "tissue"}
    assert (out / "report.html").exists() and len(list((out / "figures").glob("*.png"))) == 2


def test_records_flat_and_dropouts_rejected(quick_run):
    run, _ = quick_run
    rows = {r["sequence"]: r for r in run.rows}
    for r in rows.values():
        for k, v in r.items():
            assert isinstance(v, (int, float, bool, str, type(None), np.integer, np.floating)), k
        assert r["rejected_outside_dropout_pct"] < 10.0
    assert rows["tissue"]["rejected_in_dropout_pct"] >= 50.0  # specular dropouts and the occlusion coast
    assert rows["retina"]["rejected_in_dropout_pct"] >= 50.0
    assert 0.9 < rows["tissue"]["epsilon"] < 1.0
    assert rows["retina"]["tracker"] == "colour" and rows["tissue"]["tracker"] == "template"
    for r in rows.values():  # one schema for every trial; the reasons add up to the frames
        assert sum(r[f"reason_{x}"] for x in S.REASONS) + r["reason_other"] == r["frames"]
        assert r["reason_other"] == 0
    assert rows["tissue"]["reason_ratio"] > 0  # the ratio test caught the dropouts


def test_trial_reproducible_from_its_rng():
    params = {"sequence": "retina", "length_s": 1.0, "repeat": 0, **S.OPTIONS}
    a = S.STUDY.trial(params, np.random.default_rng(9))
    b = S.STUDY.trial(params, np.random.default_rng(9))
    assert a == b and a["frames"] == 30


def test_overlay_sequence_written(tmp_path):
    paths = S.write_overlay_sequence(tmp_path, "retina", seed=1, duration_s=0.5, every=5)
    assert [p.name for p in paths][-1] == "overlay_retina.gif"
    assert len(paths) == 4 and all(p.stat().st_size > 0 for p in paths)
