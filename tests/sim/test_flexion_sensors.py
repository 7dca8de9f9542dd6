"""Static EM-tracker error models of the flexion bench: field distortion, mounting, estimated registration."""

import math

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.sim.flexion.plant import BenchConfig, BenchGeometry, SiliconeTarget
from trocar.sim.flexion.rod_sensors import RodAndSensors, ServoWrist
from trocar.sim.flexion.sensors import (
    REALISTIC_MINIBIRD,
    DistortionField,
    EMErrorModel,
    SensorErrors,
    draw_sensor_errors,
    fiducial_box,
)
from trocar.studies import flexion as fx
from trocar.studies.flexion import trial as fx_trial

CFG = BenchConfig(include_gravity=False)
GEO = BenchGeometry.from_config(CFG)


class _Constant:
    def __init__(self, v):
        self.v = np.asarray(v, dtype=float)

    def __call__(self, p):
        p = np.asarray(p, dtype=float)
        return np.broadcast_to(self.v, p.shape).copy()


def _samples(cfg, seed=0, n=5, errors=None):
    rs = RodAndSensors(cfg, GEO, SiliconeTarget(cfg, GEO), np.random.default_rng(seed), errors=errors)
    return rs, [rs.step(k / 144.0, ServoWrist(GEO.p_wrist_nominal)) for k in range(n)]


def test_defaults_are_the_ideal_bench_bit_for_bit():
    assert BenchConfig().sensor_errors is None and fx.OPTIONS["sensor_model"] == "ideal"
    assert EMErrorModel().is_ideal and not REALISTIC_MINIBIRD.is_ideal
    rs0, a = _samples(CFG)
    rs1, b = _samples(BenchConfig(include_gravity=False, sensor_errors=EMErrorModel()))
    assert rs0.errors is None and rs1.errors is None
    for x, y in zip(a, b):
        assert (
            np.array_equal(x.p_tip_world, y.p_tip_world)
            and np.array_equal(x.p_wrist_world, y.p_wrist_world)
            and np.array_equal(x.tip_direction_world, y.tip_direction_world)
        )
    assert fx.sensor_error_model({"sensor_model": "ideal"}) is None
    # the study's bench is the class default except the named bench's three unknowns (issue 33: "identified"; the
    # class keeps 30 deg for image-guided); bench="horizontal" is the earlier default exactly
    b = fx_trial.BENCHES["identified"]
    assert fx_trial._config(dict(fx.OPTIONS)) == BenchConfig(
        rod_inclination_deg=b["rod_inclination_deg"],
        lateral_stiffness_factor=b["lateral_stiffness_factor"],
        tear_distance_m=1.19e-3,
    )
    assert fx_trial._config({**fx.OPTIONS, "bench": "horizontal"}) == BenchConfig(rod_inclination_deg=0.0)


def test_a_fixed_position_bias_shifts_both_sensors_by_the_bias():
    bias = np.array([0.4e-3, -0.7e-3, 0.2e-3])
    errs = SensorErrors(_Constant(bias), None, np.eye(3), np.eye(3), None)
    _, a = _samples(CFG)
    _, b = _samples(CFG, errors=errs)  # same noise sequence
    for x, y in zip(a, b):
        assert np.allclose(y.p_tip_world - x.p_tip_world, bias, atol=1e-15)
        assert np.allclose(y.p_wrist_world - x.p_wrist_world, bias, atol=1e-15)
        assert np.allclose(y.tip_direction_world, x.tip_direction_world, atol=1e-15)


def test_an_orientation_bias_rotates_the_tangent_and_moves_the_tracked_tip_through_the_offset():
    w = np.array([0.0, 0.0, 2e-3])  # 2 mrad about z
    errs = SensorErrors(None, _Constant(w), np.eye(3), np.eye(3), None)
    _, a = _samples(CFG)
    _, b = _samples(CFG, errors=errs)
    for x, y in zip(a, b):
        ang = math.acos(min(1.0, float(x.tip_direction_world @ y.tip_direction_world)))
        # the tangent (30 deg below horizontal) is turned by 2 mrad * cos(30 deg) about z
        assert ang == pytest.approx(2e-3 * math.cos(math.radians(30)), rel=1e-3)
        assert np.linalg.norm(y.p_tip_world - x.p_tip_world) == pytest.approx(CFG.tip_sensor_offset_m * ang, rel=1e-3)
        assert np.array_equal(x.p_wrist_world, y.p_wrist_world)


def test_distortion_field_rms_and_gradient():
    rng = np.random.default_rng(5)
    pts = rng.uniform(-0.5, 0.5, (200, 3))
    sq = [np.mean(np.sum(DistortionField(rng, 1e-3, 0.1, 8)(pts) ** 2, axis=1)) for _ in range(300)]
    assert math.sqrt(np.mean(sq)) == pytest.approx(1e-3, rel=0.06)
    f = DistortionField(np.random.default_rng(1), 1e-3, 0.1, 8)
    p = np.array([0.3, 0.01, -0.02])
    h = 1e-6
    fd = np.column_stack([(f(p + h * e) - f(p - h * e)) / (2 * h) for e in np.eye(3)])
    assert np.allclose(f.gradient(p), fd, atol=1e-9)
    assert f(np.array([p, p])).shape == (2, 3)


