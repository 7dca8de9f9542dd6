"""The flexion bench: geometry from the paper's numbers, the silicone, the EM sensors, faults, a closed-loop trial."""

import dataclasses
import math

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.sim.flexion.bench import run_flexion_trial
from trocar.sim.flexion.operator import (
    WILLIAMS_SQUARE_4,
    SeenTip,
    SubjectTraits,
    SyntheticSubject,
    controller_order,
    sample_traits,
)
from trocar.sim.flexion.plant import BenchConfig, BenchGeometry, PortFriction, SensorFault, SiliconeTarget
from trocar.sim.flexion.rod_sensors import RodAndSensors, ServoWrist

CFG = BenchConfig()
GEO = BenchGeometry.from_config(CFG)


def test_geometry_uses_the_papers_distances():
    assert GEO.p_port[0] == pytest.approx(0.460)
    assert GEO.surface_center[0] == pytest.approx(0.740)
    # straight rod from the nominal wrist through the port reaches the surface centre, 600 mm long
    u = (GEO.p_port - GEO.p_wrist_nominal) / np.linalg.norm(GEO.p_port - GEO.p_wrist_nominal)
    assert np.allclose(GEO.p_wrist_nominal + 0.6 * u, GEO.surface_center, atol=1e-12)
    assert math.degrees(math.asin(-u[2])) == pytest.approx(30.0)
    assert GEO.depth(GEO.surface_center + np.array([0.004, 0.0, 0.0])) == pytest.approx(0.004)
    assert CFG.EI == pytest.approx(0.30397, rel=1e-4)
    with pytest.raises(ValidationError, match="within reach"):
        BenchGeometry.from_config(BenchConfig(silicone_x_m=1.2))


def test_silicone_holds_then_tears():
    sil = SiliconeTarget(CFG, GEO)
    assert sil.load().stiffness == 0.0  # outside: no force
    p_in = GEO.surface_center + np.array([0.002, 0.0, 0.0])  # 2 mm deep
    sil.update(p_in)
    ld = sil.load()
    # k = 2 E r / (1 - nu^2) + 3 E d = 10.8 + 20.4 N/m at 2 mm
    assert ld.stiffness == pytest.approx(2 * 3400 * 1.19e-3 / 0.75 + 3 * 3400 * 0.002, rel=1e-9)
    assert np.allclose(ld.anchor, GEO.surface_center)  # entered at the surface point above the tip
    sil.update(p_in + np.array([0.0, 0.003, 0.0]))  # 3.6 mm from the anchor: within 2 r_tear, anchor stays
    assert np.allclose(sil.anchor, GEO.surface_center)
    p_far = p_in + np.array([0.0, 0.02, 0.0])
    sil.update(p_far)  # torn: anchor dragged to 2 r_tear behind the tip
    assert np.linalg.norm(p_far - sil.anchor) == pytest.approx(2 * CFG.tear_distance_m)
    sil.update(GEO.surface_center - np.array([0.001, 0.0, 0.0]))  # out again
    assert sil.anchor is None and sil.load().stiffness == 0.0


def test_sensors_have_the_papers_noise_and_offset():
    rng = np.random.default_rng(0)
    sil = SiliconeTarget(CFG, GEO)
    rs = RodAndSensors(BenchConfig(include_gravity=False), GEO, sil, rng)
    samples = [rs.step(0.0, ServoWrist(GEO.p_wrist_nominal)) for _ in range(400)]
    true_tip = samples[0].p_tip_true_world
    assert np.allclose(true_tip, GEO.surface_center, atol=1e-7)  # straight weightless rod, no contact
    e = np.array([s.p_wrist_world - GEO.p_wrist_nominal for s in samples])
    assert np.sqrt(np.mean(np.sum(e**2, axis=1))) == pytest.approx(0.13e-3, rel=0.1)
    u = (GEO.p_port - GEO.p_wrist_nominal) / np.linalg.norm(GEO.p_port - GEO.p_wrist_nominal)
    ang = np.array([math.acos(min(1.0, float(s.wrist_direction_world @ u))) for s in samples])
    # 3-D rms rotation 0.56 mrad -> the tangent's angular error is rms sqrt(2/3) of it
    assert np.sqrt(np.mean(ang**2)) == pytest.approx(0.00056 * math.sqrt(2 / 3), rel=0.12)
    # the tracked tip: sensor 20 mm from the tip plus 20 mm along its tangent
    tip_err = np.array([s.p_tip_world - true_tip for s in samples])
    assert np.linalg.norm(tip_err.mean(axis=0)) < 3e-5


