"""The image-guided bench's stereo tool tracker as a block, and its accuracy demo.

The tracker itself -- the rod rendered into the endoscope frames of the breathing silicone and the colour
tracker of Hager et al. IV-C.1 run on them -- is :class:`~trocar.sim.image_guided.tool_tracker.RenderedToolTracker`
(:mod:`trocar.sim.image_guided.tool_tracker`, with :data:`MARKER_SLEEVE`, :data:`STEEL_ROD` and
:func:`visible_rod_length`; import them from there). Here:

- :class:`RenderedToolTrackerSystem`, the tracker as a block of the image-guided diagram (:mod:`trocar.system`),
  with its inputs :class:`ToolTrackerBlockInputs`;
- the demo: a tip path like the bench subjects' (:func:`bench_tip_path`), measured frame by frame
  (:func:`run_path`), and the rod's visible length over the working circle (:func:`visibility_over_circle`).
  ``python -m trocar.sim.image_guided.vision`` prints the accuracy, rejections and per-frame cost
  (``docs/image-guided-vision.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trocar.sim.flexion.bench import BenchConfig, BenchGeometry
from trocar.sim.image_guided.scene import SURFACE_KINDS, BreathingSurface
from trocar.sim.image_guided.tips import EndoscopeView, VisionTipSample
from trocar.sim.image_guided.tool_tracker import RenderedToolTracker, visible_rod_length
from trocar.system import GeneratorSnapshot, LeafSystem, Record, check_finite, check_rate

__all__ = [
    "ToolTrackerBlockInputs",
    "RenderedToolTrackerSystem",
]


# ---------------------------------------------------------------------------------------------- the block
@dataclass(frozen=True)
class ToolTrackerBlockInputs(Record):
    """The frame's scene (:class:`~trocar.sim.image_guided.tips.EndoscopeView`) and the predicted tip for the
    tracker's window (m, world; the fused estimate at the capture time)."""

    view: EndoscopeView
    p_tip_predicted_world: np.ndarray | None = None


class RenderedToolTrackerSystem(LeafSystem):
    """:class:`RenderedToolTracker` as a block: renders and tracks each new visible frame once (capture time
    newer than the last), holding its last sample in between.

    Built from the tracker's own arguments (``RenderedToolTracker(kind, duration_s, seed, rng, **kwargs)``, kept
    in :attr:`tracker`); ``reset()`` rebuilds it and restores the generator. Bad input: a new visible frame with
    a non-finite true pose or prediction is refused (``ValidationError`` naming the field); a frame not newer
    than the last, or not visible, is not tracked (the last sample is held); a rejected frame gives a sample
    with ``p_tip_world`` None.
    """

    Inputs = ToolTrackerBlockInputs
    Outputs = VisionTipSample
    on_nan = {"*": "raise", "view.t_capture_s": "hold"}
    on_stale = "hold"

    def __init__(
        self,
        kind: str,
        duration_s: float,
        seed: int,
        rng: np.random.Generator,
        *,
        rate_hz: float | None = None,
        **kwargs,
    ):
        self._args = (kind, duration_s, seed)
        self._kwargs = dict(kwargs)
        self.rng = rng
        self._rng0 = GeneratorSnapshot(rng)
        self.tracker = RenderedToolTracker(kind, duration_s, seed, rng, **kwargs)
        self.rate_hz = check_rate(self.tracker.fps if rate_hz is None else rate_hz)
        self._last = self.initial_output()

    def reset(self) -> None:
        self._rng0.restore()
        self.tracker = RenderedToolTracker(*self._args, self.rng, **self._kwargs)
        self._last = self.initial_output()

    def initial_output(self) -> VisionTipSample:
        return VisionTipSample(-math.inf, None, None)

    def step(self, t: float, inputs: ToolTrackerBlockInputs) -> VisionTipSample:
        v = inputs.view
        if v.visible and v.t_capture_s > self._last.t_capture_s:
            check_finite(v, "p_tip_true_world", "p_tip_end_true_world", "tip_direction_true_world")
            check_finite(inputs, "p_tip_predicted_world")
            z = self.tracker.measure(
                v.t_capture_s, v.p_tip_end_true_world, v.tip_direction_true_world, inputs.p_tip_predicted_world
            )
            self._last = VisionTipSample(v.t_capture_s, z, None if z is None else self.tracker.R_world)
        return self._last


