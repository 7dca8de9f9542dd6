"""Record the reference traces of this directory from the library's current components.

Run: ``.venv/bin/python tests/data/reference_traces/record.py [--legacy-root CHECKOUT]``

Writes four compressed ``.npz`` files of inputs and outputs, replayed by the tests:

- ``tip_controllers.npz``: the flexion tip controller in 24 configurations (both shaft models, both tip
  sources, every option) over seeded input sequences with every kind of bad sample (NaN, missing, stale,
  frozen, spiking, port at the wrist, a failed fit, a far target), so the fallback and hold branches are
  reached; and the strict ``JacobianTipController`` in 4 configurations over 400 random cases, a tenth of
  them refused (the error type and message recorded) -> ``tests/control/test_tip_controller_equality.py``;
- ``fusion.npz``: every ``TipFusion`` call of four short image-guided trials (rendered vision, the vision
  model, no EM, a late vision) with its return value, and the :class:`~trocar.perception.FusionEstimator`
  over four 1 s sample-and-hold sequences (in order, late with and without history, bad samples)
  -> ``tests/perception/test_fusion_equality.py``;
- ``benches.npz``: the per-sample logs of four flexion-bench trials and seven image-guided trials (faults,
  friction, latency, misalignment, fused and oracle tips, guidance, smoke)
  -> ``tests/sim/test_flexion_diagram.py``, ``tests/sim/test_image_guided_diagram.py``;
- ``loop_schedule.npz``: the instants at which the legacy multi-rate loop stepped a 144 Hz and a 30 Hz
  component on a 1 kHz tick -> ``tests/system/test_diagram.py``.

The traces guard that a refactor keeps these outputs: regenerate only after an intended change, and say
in the commit what moved and why.

The first recording (the committed files) was made from a clean checkout of commit bab6b0c and checked, by
this script with ``--legacy-root`` pointing at that checkout, equal to the frozen legacy copies those tests
compared with then (``tests/control/_legacy_tip_controllers.py``, ``tests/perception/_legacy_fusion.py``,
``tests/sim/_legacy_benches.py``, ``tests/sim/_legacy_loop.py``, removed after): bitwise where the old tests
were bitwise, ``ToolFusion`` to 1e-12 m, and with the two intended differences the old tests allowed (the
straight model's ``port_distance_m``; the image-guided trial's last kinematic sample).
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
_spec = importlib.util.spec_from_file_location("trocar_reference_traces", HERE / "traces.py")
T = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = T
_spec.loader.exec_module(T)

L = 0.6
P_WRIST = np.array([0.22, 0.0, 0.139])
N_SEQUENCES, N_STEPS, N_JACOBIAN = 6, 60, 300

FLEX_CONFIGS = [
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
JAC_CONFIGS = [
    dict(),
    dict(tip_source="tracked"),
    dict(method="transpose", gain=0.3),
    dict(gain=0.4, max_wrist_step_m=0.05, sigma_threshold=0.1, max_damping=0.0),
]


def _load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


# ----------------------------------------------------------------------------- tip controllers
def _measurements():
    """Exact elastica measurements of the paper's rod at three loads (0: straight)."""
    from trocar.instruments import flexural_rigidity
    from trocar.instruments.elastica import elastica_measurements, solve_elastica

    EI = flexural_rigidity(193e9, 2.38e-3)
    x = np.array([np.cos(np.radians(30)), 0.0, -np.sin(np.radians(30))])
    x /= np.linalg.norm(x)
    y = np.array([0.0, 0.0, 1.0]) - (np.array([0.0, 0.0, 1.0]) @ x) * x
    y /= np.linalg.norm(y)
    R = np.column_stack([x, y, np.cross(x, y)])
    return [elastica_measurements(solve_elastica(L, EI, 0.28, f), P_WRIST, R) for f in (0.0, 0.1, 0.25)]


def _unit_noisy(rng, d, s):
    v = d + s * rng.normal(size=3)
    return v / np.linalg.norm(v)


