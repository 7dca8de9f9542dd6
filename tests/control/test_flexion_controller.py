"""FlexionTipController: the four variants of Fig. 3, eq. (1)-(2), and its fallbacks and holds."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trocar.control import FALLBACKS, JacobianTipController, TipControlInputs
from trocar.control.flexion import (
    VARIANTS,
    FlexionControlInputs,
    FlexionTipController,
    controller_for_variant,
)
from trocar.errors import ValidationError
from trocar.instruments import FlexibleShaft, RigidShaft, flexural_rigidity
from trocar.instruments.elastica import elastica_measurements, solve_elastica

L = 0.6
EI = flexural_rigidity(193e9, 2.38e-3)
P_PORT = np.array([0.46, 0.0, 0.0])
P_WRIST = np.array([0.22, 0.0, 0.139])


def _R_from_chord(p_w, p_t_dir, bend_dir):
    x = p_t_dir / np.linalg.norm(p_t_dir)
    y = bend_dir - (bend_dir @ x) * x
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])


def _bent(port_force=0.25, a=0.28):
    """Exact elastica of the paper's rod placed in the world: measurements and the true tip."""
    sol = solve_elastica(L, EI, a, port_force)
    R = _R_from_chord(
        P_WRIST, np.array([np.cos(np.radians(30)), 0.0, -np.sin(np.radians(30))]), np.array([0.0, 0.0, 1.0])
    )
    m = elastica_measurements(sol, P_WRIST, R)
    return sol, m


def _inputs(m, target, **kw):
    base = dict(
        p_tip_desired_world=target,
        p_wrist_world=m.p_wrist,
        wrist_direction_world=m.wrist_direction,
        p_port_world=m.p_port,
        p_tip_measured_world=m.p_tip,
        tip_direction_world=m.tip_direction,
        t_wrist_sample_s=0.0,
        t_tip_sample_s=0.0,
    )
    base.update(kw)
    return FlexionControlInputs(**base)


def test_straight_calculate_equals_the_lead_controller():
    ours = FlexionTipController(L, EI, gain=0.7, max_wrist_step_m=2e-3)
    ref = JacobianTipController(RigidShaft(L), gain=0.7, max_wrist_step_m=2e-3)
    target = RigidShaft(L).tip_position(P_WRIST, P_PORT) + np.array([0.001, -0.002, 0.0015])
    a = ours.step(0.0, FlexionControlInputs(target, P_WRIST, None, P_PORT))
    b = ref.update(TipControlInputs(target, P_WRIST, P_PORT))
    assert np.allclose(a.p_wrist_desired_world, b.p_wrist_desired_world, atol=1e-15)
    assert a.fallback == "" and not a.hold and a.shaft_model_used == "rigid"
    assert a.port_distance_m == pytest.approx(np.linalg.norm(P_PORT - P_WRIST), rel=1e-15)  # the straight rod's a


def test_variant_keys_map_to_model_and_source():
    for key, (shaft, source) in VARIANTS.items():
        c = controller_for_variant(key, L, EI)
        assert (c.shaft_model, c.tip_source, c.variant) == (shaft, source, key)
    with pytest.raises(ValidationError, match="variant"):
        controller_for_variant("flex_guess", L, EI)
    with pytest.raises(ValidationError, match="shaft_model"):
        FlexionTipController(L, EI, shaft_model="bendy")
    with pytest.raises(ValidationError, match="gain"):
        FlexionTipController(L, EI, gain=1.5)


def test_tip_used_in_eq_2_per_variant_on_an_exact_elastica():
    sol, m = _bent()
    true_tip = m.p_tip
    straight_tip = RigidShaft(L).tip_position(m.p_wrist, m.p_port)
    assert np.linalg.norm(straight_tip - true_tip) > 3e-3  # the flexion is several mm
    target = true_tip + np.array([0.0, 0.001, 0.0])
    out = {k: controller_for_variant(k, L, EI, max_wrist_step_m=1.0).step(0.0, _inputs(m, target)) for k in VARIANTS}
    assert np.allclose(out["straight_calculate"].p_tip_world, straight_tip)
    assert np.array_equal(out["straight_track"].p_tip_world, true_tip)
    assert np.array_equal(out["flex_track"].p_tip_world, true_tip)
    # Flex-Calculate: the model tip from the port fit lies within 0.05 mm of the true elastica tip
    assert np.linalg.norm(out["flex_calculate"].p_tip_world - true_tip) < 5e-5
    for k in ("flex_calculate", "flex_track"):
        assert out[k].shaft_model_used == "flexible" and out[k].fallback == ""
        assert out[k].port_distance_m == pytest.approx(0.28, abs=2e-3)


