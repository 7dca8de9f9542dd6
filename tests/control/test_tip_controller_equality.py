"""Proof that the tip controllers over the instrument-model protocol reproduce the previous ones.

``tests/control/_legacy_tip_controllers.py`` is a frozen copy of ``JacobianTipController`` and
``FlexionTipController`` as they were before the refactor (two classes, the flexion one branching
on ``shaft_model`` strings). Here both the legacy and the new code are driven with the same seeded
random input sequences (good samples, noise, NaN, missing, stale, frozen and spiking samples,
near-singular ports, all variants and options) and every output must be *bitwise* equal (the
arithmetic is the same; NaN equals NaN), and a refused input must be refused with the same message.
One output changed on purpose: the straight model's ``port_distance_m`` is now ``|p_p - p_w|``
(it was NaN); the test checks that value and compares everything else.
"""

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from trocar.control import JacobianTipController, TipControlInputs, TipController
from trocar.control.flexion import FlexionControlInputs, FlexionTipController
from trocar.instruments import RigidShaft, flexural_rigidity
from trocar.instruments.elastica import elastica_measurements, solve_elastica
from trocar.system import records_equal

_spec = importlib.util.spec_from_file_location(
    "trocar_legacy_tip_controllers", Path(__file__).with_name("_legacy_tip_controllers.py")
)
LEGACY = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = LEGACY
_spec.loader.exec_module(LEGACY)

L = 0.6
EI = flexural_rigidity(193e9, 2.38e-3)
P_WRIST = np.array([0.22, 0.0, 0.139])
N_STEPS = 120


def _measurements():
    """Exact elastica measurements of the paper's rod at three loads (0: straight)."""
    chord = np.array([np.cos(np.radians(30)), 0.0, -np.sin(np.radians(30))])
    x = chord / np.linalg.norm(chord)
    y = np.array([0.0, 0.0, 1.0]) - (np.array([0.0, 0.0, 1.0]) @ x) * x
    y /= np.linalg.norm(y)
    R = np.column_stack([x, y, np.cross(x, y)])
    return [elastica_measurements(solve_elastica(L, EI, 0.28, f), P_WRIST, R) for f in (0.0, 0.1, 0.25)]


MEAS = _measurements()


def _unit_noisy(rng, d, s):
    v = d + s * rng.normal(size=3)
    return v / np.linalg.norm(v)


def _sequence(rng, n=N_STEPS):
    """(t, FlexionControlInputs-fields) of a random sequence with every kind of bad sample."""
    m = MEAS[int(rng.integers(len(MEAS)))]
    target = m.p_tip + 0.004 * rng.normal(size=3)
    p_w = m.p_wrist.copy()
    frozen_tip = None
    out = []
    for k in range(n):
        t = k / 144.0
        p_w = p_w + 2e-4 * rng.normal(size=3)
        fields = dict(
            p_tip_desired_world=target + 1e-4 * rng.normal(size=3),
            p_wrist_world=p_w.copy(),
            wrist_direction_world=_unit_noisy(rng, m.wrist_direction, 3e-4),
            p_port_world=m.p_port.copy(),
            p_tip_measured_world=m.p_tip + (p_w - m.p_wrist) + 1.3e-4 * rng.normal(size=3),
            tip_direction_world=_unit_noisy(rng, m.tip_direction, 5.6e-4),
            t_wrist_sample_s=t - 0.004 * rng.uniform(),
            t_tip_sample_s=t - 0.004 * rng.uniform(),
        )
        r = rng.uniform()
        if r < 0.03:
            fields[
                str(
                    rng.choice(
                        [
                            "p_wrist_world",
                            "p_tip_desired_world",
                            "p_port_world",
                            "p_tip_measured_world",
                            "tip_direction_world",
                            "wrist_direction_world",
                        ]
                    )
                )
            ] = np.array([np.nan, 0.0, 0.0])
        elif r < 0.06:
            fields[str(rng.choice(["p_tip_measured_world", "tip_direction_world", "wrist_direction_world"]))] = None
        elif r < 0.09:
            fields[str(rng.choice(["t_wrist_sample_s", "t_tip_sample_s"]))] = t - 0.05  # stale
        elif r < 0.12:
            frozen_tip = fields["p_tip_measured_world"] if frozen_tip is None else frozen_tip
            fields["p_tip_measured_world"] = frozen_tip.copy()  # frozen tracker
        elif r < 0.14:
            fields["p_wrist_world"] = p_w + np.array([0.02, 0.0, 0.0])  # spike
        elif r < 0.15:
            fields["p_port_world"] = p_w + 1e-9  # port at the wrist
        elif r < 0.17:
            fields["tip_direction_world"] = -fields["tip_direction_world"]  # a fit that fails
        elif r < 0.18:
            fields["p_tip_desired_world"] = fields["p_tip_desired_world"] + 0.2  # far target: step limited
        out.append((t, fields))
    return out


