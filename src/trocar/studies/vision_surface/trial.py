"""Stereo surface tracking study (Hager et al., sec. IV-B and V-A): ours against OpenCV.

``trocar reproduce vision-surface [--quick] --out DIR``

Trials: scene x condition.  Scenes: the synthetic slanted plane, the retina-textured concave
cap (eye phantom) and the breathing/beating surface (:mod:`trocar.sim.render.stereo_scenes`), and
three smooth regions of the Middlebury "motorcycle" pair shipped with scikit-image.
Conditions: ``clean`` (images rounded to uint8, no added noise) and ``noisy`` (Gaussian noise
of sigma 2 grey levels, right image 20 % brighter from the second frame on).

Every method sees the same uint8 frames.  Ours (``trocar``) is :class:`SurfaceTracker` on the
ROI; the peers are OpenCV ``StereoSGBM`` and ``StereoBM`` on the full frame.  OpenCV's
disparity (left ``x`` matches right ``x - d_cv``, fixed point x16) is converted to the paper's
convention ``d = -d_cv / 16``; pixels the peers mark invalid are left out of their RMSE and
counted in their coverage.  A trial reads no clock: frame rates are measured by
``benchmarks/bench_vision_surface.py`` (the study's frames, the three methods) and
``benchmarks/bench_stereo.py``, so every record and the summary reproduce from the seed.

Respiration and heart rates: the depth of the ROI's centre point over the deforming sequence
is split by a Savitzky-Golay low-pass (as the paper) into respiration (the smooth part) and
heartbeat (the remainder); each rate is the spectral peak (Hann window, zero padding, log-
parabolic interpolation).  With the rat's 75 breaths/min beside a pig's heart the two bands
are close, so the heart peak is searched outside +-15 % of the recovered respiration rate
(the S-G low-pass leaks part of the respiration into the remainder).
"""

from __future__ import annotations

import json

import numpy as np

from trocar._optional import require
from trocar.perception import (
    StereoPair,
    SurfaceTracker,
    SurfaceTrackerSystem,
    TrackerInputs,
)
from trocar.perception.baselines import bm_matcher, opencv_disparity, sgbm_matcher
from trocar.perception.rates import estimate_rates

SCENES = ("slanted_plane", "spherical_cap", "deforming", "motorcycle")


#: The study's options and their defaults: the tracker's control points (``"MxN"``; the motorcycle regions' own),
#: its Gauss-Newton iterations per frame, the frame rate, the deforming scene's rates and the Savitzky-Golay filter.
OPTIONS = {
    "knots": "8x6",
    "motorcycle_knots": "4x4",
    "iterations": 10,
    "frame_rate_hz": 30.0,
    "respiration_bpm": 75.0,
    "heart_bpm": 120.0,
    "savgol_window_s": 0.7,
    "savgol_polyorder": 2,
}


#: The paper's numbers (Hager et al. sec. IV-B, V-A, Table I).
PAPER = {
    "eye_testbed_depth_resolution_mm_per_px": 3.0,
    "eye_testbed_baseline_m": 0.18,
    "eye_testbed_focal_length_m": 0.012,
    "rat_respiration_bpm": 75.0,
    "video_rate_fps": 30.0,
    "table_i": "not recoverable from the extracted text",
}


CONDITIONS = ("clean", "noisy")


METHODS = ("trocar", "sgbm", "bm")


SYNTHETIC_ROI = (60, 20, 240, 200)  # (x, y, width, height) in the 320 x 240 synthetic frames


SYNTHETIC_RANGE = (-64.0, -16.0)


#: Smooth, textured regions of skimage's motorcycle pair (741 x 500), (x, y, width, height):
#: three patches of the (planar) floor in front of the motorcycle, each fully covered by the
#: ground truth, away from the wheels and the stand, where a quadratic fits the true
#: disparity to about 0.01-0.02 px RMS.
MOTORCYCLE_REGIONS = {
    "floor_left": (100, 430, 96, 64),
    "floor_centre": (220, 416, 96, 48),
    "floor_right": (360, 424, 128, 64),
}


MOTORCYCLE_RANGE = (-64.0, -24.0)


# ------------------------------------------------------------------ the peers
def _roi(a, roi):
    x0, y0, w, h = roi
    return a[y0 : y0 + h, x0 : x0 + w]


def _rmse(est, gt, valid):
    ok = valid & np.isfinite(est)
    if not np.any(ok):
        return float("nan"), 0.0
    err = est[ok] - gt[ok]
    return float(np.sqrt(np.mean(err**2))), float(np.mean(ok[valid])) if np.any(valid) else 0.0


