"""Kinematics of the haptic interface: eqs. (1)-(17) against derivations and finite differences."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trocar.devices.haptic import (
    PAPER_LINK_LENGTHS,
    HapticInterface,
    JointLimits,
    rotation_condition_number,
    rotation_singular_values,
    tool_axis,
)
from trocar.errors import SingularJacobianError, ValidationError
from trocar.geometry import matrix_from_euler_xyz

DEV = HapticInterface()
D60 = np.pi / 3


def _random_q(rng, n, lim=D60):
    lo, hi = DEV.insertion_range_m
    return np.column_stack(
        [
            rng.uniform(-lim, lim, n),
            rng.uniform(-lim, lim, n),
            rng.uniform(-np.deg2rad(140), np.deg2rad(140), n),
            rng.uniform(lo, hi, n) / DEV.transmission_ratio,
        ]
    )


def test_defaults_are_table2_and_documented_ratio():
    assert DEV.link_lengths == PAPER_LINK_LENGTHS
    assert DEV.link_lengths.as_array() == pytest.approx([0.135, 0.050, 0.135, 0.050, 0.300])
    assert DEV.transmission_ratio == pytest.approx(0.0065)
    assert DEV.insertion_range_m == pytest.approx((0.050, 0.250))


def test_rotation_is_eq1_with_atan2_alpha():
    rng = np.random.default_rng(1)
    q = _random_q(rng, 300, lim=1.5)
    R, p = DEV.forward(q)
    alpha = np.arctan2(np.cos(q[:, 0]) * np.sin(q[:, 1]), np.cos(q[:, 1]))
    R_ref = matrix_from_euler_xyz(np.column_stack([q[:, 0], alpha, q[:, 2]]))
    assert np.max(np.abs(R - R_ref)) < 1e-14
    # Orthonormal, proper.
    assert np.max(np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3))) < 1e-14
    assert np.allclose(np.linalg.det(R), 1.0)
    # Corrected eq. (7) entry (3, 1): s1 s3 - c1^2 s2 c3 / sqrt(e).
    c1, s1, c2, s2, c3, s3 = (
        np.cos(q[:, 0]),
        np.sin(q[:, 0]),
        np.cos(q[:, 1]),
        np.sin(q[:, 1]),
        np.cos(q[:, 2]),
        np.sin(q[:, 2]),
    )
    e = c1**2 * s2**2 + c2**2
    assert np.max(np.abs(R[:, 2, 0] - (s1 * s3 - c1**2 * s2 * c3 / np.sqrt(e)))) < 1e-14
    # The printed entry differs wherever c1 != 1 and s2 c3 != 0.
    printed = -c1 * s2 * c3 / np.sqrt(e) + s1 * s3
    assert np.max(np.abs(R[:, 2, 0] - printed)) > 1e-2


def test_tip_is_eq8_and_the_shaft_is_perpendicular_to_both_arm_axes():
    rng = np.random.default_rng(2)
    q = _random_q(rng, 200)
    R, p = DEV.forward(q)
    l = DEV.transmission_ratio * q[:, 3]
    c1, s1, c2, s2 = np.cos(q[:, 0]), np.sin(q[:, 0]), np.cos(q[:, 1]), np.sin(q[:, 1])
    e = c1**2 * s2**2 + c2**2
    ref = l[:, None] * np.column_stack([c1 * s2, -s1 * c2, c1 * c2]) / np.sqrt(e)[:, None]
    assert np.max(np.abs(p - ref)) < 1e-15
    # eq. (3): z3 is perpendicular to e_y1 = (0, c1, s1) and e_x2 = (c2, 0, -s2).
    z = R[:, :, 2]
    assert np.max(np.abs(z[:, 1] * c1 + z[:, 2] * s1)) < 1e-14
    assert np.max(np.abs(z[:, 0] * c2 - z[:, 2] * s2)) < 1e-14


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    q1=st.floats(-D60, D60),
    q2=st.floats(-D60, D60),
    q3=st.floats(-2.4, 2.4),
    l=st.floats(0.05, 0.25),
)
def test_inverse_of_forward_is_identity(q1, q2, q3, l):
    q = np.array([q1, q2, q3, l / DEV.transmission_ratio])
    _, p = DEV.forward(q)
    q_back = DEV.inverse(p, roll=q3)
    assert np.max(np.abs(q_back - q) * np.array([1, 1, 1, DEV.transmission_ratio])) < 1e-12


def test_inverse_is_vectorised_and_the_printed_eq9_sign_fails():
    rng = np.random.default_rng(3)
    q = _random_q(rng, 500)
    _, p = DEV.forward(q)
    qb = DEV.inverse(p, q[:, 2])
    assert qb.shape == (500, 4)
    assert np.max(np.abs(qb - q)) < 1e-9
    q2_printed = np.arctan(-p[:, 0] / p[:, 2])
    assert np.allclose(q2_printed, -q[:, 1])  # printed eq. (9) returns the mirror image


def test_jacobian_matches_finite_differences_of_forward():
    rng = np.random.default_rng(4)
    q = _random_q(rng, 100, lim=1.4)
    J = DEV.jacobian(q)
    h = 1e-6
    for i in range(4):
        dq = np.zeros(4)
        dq[i] = h
        Rp, pp = DEV.forward(q + dq)
        Rm, pm = DEV.forward(q - dq)
        R, _ = DEV.forward(q)
        W = np.einsum("nji,njk->nik", R, (Rp - Rm) / (2 * h))  # R^T dR/dq = S(omega body)
        w = np.column_stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]])
        assert np.max(np.abs(w - J[:, :3, i])) < 1e-8
        ldot = (np.linalg.norm(pp, axis=1) - np.linalg.norm(pm, axis=1)) / (2 * h)
        assert np.max(np.abs(ldot - J[:, 3, i])) < 1e-9
        assert np.max(np.abs((pp - pm) / (2 * h) - DEV.position_jacobian(q)[:, :, i])) < 1e-8


def test_jacobian_entries_are_eq15():
    q = np.array([0.3, -0.7, 1.1, 20.0])
    c1, s1, c2, s2, c3, s3 = np.cos(0.3), np.sin(0.3), np.cos(-0.7), np.sin(-0.7), np.cos(1.1), np.sin(1.1)
    e = c1**2 * s2**2 + c2**2
    ref = np.array(
        [
            [c3 * c2 / np.sqrt(e) - s1 * s2 * s3 * c2 / e, s3 * c1 / e, 0, 0],
            [-s3 * c2 / np.sqrt(e) - c3 * c2 * s1 * s2 / e, c3 * c1 / e, 0, 0],
            [s2 * c1 / np.sqrt(e), 0, 1, 0],
            [0, 0, 0, DEV.transmission_ratio],
        ]
    )
    assert np.max(np.abs(DEV.jacobian(q) - ref)) < 1e-15


def test_det_is_eq16():
    rng = np.random.default_rng(5)
    q = _random_q(rng, 400, lim=1.55)
    c1, c2, s2 = np.cos(q[:, 0]), np.cos(q[:, 1]), np.sin(q[:, 1])
    eq16 = DEV.transmission_ratio * c2 * c1 / (s2**2 * c1**2 + c2**2) ** 1.5
    assert np.max(np.abs(np.linalg.det(DEV.jacobian(q)) - eq16)) < 1e-14
    assert np.max(np.abs(DEV.jacobian_det(q) - eq16)) < 1e-16


def test_closed_form_singular_values_and_condition_number_match_numpy():
    rng = np.random.default_rng(6)
    q = _random_q(rng, 2000, lim=1.56)
    J3 = DEV.jacobian(q)[:, :3, :3]
    sv_ref = np.linalg.svd(J3, compute_uv=False)
    sv = DEV.singular_values(q)
    assert np.max(np.abs(sv - sv_ref) / sv_ref[:, :1]) < 1e-12
    k_ref = np.linalg.cond(J3)
    assert np.max(np.abs(DEV.condition_number(q) / k_ref - 1)) < 1e-9
    # Full 4x4: block diagonal, so r is one of the singular values.
    assert np.max(np.abs(DEV.singular_values(q, "full") - np.linalg.svd(DEV.jacobian(q), compute_uv=False))) < 1e-12


def test_condition_number_does_not_depend_on_roll():
    q = np.array([[0.4, 0.9, r, 20.0] for r in np.linspace(-2.4, 2.4, 9)])
    k = np.linalg.cond(DEV.jacobian(q)[:, :3, :3])
    assert np.ptp(k) < 1e-12
    assert k[0] == pytest.approx(float(DEV.condition_number(q[0])), rel=1e-12)


def test_condition_number_values_at_edges_and_corners():
    # kappa(0, q2) = (1 + |s2|) / c2: 2.414 at 45 deg, 3.732 at 60 deg; kappa(60, 0) = 2.
    assert float(rotation_condition_number(0.0, np.pi / 4)) == pytest.approx(1 + np.sqrt(2), rel=1e-12)
    assert float(rotation_condition_number(0.0, D60)) == pytest.approx(2 + np.sqrt(3), rel=1e-12)
    assert float(rotation_condition_number(D60, 0.0)) == pytest.approx(2.0, rel=1e-12)
    assert float(rotation_condition_number(D60, D60)) == pytest.approx(3.2656, abs=1e-4)
    assert float(rotation_condition_number(np.pi / 4, np.pi / 4)) == pytest.approx(2.2975, abs=1e-4)
    assert float(rotation_condition_number(0.0, 0.0)) == pytest.approx(1.0, abs=1e-12)


def test_singularities_at_plus_minus_90_degrees():
    half = np.pi / 2
    qs = np.array(
        [[half, 0.3, 0, 20], [-half, -0.2, 0, 20], [0.4, half, 0, 20], [0.1, -half, 1.0, 20], [0.5, 0.5, 0, 20]]
    )
    sing = DEV.is_singular(qs)
    assert sing.tolist() == [True, True, True, True, False]
    assert np.all(DEV.condition_number(qs[:4]) > 1e15)  # cos(pi/2) = 6e-17 in floating point
    # Approaching: kappa grows without bound, sigma_min -> 0 linearly in the distance.
    d = np.array([1e-2, 1e-4, 1e-6])
    k = rotation_condition_number(half - d, 0.0)
    assert np.all(np.diff(k) > 0) and k[-1] > 1e5
    sv = rotation_singular_values(0.2, half - d)
    assert sv[-1, 2] < 1e-5


def test_degenerate_configuration_raises_clear_error():
    with pytest.raises(ValidationError, match="tool axis is undefined"):
        DEV.forward([np.pi / 2, np.pi / 2, 0.0, 20.0])


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.zeros(3), r"shape \(4,\) or \(N, 4\)"),
        (np.zeros((2, 5)), r"shape \(4,\) or \(N, 4\)"),
        (np.zeros((2, 2, 4)), r"shape \(4,\) or \(N, 4\)"),
        ([0.0, np.nan, 0.0, 20.0], "finite"),
        ([[0.0, 0.0, np.inf, 20.0]], "finite"),
    ],
)
def test_bad_joint_vectors_raise(bad, match):
    for f in (DEV.forward, DEV.jacobian, DEV.condition_number, DEV.is_singular):
        with pytest.raises(ValidationError, match=match):
            f(bad)


def test_ik_outside_workspace_names_target_and_limit():
    with pytest.raises(
        ValidationError,
        match=r"Target p_tip = \(0\.000, 0\.000, 300\.000\) mm.*insertion l = \|p\| in \[50\.0, 250\.0\] mm",
    ):
        DEV.inverse([0.0, 0.0, 0.3])
    # yaw 70 deg > 60 deg
    p = 0.15 * np.array([np.sin(np.deg2rad(70)), 0.0, np.cos(np.deg2rad(70))])
    with pytest.raises(ValidationError, match=r"yaw q2 in \[-60\.000 deg, 60\.000 deg\]"):
        DEV.inverse(p)
    with pytest.raises(ValidationError, match=r"p_tip\[1\].*z_p > 0"):
        DEV.inverse([[0.0, 0.0, 0.1], [0.0, 0.0, -0.1]])
    with pytest.raises(ValidationError, match=r"roll q3"):
        DEV.inverse([0.0, 0.0, 0.1], roll=3.0)
    with pytest.raises(ValidationError, match=r"shape \(3,\) or \(N, 3\)"):
        DEV.inverse([0.0, 0.1])


def test_custom_limits_and_within_limits():
    dev = HapticInterface(joint_limits=JointLimits((-1.0, 1.0), (-1.0, 1.0), (-3.0, 3.0), (0.01, 0.4)))
    q = dev.inverse([0.1, 0.1, 0.2])
    assert bool(dev.within_limits(q))
    assert not bool(DEV.within_limits(np.array([1.2, 0, 0, 20])))
    with pytest.raises(ValidationError, match="transmission_ratio"):
        HapticInterface(transmission_ratio=0.0)


def test_joint_rates_invert_the_jacobian_and_refuse_singular():
    q = np.array([0.3, -0.5, 0.7, 25.0])
    dq = np.array([0.1, -0.2, 0.3, 1.0])
    v = DEV.jacobian(q) @ dq
    assert DEV.joint_rates(q, v[:3], v[3]) == pytest.approx(dq, abs=1e-12)
    with pytest.raises(SingularJacobianError, match="singular"):
        DEV.joint_rates(np.array([np.pi / 2, 0.1, 0, 20]), [0.1, 0, 0], 0.0)


def test_tool_axis_is_unit():
    g = np.linspace(-1.5, 1.5, 31)
    u = tool_axis(*np.meshgrid(g, g))
    assert np.max(np.abs(np.linalg.norm(u, axis=-1) - 1)) < 1e-14