def test_injected_faults():
    rng = np.random.default_rng(1)
    faults = (
        SensorFault("nan", 0.1, 0.2),
        SensorFault("freeze", 0.3, 0.4),
        SensorFault("gap", 0.5, 0.6),
        SensorFault("wrist_spike", 0.7, 0.8, 0.02),
    )
    rs = RodAndSensors(CFG, GEO, SiliconeTarget(CFG, GEO), rng, faults)
    s0 = rs.step(0.05, ServoWrist(GEO.p_wrist_nominal))
    assert np.isnan(rs.step(0.15, ServoWrist(GEO.p_wrist_nominal)).p_tip_world).all()
    a = rs.step(0.25, ServoWrist(GEO.p_wrist_nominal))
    fr = rs.step(0.35, ServoWrist(GEO.p_wrist_nominal))
    assert np.array_equal(fr.p_tip_world, a.p_tip_world) and fr.t_tip_s == 0.35
    b = rs.step(0.45, ServoWrist(GEO.p_wrist_nominal))
    gp = rs.step(0.55, ServoWrist(GEO.p_wrist_nominal))
    assert np.array_equal(gp.p_tip_world, b.p_tip_world) and gp.t_tip_s == 0.45
    sp = rs.step(0.75, ServoWrist(GEO.p_wrist_nominal))
    assert sp.p_wrist_world[1] - GEO.p_wrist_nominal[1] == pytest.approx(0.02, abs=1e-3)
    assert s0.t_tip_s == 0.05
    with pytest.raises(ValidationError, match="kind"):
        SensorFault("smoke", 0.0, 1.0)


def test_rod_block_refuses_a_non_finite_wrist_and_reset_replays_a_fresh_run():
    """The block's contract: its initial output, the refused NaN servo wrist, and a reset that puts back the silicone
    as given, the generator (noise and mounting draws), the port friction and the latency queue."""
    cfg = BenchConfig(port_friction_coefficient=0.2, tracker_latency_s=1 / 144.0, sensor_misalignment_rad=0.003)
    faults = (SensorFault("freeze", 0.02, 0.05),)
    push = np.array([1e-3, 0.0, 0.0])  # 1 mm per tick toward the silicone: the tip embeds and the anchor moves

    def run(rs):
        return [rs.step(k / 144.0, ServoWrist(GEO.p_wrist_nominal + k * push)) for k in range(12)]

    sil = SiliconeTarget(cfg, GEO)
    rs = RodAndSensors(cfg, GEO, sil, np.random.default_rng(3), faults)
    assert rs.rate_hz == cfg.sensor_rate_hz
    init = rs.initial_output()
    assert not init.solved and init.t_wrist_s == -math.inf and np.isnan(init.p_tip_world).all()
    first = run(rs)
    assert rs.silicone is sil and sil.anchor is not None  # the block updates the silicone it was given
    assert first[-1].tip_force_n > 0.0 and first[0].t_tip_s == first[1].t_tip_s == 0.0  # latency: one period
    rs.reset()
    assert rs.silicone is not sil and rs.silicone.anchor is None and rs.solution is None and rs.not_converged == 0
    again = run(rs)
    fresh = run(RodAndSensors(cfg, GEO, SiliconeTarget(cfg, GEO), np.random.default_rng(3), faults))
    for x, y, z in zip(first, again, fresh):
        for f in dataclasses.fields(x):
            a, b, c = (getattr(o, f.name) for o in (x, y, z))
            assert np.array_equal(a, b, equal_nan=True) and np.array_equal(a, c, equal_nan=True), f.name
    with pytest.raises(ValidationError, match="p_wrist_servo_world"):
        rs.step(1.0, ServoWrist(np.array([np.nan, 0.0, 0.0])))


def _subject(seed=0):
    tr = sample_traits(np.random.default_rng(seed))
    return SyntheticSubject(
        tr,
        np.random.default_rng(seed + 100),
        surface_center=GEO.surface_center,
        normal_out=GEO.normal_out,
        e_lateral=GEO.e_lateral,
        e_vertical=GEO.e_vertical,
    )


def test_subject_digs_inside_the_circle_beyond_the_wall():
    sub = _subject()
    pts = np.array([sub.step(k / 144.0, SeenTip(GEO.surface_center)).p_master_world for k in range(144 * 20)])
    lat = np.array([GEO.lateral(p) for p in pts])
    depth = np.array([GEO.depth(p) for p in pts])
    assert np.max(np.hypot(lat[:, 0], lat[:, 1])) < 0.020 + 0.02  # path within the circle plus the correction bound
    assert np.max(np.hypot(lat[:, 0], lat[:, 1])) > 0.003  # it moves around
    assert np.mean(depth > 0.006) > 0.5  # mostly pressing beyond the wall
    assert depth[0] < 0.0  # starts in front of the surface