def _sequence(rng, meas, n=N_STEPS):
    """(t, FlexionControlInputs fields) of a random sequence with every kind of bad sample."""
    m = meas[int(rng.integers(len(meas)))]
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
            bad = [
                "p_wrist_world",
                "p_tip_desired_world",
                "p_port_world",
                "p_tip_measured_world",
                "tip_direction_world",
                "wrist_direction_world",
            ]
            fields[str(rng.choice(bad))] = np.array([np.nan, 0.0, 0.0])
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


def _rigid_case(rng):
    from trocar.instruments import RigidShaft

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
    return p_d, p_w, p_p, meas


def record_tip_controllers(legacy) -> dict[str, np.ndarray]:
    from trocar.control import JacobianTipController, TipControlInputs
    from trocar.control.flexion import FlexionControlInputs, FlexionTipController
    from trocar.instruments import RigidShaft, flexural_rigidity

    EI = flexural_rigidity(193e9, 2.38e-3)
    meas = _measurements()
    seqs = [_sequence(np.random.default_rng(seed), meas) for seed in range(N_SEQUENCES)]
    out = {
        "L_m": np.array(L),
        "EI_Nm2": np.array(EI),
        "flex_configs": T.as_json(FLEX_CONFIGS),
        "flex_sequence_of_config": np.arange(len(FLEX_CONFIGS)) % N_SEQUENCES,
        "flex_in_t": np.array([[t for t, _ in s] for s in seqs]),
    }
    for f in T.FLEX_VECTORS:
        pairs = [T.optional_vectors([fields[f] for _, fields in s]) for s in seqs]
        out[f"flex_in_{f}"], out[f"flex_in_{f}_none"] = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
    for f in T.FLEX_TIMES:
        out[f"flex_in_{f}"] = np.array([[fields[f] for _, fields in s] for s in seqs])
    rows = []
    for i, config in enumerate(FLEX_CONFIGS):
        seq = T.flexion_sequence(out, int(out["flex_sequence_of_config"][i]))
        new = T.replay_flexion(FlexionTipController(L, EI, **config), FlexionControlInputs, seq)
        seen = set(new["fallback"].tolist()) - {""}
        assert len(seen) >= 2 and new["hold"].any(), (config, seen)  # the fallback and hold branches are reached
        if legacy is not None:
            _check_flexion_against_legacy(legacy, config, seq, new, EI)
        rows.append(new)
    for f in (*T.FLEX_FLOATS, *T.FLEX_EXACT):
        out[f"flex_out_{f}"] = np.array([r[f] for r in rows])
    rng = np.random.default_rng(11)
    cases = [(k * 0.01, _rigid_case(rng)) for k in range(N_JACOBIAN)]
    out["jac_configs"], out["jac_in_t"] = T.as_json(JAC_CONFIGS), np.array([t for t, _ in cases])
    for j, f in enumerate(T.JAC_VECTORS):
        out[f"jac_in_{f}"], out[f"jac_in_{f}_none"] = T.optional_vectors([c[j] for _, c in cases])
    rows = []
    for kw in JAC_CONFIGS:
        new = T.replay_jacobian(
            _strict_update(JacobianTipController(RigidShaft(L), **kw)), TipControlInputs, T.jacobian_cases(out)
        )
        assert (new["error"] == "").sum() > 150 and (new["error"] != "").sum() > 15, kw
        if legacy is not None:
            old_ctrl = legacy.JacobianTipController(RigidShaft(L), **kw)
            old = T.replay_jacobian(old_ctrl.step, legacy.TipControlInputs, T.jacobian_cases(out))
            for f, v in old.items():
                assert np.array_equal(v, new[f], equal_nan=v.dtype.kind == "f"), (kw, f)  # bitwise, same refusals
        rows.append(new)
    for f in rows[0]:
        out[f"jac_out_{f}"] = np.array([r[f] for r in rows])
    return out


