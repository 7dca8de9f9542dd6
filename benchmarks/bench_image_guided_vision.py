"""Per-frame cost of the image-guided bench's two vision blocks, moved out of the simulation (no trial
reads the clock):

- the surface tracking of the endoscope sequence (render the breathing silicone at 160 x 120, then
  :class:`~trocar.perception.SurfaceTracker` on the 104 x 104 ROI), which ``TrackedSurfaceSequence``
  used to time into ``seconds_per_frame``;
- :class:`~trocar.sim.image_guided.vision.RenderedToolTracker.measure` (composite the rod into the 640 x 480
  frames, the colour tracker, triangulation), which ``python -m trocar.sim.image_guided.vision`` used to
  time into its ``ms/frame`` column.

Run: ``.venv/bin/python -m pytest benchmarks/bench_image_guided_vision.py -s`` (``ms_per_frame`` in each
benchmark's extra info). Shared 2-core machine: reported, not asserted.
"""

import math

import numpy as np

from trocar.sim.flexion.plant import BenchConfig, BenchGeometry
from trocar.sim.image_guided.scene import BreathingSurface, _track
from trocar.sim.image_guided.vision import RenderedToolTracker, bench_tip_path, run_path

DURATION_S = 1.0


def test_surface_tracking_per_frame(benchmark):
    geo = BenchGeometry.from_config(BenchConfig())
    surf = BreathingSurface.for_bench(geo, "breathing")

    def run():
        return _track(surf, DURATION_S, np.random.default_rng(0), (), 160, 0.10, 2.0, 30.0)

    run()  # JIT and caches outside the timing
    seq = benchmark.pedantic(run, rounds=2, iterations=1)
    benchmark.extra_info["ms_per_frame"] = 1e3 * benchmark.stats.stats.mean / len(seq.t_s)
    assert seq.disparity_rmse_px < 0.1


def test_rendered_tool_tracker_per_frame(benchmark):
    tr = RenderedToolTracker("breathing", DURATION_S + 0.1, 0, np.random.default_rng(100))
    ts = tr.seq.t_s[tr.seq.t_s <= DURATION_S]
    P, T = bench_tip_path(ts, None, tr.surface)
    run_path(tr, ts[:3], P[:3], T[:3])  # JIT outside the timing
    Z = benchmark.pedantic(lambda: run_path(tr, ts, P, T), rounds=2, iterations=1)
    benchmark.extra_info["ms_per_frame"] = 1e3 * benchmark.stats.stats.mean / len(ts)
    ok = np.all(np.isfinite(Z), axis=1)
    assert ok.mean() > 0.9 and math.sqrt(np.mean(np.sum((Z[ok] - P[ok]) ** 2, axis=1))) < 1e-3