def test_registration_from_noisy_fiducials_has_the_expected_fre():
    # no field, pointer error only: <FRE^2> = (1 - 2/N) FLE^2 (Fitzpatrick et al. 1998, eq. (10))
    m = EMErrorModel(registration=True, pointer_error_rms_m=0.5e-3, n_fiducials=8)
    c = np.array([0.48, 0.0, -0.01])
    fre2, fle2, rot = [], [], []
    for s in range(300):
        e = draw_sensor_errors(m, np.random.default_rng(s), fiducial_center=c)
        fre2.append(e.fre_m**2)
        fle2.append(e.fle_rms_m**2)
        rot.append(math.acos(min(1.0, (np.trace(e.registration.R) - 1) / 2)))
    assert math.sqrt(np.mean(fre2)) == pytest.approx(0.5e-3 * math.sqrt(1 - 2 / 8), rel=0.06)
    assert math.sqrt(np.mean(fle2)) == pytest.approx(0.5e-3, rel=0.05)
    assert 0.0 < np.median(rot) < 5e-3  # an estimated, not exact, transform
    # the estimated registration maps every measurement: a sensor at the fiducial centre reads R c + t
    q, _ = e.measure(c, np.array([1.0, 0.0, 0.0]), "wrist")
    assert np.allclose(q, e.registration.R @ c + e.registration.t, atol=1e-15)
    box = fiducial_box(c, (0.5, 0.1, 0.3), 4)
    assert np.linalg.matrix_rank(box[1:] - box[0]) == 3  # 4 fiducials are not coplanar


def test_realistic_errors_come_from_the_setup_seed_not_the_trial():
    cfg = BenchConfig(sensor_errors=REALISTIC_MINIBIRD, sensor_error_seed=3)
    a = RodAndSensors(cfg, GEO, SiliconeTarget(cfg, GEO), np.random.default_rng(0)).errors
    b = RodAndSensors(cfg, GEO, SiliconeTarget(cfg, GEO), np.random.default_rng(99)).errors
    c = RodAndSensors(
        BenchConfig(sensor_errors=REALISTIC_MINIBIRD, sensor_error_seed=4),
        GEO,
        SiliconeTarget(cfg, GEO),
        np.random.default_rng(0),
    ).errors
    assert np.array_equal(a.registration.R, b.registration.R) and a.fre_m == b.fre_m
    assert not np.array_equal(a.registration.R, c.registration.R)
    assert 0.2e-3 < a.fre_m < 3e-3


def test_study_sensor_model_options_and_errors():
    assert fx.sensor_error_model({"sensor_model": "realistic"}) is REALISTIC_MINIBIRD
    m = fx.sensor_error_model({"sensor_model": "realistic", "em_position_bias_mm": 0.5, "em_orientation_bias_deg": 0.1})
    assert m.position_bias_rms_m == pytest.approx(0.5e-3) and m.orientation_bias_rms_rad == pytest.approx(
        math.radians(0.1)
    )
    assert m.misalignment_rms_rad == REALISTIC_MINIBIRD.misalignment_rms_rad
    with pytest.raises(ValueError, match="sensor_model"):
        fx.sensor_error_model({"sensor_model": "perfect"})
    with pytest.raises(ValidationError, match="position_bias_rms_m"):
        EMErrorModel(position_bias_rms_m=-1.0)
    with pytest.raises(ValidationError, match="n_fiducials"):
        EMErrorModel(n_fiducials=3)
    with pytest.raises(ValidationError, match="which"):
        SensorErrors(None, None, np.eye(3), np.eye(3), None).measure(np.zeros(3), np.array([1.0, 0, 0]), "elbow")


def test_em_wrist_bias_in_eq1_leaves_a_steady_tip_offset_the_robot_wrist_does_not():
    from trocar.sim.flexion.bench import run_flexion_trial
    from trocar.sim.flexion.operator import SyntheticSubject, sample_traits

    with pytest.raises(ValidationError, match="wrist_position_source"):
        BenchConfig(wrist_position_source="camera")
    assert (
        fx.wrist_source({"sensor_model": "ideal"}) == "em" and fx.wrist_source({"sensor_model": "realistic"}) == "robot"
    )
    assert fx.wrist_source({"sensor_model": "realistic", "wrist_source": "em"}) == "em"
    geo = BenchGeometry.from_config(BenchConfig())
    offsets = {}
    for src in ("em", "robot"):
        cfg = BenchConfig(sensor_errors=REALISTIC_MINIBIRD, wrist_position_source=src)
        sub = SyntheticSubject(
            sample_traits(np.random.default_rng(1)),
            np.random.default_rng(101),
            surface_center=geo.surface_center,
            normal_out=geo.normal_out,
            e_lateral=geo.e_lateral,
            e_vertical=geo.e_vertical,
        )
        log = run_flexion_trial("straight_track", sub, np.random.default_rng(2), duration_s=4.0, cfg=cfg)
        dm = np.array([geo.depth(p) for p in log.p_tip_measured])
        dd = np.array([geo.depth(p) for p in log.p_tip_desired])
        on_wall = (dd > cfg.wall_depth_m - 1e-6) & (log.t_s > 2.0)
        assert on_wall.sum() > 100
        offsets[src] = float(np.mean((dm - dd)[on_wall]))
    # the robot's own wrist in eq. (1): the tracked tip converges onto the wall (to the noise)
    assert abs(offsets["robot"]) < 0.2e-3
    # the EM wrist (bias ~1 mm) re-added every update: a steady offset J b of the order of the bias
    assert abs(offsets["em"]) > 0.4e-3


def test_scalar_rodrigues_matches_the_rotation_matrix():
    from trocar.geometry import matrix_from_rotation_vector
    from trocar.sim.flexion.sensors import _rotate

    rng = np.random.default_rng(7)
    for _ in range(50):
        w = rng.normal(0.0, 10.0 ** rng.uniform(-14, 0), 3)
        v = rng.normal(size=3)
        assert np.allclose(_rotate(w, v), matrix_from_rotation_vector(w) @ v, atol=1e-14)
