"""The image-guided bench as a diagram: the same trial as the legacy closure loop it replaced (a frozen copy of
that wiring over today's components, ``_legacy_benches.py``), bitwise, except one count: the kinematic sample of
the last instant is taken after the estimator's last step and is no longer fused."""

import dataclasses
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from trocar.sim.flexion.bench import BenchConfig, BenchGeometry
from trocar.sim.flexion.operator import SyntheticSubject, sample_traits
from trocar.sim.image_guided import bench as IG
from trocar.sim.image_guided.tips import TipSourceConfig

HERE = Path(__file__).resolve().parent
_spec = importlib.util.spec_from_file_location("trocar_legacy_benches", HERE / "_legacy_benches.py")
LEGACY = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = LEGACY
_spec.loader.exec_module(LEGACY)

C = IG.ImageGuidedConfig
CASES = {
    "fused, rendered vision, tracked": ("flex_fused", C(), 0.8),
    "fused, vision model, no EM": ("flex_fused", C(vision_model="model", sources=TipSourceConfig(em=False)), 1.5),
    "fused, late vision, true moving wall": (
        "flex_fused",
        C(vision_model="model", fixture_source="true", sources=TipSourceConfig(vision_latency_s=0.1)),
        1.5,
    ),
    "oracle, tracked": ("flex_oracle", C(), 1.0),
    "guided, true wall": ("straight_track", C(fixture_source="true", guidance_depth_m=0.003), 1.0),
    "guided, tracked, smoke": ("flex_track", C(guidance_depth_m=0.003, surface_dropouts=((0.3, 0.6),)), 1.0),
    "static": ("straight_calculate", C(surface="static", fixture_source="true"), 1.0),
}
LEGACY_FIELDS = [f.name for f in dataclasses.fields(IG.ImageGuidedLog)][:19]  # the fields the legacy loop filled


def _subject():
    geo = BenchGeometry.from_config(BenchConfig())
    return SyntheticSubject(sample_traits(np.random.default_rng(1)), np.random.default_rng(101), surface_center=geo.surface_center,
                            normal_out=geo.normal_out, e_lateral=geo.e_lateral, e_vertical=geo.e_vertical)  # fmt: skip


@pytest.mark.parametrize("case", list(CASES))
def test_diagram_equals_the_legacy_loop(case):
    controller, scene, seconds = CASES[case]
    old = LEGACY.run_image_guided_trial(
        controller, _subject(), np.random.default_rng(2), duration_s=seconds, scene=scene
    )
    new = IG.run_image_guided_trial(controller, _subject(), np.random.default_rng(2), duration_s=seconds, scene=scene)
    assert len(new.t_s) == len(old.t_s) > 100
    for name in LEGACY_FIELDS:
        a, b = getattr(old, name), getattr(new, name)
        if name == "fusion_counts" and a:
            assert b["kinematics_accepted"] == a["kinematics_accepted"] - 1 == round(seconds * 1000) - 1
            a, b = (
                {k: v for k, v in a.items() if k != "kinematics_accepted"},
                {k: v for k, v in b.items() if k != "kinematics_accepted"},
            )
        if isinstance(a, np.ndarray):
            assert a.shape == b.shape and np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), name
        elif isinstance(a, float) and a != a:
            assert b != b, name
        else:
            assert a == b, (name, a, b)


def test_per_tick_traces_and_fixture_mode():
    log = IG.run_image_guided_trial("flex_fused", _subject(), np.random.default_rng(2), duration_s=1.0,
                                    scene=C(vision_model="model", surface_dropouts=((0.3, 0.6),)))  # fmt: skip
    K = len(log.t_s)
    for name in ("p_tip_desired_world", "p_wrist_world", "p_wrist_measured_world", "p_wrist_setpoint_world"):
        assert getattr(log, name).shape == (K, 3) and np.isfinite(getattr(log, name)).all(), name
    assert set(log.fixture_mode.tolist()) == {"tracking", "conservative"}
    assert np.array_equal(log.fixture_mode == "conservative", log.conservative)
    assert log.safety_state[-1] == log.safety_state_final and log.hold.dtype == bool and log.fallback.shape == (K,)
    true = IG.run_image_guided_trial(
        "straight_calculate", _subject(), np.random.default_rng(2), duration_s=0.2, scene=C(fixture_source="true")
    )
    assert set(true.fixture_mode.tolist()) == {"moving"} and not true.conservative.any()


def test_diagram_blocks_in_the_legacy_order():
    d = IG.build_image_guided_diagram("flex_fused", _subject(), np.random.default_rng(0), duration_s=0.5)
    assert d.names == ("camera", "rod", "fusion", "tool_tracker", "subject", "surface", "fixture", "controller", "request", "safety",
                       "plant", "kinematics", "record")  # fmt: skip
    d = IG.build_image_guided_diagram(
        "flex_track", _subject(), np.random.default_rng(0), duration_s=0.5, scene=C(fixture_source="true")
    )
    assert d.names == ("rod", "subject", "fixture", "controller", "request", "safety", "plant", "record")
    with pytest.raises(ValueError, match="controller"):
        IG.build_image_guided_diagram("flex_nothing", _subject(), np.random.default_rng(0))
