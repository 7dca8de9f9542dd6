"""JacobianTipController (eq. (1)-(2)) and the damped least-squares solver."""

import numpy as np
import pytest

from trocar.control import JacobianTipController, TipControlInputs, damped_least_squares, limit_step
from trocar.instruments import RigidShaft

P_PORT = np.array([0.46, 0.0, 0.0])
P_WRIST = np.array([0.18, 0.0, 0.1])


def test_inverse_step_reaches_the_target_in_one_update_for_a_small_move():
    shaft = RigidShaft(0.6)
    ctrl = JacobianTipController(shaft, gain=1.0, max_wrist_step_m=0.05)
    tip0 = shaft.tip_position(P_WRIST, P_PORT)
    target = tip0 + np.array([0.0, 1e-4, -1e-4])
    out = ctrl.update(TipControlInputs(target, P_WRIST, P_PORT))
    new_tip = shaft.tip_position(out.p_wrist_desired_world, P_PORT)
    assert np.linalg.norm(new_tip - target) < 1e-7  # first-order exact, second-order residual
    assert out.tip_error_m == pytest.approx(np.linalg.norm(target - tip0))
    assert not out.damped and not out.step_limited


def test_iterating_converges_for_inverse_and_transpose():
    shaft = RigidShaft(0.6)
    target = shaft.tip_position(P_WRIST, P_PORT) + np.array([0.005, -0.01, 0.008])
    for method, gain, iters in (("inverse", 0.5, 60), ("transpose", 1.0, 800)):
        ctrl = JacobianTipController(shaft, method=method, gain=gain, max_wrist_step_m=1e-3)
        p_w = P_WRIST.copy()
        for _ in range(iters):
            p_w = ctrl.update(TipControlInputs(target, p_w, P_PORT)).p_wrist_desired_world
        assert np.linalg.norm(shaft.tip_position(p_w, P_PORT) - target) < 1e-6, method


def test_tracked_tip_enters_eq_2():
    shaft = RigidShaft(0.6)
    ctrl = JacobianTipController(shaft, tip_source="tracked", gain=1.0, max_wrist_step_m=1.0)
    tip_model = shaft.tip_position(P_WRIST, P_PORT)
    measured = tip_model + np.array([0.0, 0.0, -0.002])  # the real tip sags 2 mm
    out = ctrl.update(TipControlInputs(tip_model, P_WRIST, P_PORT, p_tip_measured_world=measured))
    assert np.allclose(out.p_tip_world, measured)
    assert out.tip_error_m == pytest.approx(0.002)
    with pytest.raises(ValueError, match="p_tip_measured_world"):
        ctrl.update(TipControlInputs(tip_model, P_WRIST, P_PORT))


def test_wrist_step_is_bounded():
    shaft = RigidShaft(0.6)
    ctrl = JacobianTipController(shaft, max_wrist_step_m=5e-4)
    far = shaft.tip_position(P_WRIST, P_PORT) + np.array([0.0, 0.05, 0.0])
    out = ctrl.update(TipControlInputs(far, P_WRIST, P_PORT))
    assert np.linalg.norm(out.p_wrist_desired_world - P_WRIST) == pytest.approx(5e-4)
    assert out.step_limited


def test_near_singular_jacobian_is_damped_not_blown_up():
    shaft = RigidShaft(0.6)
    # port at 0.6 m minus 1 um from the wrist: lateral gain (L - a)/a ~ 2e-6, nearly singular
    p_p = P_WRIST + np.array([0.6 - 1e-6, 0.0, 0.0])
    ctrl = JacobianTipController(shaft, max_wrist_step_m=1.0)
    target = shaft.tip_position(P_WRIST, p_p) + np.array([0.0, 1e-3, 0.0])
    out = ctrl.update(TipControlInputs(target, P_WRIST, p_p))
    assert out.damped and out.sigma_min < 1e-5
    # undamped this would be 1e-3 / 1.7e-6 ~ 600 m; damping bounds it by |b| / (2 lambda)
    assert np.linalg.norm(out.p_wrist_desired_world - P_WRIST) <= 1e-3 / (2 * 0.05) + 1e-12


def test_damped_least_squares_is_exact_when_well_conditioned():
    rng = np.random.default_rng(3)
    J = rng.standard_normal((3, 3)) + 3 * np.eye(3)
    b = rng.standard_normal(3)
    sol = damped_least_squares(J, b, sigma_threshold=1e-3, max_damping=0.1)
    assert np.allclose(sol.x, np.linalg.solve(J, b), atol=1e-12) and not sol.damped
    zero = damped_least_squares(np.zeros((3, 3)), b, 0.05, 0.05)
    assert np.allclose(zero.x, 0.0) and zero.damping == pytest.approx(0.05)


def test_limit_step_and_bad_parameters():
    s, limited = limit_step(np.array([3.0, 4.0, 0.0]), 1.0)
    assert np.allclose(s, [0.6, 0.8, 0.0]) and limited
    with pytest.raises(ValueError, match="tip_source"):
        JacobianTipController(RigidShaft(0.6), tip_source="guessed")
    with pytest.raises(ValueError, match=r"gain in \(0, 1\]"):
        JacobianTipController(RigidShaft(0.6), gain=1.5)
    with pytest.raises(ValueError, match="max_wrist_step_m > 0"):
        JacobianTipController(RigidShaft(0.6), max_wrist_step_m=0.0)
    with pytest.raises(ValueError, match="p_wrist_world to be finite"):
        JacobianTipController(RigidShaft(0.6)).update(TipControlInputs(np.zeros(3), [np.nan, 0, 0], P_PORT))


def test_scalar_3x3_damped_solver_agrees_with_the_svd_one():
    from trocar.control import damped_least_squares3

    rng = np.random.default_rng(5)
    for k in range(400):
        U, _ = np.linalg.qr(rng.standard_normal((3, 3)))
        V, _ = np.linalg.qr(rng.standard_normal((3, 3)))
        s = np.sort(rng.uniform(0, 2, 3))[::-1]
        if k % 4 == 0:
            s[-1] = rng.uniform(0, 0.1)  # straddle the damping threshold
        J = U @ np.diag(s) @ V.T
        b = rng.standard_normal(3)
        ref = damped_least_squares(J, b, 0.05, 0.05)
        fast = damped_least_squares3(J, b, 0.05, 0.05)
        assert fast.sigma_min == pytest.approx(ref.sigma_min, abs=1e-7)
        if abs(ref.sigma_min - 0.05) > 1e-6:  # same branch on both sides
            assert np.allclose(fast.x, ref.x, rtol=1e-6, atol=1e-9 / max(ref.sigma_min, 1e-3))
