"""Task fixtures (free, insertion, alignment eq. (14), targeting, surface following) and surfaces."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trocar.control.fixtures import (
    FixtureGains,
    FreeMotion,
    PlaneSurface,
    SphereSurface,
    Surface,
    SurfaceDomainError,
    SurfaceFollowing,
    Targeting,
    ToolAlignment,
    ToolInsertion,
    TransformedSurface,
    alignment_error,
    as_surface,
    surface_signed_distance,
)
from trocar.errors import ValidationError
from trocar.geometry import Plane, matrix_from_rotation_vector, span_projection

SETTINGS = settings(max_examples=50, deadline=None, derandomize=True)
unit = (
    st.lists(st.floats(-1, 1), min_size=3, max_size=3)
    .map(np.array)
    .filter(lambda v: np.linalg.norm(v) > 0.1)
    .map(lambda v: v / np.linalg.norm(v))
)
vec = lambda s: st.lists(st.floats(-s, s), min_size=3, max_size=3).map(np.array)  # noqa: E731

CONCAVE = SphereSurface(
    np.array([0.0, 0.0, 0.075]), 0.075, concave=True, axis=np.array([0.0, 0.0, -1.0]), max_angle_rad=np.pi / 2
)


def test_free_motion_is_isotropic_admittance():
    g = FixtureGains(c=0.01, length_m=0.02)
    cmd = FreeMotion(gains=g).command([0, 0, 0], [0, 0, -1.0], [1.0, -2.0, 0.5], [0.002, 0.0, 0.0])
    np.testing.assert_allclose(cmd.v_world, [0.01, -0.02, 0.005], atol=1e-15)
    np.testing.assert_allclose(cmd.omega_world, [0.01 * 0.002 / 0.02**2, 0.0, 0.0], atol=1e-15)


@SETTINGS
@given(z=unit, F=vec(3.0), tau=vec(0.02))
def test_insertion_moves_along_the_tool_axis_only(z, F, tau):
    cmd = ToolInsertion().command([0.01, 0.0, 0.02], z, F, tau)
    # atol 0.1 nm/s: a force within about 1e-8 of perpendicular to the axis gets no insertion velocity (the
    # guidance law's rounding floor, control/fixtures/_law.py; hypothesis found z = (1e-12, 0, 1), F = x)
    np.testing.assert_allclose(cmd.v_world, 0.01 * (F @ z) * z, atol=1e-10)
    assert np.all(cmd.omega_world == 0.0)


def test_insertion_on_a_fixed_line_steers_back_to_it():
    fx = ToolInsertion(axis=[0, 0, -1.0], entry_point_m=[0, 0, 0.05])
    cmd = fx.command([0.002, 0.0, 0.03], [0, 0, -1.0], [0.0, 0.0, -1.0])
    assert cmd.error_m == pytest.approx(0.002)
    assert cmd.v_world[0] < 0.0 and cmd.v_world[2] < 0.0
    with pytest.raises(ValidationError, match="Expected axis with entry_point_m"):
        ToolInsertion(entry_point_m=[0, 0, 0.05])


@SETTINGS
@given(h=st.floats(-0.01, 0.02), F=vec(3.0), n=unit)
def test_surface_following_on_plane_never_moves_away_from_offset(h, F, n):
    """The error toward the offset never grows to first order: sign(s) (n . v) <= 0, as for the concave cap.

    Not ``|s(t + dt)| <= |s(t)|``: the general rule projects the force onto the preferred direction [d], whatever
    the error's size, so a tip a hair off the offset with a force along the normal moves at ``c |f . n|`` toward
    it and crosses it within one step (a search without derandomisation found h ~ 1e-19 m, f along n, a 0.1 mm
    overshoot in 15.6 ms). That is the paper's continuous-time law sampled, not a rounding effect; the property
    the law guarantees is the first-order one."""
    fx = SurfaceFollowing(Plane.from_point_normal([0, 0, 0.0], n), offset_m=3e-3)
    p = 0.004 * np.cross(n, [1.0, 0.0, 0.0]) + (3e-3 + h) * n
    cmd = fx.command(p, -n, F)
    s_m = n @ p - 3e-3
    assert np.sign(s_m) * (n @ cmd.v_world) <= 1e-15
    assert np.all(cmd.omega_world == 0.0)


@SETTINGS
@given(d=unit.filter(lambda v: v[2] < -0.2), r=st.floats(0.03, 0.07), F=vec(3.0))
def test_surface_following_on_concave_cap_never_moves_away_to_first_order(d, r, F):
    p = CONCAVE.center + r * d
    fx = SurfaceFollowing(CONCAVE, offset_m=3e-3)
    cmd = fx.command(p, d, F)
    q, n = CONCAVE.closest_point_and_normal(p)
    s = n @ (p - q) - 3e-3
    # d/dt |s - delta| = sign(s) * dn/dt with ds/dt = n . v (the closest point moves tangentially)
    assert np.sign(s) * (n @ cmd.v_world) <= 1e-15


def test_surface_following_with_zero_force_does_not_move():
    fx = SurfaceFollowing(CONCAVE, offset_m=3e-3)
    cmd = fx.command([0.0, 0.01, 0.02], [0, 0, -1.0], [0.0, 0.0, 0.0])
    assert np.all(cmd.v_world == 0.0) and np.all(cmd.omega_world == 0.0)


def test_alignment_error_vector_satisfies_rule_condition():
    """Eq. (14): [D] u = 0 for D = blockdiag(<n>, a)."""
    rng = np.random.default_rng(3)
    fx = ToolAlignment(surface=Plane(np.array([0.0, -0.5, np.sqrt(0.75)]), 0.0), offset_m=3e-3)
    for _ in range(20):
        p = rng.normal(size=3) * 0.02
        z = rng.normal(size=3)
        z /= np.linalg.norm(z)
        D, u, _, _ = fx.geometry(p, z)
        assert np.linalg.norm(span_projection(D) @ u) <= 1e-15


@SETTINGS
@given(z=unit, tau_scale=st.floats(0.001, 0.02), dt=st.floats(1e-3, 0.02))
def test_alignment_turns_the_tool_toward_the_target_axis(z, tau_scale, dt):
    a = np.array([0.0, 0.0, -1.0])
    angle = alignment_error(z, a)
    if angle < 1e-3 or angle > np.pi - 1e-3:
        return
    fx = ToolAlignment(direction=a, offset_m=None)
    w = np.cross(z, a)
    cmd = fx.command([0, 0, 0.01], z, [0.0, 0.0, 0.0], tau_scale * w / np.linalg.norm(w))
    assert cmd.error_rad == pytest.approx(angle)
    z_next = matrix_from_rotation_vector(dt * cmd.omega_world) @ z
    assert alignment_error(z_next, a) < angle


def test_alignment_eq14_orients_along_normal_and_moves_into_plane():
    """The paper's example: plane through the origin, target axis = normal, offset 0."""
    n = np.array([0.0, 0.0, 1.0])
    fx = ToolAlignment(surface=Plane(n, 0.0), offset_m=0.0, point_into_surface=False)
    z = np.array([np.sin(0.3), 0.0, np.cos(0.3)])
    cmd = fx.command([0.0, 0.0, 0.01], z, [0.0, 0.0, -1.0], [0.0, 0.0, 0.0])
    assert cmd.v_world[2] < 0.0  # into the plane
    assert cmd.omega_world[1] < 0.0  # z x n = (0, -sin 0.3, 0): turns x-tilt back toward n
    assert cmd.error_rad == pytest.approx(0.3)