def test_traits_and_counterbalancing():
    t = sample_traits(np.random.default_rng(3))
    assert isinstance(t, SubjectTraits) and 0.010 <= t.speed_m_s <= 0.030
    ctrls = ("a", "b", "c", "d")
    orders = [controller_order(s, ctrls) for s in range(4)]
    for pos in range(4):  # each controller once in every position
        assert sorted(o[pos] for o in orders) == list(ctrls)
    pairs = {(o[i], o[i + 1]) for o in orders for i in range(3)}
    assert len(pairs) == 12  # each ordered pair of neighbours exactly once (Williams)
    assert controller_order(5, ctrls) == orders[1]
    assert WILLIAMS_SQUARE_4[0] == (0, 1, 3, 2)
    with pytest.raises(ValidationError, match="4 controllers"):
        controller_order(0, ("a", "b"))


@pytest.mark.parametrize(
    "faults", [(), (SensorFault("nan", 1.0, 1.1), SensorFault("gap", 1.5, 1.6), SensorFault("freeze", 2.0, 2.1))]
)
def test_closed_loop_trial_tracks_and_falls_back(faults):
    log = run_flexion_trial("flex_track", _subject(1), np.random.default_rng(2), duration_s=3.0, faults=faults)
    assert len(log.t_s) == pytest.approx(3.0 * 144, abs=2)
    assert log.rod_not_converged == 0
    assert log.safety_state_final == "ENABLED"
    # the tracked controller keeps the true tip within a few mm of its (fixture-adjusted) command
    err = np.linalg.norm(log.p_tip_true - log.p_tip_desired, axis=1)
    assert np.median(err[144:]) < 5e-3
    if faults:
        # NaN (14 updates) + gap (from 30 ms on: ~10) + freeze (from the 3rd repeat: ~12)
        assert 25 <= log.fallbacks.get("tip_invalid", 0) <= 45
    else:
        assert log.fallbacks.get("tip_invalid", 0) == 0


# ---------------------------------------------------------------------------------- tracker model, port friction


def test_port_friction_sticks_then_slips_with_hysteresis():
    """Coulomb stick-slip: the servo moves toward the port in 3 um steps; the friction limit mu N / k is 10 um."""
    port = np.zeros(3)
    pf = PortFriction(0.2, 1000.0)  # mu N / k = 0.2 * 0.05 / 1000 = 10 um
    N = np.array([0.0, 0.05, 0.0])  # the port's normal force (normal to the rod along x)
    servo = np.array([-0.3, 0.0, 0.0])
    deltas, stuck = [], []
    for _ in range(12):  # toward the port (a decreases)
        w = pf.wrist(servo, port)
        deltas.append(pf.delta_m)
        stuck.append(pf.sticking)
        pf.update(float(np.linalg.norm(port - w)), N, w, port)  # an inextensible straight rod: a = |port - wrist|
        servo = servo + np.array([3e-6, 0.0, 0.0])
    # first tick: rests; then 3, 6, 9 um stuck (the wrist stays), then it slips with delta = -10 um
    assert deltas[0] == 0.0
    assert np.allclose(deltas[1:4], [-3e-6, -6e-6, -9e-6], atol=1e-12) and all(stuck[1:4])
    assert not any(stuck[4:]) and np.allclose(deltas[4:], -10e-6, atol=1e-12)
    # reverse: the rod stays stuck until the servo has moved back 20 um (from -10 um to +10 um)
    servo = servo - np.array([3e-6, 0.0, 0.0])
    back = []
    for _ in range(9):
        servo = servo - np.array([3e-6, 0.0, 0.0])
        w = pf.wrist(servo, port)
        back.append((pf.delta_m, pf.sticking))
        pf.update(float(np.linalg.norm(port - w)), N, w, port)
    assert [s for _, s in back[:6]] == [True] * 6 and not back[7][1]
    assert back[7][0] == pytest.approx(10e-6, abs=1e-12)


