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
    EYE_TESTBED_OPTICS,
    TABLE_I_OPTICS,
    StereoPair,
    SurfaceTracker,
    SurfaceTrackerSystem,
    TrackerInputs,
    disparity_from_opencv,
)
from trocar.runner import ReportContent, ReportFigure, ReportTable, Study

__all__ = ["STUDY", "grid", "trial", "summarize", "report", "MOTORCYCLE_REGIONS", "estimate_rates"]

SCENES = ("slanted_plane", "spherical_cap", "deforming", "motorcycle")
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
def _sgbm(num_disparities: int = 64):
    cv2 = require("cv2", "the OpenCV SGBM peer")

    bs = 5
    return cv2.StereoSGBM_create(minDisparity=0, numDisparities=num_disparities, blockSize=bs, P1=8 * bs * bs,
                                 P2=32 * bs * bs, disp12MaxDiff=1, uniquenessRatio=10, speckleWindowSize=100,
                                 speckleRange=2)


def _bm(num_disparities: int = 64):
    cv2 = require("cv2", "the OpenCV BM peer")

    return cv2.StereoBM_create(numDisparities=num_disparities, blockSize=15)


def _peer(matcher, left_u8, right_u8):
    return disparity_from_opencv(matcher.compute(left_u8, right_u8))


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
def _spectral_peak_bpm(x, fs, lo_bpm, hi_bpm, exclude=None):
    x = np.asarray(x, dtype=np.float64)
    x = x - np.polyval(np.polyfit(np.arange(len(x)), x, 1), np.arange(len(x)))
    n = len(x)
    nfft = 16 * n
    X = np.abs(np.fft.rfft(x * np.hanning(n), nfft))
    f = np.fft.rfftfreq(nfft, 1.0 / fs) * 60.0
    band = (f >= lo_bpm) & (f <= hi_bpm)
    if exclude is not None:
        band &= np.abs(f - exclude[0]) > exclude[1] * exclude[0]
    if not np.any(band):
        return float("nan")
    k = int(np.argmax(np.where(band, X, -1.0)))
    if 0 < k < len(X) - 1:
        a, b, c = np.log(X[k - 1 : k + 2] + 1e-300)
        den = a - 2 * b + c
        dk = 0.5 * (a - c) / den if den != 0 else 0.0
    else:
        dk = 0.0
    return float((k + dk) * (f[1] - f[0]))


def estimate_rates(signal, fs: float, *, savgol_window_s: float = 0.7, savgol_polyorder: int = 2):
    """Respiration and heart rates (per minute) of a tracked point's motion.

    Savitzky-Golay low-pass (window ``savgol_window_s``) -> respiration; the remainder ->
    heartbeat.  Returns ``(respiration_bpm, heart_bpm, respiration_signal, heart_signal)``.
    """
    from scipy.signal import savgol_filter

    x = np.asarray(signal, dtype=np.float64)
    win = int(round(savgol_window_s * fs)) | 1
    resp = savgol_filter(x, win, savgol_polyorder)
    heart = x - resp
    r_bpm = _spectral_peak_bpm(resp, fs, 20.0, 200.0)
    h_bpm = _spectral_peak_bpm(heart, fs, 40.0, 300.0, exclude=(r_bpm, 0.15))
    return r_bpm, h_bpm, resp, heart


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
    return deforming_surface_scene(rng, respiration_bpm=float(params["respiration_bpm"]),
                                   heart_bpm=float(params["heart_bpm"]))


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
    return SurfaceTrackerSystem(SurfaceTracker(roi, knots=(m, n), disparity_range=rng_range, iterations=int(params["iterations"])))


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
    sgbm, bm = _sgbm(64), _bm(64)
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
        out = _track(tracker, k / fs, fr.left, fr.right)  # captured at the frame's time (static scenes: the scene's t_s stays 0)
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
                d = _peer(matcher, fr.left, fr.right)
                e = _roi(d, roi)
                r, c = _rmse(e, gt, valid)
                per[name]["rmse"].append(r)
                per[name]["cov"].append(c)
                per[name]["surf"].append(_surface_error_m(cam, e, gt, valid, roi))
    rec = _method_fields(per)
    rec.update({
        "frames": n_frames,
        "lost_frames": lost,
        "min_confidence": float(np.min(conf)),
        "roi": "x=%d y=%d w=%d h=%d" % roi,
        "image_size": f"{cam.width}x{cam.height}",
    })
    if deforming:
        r_bpm, h_bpm, _, _ = estimate_rates(centre, fs, savgol_window_s=float(params["savgol_window_s"]),
                                            savgol_polyorder=int(params["savgol_polyorder"]))
        true_r, true_h = float(params["respiration_bpm"]), float(params["heart_bpm"])
        rec.update({
            "respiration_bpm": r_bpm,
            "heart_bpm": h_bpm,
            "respiration_bpm_true": true_r,
            "heart_bpm_true": true_h,
            "respiration_bpm_error_pct": 100.0 * (r_bpm - true_r) / true_r,
            "heart_bpm_error_pct": 100.0 * (h_bpm - true_h) / true_h,
            "centre_depth_m_frames": json.dumps([round(z, 9) for z in centre]),
        })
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
    for name, matcher in (("sgbm", _sgbm(64)), ("bm", _bm(64))):
        d_peer[name] = _peer(matcher, L8, R8)
    rec = {}
    for region, roi in MOTORCYCLE_REGIONS.items():
        g, valid = _roi(gt, roi), _roi(valid_all, roi)
        tr = _tracker(roi, params, MOTORCYCLE_RANGE, "motorcycle_knots")
        _track(tr, 0.0, L8, R8)
        out = _track(tr, 1.0 / 30.0, L8, R8)  # a tracking step from the initialised solution (the same pair, a frame later)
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


