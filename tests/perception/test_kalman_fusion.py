"""ToolKalmanFilter: equivalence with filterpy, gating, offset recovery, bad input, properties."""

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st

from trocar.errors import ValidationError
from trocar.perception.kalman import (
    H_KINEMATICS,
    H_VISION,
    ToolKalmanFilter,
    chi2_gate,
    process_noise,
    transition_matrix,
)

OFFSET = np.array([0.0, 5e-3, 0.0])


def _truth(t):
    return np.array([0.01 * math.sin(2.0 * t), 0.008 * math.cos(1.3 * t), 0.12 + 0.005 * math.sin(0.7 * t)])


def _events(rng, duration=3.0):
    """Merged, time-ordered kinematic (100 Hz, jittered) and vision (30 Hz) measurements."""
    ev = []
    for k in range(int(duration * 100)):
        t = 0.01 * k + rng.uniform(0, 0.002)
        ev.append((t, "kinematics", _truth(t) + OFFSET + rng.normal(0, 3e-4, 3)))
    for k in range(int(duration * 30)):
        t = k / 30.0 + 0.004
        ev.append((t, "vision", _truth(t) + rng.normal(0, 2e-4, 3)))
    ev.sort(key=lambda e: e[0])
    return ev


def test_same_estimates_as_filterpy_to_1e9():
    rng = np.random.default_rng(1)
    kf = ToolKalmanFilter(_truth(0.0) + OFFSET, gate_probability=1.0, q_acc=0.02, q_bias=1e-9)
    ref = KalmanFilter(dim_x=9, dim_z=3)
    ref.x = kf.x.copy()
    ref.P = kf.P.copy()
    t_prev = 0.0
    n = 0
    for t, src, z in _events(rng):
        # a per-measurement, anisotropic R (stereo depth noise larger than lateral)
        R = np.diag([4e-8, 4e-8, 4e-7]) if src == "vision" else np.eye(3) * 9e-8
        R[0, 2] = R[2, 0] = 1e-8
        res = kf.update_vision(t, z, R) if src == "vision" else kf.update_kinematics(t, z, R)
        dt = t - t_prev
        t_prev = t
        ref.predict(F=transition_matrix(dt), Q=process_noise(dt, kf.q_acc, kf.q_bias))
        ref.update(z, R=R, H=H_VISION if src == "vision" else H_KINEMATICS)
        assert res.accepted
        assert res.mahalanobis2 == pytest.approx(ref.mahalanobis**2, rel=1e-9, abs=1e-9)
        n += 1
    assert n == 390
    # relative: the variances are 1e-9..1e-7 m^2, so an absolute 1e-9 would accept 60 % errors
    np.testing.assert_allclose(kf.x, ref.x.ravel(), rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(kf.P, ref.P, rtol=1e-9, atol=1e-20)


def test_process_model_matches_the_constant_velocity_closed_form():
    """F and Q checked independently of the module (the filterpy comparison reuses them)."""
    dt, q_acc, q_bias = 0.01, 0.02, 1e-9
    F = transition_matrix(dt)
    assert np.allclose(F[:3, 3:6], dt * np.eye(3)) and np.allclose(np.diag(F), 1.0)
    assert np.count_nonzero(F - np.eye(9)) == 3
    Q = process_noise(dt, q_acc, q_bias)
    # white-acceleration model: [dt^3/3, dt^2/2; dt^2/2, dt] * q per axis (q = PSD of acceleration)
    assert Q[0, 0] == pytest.approx(q_acc * dt**3 / 3)
    assert Q[0, 3] == pytest.approx(q_acc * dt**2 / 2) and Q[3, 3] == pytest.approx(q_acc * dt)
    assert Q[6, 6] == pytest.approx(q_bias * dt) and Q[0, 6] == 0.0
    assert np.allclose(Q, Q.T) and np.all(np.linalg.eigvalsh(Q) >= -1e-30)


def test_recovers_5mm_offset_and_beats_both_sources():
    rng = np.random.default_rng(2)
    kf = ToolKalmanFilter(_truth(0.0) + OFFSET, r_kinematics=3e-4, r_vision=2e-4, q_acc=0.01)
    err = []
    for t, src, z in _events(rng, 6.0):
        (kf.update_vision if src == "vision" else kf.update_kinematics)(t, z)
        if t > 3.0:
            err.append(np.linalg.norm(kf.p_m - _truth(t)))
    assert np.linalg.norm(kf.b_m - OFFSET) < 3e-4
    # below the better sensor's 3-D noise (vision: sqrt(3) * 0.2 mm = 0.35 mm)
    assert np.sqrt(np.mean(np.square(err))) < 0.9 * math.sqrt(3) * 2e-4
    assert kf.n_rejected["vision"] <= 2


def test_asynchronous_1khz_kinematics_144hz_em_30hz_vision():
    rng = np.random.default_rng(8)
    ev = [(k / 1000.0, "kinematics", None) for k in range(3000)]
    ev += [(k / 144.0 + 0.0013, "em", None) for k in range(int(3 * 144))]
    ev += [(k / 30.0 + 0.0071, "vision", None) for k in range(90)]
    ev.sort(key=lambda e: e[0])
    kf = ToolKalmanFilter(_truth(0.0) + OFFSET, r_kinematics=3e-4, r_vision=2e-4, q_acc=0.02)
    R_em = np.eye(3) * (5e-4) ** 2
    err = []
    for t, src, _ in ev:
        if src == "kinematics":
            kf.update_kinematics(t, _truth(t) + OFFSET + rng.normal(0, 3e-4, 3))
        elif src == "em":
            assert kf.update_tracker(t, _truth(t) + rng.normal(0, 5e-4, 3), R_em, "em").t_s == t
        else:
            kf.update_vision(t, _truth(t) + rng.normal(0, 2e-4, 3))
        if t > 1.5:
            err.append(np.linalg.norm(kf.p_m - _truth(t)))
    # a 0.999 gate rejects about 1 in 1000 inliers
    assert kf.n_accepted["kinematics"] >= 2990 and kf.n_accepted["em"] >= 420 and kf.n_accepted["vision"] >= 88
    assert np.linalg.norm(kf.b_m - OFFSET) < 2e-4
    assert np.sqrt(np.mean(np.square(err))) < 2e-4
    with pytest.raises(ValidationError, match="Expected R"):
        kf.update_tracker(kf.t_s, np.zeros(3), None)


def test_outlier_rejected_not_averaged_in():
    rng = np.random.default_rng(3)
    kf = ToolKalmanFilter(_truth(0.0) + OFFSET)
    for t, src, z in _events(rng, 2.0):
        (kf.update_vision if src == "vision" else kf.update_kinematics)(t, z)
    twin = ToolKalmanFilter(np.zeros(3))
    twin._x, twin._P, twin._t = kf.x, kf.P, kf.t_s
    t = kf.t_s + 0.01
    res = kf.update_vision(t, _truth(t) + np.array([0.02, 0.0, 0.0]))  # 20 mm off: a wrong match
    assert not res.accepted and res.reason == "gated" and res.mahalanobis2 > chi2_gate(0.999)
    twin.predict(t)
    np.testing.assert_array_equal(kf.x, twin.x)  # only the prediction happened
    np.testing.assert_array_equal(kf.P, twin.P)
    assert kf.n_rejected["vision"] >= 1


def test_bad_input_rejected_or_raises_without_touching_state():
    kf = ToolKalmanFilter(np.array([0.0, 0.0, 0.1]), t0_s=1.0)
    x0, P0 = kf.x, kf.P
    assert kf.update_vision(1.1, [np.nan, 0, 0.1]).reason == "non_finite"
    assert kf.update_kinematics(1.1, [0, np.inf, 0.1]).reason == "non_finite"
    assert kf.update_vision(0.5, [0, 0, 0.1]).reason == "stale"
    assert kf.update_vision(5.0, [0, 0, 0.1]).reason == "future"
    np.testing.assert_array_equal(kf.x, x0)
    np.testing.assert_array_equal(kf.P, P0)
    assert kf.t_s == 1.0
    with pytest.raises(ValidationError, match=r"z_m with shape \(3,\), got \(2,\)"):
        kf.update_vision(1.1, [0.0, 0.1])
    with pytest.raises(ValidationError, match="t_s to be finite"):
        kf.update_kinematics(float("nan"), [0, 0, 0.1])
    with pytest.raises(ValidationError, match="positive definite"):
        kf.update_kinematics(1.1, [0, 0, 0.1], R=-np.eye(3))
    with pytest.raises(ValidationError, match="symmetric"):
        kf.update_kinematics(1.1, [0, 0, 0.1], R=np.eye(3) + np.triu(np.ones((3, 3)), 1))
    with pytest.raises(ValidationError, match="time runs forward"):
        kf.predict(0.9)
    with pytest.raises(ValidationError, match="p0_m with shape"):
        ToolKalmanFilter([0.0, 1.0])
    with pytest.raises(ValidationError, match="sigma_b0_m > 0"):
        ToolKalmanFilter(np.zeros(3), sigma_b0_m=0.0)
    np.testing.assert_array_equal(kf.x, x0)


def test_singular_innovation_rejected():
    kf = ToolKalmanFilter(np.zeros(3), sigma_p0_m=1e-30, sigma_v0_m_s=1e-30, sigma_b0_m=1e-30, q_acc=0.0, q_bias=0.0)
    x0 = kf.x
    res = kf.update_vision(0.0, np.zeros(3), R=np.diag([1.0, 1.0, 1e-40]))  # numerically singular S
    assert res.reason == "singular" and not res.accepted
    assert np.all(np.isfinite(kf.P))
    np.testing.assert_array_equal(kf.x, x0)


_meas = st.tuples(
    st.floats(-0.02, 0.05),  # dt (negative: an out-of-order timestamp)
    st.sampled_from(["vision", "kinematics"]),
    st.lists(st.one_of(st.floats(-1.0, 1.0), st.sampled_from([np.nan, np.inf, -np.inf, 1e6])), min_size=3, max_size=3),
    st.floats(-12, 2),  # log10 of the R scale
)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(_meas, min_size=1, max_size=40))
def test_property_covariance_stays_finite_symmetric_psd(seq):
    kf = ToolKalmanFilter(np.array([0.0, 0.0, 0.1]))
    t = 0.0
    for dt, src, z, logr in seq:
        t += dt
        R = np.eye(3) * 10.0**logr
        (kf.update_vision if src == "vision" else kf.update_kinematics)(t, z, R)
        P = kf.P
        assert np.all(np.isfinite(P)) and np.all(np.isfinite(kf.x))
        np.testing.assert_array_equal(P, P.T)
        assert np.linalg.eigvalsh(P)[0] > -1e-12 * max(1.0, np.abs(P).max())


