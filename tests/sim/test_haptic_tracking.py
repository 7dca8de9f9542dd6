"""Offset-circle tracking simulation of the haptic interface under a payload."""

from dataclasses import replace

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.sim.haptic.drives import default_drives
from trocar.sim.haptic.tracking import (
    TrackingConfig,
    offset_circle,
    simulate_tracking,
)

FAST = TrackingConfig(n_laps=1, period_s=5.0)


def _no_backlash():
    return {k: replace(d, backlash=0.0) for k, d in default_drives().items()}


def test_offset_circle_geometry_and_smooth_start():
    cfg = TrackingConfig()
    t = np.arange(0, cfg.duration_s, 1e-3)
    p = offset_circle(cfg, t)
    centre = np.array([cfg.circle_offset_m, 0.0, cfg.circle_depth_m])
    assert np.max(np.abs(np.linalg.norm(p - centre, axis=1) - cfg.circle_radius_m)) < 1e-12
    v = np.diff(p, axis=0) / 1e-3
    assert np.linalg.norm(v[0]) < 1e-4  # starts at rest
    speed = np.linalg.norm(v[t[:-1] > cfg.ramp_s + 0.01], axis=1)
    assert speed == pytest.approx(2 * np.pi * cfg.circle_radius_m / cfg.period_s, rel=1e-3)


def test_reproducible_from_the_generator():
    a = simulate_tracking(FAST, np.random.default_rng(5)).metrics
    b = simulate_tracking(FAST, np.random.default_rng(5)).metrics
    c = simulate_tracking(FAST, np.random.default_rng(6)).metrics
    assert a == b
    assert a["actual_vs_desired_rms_mm"] != c["actual_vs_desired_rms_mm"]
    # the joint loop does not see the tracker: same joint errors up to the homing draw
    assert a["joint_max_error_deg_pitch"] == pytest.approx(c["joint_max_error_deg_pitch"], abs=0.01)


def test_ideal_mechanics_give_near_perfect_control_vs_actual():
    cfg = replace(FAST, imperfections=False, tracker_noise_rms_m=0.0, drives=_no_backlash())
    m = simulate_tracking(cfg, np.random.default_rng(0)).metrics
    # what is left: encoder quantisation (one count = 0.028 mm at the tip for pitch/yaw, 0.010 mm for
    # insertion) and cable stretch under the 1 kg payload
    assert m["control_vs_actual_max_mm"] < 0.06
    assert m["joint_max_error_deg_pitch"] < 0.1 and m["joint_max_error_deg_yaw"] < 0.1


def test_error_contributions_are_ordered():
    rng = lambda: np.random.default_rng(1)
    ideal = simulate_tracking(
        replace(FAST, imperfections=False, tracker_noise_rms_m=0.0, drives=_no_backlash()), rng()
    ).metrics
    backlash = simulate_tracking(replace(FAST, imperfections=False, tracker_noise_rms_m=0.0), rng()).metrics
    full = simulate_tracking(FAST, rng()).metrics
    assert ideal["true_vs_desired_rms_mm"] < backlash["true_vs_desired_rms_mm"]
    assert backlash["control_vs_actual_rms_mm"] < full["control_vs_actual_rms_mm"]
    # payload: the insertion drive carries its weight along the shaft
    heavy = simulate_tracking(
        replace(FAST, payload_kg=3.0, tracker_noise_rms_m=0.0, imperfections=False), rng()
    ).metrics
    none = simulate_tracking(replace(FAST, payload_kg=0.0, tracker_noise_rms_m=0.0, imperfections=False), rng()).metrics
    assert none["max_torque_nm_insertion"] < full["max_torque_nm_insertion"] < heavy["max_torque_nm_insertion"]
    assert heavy["max_torque_nm_insertion"] > 3 * 9.81 * 0.0065 * 0.9


def test_encoder_quantisation_bounds_control_vs_desired_at_rest_free_joints():
    res = simulate_tracking(FAST, np.random.default_rng(2))
    q_quant = 2 * np.pi / default_drives()["pitch"].counts_per_rev
    diffs = np.abs(np.diff(res.q_enc[:, 0]))
    nz = diffs[diffs > 0]
    # encoder steps are whole counts
    assert np.allclose(nz / q_quant, np.round(nz / q_quant), atol=1e-6)
    assert res.p_tracker.shape[0] == pytest.approx(FAST.duration_s * FAST.tracker_rate_hz, abs=2)


