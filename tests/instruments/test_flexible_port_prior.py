"""FlexibleShaft.fit with the known port as a prior on ``a`` (mode ``"p_tip+port_prior"``, docs/flexion-model.md).

Checked: the weak-prior limit is eq. (9); no flexion gives the rigid rod exactly; the MAP estimate equals an
independent nonlinear least squares (scipy, over ``a`` and the 2-D bending vector); its optimality holds by
central differences of the objective written again here; the Jacobian of a prior state matches central
differences of the forward map; a valid noisy sample never fails, however straight the rod.
"""

import math

import numpy as np
import pytest
from scipy.optimize import least_squares

from trocar.errors import ValidationError
from trocar.geometry import matrix_from_euler_xyz
from trocar.instruments import (
    STAINLESS_STEEL_YOUNGS_MODULUS_PA,
    FlexedShaftModel,
    FlexibleShaft,
    RigidShaft,
    ShaftMeasurement,
    beam_slope,
    flexural_rigidity,
)

L = 0.6
EI = flexural_rigidity(STAINLESS_STEEL_YOUNGS_MODULUS_PA, 2.38e-3)
R0 = matrix_from_euler_xyz([0.3, -0.5, 1.1])
PW = np.array([0.1, -0.2, 0.3])
SIGMA_T = 0.00056


def _measure(a, F, R=R0):
    """Tangents (slopes of eq. (6) as angles), tracked tip on the chord at ``L`` and the model port."""
    th0 = float(beam_slope(0.0, a, F, L, EI))
    thL = float(beam_slope(L, a, F, L, EI))
    vx, vy = R[:, 0], R[:, 1]
    tw = math.cos(th0) * vx + math.sin(th0) * vy
    tt = math.cos(thL) * vx + math.sin(thL) * vy
    y_a = F * a * a * (L - a) ** 2 / (3 * EI * L)  # eq. (25)
    return tw, tt, PW + L * vx, PW + a * vx + y_a * vy


def _slope_vectors(tw, tt, u):
    """The tangents as rotation vectors from u (3-D, perpendicular to u): the reading the MAP fit uses."""
    out = []
    for t in (tw, tt):
        c = float(t @ u)
        p = t - c * u
        n = np.linalg.norm(p)
        out.append(np.zeros(3) if n == 0 else math.atan2(n, c) * p / n)
    return out


def _reference_map(tw, tt, p_tip, p_port, sigma_a):
    """An independent MAP: scipy least squares over (s, f in 3-D, f perpendicular to u) from a grid of starts."""
    u = (p_tip - PW) / np.linalg.norm(p_tip - PW)
    t0, tL = _slope_vectors(tw, tt, u)
    sp = np.linalg.norm(p_port - PW) / L
    rl = L * SIGMA_T / sigma_a

    def res(x):
        s, f = x[0], x[1:]
        f = f - (f @ u) * u
        a = s * L
        b = L - a
        k0, kL = a * b * (L + b) / (6 * EI * L), a * b * (L + a) / (6 * EI * L)
        return np.concatenate([t0 - k0 * f, tL + kL * f, [rl * (s - sp)], [x[1:] @ u]])

    best = None
    for s0 in np.linspace(0.05, 0.95, 10):
        r = least_squares(
            res,
            np.concatenate([[s0], np.zeros(3)]),
            bounds=([1e-6, -np.inf, -np.inf, -np.inf], [1 - 1e-6, np.inf, np.inf, np.inf]),
            xtol=1e-15,
            ftol=1e-15,
            gtol=1e-15,
        )
        if best is None or r.cost < best.cost:
            best = r
    s, f = best.x[0], best.x[1:]
    return s * L, np.linalg.norm(f - (f @ u) * u)


def _fit(shaft, tw, tt, p_tip, p_port, sigma_a=0.0075):
    return shaft.fit(PW, tw, tt, p_tip=p_tip, p_port=p_port, port_sigma_m=sigma_a, tangent_noise_rad=SIGMA_T)


