"""The flexion sensitivity study: cells, paired random numbers, Holm-corrected orderings, trace, report from records."""

import json
import math

import numpy as np
import pytest

from trocar.runner import expand_grid, trial_rng
from trocar.studies import flexion_sensitivity as fs
from trocar.studies.flexion_sensitivity import trial as fs_trial


def test_cells_round_trip_and_the_baseline_is_the_flexion_studys_default():
    from trocar.studies import flexion as fx

    bench = fx.trial.bench_parameters(fx.OPTIONS)  # the three unknowns: the named bench's (issue 33: identified)
    for k, v in fs.BASELINE.items():  # the sweeps' centre is the default bench of `trocar reproduce flexion`
        default = bench[k] if k in bench else fx.OPTIONS[k]
        assert default == v, k
    for quick in (True, False):
        for cid in fs_trial._cells(quick):
            assert fs.cell_id(fs.cell_overrides(cid)) == cid
    assert fs.cell_id(dict(fs.BASELINE)) == "baseline"
    assert fs.cell_overrides("noise_axes=per_axis;rod_inclination_deg=15") == {
        **fs.BASELINE,
        "noise_axes": "per_axis",
        "rod_inclination_deg": 15.0,
    }
    with pytest.raises(ValueError, match="cell parameter"):
        fs.cell_overrides("bogus=1")
    g = fs.grid(True)
    assert len(g["cell"]) == 14 and len(g["subject"]) == 2 and g["trial_s"] == [6.0]
    full = fs.grid(False, **fs.OPTIONS)
    # 33: the inclination sweep has the default bench's (identified, issue 33) beside 0, 15 and 30 deg
    assert len(full["cell"]) == 33 and len(full["subject"]) == 6 and full["trial_s"] == [20.0]
    # every map cell and sweep value is in the full grid
    for r, rv, c, cv in fs.MAPS.values():
        assert all(fs.cell_id({**fs.BASELINE, r: a, c: b}) in full["cell"] for a in rv for b in cv)
    assert all(fs.cell_id({**fs.BASELINE, k: v}) in full["cell"] for k, vals in fs.SWEEPS.items() for v in vals)


def test_trials_are_paired_across_cells_and_controllers():
    trials = expand_grid(fs.grid(True), fs.OPTIONS, fs.STUDY.paired_axes)
    by_subject = {}
    for t in trials:
        by_subject.setdefault(t.params["subject"], set()).add(t.rng_coords)
    assert all(len(v) == 1 for v in by_subject.values()) and len(by_subject) == 2  # one generator per subject
    a, b = (trial_rng(0, next(iter(by_subject[s]))) for s in (0, 1))
    assert a.random() != b.random()


def test_holm_matches_statsmodels():
    from statsmodels.stats.multitest import multipletests

    rng = np.random.default_rng(3)
    for _ in range(20):
        p = rng.uniform(0.0, 0.2, 6)
        assert np.allclose(fs.holm(p), multipletests(p, method="holm")[1], rtol=0, atol=1e-12)
    out = fs.holm([0.01, math.nan, 0.02])
    assert math.isnan(out[1]) and out[0] == pytest.approx(0.02) and out[2] == pytest.approx(0.02)


def _rows(depths: dict) -> list[dict]:
    return [
        {
            "cell": "baseline",
            "subject": s,
            "controller": c,
            "max_depth_mm": d[s],
            "max_flexion_mm": 10.0,
            "max_tip_force_n": 0.2,
            "port_stick_pct": 0.0,
            "max_wrist_deflection_um": 0.0,
        }
        for c, d in depths.items()
        for s in range(len(d))
    ]


def test_cell_summary_paired_t_and_holm_against_scipy():
    from scipy import stats

    rng = np.random.default_rng(0)
    base = rng.uniform(1.0, 2.0, 6)
    depths = {
        "flex_track": base,
        "straight_track": base + 0.5 + rng.normal(0, 0.05, 6),
        "flex_calculate": base + 1.0 + rng.normal(0, 0.05, 6),
        "straight_calculate": base + 3.0 + rng.normal(0, 0.05, 6),
    }
    s = fs.cell_summary(_rows(depths))
    assert s["order_fraction"] == 1.0 and s["full_order_supported"] and s["ft_beats_st"]
    p = stats.ttest_rel(depths["flex_track"], depths["straight_track"]).pvalue
    assert s["pairs"]["FT<ST"]["p"] == pytest.approx(p, rel=1e-9)
    assert s["FT_mean_mm"] == pytest.approx(base.mean())
    # reversed: Flex-Track clearly worse than Straight-Track -> not supported, flagged reversed
    depths2 = {**depths, "flex_track": depths["straight_track"] + 0.4 + rng.normal(0, 0.05, 6)}
    s2 = fs.cell_summary(_rows(depths2))
    assert not s2["ft_beats_st"] and s2["pairs"]["FT<ST"]["reversed"] and not s2["full_order_supported"]
    assert s2["order_fraction"] == 0.0
    # noise only (no real difference): nothing supported
    depths3 = {c: base + rng.normal(0, 0.3, 6) for c in depths}
    s3 = fs.cell_summary(_rows(depths3))
    assert sum(v["supported"] for v in s3["pairs"].values()) <= 1


def test_trace_trial_and_report_from_stored_records():
    """Two cells (frictionless, friction 0.3) x 1 subject x 4 controllers of 2 s; the report draws from the rows only."""
    fric = fs.cell_id({**fs.BASELINE, "port_friction": fs.TRACE_FRICTION})
    rows = []
    for cid in ("baseline", fric):
        for s in (0,):
            for c in fs.CONTROLLERS:
                params = {**fs.OPTIONS, "cell": cid, "subject": s, "controller": c, "trial_s": 2.0}
                rec = fs.STUDY.trial(params, trial_rng(0, (0, s, 0, 0)))
                assert all(isinstance(v, (bool, int, float, str, type(None))) for v in rec.values())
                rows.append({**params, **rec})
    traced = [r for r in rows if r["trace"]]
    assert len(traced) == 8
    tr = json.loads(next(r for r in traced if r["cell"] == fric)["trace"])
    assert len(tr["t_s"]) == len(tr["wrist_deflection_um"]) == len(tr["tip_depth_mm"]) > 100
    assert any(tr["sticking"]) and not all(tr["sticking"])
    assert max(abs(x) for x in tr["wrist_deflection_um"]) <= 1e6 * 0.3 * max(tr["normal_force_n"]) / 3500.0 + 1e-3
    # the frictionless cell has no friction state; the pairing makes the first samples of both cells identical
    assert all(r["port_stick_pct"] == 0.0 for r in rows if r["cell"] == "baseline")
    summary = fs.summarize(rows)
    assert set(summary["cells"]) == {"baseline", fric} and summary["maps"] == {}
    assert summary["sweeps"]["port_friction"] == ["baseline", fric]
    content = fs.STUDY.report(rows, summary)
    names = [f.name for f in content.figures]
    assert "stick_slip_trace" in names and "sweeps" in names
    assert any("port friction" in t.title for t in content.tables)


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="subjects >= 2"):
        fs.check_options({**fs.OPTIONS, "subjects": 1})
    with pytest.raises(ValueError, match="sensor_model in"):
        fs.check_options({**fs.OPTIONS, "sensor_model": "perfect"})
    with pytest.raises(ValueError, match="trial_duration_s > 0"):
        fs.check_options({**fs.OPTIONS, "trial_duration_s": 0})