def _scene_key(row):
    return row["scene"] if row["condition"] == "clean" else f"{row['scene']}_noisy"


def summarize(rows):
    """``rmse_px[method][scene]``, rate errors, Table I resolutions (frame rates: ``benchmarks/bench_vision_surface.py``)."""
    rmse = {m: {} for m in METHODS}
    surf = {m: {} for m in METHODS}
    for row in rows:
        key = _scene_key(row)
        for m in METHODS:
            v = row.get(f"rmse_px_{m}")
            rmse[m][key] = None if v is None or not np.isfinite(v) else float(v)
            s = row.get(f"surface_error_mm_{m}")
            if s is not None and np.isfinite(s):
                surf[m][key] = float(s)
    resp = [r["respiration_bpm_error_pct"] for r in rows if r.get("respiration_bpm_error_pct") is not None]
    heart = [r["heart_bpm_error_pct"] for r in rows if r.get("heart_bpm_error_pct") is not None]
    worst = lambda xs: float(max(xs, key=abs)) if xs else None  # noqa: E731
    smooth = [k for k in rmse["trocar"] if not k.startswith("motorcycle")]
    better = all(rmse["trocar"].get(k) is not None and rmse["sgbm"].get(k) is not None
                 and rmse["trocar"][k] < rmse["sgbm"][k] for k in smooth)
    every = all(rmse["trocar"].get(k) is not None and rmse["sgbm"].get(k) is not None
                and rmse["trocar"][k] < rmse["sgbm"][k] for k in rmse["trocar"])
    clean = [rmse["trocar"][k] for k in ("slanted_plane", "spherical_cap", "deforming") if rmse["trocar"].get(k) is not None]
    return {
        "rmse_px": rmse,
        "respiration_bpm_error_pct": worst(resp),
        "heart_bpm_error_pct": worst(heart),
        "surface_error_mm": surf,
        "trocar_max_clean_rmse_px": max(clean) if clean else None,
        "trocar_better_than_sgbm_on_every_synthetic_scene": bool(better),
        "trocar_better_than_sgbm_on_every_scene": bool(every),
        "depth_resolution_mm_per_px": {o.name: o.depth_resolution_m * 1e3 for o in TABLE_I_OPTICS},
        "eye_testbed_depth_for_3mm_per_px_m": EYE_TESTBED_OPTICS.depth_for_resolution(3e-3),
    }