def test_flex_jacobian_step_lands_on_target_under_the_flex_model():
    sol, m = _bent()
    shaft = FlexibleShaft(L, EI)
    state = shaft.fit(m.p_wrist, m.wrist_direction, m.tip_direction, p_port=m.p_port)
    target = state.tip_position + np.array([0.0, 2e-4, -1e-4])
    c = controller_for_variant("flex_calculate", L, EI, max_wrist_step_m=1.0)
    out = c.step(0.0, _inputs(m, target))
    moved = shaft.tip_from_wrist(state, out.p_wrist_desired_world)
    assert np.linalg.norm(moved - target) < 2e-6  # first-order exact
    # the straight Jacobian misses by more on the same bent rod
    rigid = RigidShaft(L)
    c2 = controller_for_variant("straight_calculate", L, EI, max_wrist_step_m=1.0)
    out2 = c2.step(0.0, _inputs(m, rigid.tip_position(m.p_wrist, m.p_port) + np.array([0.0, 2e-4, -1e-4])))
    moved2 = shaft.tip_from_wrist(state, out2.p_wrist_desired_world)
    assert np.linalg.norm((moved2 - state.tip_position) - np.array([0.0, 2e-4, -1e-4])) > 5 * np.linalg.norm(
        moved - target
    )


def test_transpose_method_converges_on_the_rigid_shaft():
    rigid = RigidShaft(L)
    target = rigid.tip_position(P_WRIST, P_PORT) + np.array([0.004, -0.006, 0.003])
    c = FlexionTipController(L, EI, method="transpose", gain=1.0, max_wrist_step_m=1e-3)
    p_w = P_WRIST.copy()
    for _ in range(1000):
        p_w = c.step(0.0, FlexionControlInputs(target, p_w, None, P_PORT)).p_wrist_desired_world
    assert np.linalg.norm(rigid.tip_position(p_w, P_PORT) - target) < 1e-6


@pytest.mark.parametrize("fault", ["nan", "missing", "stale_100ms", "frozen"])
def test_tip_dropout_falls_back_to_straight_calculate(fault):
    sol, m = _bent()
    target = m.p_tip + np.array([0.0, 0.001, -0.001])
    ref = controller_for_variant("straight_calculate", L, EI).step(
        0.1, _inputs(m, target, t_wrist_sample_s=0.1, t_tip_sample_s=0.1)
    )
    for key in ("straight_track", "flex_calculate", "flex_track"):
        c = controller_for_variant(key, L, EI)
        if fault == "nan":
            out = c.step(
                0.1,
                _inputs(
                    m,
                    target,
                    p_tip_measured_world=np.array([np.nan, 0, 0]),
                    tip_direction_world=np.full(3, np.nan),
                    t_wrist_sample_s=0.1,
                ),
            )
        elif fault == "missing":
            out = c.step(
                0.1, _inputs(m, target, p_tip_measured_world=None, tip_direction_world=None, t_wrist_sample_s=0.1)
            )
        elif fault == "stale_100ms":
            out = c.step(0.1, _inputs(m, target, t_wrist_sample_s=0.1, t_tip_sample_s=0.0))
        else:
            outs = [c.step(0.1, _inputs(m, target, t_wrist_sample_s=0.1, t_tip_sample_s=0.1)) for _ in range(3)]
            assert outs[0].fallback == "" and outs[1].fallback == ""
            out = outs[2]
        assert out.fallback == "tip_invalid", (key, fault)
        assert (out.shaft_model_used, out.tip_source_used) == ("rigid", "calculated")
        assert not out.hold
        assert np.allclose(out.p_wrist_desired_world, ref.p_wrist_desired_world, atol=1e-15)


def test_port_fit_outside_the_shaft_falls_back_to_straight():
    sol, m = _bent()
    target = m.p_tip
    # tip tangent bent the "wrong" way: eq. (9) puts the port outside (0, L)
    bad_tip_dir = m.wrist_direction + 3.0 * (m.wrist_direction - m.tip_direction)
    bad_tip_dir /= np.linalg.norm(bad_tip_dir)
    for key, source, tdir, kw in (
        ("flex_track", "tracked", bad_tip_dir, dict(port_prior_sigma_m=None)),  # the paper's eq. (9) alone
        ("flex_calculate", "calculated", -m.tip_direction, {}),
    ):
        out = controller_for_variant(key, L, EI, **kw).step(0.0, _inputs(m, target, tip_direction_world=tdir))
        assert out.fallback == "fit_failed", key
        assert (out.shaft_model_used, out.tip_source_used) == ("rigid", source)
        assert out.port_prior_weight == 1.0  # the straight model's a is the port's
        assert not out.hold
    # with the port prior (Flex-Track's default) the same sample fits: a stays on the shaft
    out = controller_for_variant("flex_track", L, EI).step(0.0, _inputs(m, target, tip_direction_world=bad_tip_dir))
    assert out.fallback == "" and out.shaft_model_used == "flexible"
    assert 0.0 < out.port_distance_m < L and 0.0 <= out.port_prior_weight <= 1.0
    # port beyond the tip (D > L): the p_port fit cannot place it
    out = controller_for_variant("flex_calculate", L, EI).step(
        0.0, _inputs(m, target, p_port_world=m.p_wrist + 0.65 * m.wrist_direction)
    )
    assert out.fallback == "fit_failed"