# ---------------------------------------------------------------------------------------------- demo
def bench_tip_path(
    t_s,
    geo: BenchGeometry | None = None,
    surface: BreathingSurface | None = None,
    *,
    radius_m: float = 0.016,
    speed_m_s: float = 0.02,
    depth_amp_m: float = 0.004,
    depth_mean_m: float = 0.003,
):
    """A tip path like the bench subjects': a Lissajous inside the 40 mm circle at about ``speed_m_s``, its depth
    beneath the (moving) surface oscillating around ``depth_mean_m``; the rod straight through the port.

    Returns ``(p_tip_world (N, 3), tangent_world (N, 3))`` (tangent toward the tip).
    """
    geo = geo or BenchGeometry.from_config(BenchConfig())
    t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
    w = speed_m_s / radius_m / 1.2
    y = radius_m * np.sin(w * t)
    z = radius_m * np.sin(1.37 * w * t + 0.6)
    depth = depth_mean_m + depth_amp_m * np.sin(0.9 * w * t + 1.1)
    h = np.zeros_like(t) if surface is None else np.array([surface.height(tt, yy, zz) for tt, yy, zz in zip(t, y, z)])
    P = (
        geo.surface_center
        + y[:, None] * geo.e_lateral
        + z[:, None] * geo.e_vertical
        + (h - depth)[:, None] * geo.normal_out
    )
    T = P - geo.p_port
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    return P, T


def run_path(tracker: RenderedToolTracker, t_s, P, T, *, use_prediction: bool = True) -> np.ndarray:
    """Measure every frame of a path; (N, 3) estimates (NaN where rejected). The prediction is the true tip
    of the previous frame (a stand-in for the fused tip) when ``use_prediction``."""
    out = np.full((len(t_s), 3), np.nan)
    for i, t in enumerate(t_s):
        pred = P[i - 1] if (use_prediction and i > 0) else None
        z = tracker.measure(float(t), P[i], T[i], pred)
        if z is not None:
            out[i] = z
    return out


def visibility_over_circle(
    tracker: RenderedToolTracker, radius_m: float = 0.020, depths_m=(0.0, 0.004, 0.008), n: int = 21
):
    """Visible rod length (m) for straight-rod tips over the circle (through the port): ``(min, mean, max, share_out)``
    where ``share_out`` is the share of grid tips outside either image."""
    geo = BenchGeometry.from_config(BenchConfig())
    g = np.linspace(-radius_m, radius_m, n)
    L = []
    for y in g:
        for z in g:
            if y * y + z * z > radius_m**2:
                continue
            for d in depths_m:
                p = geo.surface_center + y * geo.e_lateral + z * geo.e_vertical - d * geo.normal_out
                a = (geo.p_port - p) / np.linalg.norm(geo.p_port - p)
                L.append(visible_rod_length(tracker.camera, tracker.pose.to_camera(p), a @ tracker.pose.R_world_cam))
    L = np.array(L)
    return float(L.min()), float(L.mean()), float(L.max()), float(np.mean(L == 0.0))


