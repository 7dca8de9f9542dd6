"""Stereo surface tracking speed: ours (numba normal equations, the default) beside the
dense-BLAS path (``backend="blas"``, the reference implementation) and OpenCV StereoSGBM, on
the same rendered frames of the breathing/beating surface (sigma-2 noise, uint8).

Run: ``.venv/bin/python -m pytest benchmarks/bench_stereo.py -s`` (``-s`` shows the summary
lines with fps and the SGBM/ours ratio measured in one run).

Goals (Hager et al. track at video rate): >= 30 fps tracking a 320 x 240 ROI with 8 x 6 control points and >= 15 fps
on a 640 x 480 ROI on this 2-core machine.  Timings are noisy (shared cores): reported, not
asserted.
"""

import time

import numpy as np
import pytest

from trocar.perception import SurfaceTracker, disparity_from_opencv
from trocar.perception.baselines import sgbm_matcher
from trocar.sim.render.stereo_scenes import default_stereo_camera, deforming_surface_scene

N_FRAMES = 30

# (image width, height, ROI, disparity range, SGBM numDisparities)
SETUPS = {
    "320x240": (384, 256, (56, 8, 320, 240), (-64.0, -24.0), 64),
    "640x480": (760, 500, (110, 10, 640, 480), (-120.0, -60.0), 128),
}


@pytest.fixture(scope="module", params=list(SETUPS))
def sequence(request):
    w, h, roi, drange, nd = SETUPS[request.param]
    rng = np.random.default_rng(0)
    scene = deforming_surface_scene(rng, default_stereo_camera(w, h))
    frames = [scene.render(k / 30.0, rng, noise_sigma=2.0, quantize=True) for k in range(N_FRAMES)]
    return request.param, roi, drange, nd, frames


def _tracker(roi, drange, reference=False):
    return SurfaceTracker(roi, knots=(8, 6), disparity_range=drange, backend="blas" if reference else "numba")


def _run_tracking(tr, frames):
    for fr in frames:
        tr.update(fr.left, fr.right)


@pytest.mark.parametrize("reference", [False, True], ids=["numba", "blas"])
def test_bench_tracking(benchmark, sequence, reference):
    name, roi, drange, nd, frames = sequence
    trackers = []

    def setup():  # a fresh tracker initialised on frame 0 (and the JIT warm) outside the timing
        tr = _tracker(roi, drange, reference)
        tr.update(frames[0].left, frames[0].right)
        trackers.append(tr)
        return (tr, frames[1:]), {}

    benchmark.extra_info["roi"] = name
    benchmark.pedantic(_run_tracking, setup=setup, rounds=3, iterations=1)
    benchmark.extra_info["fps"] = (N_FRAMES - 1) / benchmark.stats.stats.mean
    tr = trackers[-1]
    x0, y0, w, h = roi
    fr = frames[-1]
    err = (tr.disparity - fr.disparity[y0 : y0 + h, x0 : x0 + w])[fr.valid[y0 : y0 + h, x0 : x0 + w]]
    assert np.sqrt(np.mean(err**2)) < 0.1


def test_bench_sgbm(benchmark, sequence):
    name, roi, drange, nd, frames = sequence
    sgbm = sgbm_matcher(nd)
    benchmark.extra_info["image"] = f"{frames[0].left.shape[1]}x{frames[0].left.shape[0]}"
    benchmark.pedantic(lambda: [sgbm.compute(f.left, f.right) for f in frames[:10]], rounds=2, iterations=1)
    benchmark.extra_info["fps"] = 10 / benchmark.stats.stats.mean


def test_ratio_ours_vs_sgbm_same_run(sequence):
    """Ours and SGBM measured back to back on the same frames; prints fps and the ratio."""
    name, roi, drange, nd, frames = sequence
    x0, y0, w, h = roi
    t_blas = None
    for reference in (True, False):  # the default (numba) last, so `tr` below is ours
        tr = _tracker(roi, drange, reference)
        tr.update(frames[0].left, frames[0].right)
        t0, c0 = time.perf_counter(), time.process_time()
        _run_tracking(tr, frames[1:])
        t_ours = (time.perf_counter() - t0) / (N_FRAMES - 1)
        cpu_ours = (time.process_time() - c0) / (N_FRAMES - 1)
        if reference:
            t_blas = t_ours
    sgbm = sgbm_matcher(nd)
    t0, c0 = time.perf_counter(), time.process_time()
    # SGBM on the ROI plus the search margin to its left (what it needs to cover the ROI).
    x_lo = max(0, x0 - nd)
    outs = [sgbm.compute(f.left[y0 : y0 + h, x_lo : x0 + w], f.right[y0 : y0 + h, x_lo : x0 + w]) for f in frames[1:]]
    t_sgbm = (time.perf_counter() - t0) / (N_FRAMES - 1)
    cpu_sgbm = (time.process_time() - c0) / (N_FRAMES - 1)
    fr = frames[-1]
    gt = fr.disparity[y0 : y0 + h, x0 : x0 + w]
    ok = fr.valid[y0 : y0 + h, x0 : x0 + w]
    d_s = disparity_from_opencv(outs[-1])[:, x0 - x_lo :]
    ok_s = ok & np.isfinite(d_s)
    rmse_ours = float(np.sqrt(np.mean((tr.disparity - gt)[ok] ** 2)))
    rmse_sgbm = float(np.sqrt(np.mean((d_s - gt)[ok_s] ** 2)))
    print(
        f"\n[bench_stereo] ROI {name}: ours {1 / t_ours:.1f} fps ({t_ours * 1e3:.1f} ms, RMSE {rmse_ours:.4f} px), "
        f"SGBM {1 / t_sgbm:.1f} fps ({t_sgbm * 1e3:.1f} ms, RMSE {rmse_sgbm:.4f} px), "
        f"SGBM time / ours = {t_sgbm / t_ours:.2f}; blas backend {1 / t_blas:.1f} fps; "
        f"CPU time per frame ours {cpu_ours * 1e3:.1f} ms, SGBM {cpu_sgbm * 1e3:.1f} ms (all its threads)"
    )
    assert rmse_ours < rmse_sgbm
