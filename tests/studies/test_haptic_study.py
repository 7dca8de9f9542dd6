"""The haptic study: contract, quick grid, records, summary keys, report."""

import json

import numpy as np
import pytest

from trocar.runner import ReportContent, Study
from trocar.studies import haptic as S


@pytest.fixture(scope="module")
def quick_rows():
    g = S.grid(True, **S.OPTIONS)
    rows = []
    for i, case in enumerate(g["case"]):
        params = {"case": case, **S.OPTIONS}
        rows.append({**params, **S.STUDY.trial(params, np.random.default_rng([7, i]))})
    return rows


def test_contract_and_grid():
    assert isinstance(S.STUDY, Study) and S.STUDY.name == "haptic"
    quick = S.grid(True)["case"]
    assert quick[:3] == ["isotropy", "synthesis", "torque"]
    assert quick.count("tracking:0") == 1 and "wall:1" in quick
    full = S.grid(False, tracking_replicates=3)["case"]
    assert [c for c in full if c.startswith("tracking")] == ["tracking:0", "tracking:1", "tracking:2"]
    assert "wall:1024" in full
    assert S.STUDY.paper["required_torque_nm"]["pitch"] == 8.4
    with pytest.raises(ValueError, match="Expected case"):
        S.STUDY.trial({"case": "nope"}, np.random.default_rng(0))


def test_records_are_flat_and_reproducible(quick_rows):
    for row in quick_rows:
        assert all(isinstance(v, (int, float, bool, str, type(None))) for v in row.values()), row["case"]
    p = {"case": "tracking:1", **S.OPTIONS, "laps": 1}
    a, b = S.STUDY.trial(p, np.random.default_rng(3)), S.STUDY.trial(p, np.random.default_rng(3))
    assert a == b and a["trajectory_json"] is None


def test_summary_keys_and_values(quick_rows):
    s = S.summarize(quick_rows)
    json.dumps(s)
    for key in (
        "max_condition_number",
        "singular_points_in_workspace",
        "optimal_link_lengths_mm",
        "required_torque_nm",
        "tracking_rms_mm",
        "tracking_max_mm",
    ):
        assert s[key] is not None, key
    assert s["max_condition_number"] == pytest.approx(2 + np.sqrt(3))
    assert s["singular_points_in_workspace"] == 0
    assert set(s["optimal_link_lengths_mm"]) == {"l1", "l2", "l3", "l4", "l5"}
    assert s["optimal_link_lengths_mm"]["l5"] == pytest.approx(200 + 2 * s["optimal_link_lengths_mm"]["l2"])
    assert set(s["required_torque_nm"]) == {"pitch", "yaw", "roll", "insertion", "grasp"}
    assert s["required_torque_nm"]["roll"] == pytest.approx(1.05)
    assert 0 < s["tracking_rms_mm"] < s["tracking_max_mm"] < 5.0
    assert s["wall_1n_per_mm_stable_and_passive"] is True
    assert s["largest_stable_stiffness_n_per_mm"] >= 1.0


def test_report_has_tables_and_figures(quick_rows):
    import matplotlib.pyplot as plt

    s = S.summarize(quick_rows)
    rep = S.STUDY.report(quick_rows, s)
    try:
        assert isinstance(rep, ReportContent)
        titles = " | ".join(t.title for t in rep.tables)
        for word in ("Isotropy", "synthesis", "torques", "tracking", "virtual wall"):
            assert word in titles
        iso = rep.tables[0]
        assert iso.rows[0][1] == "3.732" and iso.rows[0][2] == "about 2"
        assert {f.name for f in rep.figures} == {
            "fig7_condition_number",
            "fig8_torques",
            "fig10_joint_tracking",
            "fig11_tip_tracking",
        }
    finally:
        for f in rep.figures:  # the runner closes each figure once it has saved it; nothing saves these
            plt.close(f.figure)


def test_summary_tolerates_missing_cases():
    s = S.summarize([])
    assert s["max_condition_number"] is None and s["tracking_rms_mm"] is None


def test_torque_record_and_report_carry_the_1kg_load_case(quick_rows):
    import matplotlib.pyplot as plt

    tq = next(r for r in quick_rows if r["case"] == "torque")
    # m g l sin 60 deg at full insertion l = l5 - l2 = 250 mm: the example's 2.12 N m
    assert tq["payload_nm_pitch"] == pytest.approx(1.0 * 9.81 * 0.250 * np.sin(np.radians(60.0)), rel=1e-9)
    assert tq["payload_insertion_mm"] == pytest.approx(250.0)
    assert tq["gravity_allowance_nm"] == pytest.approx(0.25) and tq["payload_within_sizing"] is True
    assert tq["payload_nm_pitch"] < tq["required_nm_pitch"] < tq["payload_plus_table1_nm_pitch"]
    rep = S.STUDY.report(quick_rows, S.summarize(quick_rows))
    try:
        load = next(t for t in rep.tables if t.title.startswith("The 1 kg load case"))
        rows = {row[0]: row[1:] for row in load.rows}
        assert rows["drive margin with the 1 kg load and Table 1's moments together"][0].startswith("not a load case")
        assert rows["drive margin with the 1 kg load alone"][0] == "+318%"  # 8.88 / 2.124 - 1
        assert "do not act together" in load.note and "actuators' weights" in load.note
    finally:
        for f in rep.figures:
            plt.close(f.figure)
