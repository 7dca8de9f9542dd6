"""The bench rod (discrete 3-D elastic rod through a sliding port) against the reference elastica."""

import math

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.instruments import flexural_rigidity
from trocar.instruments.elastica import solve_elastica
from trocar.sim.flexion.rod import DiscreteRod, TipLoad

L = 0.6
EI = flexural_rigidity(193e9, 2.38e-3)
EA = 193e9 * math.pi * (2.38e-3) ** 2 / 4


@pytest.mark.parametrize("a,F", [(0.28, 0.3), (0.28, 0.8), (0.4, 1.0)])
def test_matches_the_exact_elastica_with_a_frictionless_port(a, F):
    # elastica with the port force normal to the shaft (a frictionless sliding port). Its tip reaction is
    # applied as a dead load plus a tissue-like spring (100 N/m) anchored at the exact tip: the exact
    # shape stays an equilibrium, and the spring makes it a stable one (a pure dead load on a rod sliding
    # through a port can be unstable in the sliding direction).
    sol = solve_elastica(L, EI, a, F, port_force_normal_to="shaft")
    p = np.array([*sol.port_position, 0.0])
    tf = np.array([*sol.tip_force, 0.0])
    tip_exact = np.array([sol.chord_length, 0.0, 0.0])
    errs = []
    for n in (10, 20):
        rod = DiscreteRod(L, EI, EA, segments_wrist_side=n, segments_tip_side=n)
        r = rod.solve(np.zeros(3), p, TipLoad(tf, 100.0, tip_exact))
        assert r.converged
        errs.append(np.linalg.norm(r.tip - tip_exact))
        assert r.port_arclength == pytest.approx(a, abs=2e-5)
        # the port force is the elastica's (normal to the shaft)
        assert np.allclose(r.port_force[:2], sol.port_force, atol=0.01 * abs(F))
        tw = rod.wrist_tangent(r)
        assert abs(math.atan2(tw[1], tw[0]) - sol.wrist_angle) < 3e-4
        pos, tan = rod.point_at(r, L - 0.02)
        assert abs(math.atan2(tan[1], tan[0]) - np.interp(L - 0.02, sol.s, sol.theta)) < 5e-4
    # 10 + 10 segments: tip within 0.5 % of the deflection; halving the segments cuts the error 3x or more
    assert errs[0] < 0.005 * sol.max_deflection
    assert errs[1] < 0.35 * errs[0]


def test_straight_without_load_and_weight_sag_direction():
    rod = DiscreteRod(L, EI, EA)
    w, p = np.array([0.22, 0.0, 0.139]), np.array([0.46, 0.0, 0.0])
    r = rod.solve(w, p, TipLoad(np.zeros(3)))
    u = (p - w) / np.linalg.norm(p - w)
    assert np.allclose(r.tip, w + L * u, atol=1e-9)
    assert r.port_arclength == pytest.approx(np.linalg.norm(p - w), abs=1e-9)
    heavy = DiscreteRod(L, EI, EA, linear_mass_kg_m=7900 * math.pi * 1.19e-3**2)
    r2 = heavy.solve(w, p, TipLoad(np.zeros(3)))
    sag = r2.tip - r.tip
    # overhang b = 0.323 m, 0.345 N/m: w b^4 / (8 EI) + the port rotation w b^2 a / (6 EI) - span load ~ 2.5-3 mm
    assert 1.5e-3 < -sag[2] < 3.5e-3


def test_tearing_spring_force_is_bounded_and_warm_start_converges():
    rod = DiscreteRod(L, EI, EA)
    w, p = np.array([0.22, 0.0, 0.139]), np.array([0.46, 0.0, 0.0])
    r0 = rod.solve(w, p, TipLoad(np.zeros(3)))
    anchor = r0.tip + np.array([0.0, 0.02, 0.0])  # 20 mm away: beyond the 2 mm yield
    r = rod.solve(w, p, TipLoad(np.zeros(3), 100.0, anchor, 0.002))
    assert r.converged
    rr = np.linalg.norm(r.tip - anchor)
    # smooth tearing spring: F_t tanh(r / r_y) with F_t = k r_y = 0.2 N, nearly saturated at r ~ 10 r_y
    assert np.linalg.norm(r.tip_force) == pytest.approx(0.2 * math.tanh(rr / 0.002), rel=1e-9)
    assert 0.19 < np.linalg.norm(r.tip_force) < 0.2
    # moving the wrist a little: the warm start converges in few iterations (the guarantee, tested under
    # perturbations below)
    r2 = rod.solve(w + np.array([0.0, 1e-4, 0.0]), p, TipLoad(np.zeros(3), 100.0, anchor, 0.002))
    assert r2.converged and r2.iterations <= 25  # the guarantee of DiscreteRod (8 here, on every kernel tried)


def _polished_tip(rod, sol, w, p, load):
    """The equilibrium to the rounding floor, by an independent Newton iteration: numpy, central-difference
    Hessian, dense solve, no line search (the solver's answer is close enough for plain Newton)."""
    from trocar.sim.flexion.rod_kernels import _energy_grad, _nodes

    q = np.r_[sol.port_arclength, sol.nodes[1 : rod.N1].ravel(), sol.nodes[rod.N1 + 1 :].ravel()]
    n = q.size
    F, anchor = np.asarray(load.force, float), np.asarray(load.anchor, float)

    def grad(x):
        g, gs = np.empty(n), np.empty(n)
        _energy_grad(
            x,
            w,
            p,
            rod.length,
            rod.N1,
            rod.N2,
            rod.EI,
            rod.EA,
            rod.linear_mass,
            rod.gravity,
            F,
            float(load.stiffness),
            anchor,
            float(load.yield_distance),
            g,
            gs,
        )
        return g

    for _ in range(3):
        H = np.empty((n, n))
        for j in range(n):
            e = np.zeros(n)
            e[j] = 1e-6
            H[:, j] = (grad(q + e) - grad(q - e)) / 2e-6
        q = q - np.linalg.solve(0.5 * (H + H.T), grad(q))
    return _nodes(q, w, p, rod.N1, rod.N2)[-1]


