"""Benchmarks of tool tracking and fusion, each beside its reference in the same run.

Run: ``.venv/bin/python -m pytest benchmarks/bench_tool_tracking.py -q -s`` (``-s`` prints the ratios).

- Kalman predict + update (9 states, 3-D measurement, Joseph form): ours
  (``ToolKalmanFilter.update_kinematics``: validation, predict and gated update in one numba
  kernel) vs filterpy's ``KalmanFilter.predict(); update(z)``.  Target: < 10 us median.
- Out-of-sequence vision update (``history_s``): one vision measurement 33 ms late while 1 kHz
  kinematics have advanced the filter (roll back, fuse, re-fuse 33 kinematic updates) vs a
  filterpy filter re-running the same 34 predict + update steps (the reprocessing it replaces).
- Colour tracker, one 640 x 480 stereo pair (both images, 2 localisation iterations each) vs
  one full-image ``cv2.matchTemplate`` of a 40 x 40 template on one 640 x 480 grey image.
  Target: >= 200 frames/s.
- Template tracker, one stereo pair (window warp + coarse-to-fine SSD with specular rejection
  in both images) vs a full-image ``cv2.matchTemplate`` of the same 72 x 56 template on both
  images.  Target: >= 200 frames/s.
"""

import cv2
import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from trocar.perception.kalman import H_KINEMATICS, ToolKalmanFilter, process_noise, transition_matrix
from trocar.perception.tool_color import StereoColourTracker
from trocar.perception.tool_pipeline import foreshortening
from trocar.perception.tool_template import StereoTemplateTracker
from trocar.sim.render.tool_render import render_templates
from trocar.sim.render.tool_sequences import retina_tool_sequence, tissue_tool_sequence


# ----------------------------------------------------------------------------- Kalman
class _Clock:
    def __init__(self):
        self.t = 0.0


def test_kalman_ours(benchmark, ratios):
    kf = ToolKalmanFilter(np.array([0.0, 0.0, 0.1]), gate_probability=1.0)
    z = np.array([1e-4, 2e-4, 0.1])
    c = _Clock()

    def step():
        c.t += 0.01
        return kf.update_kinematics(c.t, z)

    res = benchmark.pedantic(step, rounds=20000, iterations=1, warmup_rounds=200)
    assert res.accepted
    m, _ = ratios.record("Kalman predict+update (9 states)", "ours", benchmark)
    assert np.all(np.isfinite(kf.P))


def _filterpy_reference(dt_s: float) -> KalmanFilter:
    """filterpy's filter with the same state, noise and initial covariance as ours."""
    ref = KalmanFilter(dim_x=9, dim_z=3)
    ref.x = np.array([0.0, 0.0, 0.1, 0, 0, 0, 0, 0, 0])
    ref.P = np.diag([1e-4] * 3 + [2.5e-3] * 3 + [1e-4] * 3)
    ref.F = transition_matrix(dt_s)
    ref.Q = process_noise(dt_s, 0.05, 1e-9)
    ref.H = H_KINEMATICS.copy()
    ref.R = np.eye(3) * 9e-8
    return ref


def test_kalman_filterpy(benchmark, ratios):
    ref = _filterpy_reference(0.01)
    z = np.array([1e-4, 2e-4, 0.1])

    def step():
        ref.predict()
        ref.update(z)

    benchmark.pedantic(step, rounds=5000, iterations=1, warmup_rounds=100)
    ratios.record("Kalman predict+update (9 states)", "reference", benchmark)
    assert np.all(np.isfinite(ref.P))


def test_kalman_out_of_sequence_ours(benchmark, ratios):
    kf = ToolKalmanFilter(np.array([0.0, 0.0, 0.1]), gate_probability=1.0, history_s=0.05)
    z = np.array([1e-4, 2e-4, 0.1])
    c = _Clock()
    for _ in range(60):
        c.t += 0.001
        kf.update_kinematics(c.t, z)

    def late_vision():
        c.t += 0.001
        kf.update_kinematics(c.t, z)  # keeps the history at ~50 updates
        return kf.update_vision(c.t - 0.033, z, np.eye(3) * 1e-8)

    res = benchmark.pedantic(late_vision, rounds=3000, iterations=1, warmup_rounds=50)
    assert res.accepted and kf.n_out_of_sequence > 3000
    ratios.record("late vision update, 33 ms behind 1 kHz kinematics", "ours", benchmark)


