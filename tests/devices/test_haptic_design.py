"""Workspace, isotropy maps, synthesis (eq. (18)), torque sizing (eqs. (19)-(20)), force rendering."""

import numpy as np
import pytest

from trocar.devices.haptic import (
    DEFAULT_ACTUATORS,
    INITIAL_LINK_LENGTHS,
    PAPER_LINK_LENGTHS,
    TABLE1_WORKSPACE,
    CollisionModel,
    DesiredWorkspace,
    HapticInterface,
    actuator_margins,
    binding_constraint,
    condition_number_map,
    design_margins,
    joint_torques_from_wrench,
    max_condition_by_shape,
    render_wrench,
    required_torques,
    rotation_jacobian,
    sampled_design_margins,
    singular_points_inside,
    synthesis_cost,
    synthesize,
    torque_scan,
    torque_scan_loop,
)
from trocar.errors import ValidationError


def test_table1_workspace_object():
    ws = TABLE1_WORKSPACE
    assert (ws.pitch_range_deg, ws.yaw_range_deg, ws.roll_range_deg, ws.grasp_range_deg) == (120, 120, 280, 20)
    assert ws.insertion_stroke_m == 0.2
    assert ws.handle_moments_nm.tolist() == [5.0, 5.0, 1.0]
    Q1, Q2 = ws.grid(1.0)
    assert Q1.shape == (121, 121) and Q1.size == 14641
    with pytest.raises(ValidationError, match="< 180 deg"):
        DesiredWorkspace(pitch_range_deg=180)
    with pytest.raises(ValidationError, match="shape"):
        DesiredWorkspace(shape="sphere")


def test_condition_map_full_grid_matches_numpy_and_max_is_at_the_yaw_edge():
    cm = condition_number_map(TABLE1_WORKSPACE, 1.0)
    assert cm.kappa.shape == (121, 121)
    assert cm.max_kappa == pytest.approx(2 + np.sqrt(3), rel=1e-12)  # 3.732, not the paper's "about 2"
    assert abs(cm.argmax_deg[0]) < 1e-9 and abs(abs(cm.argmax_deg[1]) - 60) < 1e-9
    # spot-check against numpy on a sub-grid
    i = np.arange(0, 121, 7)
    Q1, Q2 = np.meshgrid(np.deg2rad(cm.q1_deg[i]), np.deg2rad(cm.q2_deg[i]), indexing="ij")
    J = rotation_jacobian(np.stack([Q1, Q2, np.zeros_like(Q1)], -1))
    assert np.max(np.abs(np.linalg.cond(J) - cm.kappa[np.ix_(i, i)])) < 1e-9
    assert cm.kappa.min() == pytest.approx(1.0)


def test_cone_workspace_masks_the_corners():
    cone = DesiredWorkspace(shape="cone")
    cm = condition_number_map(cone, 2.0)
    assert np.isnan(cm.kappa[0, 0]) and np.isfinite(cm.kappa[30, 0])  # corner outside, yaw-edge midpoint inside
    assert cm.max_kappa == pytest.approx(2 + np.sqrt(3), rel=1e-12)
    assert bool(cone.contains(0.0, np.deg2rad(60))) and not bool(cone.contains(np.deg2rad(60), np.deg2rad(60)))


def test_no_singular_point_inside_but_found_when_range_reaches_90():
    assert singular_points_inside(TABLE1_WORKSPACE) == 0
    wide = DesiredWorkspace(pitch_range_deg=179.0, yaw_range_deg=120)
    Q1, _ = wide.grid(0.5)
    assert np.rad2deg(Q1.max()) == pytest.approx(89.5)
    # |det J3| = c1 c2 / e^1.5 is 0.0087 at q1 = 89.5 deg, q2 = 0: near-singular poses are flagged
    assert singular_points_inside(wide, step_deg=0.5, tol=1e-2) > 0
    assert singular_points_inside(wide, step_deg=0.5, tol=1e-9) == 0


def test_condition_by_shape_table():
    rows = {(r["shape"], r["half_range_deg"]): r for r in max_condition_by_shape()}
    assert rows[("square", 45.0)]["max_kappa"] == pytest.approx(2.4142, abs=1e-4)
    assert rows[("square", 60.0)]["max_kappa"] == pytest.approx(3.7321, abs=1e-4)
    assert rows[("square", 60.0)]["kappa_at_corner"] == pytest.approx(3.2656, abs=1e-4)
    assert rows[("square", 60.0)]["kappa_pitch_edge"] == pytest.approx(2.0, abs=1e-12)
    # the yaw-edge midpoints lie on the cone's rim, so the cone has the same maximum
    assert rows[("cone", 60.0)]["max_kappa"] == pytest.approx(rows[("square", 60.0)]["max_kappa"], rel=1e-12)