def _strict_update(ctrl):
    """``(t, inputs) -> outputs`` of the strict controller: its ``update(inputs)`` (it reads no clock), or the
    ``step(t, inputs)`` it had at commit bab6b0c, where the first recording was made."""
    return (lambda t, inputs: ctrl.update(inputs)) if hasattr(ctrl, "update") else ctrl.step


def _check_flexion_against_legacy(legacy, config, seq, new, EI) -> None:
    """Bitwise equal to the legacy class, but the straight model's ``port_distance_m`` (it was NaN)."""
    old = T.replay_flexion(legacy.FlexionTipController(L, EI, **config), legacy.FlexionControlInputs, seq)
    intended = ~old["hold"] & (old["shaft_model_used"] == "rigid")
    for k in np.flatnonzero(intended):
        p_w, p_p = seq[k][1]["p_wrist_world"], seq[k][1]["p_port_world"]
        assert np.isnan(old["port_distance_m"][k]) and new["port_distance_m"][k] == math.sqrt(
            float((p_p - p_w) @ (p_p - p_w))
        )
    old["port_distance_m"] = np.where(intended, new["port_distance_m"], old["port_distance_m"])
    for f, v in old.items():
        assert np.array_equal(v, new[f], equal_nan=v.dtype.kind == "f"), (config, f)


# ----------------------------------------------------------------------------- fusion
TIP_FUSION_SCENES = {  # ImageGuidedConfig arguments, seconds
    "rendered": ({}, 0.3),
    "model": ({"vision_model": "model", "surface": "static", "fixture_source": "true"}, 0.5),
    "no-em": ({"vision_model": "model", "surface": "static", "fixture_source": "true", "sources": {"em": False}}, 0.5),
    "late-vision": (
        {"vision_model": "model", "surface": "static", "fixture_source": "true", "sources": {"vision_latency_s": 0.1}},
        0.5,
    ),
}
HELD_KINDS = {
    "in-order": (1, False, False, 0.0),
    "late-with-history": (2, True, False, 0.2),
    "late-without-history": (3, True, False, 0.0),
    "bad-samples": (4, False, True, 0.0),
}
HELD_SECONDS = 0.5
OFFSET = np.array([0.0, 5e-3, 0.0])


def _tip_fusion_calls(scene_kw: dict, seconds: float) -> list:
    """Every call the image-guided trial makes on its ``TipFusion`` (method, arguments copied)."""
    from trocar.sim.flexion.plant import BenchConfig
    from trocar.sim.image_guided import bench as IG

    logs = []

    class Recording(IG.TipFusion):
        def __init__(self, cfg, p0_m, t0_s=0.0):
            super().__init__(cfg, p0_m, t0_s)
            self.calls = [("__init__", (cfg, np.array(p0_m, dtype=float), t0_s))]
            logs.append(self.calls)

        def em(self, t_s, p_m):
            self.calls.append(("em", (t_s, _copy(p_m))))
            return super().em(t_s, p_m)

        def vision(self, t_s, p_m, R_m2=None):
            self.calls.append(("vision", (t_s, _copy(p_m), _copy(R_m2))))
            return super().vision(t_s, p_m, R_m2)

        def kinematics(self, t_s, p_m):
            self.calls.append(("kinematics", (t_s, _copy(p_m))))
            return super().kinematics(t_s, p_m)

        def estimate(self, t_s):
            self.calls.append(("estimate", (t_s,)))
            return super().estimate(t_s)

    original, IG.TipFusion = IG.TipFusion, Recording
    try:
        IG.run_image_guided_trial(
            "flex_fused",
            _fusion_subject(),
            np.random.default_rng(6),
            duration_s=seconds,
            cfg=BenchConfig(),
            scene=T.image_guided_scene(scene_kw),
        )
    finally:
        IG.TipFusion = original
    (calls,) = logs
    return calls