def _surface_error_m(camera, est, gt, valid, roi):
    """RMS 3-D distance between points triangulated from ``est`` and from ``gt``, m."""
    ok = valid & np.isfinite(est)
    if not np.any(ok):
        return float("nan")
    x0, y0, w, h = roi
    v, u = np.mgrid[y0 : y0 + h, x0 : x0 + w].astype(np.float64)
    p_est = camera.points_from_disparity(est[ok], u[ok], v[ok])
    p_gt = camera.points_from_disparity(gt[ok], u[ok], v[ok])
    dist = np.sqrt(np.sum((p_est - p_gt) ** 2, axis=1))
    dist = dist[np.isfinite(dist)]  # a disparity at or beyond infinity has no 3-D point
    return float(np.sqrt(np.mean(dist**2))) if dist.size else float("nan")


# ------------------------------------------------------------------ rates
# ------------------------------------------------------------------ study functions
def grid(quick: bool, **options):
    """Scenes x conditions; the sequence lengths depend on ``quick``."""
    return {
        "scene": list(SCENES),
        "condition": list(CONDITIONS),
        "static_frames": [3] if quick else [10],
        "duration_s": [4.0] if quick else [12.0],
    }


def _synthetic_scene(name, rng, params):
    from trocar.sim.render.stereo_scenes import deforming_surface_scene, slanted_plane_scene, spherical_cap_scene

    if name == "slanted_plane":
        return slanted_plane_scene(rng)
    if name == "spherical_cap":
        return spherical_cap_scene()
    return deforming_surface_scene(
        rng, respiration_bpm=float(params["respiration_bpm"]), heart_bpm=float(params["heart_bpm"])
    )


def _knots(params, key: str) -> tuple[int, int]:
    """``"MxN"`` control points of the tracker (both >= 4, the cubic B-spline's minimum)."""
    try:
        m, n = (int(k) for k in str(params[key]).lower().split("x"))
    except ValueError:
        raise ValueError(f"Expected {key} as 'MxN' (e.g. '8x6'), got {params[key]!r}") from None
    if m < 4 or n < 4:
        raise ValueError(f"Expected {key} with M, N >= 4, got {params[key]!r}")
    return m, n


def check_options(options: dict) -> None:
    """Every option value checked before any trial runs (``Study.check_options``; raises ValueError)."""
    _knots(options, "knots")
    _knots(options, "motorcycle_knots")
    for key in ("iterations", "frame_rate_hz", "respiration_bpm", "heart_bpm", "savgol_window_s"):
        if not float(options[key]) > 0:
            raise ValueError(f"Expected {key} > 0, got {options[key]!r}")


def _tracker(roi, params, rng_range, knots_key="knots"):
    """The surface tracker as a block (``step(t, TrackerInputs)``, stepped once per frame)."""
    m, n = _knots(params, knots_key)
    return SurfaceTrackerSystem(
        SurfaceTracker(roi, knots=(m, n), disparity_range=rng_range, iterations=int(params["iterations"]))
    )


def _track(block, t_capture_s, left, right):
    return block.step(t_capture_s, TrackerInputs(StereoPair(t_capture_s, left, right)))


