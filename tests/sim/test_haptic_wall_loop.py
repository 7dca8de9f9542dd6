"""The virtual wall's one builder (``trocar.sim.haptic.wall_loop``) and the passivity observer: the builder's
simulated side against the study's diagram and ``simulate_wall`` (bitwise), the observer against a hand
computation and its series form, the bench's torque hold (a lost controller: zero torque)."""

import math

import numpy as np
import pytest

from trocar.sim.haptic.passivity import PassivityInputs, PassivityObserver, observed_energy
from trocar.sim.haptic.wall import (
    WallConfig,
    build_wall_diagram,
    make_wall_bench,
    simulate_observed_wall,
    simulate_wall,
)
from trocar.sim.haptic.wall_loop import SimulatedWallSide, build_wall_loop
from trocar.system import SimulatedClock

SHORT = WallConfig(phases_s=(0.3, 0.2, 0.2, 0.05))  # a short push into the wall: the same blocks, 0.75 s


def _run(cfg, make):
    bench = make_wall_bench(cfg)
    diagram = make(bench)
    SimulatedClock(diagram, cfg.rate_hz).run(len(bench.prep["t"]) / cfg.rate_hz)
    return diagram


@pytest.mark.parametrize("observer", [False, True])
def test_builder_simulated_side_records_bitwise_those_of_the_study_diagram(observer):
    ref = _run(SHORT, build_wall_diagram)
    new = _run(
        SHORT,
        lambda b: build_wall_loop(
            b.renderer, SimulatedWallSide(b.reference, b.plant, SHORT.rate_hz), observer=observer
        ),
    )
    assert new.names == (
        ("reference", "renderer", "passivity", "log", "plant", "energy")
        if observer
        else ("reference", "renderer", "log", "plant", "energy")
    )
    for sink in ("log", "energy"):
        a, b = ref.system(sink).columns(), new.system(sink).columns()
        assert a.keys() == b.keys()
        for k in a:
            assert len(a[k]) == len(b[k]) > 700
            assert all(np.array_equal(x, y) for x, y in zip(a[k], b[k])), (sink, k)


def test_observed_twin_has_simulate_walls_penetration_exactly():
    res = simulate_wall(SHORT)
    twin = simulate_observed_wall(SHORT)
    assert res.max_penetration_m > 1e-3  # the hand did push into the wall
    assert twin["max_penetration_mm"] == 1e3 * res.max_penetration_m
    assert twin["wall_energy_out_mj"] == 1e3 * float(res.wall_energy_out_j[-1])
    assert twin["samples"] == len(res.penetration_m)
    assert twin["energy_min_mj"] <= min(0.0, twin["energy_final_mj"])


def test_observer_against_a_hand_computation():
    q = np.array([[0.0, 0.0, 1.0], [0.1, -0.2, 1.0], [0.3, -0.1, 1.5], [0.2, -0.1, 1.5]])
    tau = np.array([[1.0, 2.0, 0.0], [-1.0, 0.5, 2.0], [0.0, 0.0, -4.0], [9.0, 9.0, 9.0]])
    # E(n) = -sum tau(k-1) . (q(k) - q(k-1)): -(0.1 - 0.4) = 0.3; then -(-1 * 0.2 + 0.5 * 0.1 + 2 * 0.5) = -0.85;
    # then -(0.0 + 0.0 + 0.0) = 0 (the last torque is never paired)
    hand = np.array([0.0, 0.3, 0.3 - 0.85, 0.3 - 0.85])
    np.testing.assert_allclose(observed_energy(q, tau), hand, rtol=0, atol=1e-15)
    obs = PassivityObserver(rate_hz=1000.0)
    out = [obs.step(k / 1000.0, PassivityInputs(q[k], tau[k])) for k in range(4)]
    np.testing.assert_allclose([o.energy_in_j for o in out], hand, rtol=0, atol=1e-15)
    np.testing.assert_allclose([o.energy_step_j for o in out], [0.0, 0.3, -0.85, 0.0], rtol=0, atol=1e-15)
    assert out[-1].energy_min_j == pytest.approx(-0.55, abs=1e-15)
    obs.reset()
    assert obs.step(0.0, PassivityInputs(q[1], tau[1])).energy_in_j == 0.0  # no previous sample after reset


def test_observer_skips_a_non_finite_reading():
    obs = PassivityObserver()
    obs.step(0.0, PassivityInputs(np.zeros(3), np.array([1.0, 0.0, 0.0])))
    bad = obs.step(0.001, PassivityInputs(np.array([math.nan, 0.0, 0.0]), np.zeros(3)))
    assert (bad.energy_in_j, bad.energy_step_j) == (0.0, 0.0)
    good = obs.step(0.002, PassivityInputs(np.array([0.5, 0.0, 0.0]), np.zeros(3)))
    assert good.energy_in_j == pytest.approx(-0.5)  # paired with the last finite sample


def test_observed_energy_refuses_mismatched_shapes():
    with pytest.raises(ValueError, match=r"q_rad and tau_nm of one shape"):
        observed_energy(np.zeros((3, 3)), np.zeros((2, 3)))


class _Authority:
    holder = "somebody"


class _Bench:
    authority = _Authority()


def test_bench_torque_hold_zeroes_a_lost_controllers_torques():
    from trocar.bench._haptic_bench import TorqueSample, _HoldInputs, _TorqueHold

    bench = _Bench()
    hold = _TorqueHold(bench, timeout_s=0.05, rate_hz=1000.0)
    tau = np.array([0.1, -0.2, 0.01])
    fresh = hold.step(1.0, _HoldInputs(TorqueSample(tau, 0.99)))
    assert np.array_equal(fresh.tau_nm, tau) and not fresh.zeroed
    stale = hold.step(1.0, _HoldInputs(TorqueSample(tau, 0.9499)))  # 50.1 ms of silence
    assert np.array_equal(stale.tau_nm, np.zeros(3)) and stale.zeroed
    never = hold.step(1.0, _HoldInputs(TorqueSample(tau, -math.inf)))
    assert never.zeroed
    bench.authority = type("A", (), {"holder": None})()  # the holder released control or its connection closed
    assert hold.step(1.0, _HoldInputs(TorqueSample(tau, 0.999))).zeroed