def _fusion_subject():
    from trocar.sim.flexion.operator import SyntheticSubject, sample_traits
    from trocar.sim.flexion.plant import BenchConfig, BenchGeometry

    geo = BenchGeometry.from_config(BenchConfig())
    return SyntheticSubject(
        sample_traits(np.random.default_rng(4)),
        np.random.default_rng(5),
        surface_center=geo.surface_center,
        normal_out=geo.normal_out,
        e_lateral=geo.e_lateral,
        e_vertical=geo.e_vertical,
    )


def _copy(v):
    return np.array(v, dtype=np.float64) if isinstance(v, np.ndarray) else v


def _truth(t):
    return np.array([0.01 * math.sin(2.0 * t), 0.008 * math.cos(1.3 * t), 0.12 + 0.005 * math.sin(0.7 * t)])


def _held_sequence(rng, seconds, base_hz=1000.0, late=False, bad=False):
    """Sample-and-hold inputs of a 1 kHz fusion step: 100 Hz kinematics, 30 Hz vision (optionally
    delivered 1.5 kinematic periods late, or with NaN and huge outliers)."""
    steps = []
    kin = vis = None
    for k in range(int(seconds * base_hz)):
        t = k / base_hz
        if k % 10 == 0:
            p = _truth(t) + OFFSET + rng.normal(0, 3e-4, 3)
            if bad and rng.uniform() < 0.05:
                p = np.array([np.nan, 0.0, 0.0])
            kin = (t, p)
        if k % 33 == 3:
            t_cap = t - (0.015 if late else 0.0)
            p = _truth(t_cap) + rng.normal(0, 2e-4, 3)
            if bad and rng.uniform() < 0.1:
                p = p + 0.05  # outlier: gated
            vis = (t_cap, p)
        steps.append((t, kin, vis if vis is not None else (None, None)))
    return steps


def record_fusion(legacy) -> dict[str, np.ndarray]:
    from trocar.perception import FusionEstimator, FusionEstimatorInputs, ToolKalmanFilter
    from trocar.sim.image_guided.tips import TipFusion, TipSourceConfig

    out = {}
    for scene, (kw, seconds) in TIP_FUSION_SCENES.items():
        calls = _tip_fusion_calls(kw, seconds)
        assert len(calls) > 500 and {c[0] for c in calls} >= {"em", "kinematics", "estimate", "vision"}
        _, (cfg, p0, t0) = calls[0]
        assert isinstance(cfg, TipSourceConfig)
        g = {
            "cfg": T.as_json(asdict(cfg)),
            "p0": p0,
            "t0": np.array(float(t0)),
            "call": np.array([T.TIP_FUSION_CALLS.index(c[0]) for c in calls[1:]], dtype=np.int8),
            "t": np.array([c[1][0] for c in calls[1:]], dtype=float),
        }
        g["p"], g["p_none"] = T.optional_vectors([c[1][1] if len(c[1]) > 1 else None for c in calls[1:]])
        Rs = [c[1][2] for c in calls[1:] if c[0] == "vision"]
        g["R"] = np.array([np.full((3, 3), np.nan) if R is None else R for R in Rs]).reshape(-1, 3, 3)
        g["R_none"] = np.array([R is None for R in Rs], dtype=bool)
        out.update({f"{scene}/{k}": v for k, v in g.items()})
        new, f_new = T.replay_tip_fusion(TipFusion, cfg, out, scene)
        if legacy is not None:
            old, f_old = T.replay_tip_fusion(legacy.TipFusion, cfg, out, scene)
            assert all(np.array_equal(old[k], new[k]) for k in new), scene  # bitwise
            assert (f_old.accepted, f_old.rejected, f_old.ignored) == (f_new.accepted, f_new.rejected, f_new.ignored)
            assert f_old.vision_in_flight == f_new.vision_in_flight
            assert np.array_equal(f_old.kf.x, f_new.kf.x) and np.array_equal(f_old.kf.P, f_new.kf.P)
        out.update({f"{scene}/out_{k}": v for k, v in new.items()})
        out[f"{scene}/out_counts"] = T.as_json(
            {
                "accepted": f_new.accepted,
                "rejected": f_new.rejected,
                "ignored": f_new.ignored,
                "vision_in_flight": f_new.vision_in_flight,
            }
        )
        out[f"{scene}/out_kf_x"], out[f"{scene}/out_kf_P"] = np.array(f_new.kf.x), np.array(f_new.kf.P)
    R = np.eye(3) * 4e-8
    out["held/R_vision_m2"], out["held/p0"] = R, _truth(0.0) + OFFSET
    for kind, (seed, late, bad, history) in HELD_KINDS.items():
        steps = _held_sequence(np.random.default_rng(seed), HELD_SECONDS, late=late, bad=bad)
        g = {
            "t": np.array([s[0] for s in steps]),
            "t_kin": np.array([s[1][0] for s in steps]),
            "p_kin": np.array([s[1][1] for s in steps]),
            "t_vis": np.array([np.nan if s[2][0] is None else s[2][0] for s in steps]),
            "p_vis": np.array([np.full(3, np.nan) if s[2][1] is None else s[2][1] for s in steps]),
            "history_s": np.array(history),
        }
        out.update({f"{kind}/{k}": v for k, v in g.items()})

        def kf(history=history):
            return ToolKalmanFilter(out["held/p0"].copy(), r_kinematics=3e-4, q_acc=0.01, history_s=history)

        est = FusionEstimator(kf(), em=False)
        new = T.replay_estimator(est, FusionEstimatorInputs, T.held_steps(out, kind), R)
        if legacy is not None:
            _check_estimator_against_tool_fusion(legacy, kf(), T.held_steps(out, kind), R, new, est)
        out.update({f"{kind}/out_{k}": v for k, v in new.items()})
        out[f"{kind}/out_counts"] = T.as_json(
            {
                "n_accepted": est.kf.n_accepted,
                "n_rejected": est.kf.n_rejected,
                "n_out_of_sequence": est.kf.n_out_of_sequence,
            }
        )
    return out