def report(rows, summary):
    """Tables (ours beside the paper's and OpenCV's), figures of the deforming sequence."""
    content = ReportContent()
    scenes = sorted(summary["rmse_px"]["trocar"])
    fmt = lambda v, p=4: "-" if v is None else f"{v:.{p}f}"  # noqa: E731
    content.tables.append(ReportTable(
        title="Disparity RMSE (px) per scene, same frames for every method",
        columns=["scene", "trocar (ours)", "StereoSGBM", "StereoBM", "3-D error ours (mm)", "3-D error SGBM (mm)"],
        rows=[[s, fmt(summary["rmse_px"]["trocar"].get(s)), fmt(summary["rmse_px"]["sgbm"].get(s)),
               fmt(summary["rmse_px"]["bm"].get(s)), fmt(summary["surface_error_mm"]["trocar"].get(s), 3),
               fmt(summary["surface_error_mm"]["sgbm"].get(s), 3)] for s in scenes],
        note="OpenCV disparities converted to the paper's convention (d = -d_cv / 16); their invalid pixels are "
             "excluded (coverage in records.parquet). Goal: <= 0.1 px on clean smooth scenes.",
    ))
    rrows = [[r["condition"], fmt(r.get("respiration_bpm"), 2), fmt(r.get("respiration_bpm_true"), 1),
              fmt(r.get("heart_bpm"), 2), fmt(r.get("heart_bpm_true"), 1)] for r in rows if r["scene"] == "deforming"]
    content.tables.append(ReportTable(
        title="Rates recovered from a tracked surface point (Savitzky-Golay separation)",
        columns=["condition", "respiration (1/min)", "true", "heart (1/min)", "true"],
        rows=rrows,
        note="Paper (sec. V-A): rat respiration 75 breaths/min recovered from a fixed point of the tracked surface; "
             "pig heartbeat and respiration separated by Savitzky-Golay filtering (no rate printed).",
    ))
    content.tables.append(ReportTable(
        title="Depth resolution per pixel of disparity, Z^2 / (f B) (Table I with documented optics)",
        columns=["setup", "f (px)", "B (mm)", "Z (mm)", "ours (mm/px)", "paper"],
        rows=[[o.name, f"{o.f_px:.0f}", f"{o.baseline_m * 1e3:.1f}", f"{o.working_distance_m * 1e3:.0f}",
               f"{o.depth_resolution_m * 1e3:.3f}", "~3 mm/pix" if o is EYE_TESTBED_OPTICS else "(Table I lost in extraction)"]
              for o in TABLE_I_OPTICS],
        note=f"With the eye testbed's optics one pixel is worth 3 mm at Z = "
             f"{summary['eye_testbed_depth_for_3mm_per_px_m']:.2f} m (the text gives 0.6 m camera-to-robot).",
    ))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        for r in rows:
            if r["scene"] != "deforming" or "centre_depth_m_frames" not in r:
                continue
            z = np.asarray(json.loads(r["centre_depth_m_frames"]))
            fs = float(r.get("frame_rate_hz", 30.0))
            _, _, resp, heart = estimate_rates(z, fs, savgol_window_s=float(r.get("savgol_window_s", 0.7)),
                                               savgol_polyorder=int(r.get("savgol_polyorder", 2)))
            t = np.arange(len(z)) / fs
            fig, ax = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
            ax[0].plot(t, z * 1e3, label="tracked point depth")
            ax[0].plot(t, resp * 1e3, "r:", label="respiration (Savitzky-Golay)")
            ax[0].set_ylabel("Z (mm)")
            ax[0].legend(fontsize=8)
            ax[1].plot(t, heart * 1e3, label="heartbeat (remainder)")
            ax[1].set_xlabel("t (s)")
            ax[1].set_ylabel("mm")
            ax[1].legend(fontsize=8)
            content.figures.append(ReportFigure(f"tracked_point_{r['condition']}",
                                                f"Depth of the tracked centre point, {r['condition']} (cf. paper Fig. 15-16)", fig))
            fig2, ax2 = plt.subplots(figsize=(7, 3))
            for m in METHODS:
                vals = [np.nan if v is None else v for v in json.loads(r[f"rmse_px_frames_{m}"])]
                step = max(1, len(json.loads(r["rmse_px_frames_trocar"])) // max(1, len(vals)))
                ax2.semilogy(np.arange(len(vals)) * (step if m != "trocar" else 1) / fs, vals, ".-", label=m)
            ax2.set_xlabel("t (s)")
            ax2.set_ylabel("disparity RMSE (px)")
            ax2.legend(fontsize=8)
            content.figures.append(ReportFigure(f"rmse_frames_{r['condition']}",
                                                f"Per-frame disparity RMSE on the deforming surface, {r['condition']}", fig2))
    except ImportError:  # pragma: no cover - matplotlib is a core dependency
        content.notes.append("matplotlib unavailable: no figures")
    content.notes.append(
        "Disparity convention: the paper's (left (u, v) matches right (u + d, v)); negative for our rectified pairs. "
        "OpenCV's StereoBM/StereoSGBM give left x matching right x - d_cv, so d = -d_cv.")
    content.notes.append(
        "Frame rates are not part of the study (a trial reads no clock): benchmarks/bench_vision_surface.py times the "
        "three methods on the study's 320x240 frames, benchmarks/bench_stereo.py the 320x240 and 640x480 ROIs.")
    content.notes.append(
        "Heart rate 120 beats/min is an assumption (typical anaesthetised 20 kg pig); the rat's respiration "
        "(75/min) is from the paper. Table I's numbers did not survive the text extraction; our optics are documented "
        "in trocar.perception.TABLE_I_OPTICS.")
    return content


STUDY = Study(
    name="vision-surface",
    check_options=check_options,
    description="Stereo surface tracking (B-spline disparity, ZSSD Gauss-Newton) vs OpenCV SGBM/BM; respiration and heart rates",
    grid=grid,
    requires=("cv2", "skimage"),
    trial=trial,
    summarize=summarize,
    report=report,
    options={
        "knots": "8x6",
        "motorcycle_knots": "4x4",
        "iterations": 10,
        "frame_rate_hz": 30.0,
        "respiration_bpm": 75.0,
        "heart_bpm": 120.0,
        "savgol_window_s": 0.7,
        "savgol_polyorder": 2,
    },
    paper={
        "eye_testbed_depth_resolution_mm_per_px": 3.0,
        "eye_testbed_baseline_m": 0.18,
        "eye_testbed_focal_length_m": 0.012,
        "rat_respiration_bpm": 75.0,
        "video_rate_fps": 30.0,
        "table_i": "not recoverable from the extracted text",
    },
    trial_timeout_s=600.0,
)