def _trial_synthetic(params, rng):
    scene_name = params["scene"]
    noisy = params["condition"] == "noisy"
    scene = _synthetic_scene(scene_name, rng, params)
    cam = scene.camera
    fs = float(params["frame_rate_hz"])
    deforming = scene_name == "deforming"
    n_frames = int(round(float(params["duration_s"]) * fs)) if deforming else int(params["static_frames"])
    peer_every = max(1, n_frames // 12) if deforming else 1
    roi = SYNTHETIC_ROI
    tracker = _tracker(roi, params, SYNTHETIC_RANGE)
    sgbm, bm = sgbm_matcher(64), bm_matcher(64)
    per = {m: {"rmse": [], "surf": [], "cov": []} for m in METHODS}
    centre = []
    lost = 0
    conf = []
    x0, y0, w, h = roi
    for k in range(n_frames):
        t_s = k / fs if deforming else 0.0
        gain = 1.2 if (noisy and k >= 1) else 1.0
        fr = scene.render(t_s, rng, noise_sigma=2.0 if noisy else 0.0, right_gain=gain, quantize=True)
        gt, valid = _roi(fr.disparity, roi), _roi(fr.valid, roi)
        out = _track(
            tracker, k / fs, fr.left, fr.right
        )  # captured at the frame's time (static scenes: the scene's t_s stays 0)
        est = out.disparity_px
        lost += int(out.lost)
        conf.append(out.confidence)
        r, c = _rmse(est, gt, valid)
        per["trocar"]["rmse"].append(r)
        per["trocar"]["cov"].append(c)
        per["trocar"]["surf"].append(_surface_error_m(cam, est, gt, valid, roi))
        centre.append(float(cam.depth_from_disparity(est[h // 2, w // 2])))
        if k % peer_every == 0:
            for name, matcher in (("sgbm", sgbm), ("bm", bm)):
                d = opencv_disparity(matcher, fr.left, fr.right)
                e = _roi(d, roi)
                r, c = _rmse(e, gt, valid)
                per[name]["rmse"].append(r)
                per[name]["cov"].append(c)
                per[name]["surf"].append(_surface_error_m(cam, e, gt, valid, roi))
    rec = _method_fields(per)
    rec.update(
        {
            "frames": n_frames,
            "lost_frames": lost,
            "min_confidence": float(np.min(conf)),
            "roi": "x=%d y=%d w=%d h=%d" % roi,
            "image_size": f"{cam.width}x{cam.height}",
        }
    )
    if deforming:
        r_bpm, h_bpm, _, _ = estimate_rates(
            centre,
            fs,
            savgol_window_s=float(params["savgol_window_s"]),
            savgol_polyorder=int(params["savgol_polyorder"]),
        )
        true_r, true_h = float(params["respiration_bpm"]), float(params["heart_bpm"])
        rec.update(
            {
                "respiration_bpm": r_bpm,
                "heart_bpm": h_bpm,
                "respiration_bpm_true": true_r,
                "heart_bpm_true": true_h,
                "respiration_bpm_error_pct": 100.0 * (r_bpm - true_r) / true_r,
                "heart_bpm_error_pct": 100.0 * (h_bpm - true_h) / true_h,
                "centre_depth_m_frames": json.dumps([round(z, 9) for z in centre]),
            }
        )
    return rec


def _method_fields(per):
    rec = {}
    for m, vals in per.items():
        rm = np.asarray(vals["rmse"], dtype=np.float64)
        rec[f"rmse_px_{m}"] = float(np.sqrt(np.nanmean(rm**2))) if np.any(np.isfinite(rm)) else float("nan")
        rec[f"rmse_px_max_{m}"] = float(np.nanmax(rm)) if np.any(np.isfinite(rm)) else float("nan")
        sf = np.asarray(vals["surf"], dtype=np.float64)
        rec[f"surface_error_mm_{m}"] = float(np.sqrt(np.nanmean(sf**2)) * 1e3) if np.any(np.isfinite(sf)) else None
        rec[f"coverage_{m}"] = float(np.mean(vals["cov"])) if vals["cov"] else float("nan")
        rec[f"rmse_px_frames_{m}"] = json.dumps([None if not np.isfinite(x) else round(float(x), 5) for x in rm])
    return rec


def _trial_motorcycle(params, rng):
    data = require("skimage.data", "the Middlebury motorcycle pair")

    left_rgb, right_rgb, gt_cv = data.stereo_motorcycle()
    left = np.rint(left_rgb.astype(np.float64).mean(axis=2))
    right = np.rint(right_rgb.astype(np.float64).mean(axis=2))
    gt = -np.asarray(gt_cv, dtype=np.float64)  # Middlebury: left x matches right x - d
    valid_all = np.isfinite(gt)
    noisy = params["condition"] == "noisy"
    if noisy:
        left = left + rng.normal(0, 2.0, left.shape)
        right = 1.2 * right + rng.normal(0, 2.0, right.shape)
    L8 = np.clip(np.rint(left), 0, 255).astype(np.uint8)
    R8 = np.clip(np.rint(right), 0, 255).astype(np.uint8)
    per = {m: {"rmse": [], "surf": [], "cov": []} for m in METHODS}
    sq = {m: [] for m in METHODS}
    d_peer = {}
    for name, matcher in (("sgbm", sgbm_matcher(64)), ("bm", bm_matcher(64))):
        d_peer[name] = opencv_disparity(matcher, L8, R8)
    rec = {}
    for region, roi in MOTORCYCLE_REGIONS.items():
        g, valid = _roi(gt, roi), _roi(valid_all, roi)
        tr = _tracker(roi, params, MOTORCYCLE_RANGE, "motorcycle_knots")
        _track(tr, 0.0, L8, R8)
        out = _track(
            tr, 1.0 / 30.0, L8, R8
        )  # a tracking step from the initialised solution (the same pair, a frame later)
        est = out.disparity_px
        rec[f"confidence_{region}"] = out.confidence
        for m, e in (("trocar", est), ("sgbm", _roi(d_peer["sgbm"], roi)), ("bm", _roi(d_peer["bm"], roi))):
            r, c = _rmse(e, g, valid)
            rec[f"rmse_px_{m}_{region}"] = r
            okb = valid & np.isfinite(e)
            rec[f"bias_px_{m}_{region}"] = float(np.mean(e[okb] - g[okb])) if np.any(okb) else None
            per[m]["rmse"].append(r)
            per[m]["cov"].append(c)
            ok = valid & np.isfinite(e)
            sq[m].append((e[ok] - g[ok]) ** 2)
    rec.update(_method_fields(per))
    for m in METHODS:
        allsq = np.concatenate(sq[m]) if sq[m] else np.array([])
        rec[f"rmse_px_{m}"] = float(np.sqrt(np.mean(allsq))) if allsq.size else float("nan")
    rec.update({"frames": 1, "lost_frames": 0, "roi": json.dumps(MOTORCYCLE_REGIONS), "image_size": "741x500"})
    return rec


def trial(params, rng):
    """One scene under one condition: RMSE and 3-D error of each method; rates (no timing: see the benchmarks)."""
    if params["scene"] == "motorcycle":
        return _trial_motorcycle(params, rng)
    return _trial_synthetic(params, rng)