def test_holds_on_bad_essentials_keep_the_previous_setpoint():
    sol, m = _bent()
    c = controller_for_variant("flex_track", L, EI)
    first = c.step(0.0, _inputs(m, m.p_tip + 0.001))
    assert not first.hold
    cases = {
        "wrist_invalid": dict(p_wrist_world=np.array([np.inf, 0.0, 0.0])),
        "wrist_stale": dict(t_wrist_sample_s=-0.031),
        "wrist_spike": dict(p_wrist_world=m.p_wrist + np.array([0.0, 0.02, 0.0])),
        "desired_invalid": dict(p_tip_desired_world=np.array([0.0, np.nan, 0.0])),
        "port_invalid": dict(p_port_world=None),
    }
    for reason, kw in cases.items():
        out = c.step(0.0, _inputs(m, m.p_tip + 0.001, **kw))
        assert out.hold and out.fallback == reason
        assert np.array_equal(out.p_wrist_desired_world, first.p_wrist_desired_world)
    fresh = controller_for_variant("straight_track", L, EI)
    out = fresh.step(0.0, _inputs(m, m.p_tip, p_wrist_world=None))
    assert out.hold and np.isnan(out.p_wrist_desired_world).all()
    assert set(FALLBACKS) >= {o for o in cases}
    with pytest.raises(ValidationError, match="TipControllerInputs"):
        c.step(0.0, {"p_wrist_world": m.p_wrist})


_f = st.floats(allow_nan=True, allow_infinity=True, width=64)
_vec = st.one_of(
    st.none(),
    st.tuples(_f, _f, _f).map(np.array),
    st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).map(np.array),
)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    key=st.sampled_from(list(VARIANTS)),
    dw=st.tuples(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(-0.05, 0.05)),
    dt=st.tuples(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(-0.05, 0.05)),
    tip_dir=_vec,
    wrist_dir=_vec,
    p_tip=_vec,
    t_tip=st.one_of(st.none(), st.floats(-1.0, 1.0)),
)
def test_never_raises_and_never_exceeds_the_step_bound(key, dw, dt, tip_dir, wrist_dir, p_tip, t_tip):
    c = controller_for_variant(key, L, EI, max_wrist_step_m=1e-3)
    p_w = P_WRIST + np.asarray(dw)
    target = RigidShaft(L).tip_position(P_WRIST, P_PORT) + np.asarray(dt)
    inp = FlexionControlInputs(target, p_w, wrist_dir, P_PORT, p_tip, tip_dir, 0.0, t_tip)
    out = c.step(0.0, inp)
    assert out.fallback in FALLBACKS
    if not out.hold:
        assert np.linalg.norm(out.p_wrist_desired_world - p_w) <= 1e-3 * (1 + 1e-12)


def test_port_mismatch_check_rejects_a_fit_far_from_the_known_port():
    sol, m = _bent()
    target = m.p_tip + np.array([0.0, 0.001, 0.0])
    far_port = m.p_port + np.array([0.0, 0.0, 0.03])  # the "known" port 30 mm from the fitted one
    loose = controller_for_variant("flex_track", L, EI).step(0.0, _inputs(m, target, p_port_world=far_port))
    assert loose.fallback == "" and loose.shaft_model_used == "flexible"
    strict = controller_for_variant("flex_track", L, EI, max_port_mismatch_m=0.02).step(
        0.0, _inputs(m, target, p_port_world=far_port)
    )
    assert (
        strict.fallback == "fit_failed" and strict.shaft_model_used == "rigid" and strict.tip_source_used == "tracked"
    )
    ok = controller_for_variant("flex_track", L, EI, max_port_mismatch_m=0.02).step(0.0, _inputs(m, target))
    assert ok.fallback == ""
    with pytest.raises(ValidationError, match="track_fit"):
        FlexionTipController(L, EI, track_fit="p_guess")