CONFIGS = [
    dict(shaft_model=s, tip_source=src, **extra)
    for s in ("rigid", "flexible")
    for src in ("calculated", "tracked")
    for extra in (
        {},
        dict(method="transpose", gain=0.8, max_wrist_step_m=5e-4),
        dict(gain=0.5, track_fit="p_port"),
        dict(max_port_mismatch_m=0.002, straight_tolerance_rad=1e-3),
        dict(length_correction="cantilever", max_wrist_step_m=5e-3),
        dict(length_correction="none", frozen_updates=2, max_sample_age_s=0.003),
    )
]


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: "-".join(f"{k}={v}" for k, v in c.items()))
def test_flexion_controller_outputs_bitwise_equal_to_the_legacy_class(config):
    old = LEGACY.FlexionTipController(L, EI, **config)
    new = FlexionTipController(L, EI, **config)
    assert isinstance(new, TipController) and new.variant == old.variant
    seen = set()
    for seed in range(6):
        rng = np.random.default_rng(seed)
        old.reset()
        new.reset()
        for t, fields in _sequence(rng):
            a = old.step(t, LEGACY.FlexionControlInputs(**fields))
            b = new.step(t, FlexionControlInputs(**fields))
            fa = {f: getattr(a, f) for f in a.__dataclass_fields__}
            fb = {f: getattr(b, f) for f in b.__dataclass_fields__}
            if not a.hold and a.shaft_model_used == "rigid":
                # the one intended change: the straight model reports a = |p_p - p_w| (it reported NaN)
                p_w, p_p = np.asarray(fields["p_wrist_world"]), np.asarray(fields["p_port_world"])
                assert np.isnan(fa["port_distance_m"]) and fb["port_distance_m"] == math.sqrt(
                    float((p_p - p_w) @ (p_p - p_w))
                )
                fb["port_distance_m"] = fa["port_distance_m"]
            assert records_equal(fa, fb), (config, seed, t, fa, fb)
            seen.add(a.fallback)
    assert len(seen) >= 3, seen  # the sequences reach the fallbacks, not only the nominal path


def _rigid_case(rng):
    p_w = P_WRIST + 0.02 * rng.normal(size=3)
    p_p = np.array([0.46, 0.0, 0.0]) + 0.02 * rng.normal(size=3)
    p_d = RigidShaft(L).tip_position(p_w, p_p) + 0.003 * rng.normal(size=3)
    meas = p_d + 0.002 * rng.normal(size=3) if rng.uniform() < 0.8 else None
    r = rng.uniform()
    if r < 0.05:
        p_w = np.array([np.nan, 0.0, 0.0])
    elif r < 0.08:
        p_p = p_w.copy()  # port at the wrist: refused
    elif r < 0.11 and meas is not None:
        meas = np.array([0.0, np.inf, 0.0])
    elif r < 0.2:
        p_p = p_w + L * (p_p - p_w) / np.linalg.norm(p_p - p_w) * (1 + 1e-6 * rng.normal())  # port at the tip: singular
    return TipControlInputs(p_d, p_w, p_p, meas)


@pytest.mark.parametrize(
    "kw",
    [
        dict(),
        dict(tip_source="tracked"),
        dict(method="transpose", gain=0.3),
        dict(gain=0.4, max_wrist_step_m=0.05, sigma_threshold=0.1, max_damping=0.0),
    ],
)
def test_jacobian_controller_outputs_bitwise_equal_to_the_legacy_class(kw):
    old = LEGACY.JacobianTipController(RigidShaft(L), **kw)
    new = JacobianTipController(RigidShaft(L), **kw)
    rng = np.random.default_rng(11)
    n_ok = n_refused = 0
    for k in range(2000):
        inputs = _rigid_case(rng)
        try:
            a = old.step(
                k * 0.01,
                LEGACY.TipControlInputs(
                    inputs.p_tip_desired_world, inputs.p_wrist_world, inputs.p_port_world, inputs.p_tip_measured_world
                ),
            )
        except ValueError as exc:
            with pytest.raises(type(exc), match="^" + __import__("re").escape(str(exc)) + "$"):
                new.step(k * 0.01, inputs)
            n_refused += 1
            continue
        b = new.step(k * 0.01, inputs)
        fa = {f: getattr(a, f) for f in a.__dataclass_fields__}
        fb = {f: getattr(b, f) for f in b.__dataclass_fields__}
        assert records_equal(fa, fb), (kw, k, fa, fb)
        n_ok += 1
    assert n_ok > 1000 and n_refused > 50, (n_ok, n_refused)


def test_the_rigid_and_the_strict_controller_agree_on_finite_inputs():
    """The stateful TipController over a RigidShaft gives the strict front-end's setpoint bitwise."""
    strict = JacobianTipController(RigidShaft(L), gain=0.7, max_wrist_step_m=2e-3)
    ctrl = TipController(RigidShaft(L), gain=0.7, max_wrist_step_m=2e-3, max_wrist_jump_m=1.0)
    rng = np.random.default_rng(3)
    for _ in range(500):
        i = _rigid_case(rng)
        if not (np.all(np.isfinite(i.p_wrist_world)) and np.linalg.norm(i.p_port_world - i.p_wrist_world) > 1e-3):
            continue
        a = strict.step(0.0, TipControlInputs(i.p_tip_desired_world, i.p_wrist_world, i.p_port_world))
        ctrl.reset()
        b = ctrl.step(0.0, FlexionControlInputs(i.p_tip_desired_world, i.p_wrist_world, None, i.p_port_world))
        assert np.array_equal(a.p_wrist_desired_world, b.p_wrist_desired_world) and a.sigma_min == b.sigma_min