def test_convergence_guarantee_holds_under_rounding_sized_perturbations():
    """The stated guarantee of DiscreteRod: tip within 1e-9 m of the equilibrium; a warm solve after a 0.1 mm
    wrist move converges within 25 iterations. Inputs perturbed by a few ulps (and the move's direction drawn),
    over many seeds: what a different BLAS kernel or CPU does to the arithmetic, the inputs do here."""
    w0, p0 = np.array([0.22, 0.0, 0.139]), np.array([0.46, 0.0, 0.0])
    warm_iterations = []
    for seed in range(40):
        rng = np.random.default_rng(seed)

        def ulps(x):
            # B023: the closure is called in this iteration only
            return np.asarray(x) * (1.0 + rng.uniform(-4.0, 4.0, 3) * np.finfo(float).eps)  # noqa: B023

        rod = DiscreteRod(L, EI, EA)
        w, p = ulps(w0), ulps(p0)
        r0 = rod.solve(w, p, TipLoad(np.zeros(3)))
        lateral = rng.uniform(0.005, 0.02) * np.array([0.0, np.cos(rng.uniform(0, 2 * np.pi)), 0.0])
        load = TipLoad(np.zeros(3), 100.0, ulps(r0.tip + lateral + np.array([0.0, 0.0, 1e-3])), 0.002)
        r1 = rod.solve(w, p, load)
        assert r1.converged and r1.criterion in ("step", "rounding")
        move = rng.normal(size=3)
        w2 = ulps(w + 1e-4 * move / np.linalg.norm(move))
        r2 = rod.solve(w2, p, load)
        assert r2.converged and r2.criterion in ("step", "rounding"), (seed, r2.iterations, r2.criterion)
        warm_iterations.append(r2.iterations)
        assert np.linalg.norm(r2.tip - _polished_tip(rod, r2, w2, p, load)) <= 1e-9, seed
    assert max(warm_iterations) <= 25, warm_iterations


def test_the_solver_stops_at_the_rounding_floor_instead_of_running_to_max_iter():
    """A tolerance no arithmetic can meet (1e-15 m, below the rounding floor of the Newton step) ends on the
    rounding criterion in a bounded number of iterations, at the same equilibrium."""
    w, p = np.array([0.22, 0.0, 0.139]), np.array([0.46, 0.0, 0.0])
    tight = DiscreteRod(L, EI, EA, tol_m=1e-15)
    normal = DiscreteRod(L, EI, EA)
    for rod in (tight, normal):
        r0 = rod.solve(w, p, TipLoad(np.zeros(3)))
    load = TipLoad(np.zeros(3), 100.0, r0.tip + np.array([0.0, 0.02, 0.0]), 0.002)
    rt, rn = tight.solve(w, p, load), normal.solve(w, p, load)
    assert rt.converged and rt.criterion == "rounding" and rt.iterations < 60
    assert np.linalg.norm(rt.tip - rn.tip) <= 1e-9


def test_validation():
    with pytest.raises(ValidationError, match="segments_wrist_side"):
        DiscreteRod(L, EI, EA, segments_wrist_side=1)
    rod = DiscreteRod(L, EI, EA)
    with pytest.raises(ValidationError, match="wrist-to-port distance"):
        rod.straight_guess(np.zeros(3), np.array([0.7, 0.0, 0.0]))
    r = rod.solve(np.zeros(3), np.array([0.3, 0.0, 0.0]), TipLoad(np.zeros(3)))
    with pytest.raises(ValidationError, match="s in"):
        rod.point_at(r, 0.7)


def test_a_wrist_jump_the_warm_solve_misses_is_followed_by_continuation_on_the_same_branch():
    """A 20 mm wrist jump in one solve with the tip held by the tearing spring. With the default iteration budget
    the warm solve follows it directly; with a budget of 10 iterations it misses, and the sub-stepped continuation
    converges instead. Both land where slow motion of the wrist ends (the physical branch), not where a cold
    restart could land."""
    p = np.array([0.46, 0.0, 0.0])
    u = np.array([math.cos(math.radians(30)), 0.0, -math.sin(math.radians(30))])
    w0, jump = p - 0.3 * u, np.array([0.0, 0.02, 0.0])
    load = TipLoad(np.zeros(3), 200.0, p + 0.3 * u, 2.38e-3)
    for max_iter, continuations in ((100, 0), (10, 1)):
        kw = dict(linear_mass_kg_m=0.0345, tol_m=1e-7, max_iter=max_iter)
        rod = DiscreteRod(L, EI, EA, **kw)
        assert rod.solve(w0, p, load).converged
        r = rod.solve(w0 + jump, p, load)
        assert r.converged and rod.continuations == continuations
        slow = DiscreteRod(L, EI, EA, **kw)
        for j in range(41):
            r_slow = slow.solve(w0 + jump * (j / 40), p, load)
            assert r_slow.converged
        assert slow.continuations == 0
        np.testing.assert_allclose(r.tip, r_slow.tip, atol=1e-6)
        np.testing.assert_allclose(r.port_arclength, r_slow.port_arclength, atol=1e-6)
