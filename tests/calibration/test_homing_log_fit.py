"""The hinge fit of ``analyse_log``: exact recovery, a brute-force second algorithm, its covariance."""

import math

import numpy as np
import pytest

from trocar.calibration.homing import fit_contact_onset, fit_hinge


def _brute_force(u, y, cands):
    """Second algorithm: an ordinary least-squares solve per candidate break."""
    best = (np.inf, None)
    for c in cands:
        X = np.column_stack([np.ones_like(u), u - u.mean(), np.maximum(0.0, u - c)])
        theta, *_ = np.linalg.lstsq(X, y, rcond=None)
        if theta[2] <= 0:
            continue
        r = y - X @ theta
        sse = float(r @ r)
        if sse < best[0]:
            best = (sse, (c, *theta))
    return best


def test_noise_free_hinge_with_a_sloped_free_line_is_recovered_exactly():
    u = np.linspace(0.0, 40.0, 401)
    y = 0.6 + 0.002 * (u - 20.0) + 0.05 * np.maximum(0.0, u - 31.37)
    f = fit_hinge(u, y)
    assert f.c == pytest.approx(31.37, abs=1e-6)
    assert f.s == pytest.approx(0.05, rel=1e-6) and f.b == pytest.approx(0.002, rel=1e-5)
    assert f.level_at(31.37) == pytest.approx(0.6 + 0.002 * 11.37, abs=1e-7)
    assert f.sse < 1e-12


def test_profile_matches_a_brute_force_least_squares_solve_per_break():
    rng = np.random.default_rng(3)
    u = np.sort(rng.uniform(0.0, 30.0, 300))
    y = 0.5 - 0.001 * u + 0.04 * np.maximum(0.0, u - 22.0) + rng.normal(0.0, 0.03, u.size)
    f = fit_hinge(u, y)
    cands = np.linspace(f.c - 0.5, f.c + 0.5, 2001)
    sse_bf, (c_bf, a_bf, b_bf, s_bf) = _brute_force(u, y, cands)
    assert f.c == pytest.approx(c_bf, abs=1e-3)
    assert f.sse == pytest.approx(sse_bf, rel=1e-6)
    assert f.s == pytest.approx(s_bf, rel=1e-3) and f.b == pytest.approx(b_bf, rel=1e-2)


def test_flat_baseline_agrees_with_the_state_machines_hinge():
    rng = np.random.default_rng(5)
    q = np.linspace(0.0, 0.5, 400)  # rad, a sweep toward +
    y = 0.7 + 2.0 * np.maximum(0.0, q - 0.35) + rng.normal(0.0, 0.01, q.size)
    q_on, level, slope = fit_contact_onset(q, y, +1, grid_step_rad=1e-5)
    f = fit_hinge(np.degrees(q), y)
    # the state machine's hinge has no free-line slope: the two agree to within the onset's uncertainty
    assert abs(f.c - math.degrees(q_on)) < 2 * f.c_sd
    assert abs(f.c - math.degrees(0.35)) < 3 * f.c_sd


def test_onset_standard_deviation_is_calibrated_monte_carlo():
    """The analytic (Gauss-Newton) covariance of the break against the scatter over 400 noisy fits."""
    rng = np.random.default_rng(11)
    u = np.linspace(0.0, 30.0, 240)
    truth = 0.6 + 0.03 * np.maximum(0.0, u - 20.0)
    cs, sds = [], []
    for _ in range(400):
        f = fit_hinge(u, truth + rng.normal(0.0, 0.04, u.size))
        cs.append(f.c)
        sds.append(f.c_sd)
    cs, sds = np.asarray(cs), np.asarray(sds)
    assert abs(cs.mean() - 20.0) < 3 * cs.std() / math.sqrt(cs.size)  # unbiased
    assert 0.8 < np.median(sds) / cs.std() < 1.25
    assert 0.6 < np.mean(np.abs(cs - 20.0) <= sds) < 0.76


def test_no_rise_of_the_required_sign_gives_none():
    u = np.linspace(0.0, 10.0, 50)
    assert fit_hinge(u, 1.0 - 0.05 * np.maximum(0.0, u - 5.0)) is None
    assert fit_hinge(u[:4], np.zeros(4)) is None