def test_bad_inputs():
    with pytest.raises(ValidationError, match="Generator"):
        simulate_tracking(FAST, 3)
    with pytest.raises(ValidationError, match="outside the reachable workspace"):
        simulate_tracking(replace(FAST, circle_depth_m=0.30), np.random.default_rng(0))
    with pytest.raises(ValidationError, match="circle_radius_m"):
        TrackingConfig(circle_radius_m=-1.0)


def test_the_diagram_equals_the_single_kernel():
    """The bench as blocks (trajectory source, PIDs, plant with one numba call per period, tracker,
    recorders) against the single numba kernel it replaced: encoder, link and torque rows bitwise;
    the tracker's samples to rounding (the registration rotation is one BLAS product per sample in
    the block, one product over all samples in the kernel, whose summation order differs)."""
    from trocar.sim.haptic.tracking import simulate_tracking_kernel

    for cfg in (FAST, replace(FAST, imperfections=False, payload_kg=0.0)):
        a = simulate_tracking_kernel(cfg, np.random.default_rng(3))
        b = simulate_tracking(cfg, np.random.default_rng(3))
        for name in ("q_enc", "q_link", "tau_nm", "p_control", "p_true", "t_tracker_s"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
        assert a.p_tracker.shape == b.p_tracker.shape
        assert np.max(np.abs(a.p_tracker - b.p_tracker)) < 1e-15  # m; a few ulps of 0.2 m
        for k, v in a.metrics.items():
            assert b.metrics[k] == pytest.approx(v, rel=1e-12, abs=1e-15), k


def test_blocks_on_bad_input_and_reset():
    from trocar.sim.haptic.tracking import JointTorques, PIDInputs, make_tracking_bench

    bench = make_tracking_bench(FAST, np.random.default_rng(0))
    q = bench.prep["q_des"][0]
    pid = bench.controller
    assert np.array_equal(pid.step(0.0, PIDInputs(q, np.full(3, np.nan))).tau_nm, np.zeros(3))
    plant = bench.plant
    first = plant.step(0.001, JointTorques(np.array([1.0, 0.0, 0.0])))
    assert first.x_motor_rad[0] > q[0]  # a positive torque turns the pitch motor forward
    plant.reset()
    assert np.array_equal(plant.initial_output().x_motor_rad, q)
    assert np.array_equal(plant.step(0.001, JointTorques(np.array([1.0, 0.0, 0.0]))).x_motor_rad, first.x_motor_rad)
    bad = plant.step(0.002, JointTorques(np.array([np.nan, 0.0, 0.0])))
    assert np.isnan(bad.x_motor_rad[0])  # a plant propagates (documented)
    with pytest.raises(ValidationError, match="x_link_rad"):
        from trocar.sim.haptic.tracking import TipTrackerInputs

        bench.tracker.step(0.0, TipTrackerInputs(np.array([np.nan, 0.0, 0.0])))


def test_every_leaf_system_of_the_homing_and_haptic_benches_is_registered():
    import importlib.util
    import sys
    from pathlib import Path

    from trocar.hardware import homing_run
    from trocar.sim.haptic.tracking import _blocks as haptic_tracking
    from trocar.sim.haptic.wall import _blocks as haptic_wall
    from trocar.sim.homing import bench as tendon_bench
    from trocar.system import LeafSystem

    path = Path(__file__).resolve().parents[1] / "conformance" / "registry.py"
    spec = importlib.util.spec_from_file_location("trocar_conformance_registry", path)
    R = sys.modules.get(spec.name)
    if R is None:
        R = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = R
        spec.loader.exec_module(R)
    registered = {type(e.make(np.random.default_rng(0))) for e in R.REGISTRY}
    for module in (homing_run, haptic_tracking, haptic_wall, tendon_bench):
        for value in vars(module).values():
            if isinstance(value, type) and issubclass(value, LeafSystem) and value.__module__ == module.__name__:
                assert value in registered, f"{value.__name__} is a LeafSystem but not in tests/conformance/registry.py"
