"""The image-guided bench as a diagram: the same trials as its recorded reference trace
(``tests/data/reference_traces/benches.npz``: made by ``record.py`` there and checked bitwise equal to the
legacy closure loop the diagram replaced, except one count: the kinematic sample of the last instant is taken
after the estimator's last step and is no longer fused); the traces and the fixture mode; the blocks."""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from trocar.sim.flexion.operator import SyntheticSubject, sample_traits
from trocar.sim.flexion.plant import BenchConfig, BenchGeometry
from trocar.sim.image_guided import bench as IG

HERE = Path(__file__).resolve().parent
_spec = importlib.util.spec_from_file_location(
    "trocar_reference_traces", HERE.parent / "data" / "reference_traces" / "traces.py"
)
T = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = T
_spec.loader.exec_module(T)
TRACE = T.load("benches")
#: Closed-loop trials: recorded on one CPU, replayed on another they differ by rounding (BLAS and libm kernels
#: are picked per CPU at run time), amplified by the loop: up to 1.7e-9 (m, N) when replayed here under the
#: Nehalem / Sandybridge kernels without AVX or FMA. Floats within 1e-7 absolute (SI) + 1e-7 relative;
#: times, counts, flags, labels and the per-sample shapes exactly.
RTOL_LOOP, ATOL_LOOP = 1e-7, 1e-7

C = IG.ImageGuidedConfig


def _subject():
    geo = BenchGeometry.from_config(BenchConfig())
    return SyntheticSubject(
        sample_traits(np.random.default_rng(1)),
        np.random.default_rng(101),
        surface_center=geo.surface_center,
        normal_out=geo.normal_out,
        e_lateral=geo.e_lateral,
        e_vertical=geo.e_vertical,
    )


@pytest.mark.parametrize("case", list(T.IMAGE_GUIDED_CASES))
def test_diagram_replays_the_recorded_trials(case):
    assert T.from_json(TRACE[f"image_guided/{case}/case"]) == json.loads(json.dumps(T.IMAGE_GUIDED_CASES[case]))
    got = T.log_arrays(T.run_image_guided_case(IG.run_image_guided_trial, case), T.IMAGE_GUIDED_FIELDS)
    assert len(got["t_s"]) > 100
    for name in T.IMAGE_GUIDED_FIELDS:
        recorded = TRACE[f"image_guided/{case}/{name}"]
        if recorded.dtype.kind == "f" and name != "t_s":
            T.assert_close(recorded, got[name], rtol=RTOL_LOOP, atol=ATOL_LOOP, what=f"{case}: {name}")
        else:
            T.assert_close(recorded, got[name], rtol=0, atol=0, what=f"{case}: {name}")
    counts = T.from_json(got["fusion_counts"])
    if counts:  # the last instant's kinematic sample comes after the estimator's last step
        assert counts["kinematics_accepted"] == round(T.IMAGE_GUIDED_CASES[case][2] * 1000) - 1


def test_per_tick_traces_and_fixture_mode():
    log = IG.run_image_guided_trial(
        "flex_fused",
        _subject(),
        np.random.default_rng(2),
        duration_s=1.0,
        scene=C(vision_model="model", surface_dropouts=((0.3, 0.6),)),
    )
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
    assert d.names == (
        "camera",
        "rod",
        "fusion",
        "tool_tracker",
        "subject",
        "surface",
        "fixture",
        "controller",
        "request",
        "safety",
        "plant",
        "kinematics",
        "record",
    )
    d = IG.build_image_guided_diagram(
        "flex_track", _subject(), np.random.default_rng(0), duration_s=0.5, scene=C(fixture_source="true")
    )
    assert d.names == ("rod", "subject", "fixture", "controller", "request", "safety", "plant", "record")
    with pytest.raises(ValueError, match="controller"):
        IG.build_image_guided_diagram("flex_nothing", _subject(), np.random.default_rng(0))
