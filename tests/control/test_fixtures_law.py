"""Admittance law eq. (9) and general virtual-fixture rule eq. (11)-(13) of Hager et al."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trocar.control.fixtures import (
    admittance_velocity,
    general_rule_direction,
    generalized_wrench,
    guidance_velocity,
    plane_closed_loop_direction,
    span_apply,
    twist_from_generalized,
)
from trocar.errors import ValidationError
from trocar.geometry import kernel_projection, span_projection

SETTINGS = settings(max_examples=60, deadline=None, derandomize=True)


@st.composite
def direction_matrices(draw, n=None):
    """D of shape (n, k), with rank 0..k: generic, products of lower rank, zero or repeated columns."""
    n = draw(st.sampled_from([3, 6])) if n is None else n
    k = draw(st.integers(1, n))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    kind = draw(st.sampled_from(["generic", "low_rank", "zero_col", "repeated", "zero"]))
    D = rng.normal(size=(n, k))
    if kind == "low_rank" and k > 1:
        r = draw(st.integers(1, k - 1))
        D = rng.normal(size=(n, r)) @ rng.normal(size=(r, k))
    elif kind == "zero_col":
        D[:, rng.integers(k)] = 0.0
    elif kind == "repeated" and k > 1:
        D[:, 1] = 2.0 * D[:, 0]
    elif kind == "zero":
        D[:] = 0.0
    return D


def forces(n, scale=10.0):
    return st.lists(st.floats(-scale, scale), min_size=n, max_size=n).map(np.array)


def naive_admittance(D, f, c, c_tau):
    """Reference eq. (9) with the pseudo-inverse of eq. (5)."""
    P = D @ np.linalg.pinv(D.T @ D) @ D.T
    return c * (P + c_tau * (np.eye(len(f)) - P)) @ f


@SETTINGS
@given(D=direction_matrices(), data=st.data())
def test_span_apply_matches_geometry_projection(D, data):
    x = data.draw(forces(D.shape[0]))
    np.testing.assert_allclose(span_apply(D, x), span_projection(D) @ x, rtol=0, atol=1e-12 * max(1.0, np.abs(x).max()))


@SETTINGS
@given(D=direction_matrices(), data=st.data(), c=st.floats(1e-3, 1.0))
def test_hard_fixture_has_no_nonpreferred_velocity(D, data, c):
    f = data.draw(forces(D.shape[0]))
    v = admittance_velocity(D, f, c=c, c_tau=0.0)
    assert np.linalg.norm(kernel_projection(D) @ v) <= 1e-12 * max(1.0, c * np.linalg.norm(f))


@SETTINGS
@given(D=direction_matrices(), data=st.data(), c=st.floats(1e-3, 1.0), c_tau=st.floats(0.0, 1.0))
def test_soft_fixture_attenuates_nonpreferred_by_exactly_c_tau(D, data, c, c_tau):
    f = data.draw(forces(D.shape[0]))
    v = admittance_velocity(D, f, c=c, c_tau=c_tau)
    K, P = kernel_projection(D), span_projection(D)
    tol = 1e-12 * max(1.0, c * np.linalg.norm(f))
    np.testing.assert_allclose(K @ v, c * c_tau * (K @ f), rtol=0, atol=tol)
    np.testing.assert_allclose(P @ v, c * (P @ f), rtol=0, atol=tol)
    np.testing.assert_allclose(
        v, naive_admittance(D, f, c, c_tau), rtol=0, atol=1e-11 * max(1.0, c * np.linalg.norm(f))
    )


def test_isotropic_and_empty_fixtures():
    f = np.array([1.0, -2.0, 0.5])
    D = np.array([[1.0], [0.0], [0.0]])
    np.testing.assert_allclose(admittance_velocity(D, f, c=0.01, c_tau=1.0), 0.01 * f, atol=1e-15)
    np.testing.assert_allclose(admittance_velocity(np.zeros((3, 2)), f, c=0.01, c_tau=0.25), 0.0025 * f, atol=1e-15)
    np.testing.assert_allclose(admittance_velocity(D, f, c=0.01, c_tau=0.0), [0.01, 0.0, 0.0], atol=1e-15)


def test_six_dimensional_twist_block_fixture():
    # translations along x only, rotation about z only: eq. (9) on a 6 x 2 D
    D = np.zeros((6, 2))
    D[0, 0] = 1.0
    D[5, 1] = 3.0
    f = np.arange(1.0, 7.0)
    v = admittance_velocity(D, f, c=0.5, c_tau=0.1)
    np.testing.assert_allclose(v, 0.5 * np.array([1.0, 0.2, 0.3, 0.4, 0.5, 6.0]), atol=1e-14)


def test_generalized_wrench_and_twist_round_trip():
    w = generalized_wrench([1.0, 2.0, 3.0], [0.02, 0.0, -0.04], 0.02)
    np.testing.assert_allclose(w, [1.0, 2.0, 3.0, 1.0, 0.0, -2.0])
    v, omega = twist_from_generalized(np.array([0.1, 0.0, 0.0, 0.002, 0.0, 0.0]), 0.02)
    np.testing.assert_allclose(v, [0.1, 0.0, 0.0])
    np.testing.assert_allclose(omega, [0.1, 0.0, 0.0])


# ----------------------------------------------------------------------------- general rule


@st.composite
def rule_inputs(draw):
    """D, an error u with [D] u = 0 (condition 3 of the rule), a force f."""
    D = draw(direction_matrices())
    n = D.shape[0]
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    u = kernel_projection(D) @ rng.normal(size=n) * draw(st.floats(0.0, 0.02))
    f = draw(forces(n, 5.0))
    return D, u, f


@SETTINGS
@given(args=rule_inputs(), c_tau=st.floats(0.0, 1.0), k_d=st.floats(0.0, 1.0))
def test_general_rule_matches_projection_formula(args, c_tau, k_d):
    D, u, f = args
    d_ref = (1 - k_d) * span_projection(D) @ f + k_d * np.linalg.norm(f) * kernel_projection(D) @ u / 1e-3
    d = general_rule_direction(D, u, f, k_d=k_d)
    np.testing.assert_allclose(d, d_ref, rtol=0, atol=1e-12 * max(1.0, np.abs(d_ref).max()))
    res = guidance_velocity(D, u, f, c=0.01, c_tau=c_tau, k_d=k_d, oppose="pass")
    e = d_ref / max(np.abs(d_ref).max(), 1e-300)  # scale invariance; avoids underflow for tiny k_d
    v_ref = 0.01 * (span_projection(e) + c_tau * kernel_projection(e)) @ f
    np.testing.assert_allclose(res.v, v_ref, rtol=0, atol=1e-12 * max(1.0, np.abs(v_ref).max()))


@SETTINGS
@given(args=rule_inputs(), k_d=st.floats(0.0, 1.0))
def test_hard_general_rule_moves_only_along_the_closed_loop_direction_and_never_against_the_error(args, k_d):
    D, u, f = args
    res = guidance_velocity(D, u, f, c=0.01, c_tau=0.0, k_d=k_d)
    scale = 1e-12 * max(1.0, 0.01 * np.linalg.norm(f))
    e = res.direction / max(np.abs(res.direction).max(), 1e-300)
    assert np.linalg.norm(kernel_projection(e) @ res.v) <= scale
    assert u @ res.v >= -scale * max(1.0, np.linalg.norm(u))


@SETTINGS
@given(args=rule_inputs(), c_tau=st.floats(0.0, 1.0), k_d=st.floats(0.0, 1.0))
def test_soft_general_rule_attenuates_by_c_tau(args, c_tau, k_d):
    D, u, f = args
    res = guidance_velocity(D, u, f, c=0.01, c_tau=c_tau, k_d=k_d)
    tol = 1e-12 * max(1.0, 0.01 * np.linalg.norm(f))
    if res.switched:  # the whole motion is non-preferred
        np.testing.assert_allclose(res.v, 0.01 * c_tau * f, rtol=0, atol=tol)
    else:
        K = kernel_projection(res.direction / max(np.abs(res.direction).max(), 1e-300))
        np.testing.assert_allclose(K @ res.v, 0.01 * c_tau * (K @ f), rtol=0, atol=tol)


@SETTINGS
@given(D=direction_matrices(), data=st.data(), c_tau=st.floats(0.0, 1.0))
def test_zero_force_gives_zero_velocity_without_division(D, data, c_tau):
    u = kernel_projection(D) @ np.array(data.draw(forces(D.shape[0], 0.01)))
    res = guidance_velocity(D, u, np.zeros(D.shape[0]), c=0.01, c_tau=c_tau, k_d=0.5)
    assert np.all(np.isfinite(res.v)) and np.all(res.v == 0.0)
    assert np.all(res.direction == 0.0)
    assert not res.switched


@SETTINGS
@given(
    h=st.floats(-0.02, 0.02),
    f=forces(3, 5.0),
    k_d=st.floats(0.0, 1.0),
    dt=st.floats(1e-4, 0.05),
)
def test_rule_never_increases_distance_to_plane(h, f, k_d, dt):
    """Hard fixture, plane z = 0: one Euler step never moves the tip away from the plane."""
    n = np.array([0.0, 0.0, 1.0])
    p = np.array([0.003, -0.001, h])
    res = guidance_velocity(np.eye(3) - np.outer(n, n), -(n @ p) * n, f, c=0.01, c_tau=0.0, k_d=k_d)
    assert abs((p + dt * res.v) @ n) <= abs(p @ n) + 1e-15


def test_zero_user_force_keeps_distance_to_plane():
    n = np.array([0.0, 0.6, 0.8])
    p = np.array([0.01, 0.02, 0.03])
    res = guidance_velocity(np.eye(3) - np.outer(n, n), -(n @ p) * n, np.zeros(3), c=0.01, c_tau=0.3, k_d=0.3)
    assert abs((p + 0.01 * res.v) @ n) == abs(p @ n)


def test_eq11_is_eq13_with_D_kernel_of_n():
    n = np.array([0.0, 0.6, 0.8])
    p = np.array([0.01, 0.02, 0.03])
    f = np.array([0.3, -1.0, 0.2])
    d11 = plane_closed_loop_direction(n, p, f, k_d=0.3)
    d13 = general_rule_direction(np.eye(3) - np.outer(n, n), -(n @ p) * n, f, k_d=0.3)
    np.testing.assert_allclose(d11, d13, atol=1e-13)


def test_eq11_as_printed_drives_away_from_the_plane():
    """Erratum: ``+ k_d |f| [n] x`` (printed) moves a tool above the plane further up."""
    n = np.array([0.0, 0.0, 1.0])
    p = np.array([0.0, 0.0, 0.005])  # 5 mm above
    f = np.array([1.0, 0.0, 0.0])  # the user pushes along the plane
    k_d = 0.3
    printed = (1 - k_d) * (f - (n @ f) * n) + k_d * np.linalg.norm(f) * (n @ p) * n / 1e-3
    v_printed = admittance_velocity(printed, f, c=0.01, c_tau=0.0)
    v_fixed = admittance_velocity(plane_closed_loop_direction(n, p, f, k_d=k_d), f, c=0.01, c_tau=0.0)
    assert v_printed @ n > 1e-4
    assert v_fixed @ n < -1e-4
    assert v_fixed @ n == pytest.approx(-(v_printed @ n), rel=1e-12)


def test_on_the_plane_rule_is_a_pure_subspace_constraint():
    n = np.array([0.0, 0.0, 1.0])
    f = np.array([0.4, -0.2, 0.9])
    res = guidance_velocity(np.eye(3) - np.outer(n, n), np.zeros(3), f, c=0.01, k_d=0.4)
    np.testing.assert_allclose(res.v, 0.01 * np.array([0.4, -0.2, 0.0]), atol=1e-15)


def test_targeting_mode_switches_gain_for_force_away_from_target():
    u = np.array([0.01, 0.0, 0.0])  # target 10 mm along +x
    toward = guidance_velocity(u, u, np.array([1.0, 0.5, 0.0]), c=0.01, c_tau=0.0)
    np.testing.assert_allclose(toward.v, [0.01, 0.0, 0.0], atol=1e-15)
    away = guidance_velocity(u, u, np.array([-1.0, 0.5, 0.0]), c=0.01, c_tau=0.2)
    assert away.switched
    np.testing.assert_allclose(away.v, 0.01 * 0.2 * np.array([-1.0, 0.5, 0.0]), atol=1e-15)
    raw = guidance_velocity(u, u, np.array([-1.0, 0.5, 0.0]), c=0.01, c_tau=0.0, oppose="pass")
    assert not raw.switched
    np.testing.assert_allclose(raw.v, [-0.01, 0.0, 0.0], atol=1e-15)


def test_force_against_surface_error_is_attenuated():
    n = np.array([0.0, 0.0, 1.0])
    u = np.array([0.0, 0.0, -0.004])  # 4 mm above the offset surface
    f = np.array([0.1, 0.0, 2.0])  # pulls away strongly
    res = guidance_velocity(np.eye(3) - np.outer(n, n), u, f, c=0.01, c_tau=0.0, k_d=0.5)
    assert res.switched and np.all(res.v == 0.0)
    raw = guidance_velocity(np.eye(3) - np.outer(n, n), u, f, c=0.01, c_tau=0.0, k_d=0.5, oppose="pass")
    assert raw.v @ n > 0.0  # the raw rule lets the user drive away


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_force_is_rejected(bad):
    with pytest.raises(ValidationError, match="Expected f to be finite"):
        admittance_velocity(np.eye(3), [1.0, bad, 0.0], c=0.01)
    with pytest.raises(ValidationError, match="Expected f to be finite"):
        guidance_velocity(np.eye(3), np.zeros(3), [1.0, bad, 0.0], c=0.01)


@pytest.mark.parametrize("c_tau", [-0.1, 1.5, np.nan])
def test_c_tau_outside_unit_interval_is_rejected(c_tau):
    with pytest.raises(ValidationError, match=r"Expected c_tau in \[0, 1\]"):
        admittance_velocity(np.eye(3), [1.0, 0.0, 0.0], c=0.01, c_tau=c_tau)
    with pytest.raises(ValidationError, match=r"Expected c_tau in \[0, 1\]"):
        guidance_velocity(np.eye(3), np.zeros(3), [1.0, 0.0, 0.0], c=0.01, c_tau=c_tau)


@pytest.mark.parametrize(
    "D, f, message",
    [
        (np.eye(4)[:, :2], np.ones(3), r"shape \(3, k\) for translations or \(6, k\)"),
        (np.zeros((3, 0)), np.ones(3), r"got \(3, 0\)"),
        (np.ones((3, 4)), np.ones(3), r"1 <= k <= rows, got \(3, 4\)"),
        (np.ones((6, 2)), np.ones(3), r"Expected D with 3 rows to match the force of size 3, got shape \(6, 2\)"),
        (np.ones((3, 2, 1)), np.ones(3), r"got \(3, 2, 1\)"),
    ],
)
def test_wrong_shape_D_is_rejected(D, f, message):
    with pytest.raises(ValidationError, match=message):
        admittance_velocity(D, f, c=0.01)


def test_other_bad_parameters_are_rejected():
    with pytest.raises(ValidationError, match="Expected c > 0"):
        admittance_velocity(np.eye(3), np.ones(3), c=0.0)
    with pytest.raises(ValidationError, match=r"Expected k_d in \[0, 1\]"):
        guidance_velocity(np.eye(3), np.zeros(3), np.ones(3), c=0.01, k_d=1.2)
    with pytest.raises(ValidationError, match="Expected oppose in"):
        guidance_velocity(np.eye(3), np.zeros(3), np.ones(3), c=0.01, oppose="ignore")
    with pytest.raises(ValidationError, match=r"Expected f with shape \(3,\) or \(6,\)"):
        admittance_velocity(np.eye(3), np.ones(4), c=0.01)
    with pytest.raises(ValidationError, match=r"Expected u with shape \(3,\)"):
        guidance_velocity(np.eye(3), np.zeros(6), np.ones(3), c=0.01)


def test_fast_span_uses_the_same_rank_rule_as_geometry():
    """A direction 1e-13 times the others is rank-deficient for both code paths (regression:
    the numba kernel once used eps*max(n,k), the geometry RANK_RTOL, and a hard fixture leaked
    normal motion when the surface error was ~1e-19 m)."""
    from trocar.control.fixtures import span_apply
    from trocar.geometry import span_projection

    D = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1e-13]]).T
    x = np.array([0.3, -0.2, 0.9])
    assert np.allclose(span_apply(D, x), span_projection(D) @ x, atol=1e-15)
    assert abs(span_apply(D, x)[2]) < 1e-15