@pytest.mark.parametrize("frac, defl", [(0.3, 0.005), (0.5, 0.010), (0.75, 0.020), (0.8, 0.002)])
def test_weak_prior_is_eq_9(frac, defl):
    shaft = FlexibleShaft(L, EI)
    a = frac * L
    F = 3 * EI * L * defl / (a * a * (L - a) ** 2)
    tw, tt, p_tip, p_port = _measure(a, F)
    s9 = shaft.fit(PW, tw, tt, p_tip=p_tip)
    sp = _fit(shaft, tw, tt, p_tip, p_port + 0.05 * R0[:, 0], sigma_a=1e4)  # a far, very weak prior
    assert sp.mode == "p_tip+port_prior" and s9.mode == "p_tip"
    assert sp.port_distance == pytest.approx(s9.port_distance, abs=1e-9)
    assert sp.port_force == pytest.approx(s9.port_force, rel=1e-7)
    np.testing.assert_allclose(sp.tip_position, s9.tip_position, atol=1e-12)
    np.testing.assert_allclose(shaft.jacobian(sp), shaft.jacobian(s9), atol=1e-6)
    assert sp.port_prior_weight < 1e-6 and s9.port_prior_weight == 0.0


def test_no_flexion_gives_the_rigid_rod_exactly():
    shaft, rigid = FlexibleShaft(L, EI), RigidShaft(L)
    vx = R0[:, 0]
    p_port = PW + 0.32 * vx
    st = _fit(shaft, vx, vx, PW + L * vx, p_port)
    assert st.straight and st.port_force == 0.0 and st.port_prior_weight == 1.0 and st.port_observable
    assert st.port_distance == pytest.approx(0.32, abs=1e-15)
    np.testing.assert_allclose(shaft.jacobian(st), rigid.jacobian(PW, p_port), atol=1e-14)
    np.testing.assert_allclose(st.tip_position, rigid.tip_position(PW, p_port), atol=1e-15)


def test_vanishing_flexion_tends_to_the_rigid_rod():
    shaft, rigid = FlexibleShaft(L, EI), RigidShaft(L)
    a = 0.3 * L
    errs = []
    for defl in (1e-3, 1e-4, 1e-5):
        F = 3 * EI * L * defl / (a * a * (L - a) ** 2)
        tw, tt, p_tip, _ = _measure(a, F)
        p_port = PW + a * R0[:, 0]  # the rigid rod's port
        st = _fit(shaft, tw, tt, p_tip, p_port)
        errs.append(np.abs(shaft.jacobian(st) - rigid.jacobian(PW, p_port)).max())
        assert 0.0 < st.port_prior_weight <= 1.0
    assert errs[1] < 0.2 * errs[0] and errs[2] < 0.2 * errs[1]  # linear in the deflection


@pytest.mark.parametrize("seed", range(6))
def test_map_equals_independent_least_squares(seed):
    rng = np.random.default_rng(seed)
    shaft = FlexibleShaft(L, EI)
    a = rng.uniform(0.2, 0.8) * L
    F = 3 * EI * L * rng.uniform(0.0005, 0.02) / (a * a * (L - a) ** 2)
    tw, tt, p_tip, p_port = _measure(a, F)
    for t in (tw, tt):  # tangent noise, out of the bending plane too
        t += rng.normal(0.0, 3 * SIGMA_T, 3)
        t /= np.linalg.norm(t)
    p_port = p_port + rng.normal(0.0, 0.005, 3)
    st = _fit(shaft, tw, tt, p_tip, p_port)
    a_ref, F_ref = _reference_map(tw, tt, p_tip, p_port, 0.0075)
    assert st.port_distance == pytest.approx(a_ref, abs=1e-8)
    assert st.port_force == pytest.approx(F_ref, rel=1e-6, abs=1e-9)


def _objective(s, t0, tL, lam, sp):
    """The MAP objective over s = a / L with f eliminated, written again from its definition."""
    a = s * L
    b = L - a
    k = np.array([a * b * (L + b), -a * b * (L + a)])
    k = k / np.linalg.norm(k)
    proj = k[0] * t0 + k[1] * tL
    return -(proj @ proj) + lam * (s - sp) ** 2


def test_optimum_by_central_differences_and_weight():
    rng = np.random.default_rng(7)
    shaft = FlexibleShaft(L, EI)
    a = 0.4 * L
    F = 3 * EI * L * 0.003 / (a * a * (L - a) ** 2)
    tw, tt, p_tip, p_port = _measure(a, F)
    tw = tw + rng.normal(0, SIGMA_T, 3)
    tw /= np.linalg.norm(tw)
    st = _fit(shaft, tw, tt, p_tip, p_port + 0.004 * R0[:, 0])
    u = (p_tip - PW) / np.linalg.norm(p_tip - PW)
    t0, tL = _slope_vectors(tw, tt, u)
    lam = (L * SIGMA_T / 0.0075) ** 2
    sp = np.linalg.norm(p_port + 0.004 * R0[:, 0] - PW) / L
    s, h = st.port_distance / L, 1e-5
    g = (_objective(s + h, t0, tL, lam, sp) - _objective(s - h, t0, tL, lam, sp)) / (2 * h)
    curv = (
        _objective(s + h, t0, tL, lam, sp) - 2 * _objective(s, t0, tL, lam, sp) + _objective(s - h, t0, tL, lam, sp)
    ) / h**2
    assert abs(g) < 1e-9 * curv  # stationary
    assert curv > 0  # a minimum
    assert st.port_prior_weight == pytest.approx(2 * lam / curv, rel=1e-4)


