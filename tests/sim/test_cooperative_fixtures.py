"""Cooperative-robot simulation: operator, vision timing, robot, and closed-loop behaviour."""

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.sim.cooperative import (
    AdmittanceRobot,
    OperatorParams,
    OperatorView,
    RobotInputs,
    RobotParams,
    SyntheticOperator,
    VisionInputs,
    VisionParams,
    VisionSystem,
    make_scene,
    make_surface,
    run_cooperative_task,
)

QUIET_OPERATOR = OperatorParams(
    tremor_force_n=0.0,
    tremor_torque_nm=0.0,
    force_noise_n=0.0,
    torque_noise_nm=0.0,
    depth_bias_sigma_m=0.0,
    lateral_bias_sigma_m=0.0,
    axis_bias_sigma_rad=0.0,
)
PERFECT_VISION = VisionParams(
    tip_noise_m=(0.0, 0.0, 0.0),
    tip_bias_m=(0.0, 0.0, 0.0),
    axis_noise_rad=0.0,
    axis_bias_rad=0.0,
    surface_noise_m=0.0,
    surface_bias_m=0.0,
    surface_tilt_rad=0.0,
    calibration_rot_rad=0.0,
)


def test_same_seed_same_trial_and_different_seed_differs():
    a = run_cooperative_task("targeting", "plane", np.random.default_rng(5), duration_s=1.0)
    b = run_cooperative_task("targeting", "plane", np.random.default_rng(5), duration_s=1.0)
    c = run_cooperative_task("targeting", "plane", np.random.default_rng(6), duration_s=1.0)
    np.testing.assert_array_equal(a.error, b.error)
    assert np.abs(a.error - c.error).max() > 1e-4
    assert a.t_s.size == 101 and a.t_s[1] == pytest.approx(0.01)


def test_operator_pushes_toward_the_goal_through_a_low_pass():
    op = SyntheticOperator(QUIET_OPERATOR, np.random.default_rng(0), 0.01)
    inp = OperatorView(np.zeros(3), np.array([0, 0, -1.0]), np.array([0.004, 0.0, 0.0]))
    forces = [op.step(0.01 * k, inp).force_world for k in range(200)]
    assert forces[0][0] == pytest.approx(0.8 * 0.01 / 0.16)  # first step of the low-pass
    assert forces[-1][0] == pytest.approx(200.0 * 0.004, rel=1e-5)  # K_h e in steady state
    assert abs(forces[-1][1]) < 1e-15
    far = OperatorView(np.zeros(3), np.array([0, 0, -1.0]), np.array([1.0, 0.0, 0.0]))
    op2 = SyntheticOperator(QUIET_OPERATOR, np.random.default_rng(0), 0.01)
    for k in range(300):
        f = op2.step(0.01 * k, far).force_world
    assert np.linalg.norm(f) == pytest.approx(3.0, rel=1e-6)  # saturation


def test_vision_rate_latency_and_hold():
    cam = VisionSystem(
        VisionParams(rate_hz=12.0, latency_s=0.08), np.random.default_rng(1), np.zeros(3), np.array([0, 0, -1.0])
    )
    new_at, captures = [], []
    for k in range(101):
        t = 0.01 * k
        out = cam.step(t, VisionInputs(np.array([t, 0.0, 0.0]), np.array([0, 0, -1.0])))
        if out.new:
            new_at.append(t)
            captures.append(out.t_capture_s)
    assert new_at[0] == pytest.approx(0.08)
    assert len(new_at) == 12  # frames captured at 0, 1/12, ..., 11/12 s arrive by 1 s (the last at 1.0)
    np.testing.assert_allclose(np.diff(captures), 1 / 12, atol=0.011)
    assert all(t - c >= 0.08 - 1e-9 for t, c in zip(new_at, captures))


def test_robot_saturates_speed_keeping_direction():
    bot = AdmittanceRobot(RobotParams(max_speed_m_s=0.02), np.zeros(3), np.eye(3))
    out = bot.step(0.0, RobotInputs(np.array([0.03, 0.04, 0.0]), np.zeros(3)))
    np.testing.assert_allclose(out.p_tip_world, [0.00012, 0.00016, 0.0], atol=1e-15)
    out = bot.step(0.01, RobotInputs(np.zeros(3), np.array([0.0, 0.0, 0.5])))
    assert out.R_world_tool[0, 1] == pytest.approx(-np.sin(0.005))
    np.testing.assert_allclose(out.z_tool_world, [0.0, 0.0, 1.0])


@pytest.mark.parametrize("surface", ["plane", "concave"])
def test_hard_fixture_with_perfect_vision_holds_the_offset(surface):
    res = run_cooperative_task(
        "surface_following",
        surface,
        np.random.default_rng(2),
        operator=QUIET_OPERATOR,
        vision=PERFECT_VISION,
        pose_source="vision+kinematics",
    )
    late = res.t_s > 3.0
    assert res.error[late].max() < 0.2e-3
    assert abs(res.distance_m[late].mean() - 3e-3) < 0.1e-3


def test_fixture_beats_free_motion_for_surface_following_with_a_biased_operator():
    op = OperatorParams(depth_bias_sigma_m=3e-3)
    fx = [
        run_cooperative_task("surface_following", "plane", np.random.default_rng(s), operator=op).error[500:].mean()
        for s in range(3)
    ]
    free = [
        run_cooperative_task("surface_following", "plane", np.random.default_rng(s), operator=op, fixture=False)
        .error[500:]
        .mean()
        for s in range(3)
    ]
    assert np.mean(fx) < np.mean(free)


def test_alignment_converges_with_the_fixture():
    res = run_cooperative_task(
        "alignment", "concave", np.random.default_rng(4), operator=QUIET_OPERATOR, vision=PERFECT_VISION
    )
    assert res.error[0] > np.radians(19.0)
    assert res.error[-1] < np.radians(1.0)
    assert np.all(np.diff(res.error[::100]) < 0.0)  # decays second by second


def test_scenes_and_bad_names():
    s = make_scene("targeting", "concave", np.random.default_rng(0))
    q, n = s.surface.closest_point_and_normal(s.target_m)
    assert n @ (s.target_m - q) == pytest.approx(3e-3)
    with pytest.raises(ValidationError, match="Expected task in"):
        make_scene("suturing", "plane", np.random.default_rng(0))
    with pytest.raises(ValidationError, match="Expected surface kind in"):
        make_surface("torus")
    with pytest.raises(ValidationError, match="Expected pose_source in"):
        run_cooperative_task("targeting", "plane", np.random.default_rng(0), pose_source="magic")