def _main(argv=None):  # pragma: no cover - prints the docs' table
    import argparse

    ap = argparse.ArgumentParser(
        description="Accuracy and rejections of the rendered tool tracker (per-frame cost: "
        "benchmarks/bench_image_guided_vision.py)"
    )
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--refractive-index", type=float, default=1.0)
    ap.add_argument(
        "--factor", type=int, default=4, help="resolution factor of the tool images over the 160 x 120 frames"
    )
    ap.add_argument("--no-prediction", action="store_true", help="predict from the tracker's last estimate only")
    args = ap.parse_args(argv)
    geo = BenchGeometry.from_config(BenchConfig())
    print(
        f"resolution factor {args.factor}, refractive index {args.refractive_index:g}, "
        f"prediction {'last estimate' if args.no_prediction else 'previous true tip'}, {args.duration:g} s per run"
    )
    print(
        "| surface | seed | frames | rejected % | 3-D rms mm | along-normal rms mm (mean) | lateral rms mm | reasons |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    pix = []
    tr = None
    for kind in SURFACE_KINDS:
        allE, nrej, nfr = [], 0, 0
        for seed in range(args.seeds):
            tr = RenderedToolTracker(
                kind,
                args.duration + 0.1,
                seed,
                np.random.default_rng(100 + seed),
                refractive_index=args.refractive_index,
                resolution_factor=args.factor,
            )
            ts = tr.seq.t_s[tr.seq.t_s <= args.duration]
            P, T = bench_tip_path(ts + 0.37 * seed, geo, tr.surface)
            Z = run_path(tr, ts, P, T, use_prediction=not args.no_prediction)
            ok = np.all(np.isfinite(Z), axis=1)
            E = Z[ok] - P[ok]
            allE.append(E)
            nrej += tr.n_rejected
            nfr += tr.n_frames
            en = E @ geo.normal_out
            lat = np.sqrt(np.maximum(np.sum(E**2, axis=1) - en**2, 0.0))
            print(
                f"| {kind} | {seed} | {len(ts)} | {100 * tr.rejected_share:.1f} | {1e3 * math.sqrt(np.mean(np.sum(E**2, 1))):.3f} | "
                f"{1e3 * math.sqrt(np.mean(en**2)):.3f} ({1e3 * np.mean(en):+.3f}) | {1e3 * math.sqrt(np.mean(lat**2)):.3f} | "
                f"{dict(tr.reasons)} |"
            )
        E = np.concatenate(allE)
        en = E @ geo.normal_out
        lat = np.sqrt(np.maximum(np.sum(E**2, axis=1) - en**2, 0.0))
        print(
            f"| **{kind}, all** | | {nfr} | {100 * nrej / nfr:.1f} | {1e3 * math.sqrt(np.mean(np.sum(E**2, 1))):.3f} | "
            f"{1e3 * math.sqrt(np.mean(en**2)):.3f} ({1e3 * np.mean(en):+.3f}) | {1e3 * math.sqrt(np.mean(lat**2)):.3f} | |"
        )
        pix.append(E @ tr.pose.R_world_cam)
    Ec = np.concatenate(pix)
    z = 0.1
    f = tr.camera.f_px
    sd = np.sqrt(np.mean(Ec**2, axis=0))
    print(
        f"per camera axis rms mm (x, y, z): {', '.join(f'{1e3 * v:.3f}' for v in sd)}; as pixels at 100 mm: "
        f"sigma_uv ~ {sd[:2].mean() * f / z:.2f} px, sigma_d ~ {sd[2] * f * tr.camera.baseline_m / z**2:.2f} px "
        f"(covariance in use: sigma_uv {tr.tracker.sigma_uv_px:g}, sigma_d {tr.tracker.sigma_d_px:g})"
    )
    mn, mean, mx, out = visibility_over_circle(tr)
    print(
        f"visible rod over the 40 mm circle (depth 0-8 mm, straight rod through the port): min {1e3 * mn:.1f} mm, "
        f"mean {1e3 * mean:.1f} mm, max {1e3 * mx:.1f} mm; tips outside an image: {100 * out:.1f} %; "
        f"sleeve {1e3 * tr.sleeve_length_m:.0f} mm"
    )


if __name__ == "__main__":  # pragma: no cover
    _main()
