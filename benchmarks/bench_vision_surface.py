"""Frame rates of the vision-surface study's three methods, moved out of the study (a trial reads no clock).

The study's synthetic setup: 320 x 240 frames of the breathing/beating surface (sigma-2 noise,
uint8); ours (:class:`~trocar.perception.SurfaceTracker`, 8 x 6 control points, the study's
240 x 200 ROI and disparity range, tracking from the previous frame: the first frame's
initialisation is excluded) beside the two peers the study compares with, OpenCV StereoSGBM and
StereoBM on the full frame (the study's matcher settings).

Run: ``.venv/bin/python -m pytest benchmarks/bench_vision_surface.py -s`` (``fps`` in each
benchmark's extra info). Timings on the shared 2-core machine are noisy: reported, not asserted.
"""

import numpy as np
import pytest

from trocar.perception import SurfaceTracker, disparity_from_opencv
from trocar.perception.baselines import bm_matcher, sgbm_matcher
from trocar.sim.render.stereo_scenes import deforming_surface_scene
from trocar.studies.vision_surface import SYNTHETIC_RANGE, SYNTHETIC_ROI

N_FRAMES = 30


@pytest.fixture(scope="module")
def frames():
    rng = np.random.default_rng(0)
    scene = deforming_surface_scene(rng)
    return [scene.render(k / 30.0, rng, noise_sigma=2.0, quantize=True) for k in range(N_FRAMES)]


def test_fps_trocar(benchmark, frames):
    def setup():
        tr = SurfaceTracker(SYNTHETIC_ROI, knots=(8, 6), disparity_range=SYNTHETIC_RANGE, iterations=10)
        tr.update(frames[0].left, frames[0].right)  # initialisation (and the JIT) outside the timing
        return (tr,), {}

    def run(tr):
        for fr in frames[1:]:
            tr.update(fr.left, fr.right)
        return tr

    tr = benchmark.pedantic(run, setup=setup, rounds=3, iterations=1)
    benchmark.extra_info["fps"] = (N_FRAMES - 1) / benchmark.stats.stats.mean
    x0, y0, w, h = SYNTHETIC_ROI
    fr = frames[-1]
    err = (tr.disparity - fr.disparity[y0 : y0 + h, x0 : x0 + w])[fr.valid[y0 : y0 + h, x0 : x0 + w]]
    assert np.sqrt(np.mean(err**2)) < 0.1


@pytest.mark.parametrize("peer", ["sgbm", "bm"])
def test_fps_opencv_peer(benchmark, frames, peer):
    matcher = sgbm_matcher(64) if peer == "sgbm" else bm_matcher(64)
    out = benchmark.pedantic(lambda: [matcher.compute(f.left, f.right) for f in frames[1:]], rounds=3, iterations=1)
    benchmark.extra_info["fps"] = (N_FRAMES - 1) / benchmark.stats.stats.mean
    assert np.isfinite(disparity_from_opencv(out[-1])).any()