def test_kalman_out_of_sequence_filterpy_reprocessing(benchmark, ratios):
    ref = _filterpy_reference(0.001)
    z = np.array([1e-4, 2e-4, 0.1])
    H_vis = np.hstack([np.eye(3), np.zeros((3, 6))])

    def reprocess():
        ref.predict()
        ref.update(z, H=H_vis)
        for _ in range(33):
            ref.predict()
            ref.update(z, H=H_KINEMATICS)

    benchmark.pedantic(reprocess, rounds=300, iterations=1, warmup_rounds=10)
    ratios.record("late vision update, 33 ms behind 1 kHz kinematics", "reference", benchmark)
    assert np.all(np.isfinite(ref.P))


# ----------------------------------------------------------------------------- colour tracker
@pytest.fixture(scope="module")
def retina():
    seq = retina_tool_sequence(np.random.default_rng(0), duration_s=0.5, occlusions_s=())
    left, right = seq.frame(3)
    sl, sr = seq.tool_masks(0)
    l0, r0 = seq.frame(0)
    tr = StereoColourTracker(seq.camera).init(
        l0, r0, sl, sr, seq.uv_left[0], seq.angle_left[0], seq.uv_right[0], seq.angle_right[0]
    )
    return seq, tr, left, right


def test_colour_tracker_ours(benchmark, ratios, retina):
    seq, tr, left, right = retina
    args = (left, right, seq.uv_left[3] + 1.0, seq.angle_left[3], seq.uv_right[3] + 1.0, seq.angle_right[3])
    est = benchmark.pedantic(tr.track, args=args, rounds=300, iterations=1, warmup_rounds=5)
    assert est.ok
    m, _ = ratios.record("colour tracker, stereo pair 640x480", "ours", benchmark)
    print(f"\ncolour tracker: {1.0 / m:.0f} stereo frames/s (target >= 200)")


def test_colour_tracker_reference_matchtemplate(benchmark, ratios, retina):
    seq, _, left, _ = retina
    grey = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    u, v = np.round(seq.uv_left[3]).astype(int)
    tpl = grey[v - 10 : v + 30, u - 20 : u + 20].copy()
    res = benchmark.pedantic(
        cv2.matchTemplate, args=(grey, tpl, cv2.TM_SQDIFF), rounds=100, iterations=1, warmup_rounds=3
    )
    assert res.shape == (441, 601)
    ratios.record("colour tracker, stereo pair 640x480", "reference", benchmark)


# ----------------------------------------------------------------------------- template tracker
@pytest.fixture(scope="module")
def tissue():
    seq = tissue_tool_sequence(np.random.default_rng(0), duration_s=0.5, occlusions_s=(), specular_s=())
    tpls = render_templates(seq.camera, seq.model)
    tr = StereoTemplateTracker(seq.camera, tpls, tpls, epsilon=0.9)
    left, right = seq.frame(3)
    return seq, tr, tpls, left, right


def test_template_tracker_ours(benchmark, ratios, tissue):
    seq, tr, _, left, right = tissue
    k = 3
    p, a = seq.p_tip_m[k], seq.axis[k]
    fs = (foreshortening(p, a), foreshortening(p, a, True, seq.camera.baseline_m))
    args = (
        left,
        right,
        seq.uv_left[k] + 1.5,
        seq.angle_left[k],
        seq.uv_right[k] + 1.5,
        seq.angle_right[k],
        p[2],
        seq.elevation_rad[k],
        seq.roll_rad[k],
        8,
        fs,
    )
    est, ml, _ = benchmark.pedantic(tr.track, args=args, rounds=300, iterations=1, warmup_rounds=5)
    assert est.ok and ml.ratio > 0.9
    m, _ = ratios.record("template tracker, stereo pair 640x480", "ours", benchmark)
    print(f"\ntemplate tracker: {1.0 / m:.0f} stereo frames/s (target >= 200)")


def test_template_tracker_reference_matchtemplate(benchmark, ratios, tissue):
    _, _, tpls, left, right = tissue
    tpl = tpls[4].image.astype(np.float32)
    lf, rf = left.astype(np.float32), right.astype(np.float32)

    def both():
        return cv2.matchTemplate(lf, tpl, cv2.TM_SQDIFF), cv2.matchTemplate(rf, tpl, cv2.TM_SQDIFF)

    a, _ = benchmark.pedantic(both, rounds=50, iterations=1, warmup_rounds=2)
    assert a.shape == (480 - 72 + 1, 640 - 56 + 1)
    ratios.record("template tracker, stereo pair 640x480", "reference", benchmark)