def test_synthesis_finds_minimum_with_deciding_constraints():
    res = synthesize()
    assert res.feasible and np.isfinite(res.cost)
    L = res.lengths
    assert L.l1 == pytest.approx(L.l3, abs=1e-9) and L.l2 == pytest.approx(L.l4, abs=1e-9)
    assert res.deciding["l2"] == ["pitch.bar_clears_carriage"]
    assert res.deciding["l1"] == ["pitch.slot_within_legs"]
    assert res.deciding["l5"] == ["shaft.stroke"]
    # analytic optimum of the model: b = hypot(h, R) + w/2 + c; a = (b + w/2) tan 60 + r/cos 60 + w/2 + c
    m = CollisionModel()
    b = np.hypot(m.carriage_half_length_m, m.carriage_radius_m) + m.bar_width_m / 2 + m.clearance_m
    a = (b + m.bar_width_m / 2) * np.tan(np.pi / 3) + m.shaft_radius_m / 0.5 + m.bar_width_m / 2 + m.clearance_m
    assert L.l2 == pytest.approx(b, abs=1e-7)
    assert L.l1 == pytest.approx(a, abs=1e-7)
    assert L.l5 == pytest.approx(0.2 + 2 * b, abs=1e-7)
    # any design cheaper than the optimum is infeasible
    assert synthesis_cost(res.lengths.as_array() * 0.99) == np.inf


def test_cost_eq18_values_and_infeasible_reasons():
    # Table 2 optimised lengths are collision free in our model; cost = sum l / l*.
    expected = 2 * 135 / 141 + 2 * 50 / 63 + 1.0
    assert synthesis_cost(PAPER_LINK_LENGTHS) == pytest.approx(expected)
    # The initial lengths are not: l5 - l2 - l4 = 174 mm < 200 mm stroke.
    assert synthesis_cost(INITIAL_LINK_LENGTHS) == np.inf
    assert binding_constraint(INITIAL_LINK_LENGTHS)[0] == "shaft.stroke"
    assert binding_constraint(INITIAL_LINK_LENGTHS)[1] == pytest.approx(-0.026)
    name, margin = binding_constraint([0.05, 0.05, 0.135, 0.05, 0.3])
    assert name == "pitch.slot_within_legs" and margin < 0


def test_synthesis_reports_binding_constraint_when_bounds_make_it_infeasible():
    res = synthesize(bounds_m=(0.005, 0.08))
    assert not res.feasible and res.cost == np.inf
    assert res.binding in ("pitch.slot_within_legs", "yaw.slot_within_legs", "shaft.stroke")
    assert "binding constraint" in res.message


def test_closed_form_margins_agree_with_workspace_sampling():
    for L in (PAPER_LINK_LENGTHS, synthesize().lengths, INITIAL_LINK_LENGTHS):
        a, b = design_margins(L), sampled_design_margins(L, step_deg=1.0, n_roll=180)
        for k in a:
            assert a[k] == pytest.approx(b[k], abs=2e-5), k


def test_torque_scan_matches_per_pose_loop_and_numbers():
    ws = DesiredWorkspace(pitch_range_deg=60, yaw_range_deg=60)
    fast = torque_scan(ws, step_deg=3.0).tau_nm
    slow = torque_scan_loop(ws, step_deg=3.0)
    assert np.max(np.abs(fast - slow)) < 1e-12
    req = required_torques()
    assert req["roll"] == pytest.approx(1.05)
    assert req["insertion"] == pytest.approx(31.5 * 0.0065)
    assert req["grasp"] == pytest.approx(15.75 * 0.04 / 10)
    # yaw: 5.25 * max(c1/e) * (|s3| + |c3|) at q3 = 45 deg; max c1/e over the square is 2/sqrt(3)
    assert req["yaw"] == pytest.approx(5.25 * (2 / np.sqrt(3)) * np.sqrt(2), rel=1e-3)
    assert req["pitch"] > req["yaw"] > 5.25