def test_jacobian_of_a_prior_state_matches_central_differences():
    shaft = FlexibleShaft(L, EI)
    a = 0.35 * L
    F = 3 * EI * L * 0.012 / (a * a * (L - a) ** 2)
    tw, tt, p_tip, p_port = _measure(a, F)
    st = _fit(shaft, tw, tt, p_tip, p_port + 0.006 * R0[:, 0])
    J = shaft.jacobian(st)
    h = 1e-6
    Jfd = np.column_stack(
        [(shaft.tip_from_wrist(st, PW + h * e) - shaft.tip_from_wrist(st, PW - h * e)) / (2 * h) for e in np.eye(3)]
    )
    R = st.R_world_model
    Jm, Jfdm = R.T @ J @ R, R.T @ Jfd @ R
    np.testing.assert_allclose(Jm[:2, :2], Jfdm[:2, :2], atol=2e-7)  # in-plane block (out of plane: eq. (26)'s ratio)


def test_nearly_straight_noisy_samples_never_fail():
    """The issue's failure: a nearly straight rod, end slopes differing by about the tangent noise."""
    rng = np.random.default_rng(3)
    shaft = FlexibleShaft(L, EI, straight_tolerance_rad=0.0)
    model = FlexedShaftModel(shaft, port_prior_sigma_m=0.0075, tangent_noise_rad=SIGMA_T)
    paper = FlexedShaftModel(shaft)
    vx = R0[:, 0]
    failures_eq9, weights = 0, []
    for _ in range(2000):
        a = rng.uniform(0.25, 0.75) * L
        F = 3 * EI * L * rng.uniform(0.0, 0.002) / (a * a * (L - a) ** 2)
        tw, tt, p_tip, _ = _measure(a, F)
        tw, tt = tw + rng.normal(0, SIGMA_T, 3), tt + rng.normal(0, SIGMA_T, 3)
        m = ShaftMeasurement(
            PW, PW + a * vx, tw / np.linalg.norm(tw), tt / np.linalg.norm(tt), p_tip + rng.normal(0, 1e-4, 3)
        )
        fit = model.tip_and_jacobian_from(m)
        assert 0.0 < fit.port_distance_m < L and np.isfinite(fit.jacobian).all()
        weights.append(fit.port_prior_weight)
        try:
            paper.tip_and_jacobian_from(m)
        except ValueError:
            failures_eq9 += 1
    assert failures_eq9 > 100  # eq. (9) alone does fail on these samples...
    assert 0.0 <= min(weights) and max(weights) <= 1.0 and np.median(weights) > 0.5  # ...the prior carries a


def test_port_prior_errors():
    shaft = FlexibleShaft(L, EI)
    vx = R0[:, 0]
    with pytest.raises(ValidationError, match="port_sigma_m and tangent_noise_rad together"):
        shaft.fit(PW, vx, vx, p_tip=PW + L * vx, p_port=PW + 0.3 * vx, port_sigma_m=0.01)
    with pytest.raises(ValidationError, match="both p_tip and p_port with port_sigma_m"):
        shaft.fit(PW, vx, vx, p_tip=PW + L * vx, port_sigma_m=0.01, tangent_noise_rad=SIGMA_T)
    with pytest.raises(ValidationError, match="p_port on the shaft"):
        _fit(shaft, vx, vx, PW + L * vx, PW + 0.7 * vx)
    with pytest.raises(ValidationError, match="p_port to be finite"):
        _fit(shaft, vx, vx, PW + L * vx, np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValidationError, match="port_sigma_m"):
        _fit(shaft, vx, vx, PW + L * vx, PW + 0.3 * vx, sigma_a=-1.0)
    with pytest.raises(ValidationError, match="port_prior_sigma_m"):
        FlexedShaftModel(shaft, port_prior_sigma_m=0.0)