def _check_estimator_against_tool_fusion(legacy, kf, steps, R, new, est) -> None:
    """As the old test: fused position, velocity and offset within 1e-12 m (m/s), the same gate decisions."""
    old = legacy.ToolFusion(kf)
    for k, (t, (tk, pk), (tv, pv)) in enumerate(steps):
        a = old.step(t, legacy.FusionInputs(pk, tk, pv, tv, R))
        for x, f in ((a.p_tip_m, "p_tip_world"), (a.v_tip_m_s, "v_tip_world"), (a.offset_m, "offset_world")):
            assert float(np.max(np.abs(x - new[f][k]))) < 1e-12, (t, f)
        assert (-1 if a.vision_accepted is None else int(a.vision_accepted)) == new["vision_accepted"][k], t
    assert old.kf.n_accepted == est.kf.n_accepted and old.kf.n_rejected == est.kf.n_rejected


# ----------------------------------------------------------------------------- benches and the loop schedule
def record_benches(legacy_benches) -> dict[str, np.ndarray]:
    from trocar.sim.flexion.bench import run_flexion_trial
    from trocar.sim.image_guided.bench import run_image_guided_trial

    out = {}
    for case, spec in T.FLEXION_CASES.items():
        new = T.log_arrays(T.run_flexion_case(run_flexion_trial, case), T.FLEXION_FIELDS)
        assert len(new["t_s"]) == round(spec[3] * 144)
        if legacy_benches is not None:
            old = T.log_arrays(T.run_flexion_case(legacy_benches.run_flexion_trial, case), T.FLEXION_FIELDS)
            for f, v in old.items():
                assert v.shape == new[f].shape and np.array_equal(v, new[f], equal_nan=v.dtype.kind == "f"), (case, f)
        out[f"flexion/{case}/case"] = T.as_json(spec)
        out.update({f"flexion/{case}/{f}": v for f, v in new.items()})
    for case, spec in T.IMAGE_GUIDED_CASES.items():
        new = T.log_arrays(T.run_image_guided_case(run_image_guided_trial, case), T.IMAGE_GUIDED_FIELDS)
        if legacy_benches is not None:
            _check_image_guided_against_legacy(legacy_benches, case, spec, new)
        out[f"image_guided/{case}/case"] = T.as_json(spec)
        out.update({f"image_guided/{case}/{f}": v for f, v in new.items()})
    return out