def test_sign_combination_is_worst_case():
    q = np.array([0.7, -0.4, 0.6])
    J = rotation_jacobian(q)
    m = np.array([5.25, 5.25, 1.05])
    signs = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)])
    brute = np.max(np.abs(signs * m @ J), axis=0)
    assert brute == pytest.approx(np.abs(J).T @ m)


def test_actuator_margins():
    out = actuator_margins({"pitch": 9.0, "roll": 1.0}, DEFAULT_ACTUATORS)
    assert out["pitch"]["continuous_nm"] == pytest.approx(0.444 * 20)
    assert out["pitch"]["ok"] is False and out["pitch"]["margin"] == pytest.approx(8.88 / 9 - 1)
    assert out["roll"]["ok"] is True
    with pytest.raises(ValidationError, match="actuator for joint 'elbow'"):
        actuator_margins({"elbow": 1.0})


def test_render_wrench_jt_and_saturation():
    dev = HapticInterface()
    q = np.array([0.2, -0.3, 0.4, 30.0])
    F = np.array([1.0, -2.0, 3.0])
    r = render_wrench(dev, q, F)
    Jp = dev.position_jacobian(q)
    assert r.tau_desired_nm == pytest.approx(Jp.T @ F)
    assert not r.any_saturated and float(r.scale) == 1.0
    # Power balance: F . v == tau . dq
    dq = np.array([0.3, -0.1, 0.2, 0.5])
    assert float(F @ (Jp @ dq)) == pytest.approx(float(r.tau_desired_nm @ dq))
    big = render_wrench(dev, q, 200 * F)
    assert big.any_saturated
    assert np.max(np.abs(big.tau_joint_nm) / np.array([9.0, 9.0, 1.3, 0.34])) == pytest.approx(1.0)
    assert big.tau_joint_nm / np.linalg.norm(big.tau_joint_nm) == pytest.approx(
        big.tau_desired_nm / np.linalg.norm(big.tau_desired_nm)
    )
    clip = render_wrench(dev, q, 200 * F, mode="clip")
    assert np.all(np.abs(clip.tau_joint_nm) <= np.array([9.0, 9.0, 1.3, 0.34]) + 1e-12)
    # A pure moment m about the shaft: tau = J3^T (0, 0, m) = m (sin(alpha), 0, 1), none on insertion.
    R, _ = dev.forward(q)
    rm = render_wrench(dev, q, np.zeros(3), moment_base=R[:, 2] * 0.5)
    s_alpha = np.cos(0.2) * np.sin(-0.3) / np.sqrt(np.cos(0.2) ** 2 * np.sin(-0.3) ** 2 + np.cos(-0.3) ** 2)
    assert rm.tau_desired_nm == pytest.approx([0.5 * s_alpha, 0.0, 0.5, 0.0], abs=1e-12)
    with pytest.raises(ValidationError, match="force_base"):
        render_wrench(dev, q, np.zeros(2))


# ----------------------------------------------------------------------------- the 1 kg load case (Sec. 2.4)
def _tip_by_hand(l, q1, q2):
    """The tip written out from the gimbal's geometry (docs/haptic.md conventions), independent of the device:
    the pitch arm tilts the shaft in the y-z plane by q1, the yaw arm in the x-z plane by q2."""
    d = np.array([np.cos(q1) * np.sin(q2), -np.sin(q1) * np.cos(q2), np.cos(q1) * np.cos(q2)])
    return l * d / np.linalg.norm(d)