def test_fusion_estimator_in_a_diagram():
    """100 Hz kinematics and 30 Hz vision (seeded sensors) into the event-driven estimator: each
    sample fused once, the 5 mm kinematic offset recovered, the tip tracked."""
    from dataclasses import dataclass

    from trocar.perception import FusionEstimator
    from trocar.system import DiagramBuilder, LeafSystem, Record, SimulatedClock

    @dataclass(frozen=True)
    class Sample(Record):
        p_world: np.ndarray
        t_s: float

    class Sensor(LeafSystem):
        Outputs = Sample

        def __init__(self, rng, rate_hz, offset, sigma):
            self.rng, self.rate_hz, self.offset, self.sigma = rng, rate_hz, offset, sigma

        def initial_output(self):
            return Sample(np.full(3, np.nan), -np.inf)

        def reset(self):
            pass

        def step(self, t, inputs):
            return Sample(_truth(t) + self.offset + self.rng.normal(0, self.sigma, 3), t)

    rng = np.random.default_rng(12)
    fusion = FusionEstimator(ToolKalmanFilter(_truth(0.0) + OFFSET, r_kinematics=3e-4, q_acc=0.01), em=False)
    b = DiagramBuilder()
    b.add("kin", Sensor(rng, 100.0, OFFSET, 3e-4))
    b.add("cam", Sensor(rng, 30.0, np.zeros(3), 2e-4))
    b.add("fusion", fusion)
    b.connect("kin.p_world", "fusion.p_kinematics_world")
    b.connect("kin.t_s", "fusion.t_kinematics_s")
    b.connect("cam.p_world", "fusion.p_vision_world")
    b.connect("cam.t_s", "fusion.t_vision_capture_s")
    b.fix_input("fusion.R_vision_m2", np.eye(3) * 4e-8)
    d = b.build()
    SimulatedClock(d, 1000.0).run(4.0)
    assert fusion.accepted["kinematics"] + fusion.rejected["kinematics"] == 400
    assert fusion.accepted["vision"] + fusion.rejected["vision"] == 120
    out = d.output("fusion")
    assert np.linalg.norm(out.offset_world - OFFSET) < 3e-4
    assert np.linalg.norm(out.p_tip_world - _truth(out.t_filter_s)) < 1e-3
    with pytest.raises(ValidationError, match="ToolKalmanFilter"):
        FusionEstimator(object())