def test_alignment_antipodal_axis_is_handled():
    fx = ToolAlignment(direction=[0.0, 0.0, -1.0], offset_m=None)
    cmd = fx.command([0, 0, 0.01], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.01, 0.0])
    assert cmd.error_rad == pytest.approx(np.pi)
    assert np.all(np.isfinite(cmd.omega_world))


def test_targeting_moves_only_along_the_line_to_the_target():
    fx = Targeting(target_m=[0.0, 0.0, 0.0])
    cmd = fx.command([0.01, 0.0, 0.0], [0, 0, -1.0], [-1.0, 0.7, 0.2])
    np.testing.assert_allclose(cmd.v_world, [-0.01, 0.0, 0.0], atol=1e-15)
    assert cmd.error_m == pytest.approx(0.01)
    back = fx.command([0.01, 0.0, 0.0], [0, 0, -1.0], [1.0, 0.7, 0.2])
    assert back.switched and np.all(back.v_world == 0.0)
    at = fx.command([0.0, 0.0, 0.0], [0, 0, -1.0], [1.0, 0.0, 0.0])
    assert np.all(at.v_world == 0.0)  # at the target nothing is preferred: hard stop


def test_with_target_replaces_the_surface():
    fx = SurfaceFollowing(Plane(np.array([0, 0, 1.0]), 0.0))
    moved = fx.with_target(surface=Plane(np.array([0, 0, 1.0]), 0.01))
    assert moved.command([0, 0, 0.013], [0, 0, -1.0], [1.0, 0, 0]).error_m == pytest.approx(0.0, abs=1e-15)
    assert fx.command([0, 0, 0.013], [0, 0, -1.0], [1.0, 0, 0]).error_m == pytest.approx(0.01)