def test_bench_port_friction_bounds_the_wrist_and_off_is_todays_bench():
    cfg0 = BenchConfig(include_gravity=True, rod_inclination_deg=0.0)
    cfg = BenchConfig(
        include_gravity=True, rod_inclination_deg=0.0, port_friction_coefficient=0.3, wrist_axial_stiffness_n_m=3500.0
    )
    geo = BenchGeometry.from_config(cfg)
    u = (geo.p_port - geo.p_wrist_nominal) / np.linalg.norm(geo.p_port - geo.p_wrist_nominal)
    a = RodAndSensors(cfg0, geo, SiliconeTarget(cfg0, geo), np.random.default_rng(1))
    b = RodAndSensors(cfg, geo, SiliconeTarget(cfg, geo), np.random.default_rng(1))
    assert a.friction is None and b.friction is not None
    path = (
        [0.2e-3 * k for k in range(20)] + [0.2e-3 * 19] * 10 + [0.2e-3 * (19 - k) for k in range(1, 20)]
    )  # push, hold, pull back
    stuck = []
    for k, x in enumerate(path):
        s = geo.p_wrist_nominal + x * u
        ea, eb = a.step(k / 144.0, ServoWrist(s)), b.step(k / 144.0, ServoWrist(s))
        assert np.array_equal(ea.p_wrist_true_world, s) and np.array_equal(ea.p_wrist_servo_world, s)
        dev = eb.p_wrist_true_world - eb.p_wrist_servo_world
        assert np.linalg.norm(np.cross(dev, u)) < 1e-12  # the wrist yields along the rod only
        assert (
            abs(b.friction.delta_m) <= 0.3 * 0.3 / 3500.0 + 1e-12
        )  # the normal force here is the rod's weight share (< 0.3 N)
        if k > 1 and not eb.port_sticking:  # slipping: the servo's spring carries exactly mu N (of the previous solve)
            assert abs(float(dev @ u)) == pytest.approx(abs(b.friction.delta_m), rel=1e-9)
            assert abs(b.friction.delta_m) > 0.0
        stuck.append(eb.port_sticking)
    # moving: slips every tick; holding still: it settles (the normal force relaxes by nanonewtons, a few
    # nanometre slips) and sticks
    assert not any(stuck[2:20]) and all(stuck[24:30])
    assert not any(stuck[31:])  # 0.2 mm per tick back is more than the 2 mu N / k the reversal needs


def test_tracker_latency_delivers_the_measurement_of_n_periods_ago():
    cfg0 = BenchConfig(include_gravity=False)
    cfg2 = BenchConfig(include_gravity=False, tracker_latency_s=2 / 144.0)
    assert cfg2.latency_periods == 2
    a = RodAndSensors(cfg0, GEO, SiliconeTarget(cfg0, GEO), np.random.default_rng(5))
    b = RodAndSensors(cfg2, GEO, SiliconeTarget(cfg2, GEO), np.random.default_rng(5))
    u = np.array([0.0, 1.0, 0.0])
    sa, sb = [], []
    for k in range(8):
        w = GEO.p_wrist_nominal + 1e-3 * k * u
        sa.append(a.step(k / 144.0, ServoWrist(w)))
        sb.append(b.step(k / 144.0, ServoWrist(w)))
    for k in range(2, 8):
        assert np.array_equal(sb[k].p_tip_world, sa[k - 2].p_tip_world) and np.array_equal(
            sb[k].p_wrist_world, sa[k - 2].p_wrist_world
        )
        assert sb[k].t_tip_s == pytest.approx((k - 2) / 144.0) and sb[k].t_wrist_s == sb[k].t_tip_s
        assert np.array_equal(sb[k].p_tip_true_world, sa[k].p_tip_true_world)  # the truth is now
    with pytest.raises(ValidationError, match="tracker_latency_s"):
        BenchConfig(tracker_latency_s=0.05)
    with pytest.raises(ValidationError, match="noise_axes"):
        BenchConfig(noise_axes="2d")


def test_noise_per_axis_is_sqrt3_larger_than_3d():
    cfg = BenchConfig(include_gravity=False, noise_axes="per_axis")
    rs = RodAndSensors(cfg, GEO, SiliconeTarget(cfg, GEO), np.random.default_rng(0))
    e = np.array(
        [rs.step(0.0, ServoWrist(GEO.p_wrist_nominal)).p_wrist_world - GEO.p_wrist_nominal for _ in range(600)]
    )
    assert np.sqrt(np.mean(e**2, axis=0)) == pytest.approx(np.full(3, 0.13e-3), rel=0.12)  # each axis 0.13 mm rms


def test_the_papers_horizontal_rod_puts_the_wrist_at_140_mm():
    g = BenchGeometry.from_config(BenchConfig(rod_inclination_deg=0.0))
    assert np.allclose(g.p_wrist_nominal, [0.140, 0.0, 0.0], atol=1e-12)  # a = 320 mm, b = 280 mm
    assert np.linalg.norm(g.p_port - g.p_wrist_nominal) == pytest.approx(0.320)
    assert np.linalg.norm(g.surface_center - g.p_port) == pytest.approx(0.280)
