"""The flexion-identification study: the fit's maths on a synthetic grid, paired cells, the quick run's summary."""

import json
import math
import tomllib
from pathlib import Path

import pytest

from trocar.runner import expand_grid
from trocar.studies import flexion as fx
from trocar.studies import flexion_identification as fi
from trocar.studies.flexion import trial as fx_trial

REF = "trocar.studies.flexion_identification:STUDY"


def _synthetic_rows(truth=(-20.0, 3.0, 2.38), sd=(0.5, 5.0)):
    """Three subjects per cell of the full grid; depth and time are smooth functions with their exact paper
    values at ``truth`` and a known spread (``mean +- sd``: the subjects at -sd, 0, +sd)."""
    rows = []
    for psi in fi.GRID["rod_inclination_deg"]:
        for c in fi.GRID["lateral_stiffness_factor"]:
            for r in fi.GRID["tear_distance_mm"]:
                depth = 6.0 - 0.3 * (psi - truth[0]) + 0.8 * math.log(c / truth[1]) + 0.2 * (r - truth[2])
                tir = 78.0 - 1.5 * abs(psi - truth[0]) - 4.0 * abs(math.log(c / truth[1])) - 3.0 * abs(r - truth[2])
                for k in (-1, 0, 1):
                    rows.append(
                        {
                            "rod_inclination_deg": psi,
                            "lateral_stiffness_factor": c,
                            "tear_distance_mm": r,
                            "subject": k + 1,
                            "max_depth_mm": depth + k * sd[0],
                            "time_in_region_pct": tir + k * sd[1],
                            "area_trapezoid_mm2": 100.0,
                            "area_projection_mm2": 50.0,
                            "rod_not_converged": 0,
                        }
                    )
    return rows


def test_the_fit_finds_a_known_optimum_with_its_profiles_and_regions():
    rows = _synthetic_rows()
    s = fi.summarize(rows)
    assert s["best"] == {"rod_inclination_deg": -20.0, "lateral_stiffness_factor": 3.0, "tear_distance_mm": 2.38}
    assert s["chi2_min"] == pytest.approx(0.0, abs=1e-12)
    assert s["residual_z_paper_sd"] == {
        "max_depth_mm": pytest.approx(0.0, abs=1e-12),
        "time_in_region_pct": pytest.approx(0.0, abs=1e-12),
    }
    # chi2 by hand at a neighbour: the SE of a difference of two means, paper 10 subjects, ours 3 (SD 0.5, 5)
    stats = fi.cell_statistics(rows)
    key = (-25.0, 3.0, 2.38)
    d_depth, d_tir = 0.3 * 5.0, -1.5 * 5.0
    want = d_depth**2 / (0.5**2 / 10 + 0.5**2 / 3) + d_tir**2 / (10.0**2 / 10 + 5.0**2 / 3)
    assert fi.chi_square(stats[key], fi.PAPER["straight_calculate"], 10) == pytest.approx(want, rel=1e-12)
    prof = s["profiles"]["rod_inclination_deg"]
    assert prof["values"] == list(fi.GRID["rod_inclination_deg"])
    assert prof["chi2"][prof["values"].index(-25.0)] == pytest.approx(
        min(
            fi.chi_square(stats[(-25.0, c, r)], fi.PAPER["straight_calculate"], 10)
            for c in fi.GRID["lateral_stiffness_factor"]
            for r in fi.GRID["tear_distance_mm"]
        )
    )
    assert prof["within_1_sigma"] == [-20.0] and prof["within_2_sigma"] == [-20.0]
    assert s["cells"][0]["chi2"] == s["chi2_min"] and s["cells"][0]["accepted"]
    assert {"rod_inclination_deg": -20.0, "lateral_stiffness_factor": 3.0, "tear_distance_mm": 2.38} in s[
        "cells_accepted"
    ]
    json.dumps(s)  # the summary is JSON


def test_a_flat_direction_widens_the_profile_region():
    rows = [dict(r, max_depth_mm=6.0, time_in_region_pct=78.0) for r in _synthetic_rows()]
    s = fi.summarize(rows)  # every cell fits exactly: every value of every parameter is within 1 sigma
    for k in fi.PARAMETERS:
        assert s["profiles"][k]["within_1_sigma"] == list(fi.GRID[k])
    assert fi.within({1.0: 0.5, 2.0: 1.4, 3.0: 4.6}, 0.5, 1.0) == [1.0, 2.0]


def test_cells_share_random_numbers_and_the_grid_is_the_documented_one():
    trials = expand_grid(fi.grid(True), fi.OPTIONS, fi.STUDY.paired_axes)
    coords = {}
    for t in trials:
        coords.setdefault(t.params["subject"], set()).add(t.rng_coords)
    assert len(coords) == 2 and all(len(v) == 1 for v in coords.values())  # one generator per subject
    full = fi.grid(False, **fi.OPTIONS)
    assert (
        [len(full[k]) for k in fi.PARAMETERS] == [7, 3, 3] and full["trial_s"] == [60.0] and len(full["subject"]) == 3
    )
    with pytest.raises(ValueError, match="subjects"):
        fi.check_options({"subjects": 1})
    with pytest.raises(ValueError, match="trial_duration_s"):
        fi.check_options({"trial_duration_s": 0})


def test_the_study_is_registered_under_its_name():
    pyproject = tomllib.loads((Path(__file__).parents[2] / "pyproject.toml").read_text())
    assert pyproject["project"]["entry-points"]["trocar.studies"]["flexion-identification"] == REF


def test_the_flexion_default_is_the_identified_bench_and_explicit_options_win():
    assert fx.OPTIONS["bench"] == "identified"
    assert fx_trial.bench_parameters(fx.OPTIONS) == fx_trial.BENCHES["identified"]
    assert fx_trial.bench_parameters({"bench": "horizontal"})["rod_inclination_deg"] == 0.0
    assert (
        fx_trial.bench_parameters({"bench": "inclined_30", "lateral_stiffness_factor": 6})["lateral_stiffness_factor"]
        == 6.0
    )
    with pytest.raises(ValueError, match="bench"):
        fx.check_options({**fx.OPTIONS, "bench": "vertical"})
    cfg = fx_trial._config({**fx.OPTIONS, "bench": "horizontal"})
    assert cfg.rod_inclination_deg == 0.0 and cfg.tear_distance_m == 2.38e-3  # the pre-issue-33 default, exactly


def test_quick_run_writes_the_summary_fields(tmp_path):
    from trocar.runner import run_study

    run = run_study(REF, tmp_path / "d", quick=True, seed=0, executor="pool", workers=2)
    assert run.failed == 0 and run.total == 4
    s = json.loads((tmp_path / "d" / "summary.json").read_text())
    for key in (
        "best",
        "chi2_min",
        "best_cell",
        "residual_z_paper_sd",
        "held_out_z_paper_sd",
        "profiles",
        "cells_within_1_sigma",
        "cells_within_2_sigma",
        "cells_accepted",
        "cells",
        "subjects_per_cell",
    ):
        assert key in s, key
    assert set(s["best"]) == set(fi.PARAMETERS) and math.isfinite(s["chi2_min"])
    for k in fi.FIT_TARGETS + fi.HELD_OUT:
        assert isinstance(s["best_cell"][f"{k}_mean"], float)
    assert len(s["cells"]) == 2 and (tmp_path / "d" / "report.html").exists()