def _deliver(kf, t, kind, z):
    return kf.update_kinematics(t, z) if kind == "kinematics" else kf.update_vision(t, z)


@pytest.mark.parametrize("gate", [1.0, 0.999])
def test_out_of_sequence_vision_equals_in_order_processing(gate):
    """Vision delivered 40 ms after capture (while kinematics advance the filter) gives the estimates
    of the filter that had every measurement in time order."""
    ev = _events(np.random.default_rng(5))
    ev.append((1.5004, "vision", _truth(1.5) + np.array([0.02, 0.0, 0.0])))  # an outlier, gated the same way
    ev.sort(key=lambda e: e[0])
    kw = dict(gate_probability=gate, q_acc=0.02, q_bias=1e-8)
    ordered = ToolKalmanFilter(_truth(0.0) + OFFSET, **kw)
    late = ToolKalmanFilter(_truth(0.0) + OFFSET, history_s=0.1, **kw)
    latency = 0.040
    arrivals = sorted(
        [(t + (latency if kind == "vision" else 0.0), t, kind, z) for t, kind, z in ev], key=lambda a: a[0]
    )
    res_ordered = {(t, kind): _deliver(ordered, t, kind, z).reason for t, kind, z in ev}
    res_late = {}
    checks = 0
    for _t_arr, t, kind, z in arrivals:
        res_late[(t, kind)] = _deliver(late, t, kind, z).reason
    # the final states agree, and so do the per-measurement outcomes
    ordered.predict(max(ordered.t_s, late.t_s))
    late.predict(ordered.t_s)
    np.testing.assert_allclose(late.x, ordered.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(late.P, ordered.P, rtol=0, atol=1e-15)
    assert res_late == res_ordered
    assert late.n_out_of_sequence == sum(1 for _, kind, _ in ev if kind == "vision")
    assert late.n_accepted == ordered.n_accepted and late.n_rejected == ordered.n_rejected
    if gate < 1.0:
        assert res_ordered[(1.5004, "vision")] == "gated"
    # mid-sequence agreement: replaying a prefix
    for cut in (50, 200):
        a = ToolKalmanFilter(_truth(0.0) + OFFSET, **kw)
        b = ToolKalmanFilter(_truth(0.0) + OFFSET, history_s=0.1, **kw)
        t_cut = arrivals[cut][0]
        for t, kind, z in ev:
            if t + (latency if kind == "vision" else 0.0) <= t_cut:
                _deliver(a, t, kind, z)
        for _t_arr, t, kind, z in arrivals[: cut + 1]:
            _deliver(b, t, kind, z)
        a.predict(max(a.t_s, b.t_s))
        b.predict(a.t_s)
        np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-12)
        checks += 1
    assert checks == 2


def test_out_of_sequence_beyond_the_history_or_without_one_is_stale():
    kf = ToolKalmanFilter(np.zeros(3), history_s=0.05)
    for k in range(1, 101):
        assert kf.update_kinematics(0.001 * k, np.zeros(3)).accepted
    assert kf.update_vision(0.06, np.zeros(3)).accepted  # 40 ms late: inside the history
    res = kf.update_vision(0.03, np.zeros(3))  # 70 ms late: beyond it
    assert (res.accepted, res.reason) == (False, "stale")
    assert kf.t_s == pytest.approx(0.1)
    plain = ToolKalmanFilter(np.zeros(3))
    plain.update_kinematics(0.1, np.zeros(3))
    assert plain.update_vision(0.09, np.zeros(3)).reason == "stale"
    with pytest.raises(ValidationError, match="history_s"):
        ToolKalmanFilter(np.zeros(3), history_s=-1.0)