# ----------------------------------------------------------------------------- surfaces


@SETTINGS
@given(p=vec(0.06))
def test_sphere_closest_point_and_normal(p):
    s = SphereSurface(np.zeros(3), 0.05)
    if np.linalg.norm(p) < 1e-6:
        return
    q, n = s.closest_point_and_normal(p)
    assert np.linalg.norm(q) == pytest.approx(0.05)
    assert surface_signed_distance(s, p) == pytest.approx(np.linalg.norm(p) - 0.05, abs=1e-15)
    inside = SphereSurface(np.zeros(3), 0.05, concave=True)
    assert surface_signed_distance(inside, p) == pytest.approx(0.05 - np.linalg.norm(p), abs=1e-15)
    np.testing.assert_allclose(inside.closest_point_and_normal(p)[1], -n)


def test_plane_surface_matches_plane():
    pl = Plane(np.array([0.0, 0.6, 0.8]), 0.01)
    q, n = PlaneSurface(pl).closest_point_and_normal(np.array([0.1, 0.2, 0.3]))
    assert pl.normal @ q == pytest.approx(0.01)
    assert surface_signed_distance(pl, [0.1, 0.2, 0.3]) == pytest.approx(0.6 * 0.2 + 0.8 * 0.3 - 0.01)


def test_transformed_surface_moves_points_and_normals():
    R = matrix_from_rotation_vector([0.1, -0.2, 0.05])
    t = np.array([0.001, 0.002, -0.003])
    moved = TransformedSurface(CONCAVE, R, t)
    p = np.array([0.01, -0.02, 0.03])
    q, n = moved.closest_point_and_normal(p)
    q0, n0 = CONCAVE.closest_point_and_normal(R.T @ (p - t))
    np.testing.assert_allclose(q, R @ q0 + t, atol=1e-15)
    np.testing.assert_allclose(n, R @ n0, atol=1e-15)


def test_any_object_with_closest_point_is_a_surface():
    class Floor:
        def closest_point_and_normal(self, p):
            return np.array([p[0], p[1], 0.0]), np.array([0.0, 0.0, 1.0])

    assert isinstance(Floor(), Surface)
    fx = SurfaceFollowing(Floor(), offset_m=0.002)
    assert fx.command([0.0, 0.0, 0.005], [0, 0, -1.0], [1.0, 0.0, 0.0]).error_m == pytest.approx(0.003)
    with pytest.raises(ValidationError, match="closest_point_and_normal"):
        as_surface(42)


def test_surface_query_outside_its_domain_raises():
    with pytest.raises(SurfaceDomainError, match="away from the sphere centre"):
        CONCAVE.closest_point_and_normal(CONCAVE.center.copy())
    with pytest.raises(SurfaceDomainError, match="within 90 deg of the cap axis"):
        CONCAVE.closest_point_and_normal(np.array([0.0, 0.0, 0.1]))  # above the bowl's rim
    with pytest.raises(SurfaceDomainError):
        SurfaceFollowing(CONCAVE).command([0.0, 0.0, 0.1], [0, 0, -1.0], [1.0, 0, 0])
    assert issubclass(SurfaceDomainError, ValueError)


def test_bad_fixture_construction_is_rejected():
    with pytest.raises(ValidationError, match=r"Expected c_tau in \[0, 1\]"):
        FixtureGains(c_tau=2.0)
    with pytest.raises(ValidationError, match="Expected a surface for SurfaceFollowing"):
        SurfaceFollowing()
    with pytest.raises(ValidationError, match="Expected a surface or a direction"):
        ToolAlignment(offset_m=None)
    with pytest.raises(ValidationError, match="Expected z_tool_world to be a unit vector"):
        FreeMotion().command([0, 0, 0], [0, 0, 2.0], [1.0, 0, 0])
    with pytest.raises(ValidationError, match="Expected force_world to be finite"):
        FreeMotion().command([0, 0, 0], [0, 0, 1.0], [np.nan, 0, 0])
    with pytest.raises(ValidationError, match="Expected axis and max_angle_rad"):
        SphereSurface(np.zeros(3), 0.05, axis=np.array([0, 0, 1.0]))
