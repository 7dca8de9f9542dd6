"""Tip error of FlexibleShaft.fit against the exact elastica of the paper's 600 mm x 2.38 mm rod (issue goals)."""

import numpy as np
import pytest

from trocar.geometry import matrix_from_euler_xyz
from trocar.instruments import FlexibleShaft, flexural_rigidity
from trocar.instruments.elastica import (
    elastica_measurements,
    flexion_model_error_table,
    format_error_table,
    linear_port_force_for_deflection,
    solve_elastica,
)

L = 0.6
EI = flexural_rigidity(193e9, 2.38e-3)


@pytest.fixture(scope="module")
def rows():
    return flexion_model_error_table(L, EI, port_fractions=(0.3, 0.55, 0.8), deflections_m=(0.002, 0.006, 0.02))


def test_error_goals_p_tip_and_p_port(rows):
    assert len(rows) == 9
    for r in rows:
        assert r["arclength_p_tip_m"] < 0.05e-3
        assert r["arclength_p_port_m"] < 0.3e-3
        if r["deflection_m"] > 0.005:
            assert r["straight_p_tip_m"] > 10 * r["arclength_p_tip_m"]
            assert r["straight_p_port_m"] > 10 * r["arclength_p_port_m"]
    assert max(r["deflection_m"] for r in rows) > 0.0195


def test_paper_cantilever_correction_is_exact_only_near_mid_shaft(rows):
    by = {(r["port_fraction"], round(r["deflection_m"], 3)): r for r in rows}
    mid, off = by[(0.55, 0.02)], by[(0.8, 0.02)]
    assert mid["cantilever_p_tip_m"] < 0.1e-3
    # off-centre the two-cantilever length is no better than ignoring the shortening
    assert off["cantilever_p_tip_m"] > 1e-3
    assert off["cantilever_p_tip_m"] > 0.5 * off["none_p_tip_m"]
    assert off["arclength_p_tip_m"] < 0.01 * off["cantilever_p_tip_m"]


def test_design_note_numbers_port_at_075L_10mm():
    """DESIGN.md: cantilever chord ~0.6 mm off at 0.75 L, 10 mm; arclength under 0.03 mm."""
    a = 0.75 * L
    sol = solve_elastica(L, EI, a, linear_port_force_for_deflection(L, EI, a, 0.01))
    m = elastica_measurements(sol, np.zeros(3), np.eye(3))
    err = {}
    for corr in ("arclength", "cantilever"):
        st = FlexibleShaft(L, EI, length_correction=corr).fit(
            m.p_wrist, m.wrist_direction, m.tip_direction, p_tip=m.p_tip
        )
        err[corr] = abs(st.chord_length - sol.chord_length)
    assert 0.3e-3 < err["cantilever"] < 1.0e-3
    assert err["arclength"] < 0.03e-3


@pytest.mark.parametrize("frac", [0.35, 0.7])
def test_error_goals_with_a_frictionless_port_in_a_random_pose(frac):
    """Port force normal to the rod (not to the chord): the model's loading assumption is off, goals still hold."""
    a = frac * L
    sol = solve_elastica(L, EI, a, linear_port_force_for_deflection(L, EI, a, 0.015), port_force_normal_to="shaft")
    R = matrix_from_euler_xyz([1.0, -0.7, 2.5])
    m = elastica_measurements(sol, np.array([0.2, 0.1, -0.3]), R)
    shaft = FlexibleShaft(L, EI)
    e_tip = np.linalg.norm(
        shaft.fit(m.p_wrist, m.wrist_direction, m.tip_direction, p_tip=m.p_tip).tip_position - m.p_tip
    )
    e_port = np.linalg.norm(
        shaft.fit(m.p_wrist, m.wrist_direction, m.tip_direction, p_port=m.p_port).tip_position - m.p_tip
    )
    assert e_tip < 0.05e-3 and e_port < 0.3e-3


def test_format_error_table(rows):
    text = format_error_table(rows)
    assert text.count("\n| 0.") == 9
    assert "default (arclength), p_tip: worst tip error" in text
