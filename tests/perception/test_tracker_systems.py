"""The stereo trackers behind one signature (``step(t, TrackerInputs)``): the wrappers return what the
pure trackers return on the same frames, hold on repeated frames, and refuse bad input by name."""

import dataclasses
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from trocar.perception import (
    StereoPair,
    SurfaceTracker,
    ToolPrediction,
    TrackerInputs,
)
from trocar.perception.tool_template import StereoTemplateTracker
from trocar.system import ConstantSource, DiagramBuilder, SimulatedClock

_spec = importlib.util.spec_from_file_location(
    "trocar_conformance_registry_p", Path(__file__).parents[1] / "conformance" / "registry.py"
)
R = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = R
_spec.loader.exec_module(R)


def test_surface_tracker_system_equals_the_tracker_on_a_sequence():
    frames = R._surface_frames()
    ref = SurfaceTracker((60, 20, 240, 200), knots=(6, 5), disparity_range=(-64.0, -16.0), iterations=5)
    block = R._surface_tracker(None)
    for k, (left, right) in enumerate(frames):
        d = ref.update(left, right)
        out = block.step(k / 30.0, TrackerInputs(StereoPair(k / 30.0, left, right)))
        assert np.array_equal(out.disparity_px, d) and out.confidence == ref.confidence_ and out.lost == ref.lost_
    assert not out.lost


def test_tool_tracker_systems_equal_the_trackers():
    seqs = R._tool_sequences()
    seq, frames = seqs["tissue"]
    ref = StereoTemplateTracker(seq.camera, seqs["templates"], seqs["templates"], epsilon=0.3)
    block = R._template_tracker(None)
    colour_ref = R._colour_tracker(None).tracker  # an initialised colour tracker
    colour = R._colour_tracker(None)
    rseq, rframes = seqs["retina"]
    for k in range(len(frames)):
        pred = ToolPrediction(
            seq.uv_left[k] + 0.3,
            float(seq.angle_left[k]),
            seq.uv_right[k] + 0.3,
            float(seq.angle_right[k]),
            float(seq.p_tip_m[k][2]),
            float(seq.elevation_rad[k]),
            float(seq.roll_rad[k]),
            search_px=8,
        )
        est, _, _ = ref.track(
            *frames[k],
            pred.tip_left_uv_px,
            pred.angle_left_rad,
            pred.tip_right_uv_px,
            pred.angle_right_rad,
            pred.depth_m,
            pred.elevation_rad,
            pred.roll_rad,
            search_px=8,
        )
        out = block.step(k / 30.0, TrackerInputs(StereoPair(k / 30.0, *frames[k]), pred))
        assert (
            out.ok == est.ok
            and np.array_equal(out.p_tip_camera, est.p_tip_m, equal_nan=True)
            and out.reason == est.reason
        )
        cp = ToolPrediction(rseq.uv_left[k], float(rseq.angle_left[k]), rseq.uv_right[k], float(rseq.angle_right[k]))
        ce = colour_ref.track(*rframes[k], cp.tip_left_uv_px, cp.angle_left_rad, cp.tip_right_uv_px, cp.angle_right_rad)
        co = colour.step(k / 30.0, TrackerInputs(StereoPair(k / 30.0, *rframes[k]), cp))
        assert co.ok and np.array_equal(co.p_tip_camera, ce.p_tip_m) and np.array_equal(co.R_camera_m2, ce.R_m2)
    # the 3-D tip is near the truth (left camera frame)
    assert np.linalg.norm(co.p_tip_camera - rseq.p_tip_m[k]) < 1e-3


def test_reset_restores_the_initialised_colour_models():
    seq, frames = R._tool_sequences()["retina"]
    block = R._colour_tracker(None)
    inputs = [
        TrackerInputs(
            StereoPair(k / 30.0, *frames[k]),
            ToolPrediction(seq.uv_left[k], float(seq.angle_left[k]), seq.uv_right[k], float(seq.angle_right[k])),
        )
        for k in range(len(frames))
    ]
    first = [block.step(k / 30.0, i) for k, i in enumerate(inputs)]
    block.reset()
    again = [block.step(k / 30.0, i) for k, i in enumerate(inputs)]
    assert all(np.array_equal(a.p_tip_camera, b.p_tip_camera) for a, b in zip(first, again))


def test_bad_frames_and_predictions_are_refused_by_name():
    block = R._surface_tracker(None)
    left, right = R._surface_frames()[0]
    bad = left.astype(float)
    bad[3, 4] = np.nan
    with pytest.raises(ValueError, match="left_image"):
        block.step(0.0, TrackerInputs(StereoPair(0.0, bad, right.astype(float))))
    tool = R._template_tracker(None)
    ok = R._tool_inputs("tissue")(np.random.default_rng(0), 0.0)
    with pytest.raises(ValueError, match="tip_right_uv_px"):
        tool.step(
            0.0,
            dataclasses.replace(
                ok, prediction=dataclasses.replace(ok.prediction, tip_right_uv_px=np.array([np.nan, 1.0]))
            ),
        )
    with pytest.raises(ValueError, match="TrackerInputs.prediction"):
        tool.step(0.0, dataclasses.replace(ok, prediction=None))


def test_event_driven_tracker_steps_once_per_frame_in_a_diagram():
    b = DiagramBuilder()
    left, right = R._surface_frames()[0]
    b.add("camera", ConstantSource(TrackerInputs(StereoPair(0.0, left, right)), rate_hz=30.0))
    b.add("tracker", R._surface_tracker(None))
    b.connect("camera", "tracker")
    d = b.build()
    SimulatedClock(d, 120.0).run(0.2)
    assert d.steps_of("tracker") == 6 and d.output("tracker").t_capture_s == 0.0  # one frame tracked, then held
