"""Proof that the fusion estimator reproduces the two fusion front-ends it replaces.

``tests/perception/_legacy_fusion.py`` is a frozen copy of ``ToolFusion`` (perception.kalman) and
``TipFusion`` (sim.image_guided.tips) before the merge. Both are driven with the same recorded
input sequences as :class:`~trocar.perception.FusionEstimator` (through the new ``TipFusion``
front-end for the per-source calls of the image-guided loop) and the outputs compared:

- ``TipFusion``: every call's return value bitwise equal, on the call sequences recorded from real
  image-guided trials (rendered-vision and vision-model scenes, EM on and off, a late vision);
- ``ToolFusion``: fused position, velocity and offset equal to 1e-12 m (m/s) on sample-and-hold
  sequences. Not bitwise: ``ToolFusion`` predicted the filter to every step time, the estimator does
  not change the filter between measurements (two constant-velocity predictions compose to one in
  exact arithmetic, not in rounding), and on a tie it fused kinematics before vision.
"""

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from trocar.perception import FusionEstimator, FusionEstimatorInputs, ToolKalmanFilter
from trocar.sim.image_guided import bench as IG
from trocar.sim.image_guided.tips import TipFusion, TipSourceConfig

_spec = importlib.util.spec_from_file_location("trocar_legacy_fusion", Path(__file__).with_name("_legacy_fusion.py"))
LEGACY = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = LEGACY
_spec.loader.exec_module(LEGACY)


def _copy(v):
    return np.array(v, dtype=np.float64) if isinstance(v, np.ndarray) else v


class _RecordingTipFusion(TipFusion):
    """The new front-end, recording every call (method, arguments) for the replay."""

    logs: list = []

    def __init__(self, cfg, p0_m, t0_s=0.0):
        super().__init__(cfg, p0_m, t0_s)
        self.calls = [("__init__", (cfg, np.array(p0_m, dtype=float), t0_s))]
        _RecordingTipFusion.logs.append(self.calls)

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


def _record(monkeypatch, scene, seconds):
    from trocar.sim.flexion.bench import BenchConfig, BenchGeometry
    from trocar.sim.flexion.operator import SyntheticSubject, sample_traits

    _RecordingTipFusion.logs = []
    monkeypatch.setattr(IG, "TipFusion", _RecordingTipFusion)
    cfg = BenchConfig()
    geo = BenchGeometry.from_config(cfg)
    op = SyntheticSubject(sample_traits(np.random.default_rng(4)), np.random.default_rng(5), surface_center=geo.surface_center,
                          normal_out=geo.normal_out, e_lateral=geo.e_lateral, e_vertical=geo.e_vertical)  # fmt: skip
    IG.run_image_guided_trial("flex_fused", op, np.random.default_rng(6), duration_s=seconds, cfg=cfg, scene=scene)
    (calls,) = _RecordingTipFusion.logs
    return calls


def _replay(cls, calls):
    _, (cfg, p0, t0) = calls[0]
    fusion = cls(cfg, p0, t0)
    out = []
    for name, args in calls[1:]:
        out.append(getattr(fusion, name)(*args))
    return out, fusion


SCENES = {
    "rendered": IG.ImageGuidedConfig(),
    "model": IG.ImageGuidedConfig(vision_model="model", surface="static", fixture_source="true"),
    "no-em": IG.ImageGuidedConfig(
        vision_model="model", surface="static", fixture_source="true", sources=TipSourceConfig(em=False)
    ),
    "late-vision": IG.ImageGuidedConfig(
        vision_model="model", surface="static", fixture_source="true", sources=TipSourceConfig(vision_latency_s=0.1)
    ),
}


@pytest.mark.parametrize("scene", list(SCENES))
def test_tip_fusion_equals_the_legacy_front_end_bitwise_on_recorded_trials(monkeypatch, scene):
    calls = _record(monkeypatch, SCENES[scene], 0.6 if scene == "rendered" else 1.0)
    assert len(calls) > 700 and {c[0] for c in calls} >= {"em", "kinematics", "estimate", "vision"}
    old, f_old = _replay(LEGACY.TipFusion, calls)
    new, f_new = _replay(TipFusion, calls)
    for k, (a, b) in enumerate(zip(old, new)):
        if isinstance(a, np.ndarray):
            assert np.array_equal(a, b), (scene, k, calls[k + 1], a, b)
        else:
            assert a == b, (scene, k, calls[k + 1], a, b)
    assert f_old.accepted == f_new.accepted and f_old.rejected == f_new.rejected and f_old.ignored == f_new.ignored
    assert f_old.vision_in_flight == f_new.vision_in_flight
    assert np.array_equal(f_old.kf.x, f_new.kf.x) and np.array_equal(f_old.kf.P, f_new.kf.P)


OFFSET = np.array([0.0, 5e-3, 0.0])


def _truth(t):
    return np.array([0.01 * math.sin(2.0 * t), 0.008 * math.cos(1.3 * t), 0.12 + 0.005 * math.sin(0.7 * t)])


def _held_sequence(rng, seconds=3.0, base_hz=1000.0, late=False, bad=False):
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
        steps.append((t, kin, vis))
    return steps


@pytest.mark.parametrize("kind", ["in-order", "late-with-history", "late-without-history", "bad-samples"])
def test_estimator_equals_tool_fusion_to_1e12_on_held_sequences(kind):
    rng = np.random.default_rng(
        {"in-order": 1, "late-with-history": 2, "late-without-history": 3, "bad-samples": 4}[kind]
    )
    steps = _held_sequence(rng, late=kind.startswith("late"), bad=kind == "bad-samples")
    history = 0.2 if kind == "late-with-history" else 0.0
    R = np.eye(3) * 4e-8

    def kf():
        return ToolKalmanFilter(_truth(0.0) + OFFSET, r_kinematics=3e-4, q_acc=0.01, history_s=history)

    old = LEGACY.ToolFusion(kf())
    new = FusionEstimator(kf(), em=False)
    worst = 0.0
    n_vision = 0
    for t, (tk, pk), vis in steps:
        tv, pv = vis if vis is not None else (None, None)
        a = old.step(t, LEGACY.FusionInputs(pk, tk, pv, tv, R))
        b = new.step(
            t,
            FusionEstimatorInputs(
                p_vision_world=pv, t_vision_capture_s=tv, R_vision_m2=R, p_kinematics_world=pk, t_kinematics_s=tk
            ),
        )
        for x, y in ((a.p_tip_m, b.p_tip_world), (a.v_tip_m_s, b.v_tip_world), (a.offset_m, b.offset_world)):
            worst = max(worst, float(np.max(np.abs(x - y))))
        assert a.vision_accepted == b.vision_accepted, (kind, t)
        n_vision += a.vision_accepted is not None
    print(f"{kind}: worst |ToolFusion - FusionEstimator| = {worst:.3g}")
    assert worst < 1e-12, worst
    assert n_vision > 80
    assert old.kf.n_accepted == new.kf.n_accepted and old.kf.n_rejected == new.kf.n_rejected
    if kind == "late-without-history":
        assert new.kf.n_rejected["vision"] > 80  # late and no history: stale, in both
    if kind == "late-with-history":
        assert new.kf.n_out_of_sequence > 80