def test_payload_load_case_against_m_g_r_by_hand():
    from trocar.devices.haptic import payload_load_case

    m, g = 1.0, 9.81
    L = PAPER_LINK_LENGTHS
    l_full = L.l5 - L.l2  # full insertion: the shaft's 300 mm less the pitch yoke's 50 mm
    assert l_full == pytest.approx(0.250)
    load = payload_load_case(mass_kg=m, gravity_m_s2=g)
    assert load.insertion_m == pytest.approx(l_full)
    i0, i60 = int(np.flatnonzero(load.q1_deg == 0.0)[0]), int(np.argmin(np.abs(load.q1_deg - 60.0)))
    # yaw edge (0, 60 deg): the weight hangs r = l sin 60 from the vertical through the centre, in the x-z plane
    r = np.hypot(*_tip_by_hand(l_full, 0.0, np.radians(60.0))[:2])
    assert r == pytest.approx(l_full * np.sin(np.radians(60.0)), rel=1e-12)
    assert abs(load.tau_nm[i0, i60, 1]) == pytest.approx(m * g * r, rel=1e-9)  # 2.124 N m
    assert abs(load.tau_nm[i0, i60, 0]) < 1e-9  # no pitch torque: the arm lies in the yaw plane
    assert abs(load.tau_nm[i60, i0, 0]) == pytest.approx(m * g * r, rel=1e-9)  # pitch edge, by symmetry
    assert load.max_by_joint_nm["pitch"] == pytest.approx(m * g * r, rel=1e-9)
    assert load.max_by_joint_nm["yaw"] == pytest.approx(m * g * r, rel=1e-9)
    # home pose: the tool hangs straight, the pinion carries the whole weight, m g r_pinion
    assert abs(load.tau_nm[i0, i0, 3]) == pytest.approx(m * g * 0.0065, rel=1e-9)
    assert load.max_by_joint_nm["insertion"] == pytest.approx(m * g * 0.0065, rel=1e-9)
    # the moment about the centre is m g times the horizontal distance, largest at the corners
    r_corner = np.hypot(*_tip_by_hand(l_full, np.radians(60.0), np.radians(60.0))[:2])
    assert np.linalg.norm(load.moment_tool_nm[i60, i60]) == pytest.approx(m * g * r_corner, rel=1e-9)
    assert load.max_moment_nm == pytest.approx(m * g * r_corner, rel=1e-9)  # 2.27 N m
    assert np.abs(load.moment_tool_nm[..., 2]).max() < 1e-12  # a force on the axis: no roll moment


def test_payload_is_inside_the_sizing_and_its_gravity_allowance_is_a_quarter_newton_metre():
    from trocar.devices.haptic import payload_load_case

    load = payload_load_case()
    assert load.handle_moments_nm.tolist() == pytest.approx([5.25, 5.25, 1.05])
    assert load.gravity_allowance_nm.tolist() == pytest.approx([0.25, 0.25, 0.05])  # 5 % of Table 1 (Sec. 2.3)
    assert load.within_sizing  # 2.27 N m <= 5.25 N m
    # the weight's torques are eq. (19) applied to its moment: the same map as the handle moments
    Q1, Q2 = np.meshgrid(np.radians(load.q1_deg), np.radians(load.q2_deg), indexing="ij")
    J3 = rotation_jacobian(np.stack([Q1, Q2, np.zeros_like(Q1)], -1))
    assert np.abs(np.einsum("...ki,...k->...i", J3, load.moment_tool_nm) - load.tau_nm[..., :3]).max() < 1e-12
    req = required_torques()
    assert np.all(load.tau_nm[..., 0] <= req["pitch"]) and np.all(np.abs(load.tau_nm[..., 1]) <= req["yaw"])
    heavy = payload_load_case(mass_kg=2.5)  # 2.5 * 2.27 = 5.68 N m > 5.25: outside the sizing
    assert not heavy.within_sizing
    assert heavy.max_by_joint_nm["pitch"] == pytest.approx(2.5 * load.max_by_joint_nm["pitch"], rel=1e-12)


def test_payload_plus_table1_matches_a_per_pose_recomputation():
    from trocar.devices.haptic import payload_load_case

    dev = HapticInterface()
    load = payload_load_case(dev, step_deg=10.0)
    table1 = torque_scan_loop(step_deg=10.0)[..., :2]  # (roll, n1, n2, 2), per pose |J3|^T m
    Q1, Q2 = TABLE1_WORKSPACE.grid(10.0)
    l_full = dev.insertion_range_m[1]
    tau = np.array(
        [
            joint_torques_from_wrench(dev, [a, b, 0.0, l_full / dev.transmission_ratio], [0.0, 0.0, -9.81])[:2]
            for a, b in zip(Q1.ravel(), Q2.ravel())
        ]
    ).reshape(Q1.shape + (2,))
    expected = (table1 + np.abs(tau)[None]).reshape(-1, 2).max(axis=0)
    assert load.combined_nm == pytest.approx(expected, rel=1e-12)
    assert np.all(load.combined_nm > torque_scan(step_deg=10.0).max_by_joint_nm[:2])


def test_payload_load_case_rejects_bad_arguments():
    from trocar.devices.haptic import payload_load_case

    with pytest.raises(ValidationError, match="mass_kg"):
        payload_load_case(mass_kg=0.0)
    with pytest.raises(ValidationError, match=r"insertion_m in \[0.05, 0.25\]"):
        payload_load_case(insertion_m=0.3)