def _check_image_guided_against_legacy(legacy_benches, case, spec, new) -> None:
    """Bitwise, but the last kinematic sample (taken after the estimator's last step: no longer fused)."""
    old = T.log_arrays(T.run_image_guided_case(legacy_benches.run_image_guided_trial, case), T.IMAGE_GUIDED_FIELDS)
    assert len(new["t_s"]) == len(old["t_s"]) > 100
    a, b = T.from_json(old["fusion_counts"]), T.from_json(new["fusion_counts"])
    if a:
        assert b.pop("kinematics_accepted") == a.pop("kinematics_accepted") - 1 == round(spec[2] * 1000) - 1
    assert a == b, case
    for f, v in old.items():
        if f != "fusion_counts":
            assert v.shape == new[f].shape and np.array_equal(v, new[f], equal_nan=v.dtype.kind == "f"), (case, f)


def record_loop_schedule(legacy_loop) -> dict[str, np.ndarray]:
    """The instants at which the legacy multi-rate loop steps a 144 Hz and a 30 Hz component on a 1 kHz tick
    for 1 s: from the frozen legacy copy when given, else from ``benchmarks/_reference_loop.py`` (the same
    loop, kept as the speed reference of ``benchmarks/bench_system.py``)."""
    if legacy_loop is None:
        legacy_loop = _load("trocar_reference_loop", HERE.parents[2] / "benchmarks" / "_reference_loop.py")
    seen = {"em": [], "cam": []}

    class Rec:
        def __init__(self, key):
            self.key = key

        def step(self, t, inputs):
            seen[self.key].append(t)

    loop = legacy_loop.MultiRateLoop(1000.0)
    loop.add("em", Rec("em"), 144.0, lambda t, bus: None)
    loop.add("cam", Rec("cam"), 30.0, lambda t, bus: None)
    loop.run(1.0)
    return {
        "base_rate_hz": np.array(1000.0),
        "em_rate_hz": np.array(144.0),
        "cam_rate_hz": np.array(30.0),
        "em_t_s": np.array(seen["em"]),
        "cam_t_s": np.array(seen["cam"]),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--legacy-root",
        type=Path,
        default=None,
        help="a checkout whose tests/ holds the frozen legacy copies (commit bab6b0c): check equality",
    )
    parser.add_argument("--out", type=Path, default=HERE, help="directory for the .npz files (default: here)")
    args = parser.parse_args(argv)
    legacy = {}
    if args.legacy_root is not None:
        tests = args.legacy_root.resolve() / "tests"
        legacy["tip"] = _load("trocar_legacy_tip_controllers", tests / "control" / "_legacy_tip_controllers.py")
        legacy["fusion"] = _load("trocar_legacy_fusion", tests / "perception" / "_legacy_fusion.py")
        legacy["loop"] = _load("trocar_legacy_loop", tests / "sim" / "_legacy_loop.py")
        legacy["benches"] = _load("trocar_legacy_benches", tests / "sim" / "_legacy_benches.py")
    import trocar

    print(
        f"recording from {Path(trocar.__file__).parent}" + (f", checked against {args.legacy_root}" if legacy else "")
    )
    args.out.mkdir(parents=True, exist_ok=True)
    files = {
        "tip_controllers": record_tip_controllers(legacy.get("tip")),
        "fusion": record_fusion(legacy.get("fusion")),
        "benches": record_benches(legacy.get("benches")),
        "loop_schedule": record_loop_schedule(legacy.get("loop")),
    }
    for name, arrays in files.items():
        np.savez_compressed(args.out / f"{name}.npz", **arrays)
        print(f"{name}.npz: {(args.out / f'{name}.npz').stat().st_size / 1024:.0f} KiB, {len(arrays)} arrays")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
