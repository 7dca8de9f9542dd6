"""The flexion study of Beasley & Howe (sections II-F, II-G, III): four controllers x synthetic subjects.

Each trial is one subject with one controller (Straight-Calculate, Straight-Track, Flex-Calculate,
Flex-Track) on the simulated bench (:mod:`trocar.sim.flexion.bench`) for one minute (10 s with
``--quick``). The subject (:mod:`trocar.sim.flexion.operator`) digs in the silicone inside the 40 mm
circle and relies on the virtual wall 6 mm under the surface; the controllers' order per subject is
counterbalanced (Williams square; recorded as ``order_position``: our simulated subjects neither learn nor
tire, so the order has no effect here).

Per trial (true tip, sampled at the tracker's 144 Hz; the paper used the tip tracker's record):

- ``time_in_region_pct``: share of samples beyond the wall;
- ``max_depth_mm``: deepest incursion beyond the wall;
- ``area_trapezoid_mm2``: trapezoidal rule between the wall and temporally adjacent tip positions
  inside the region (lateral distance between the two samples x mean depth beyond the wall);
- ``area_projection_mm2``: the trajectory inside the region projected onto two planes orthogonal to the
  wall and to each other (``normal-lateral`` and ``normal-vertical``); in each, the area of the
  region between the wall and the projected path (each lateral 0.1 mm bin counted once, at the deepest
  incursion over it), the two areas summed (each piece of silicone counted once per plane);
- ``hist_<k>_s``: seconds spent at incursion depths ``[0.5 k, 0.5 (k + 1))`` mm (Fig. 9);
- fault bookkeeping: fallbacks the controller took, safety-monitor events, rod solves that did not converge.

- ``max_depth_tracked_mm``, ``time_in_region_tracked_pct``: the same from the tip tracker's record (the
  paper's metric), in the registered frame;
- with ``sensor_model="realistic"``: ``registration_fre_mm`` and the tracked tip's static error
  (``static_tip_error_mm``, ``static_tip_error_depth_mm``) of the set-up.

Sensor model (option ``sensor_model``): ``"ideal"`` (default) -- the EM trackers have the paper's rms noise
only; ``"realistic"`` -- plus static field distortion, mounting misalignment and a registration estimated
from fiducials (:data:`trocar.sim.flexion.sensors.REALISTIC_MINIBIRD`, drawn once per set-up from
``sensor_seed``), with ``p_w`` of eq. (1) from the robot's encoders (option ``wrist_source``). Overrides for
sensitivity runs: ``em_position_bias_mm``, ``em_orientation_bias_deg``, ``em_mount_deg``,
``registration_pointer_mm``.

Bench options (defaults: the paper's horizontal rod and our earlier assumptions; sources and ranges in
``docs/flexion-study.md``, swept by ``trocar reproduce flexion-sensitivity``): ``rod_inclination_deg`` (0),
``lateral_stiffness_factor`` (3), ``tear_distance_mm`` (one rod diameter), ``wrist_bandwidth_hz`` (8),
``tracker_latency_ms`` (0, whole 6.94 ms periods), ``noise_axes`` (``"3d"`` or ``"per_axis"``),
``port_friction`` (0: frictionless) with ``wrist_stiffness_n_mm`` (3.5).

``summary.json``: under each controller key ``time_in_region_pct``, ``max_depth_mm_mean``,
``max_depth_mm_sd``, ``area_trapezoid_mm2``, ``area_projection_mm2`` (means over subjects),
``reduction_vs_straight_calculate_pct``, plus ``ordering_consistent_subjects`` and the repeated-measures
ANOVA p-values (statsmodels ``AnovaRM``).
"""

from __future__ import annotations

import math

import numpy as np

from trocar._optional import available, missing_extra
from trocar.runner import ReportContent, ReportFigure, ReportTable, Study, Trace, TrialOutput
from trocar.sim.flexion.bench import BenchConfig, BenchGeometry, SensorFault, run_flexion_trial
from trocar.sim.flexion.operator import SyntheticSubject, controller_order, sample_traits
from trocar.sim.flexion.sensors import REALISTIC_MINIBIRD, EMErrorModel

__all__ = ["STUDY", "grid", "trial", "summarize", "report", "trial_metrics", "CONTROLLERS", "PAPER", "TRACE_COLUMNS", "flexion_trace"]

CONTROLLERS = ("straight_calculate", "straight_track", "flex_calculate", "flex_track")
LABELS = {"straight_calculate": "Straight-Calculate", "straight_track": "Straight-Track", "flex_calculate": "Flex-Calculate", "flex_track": "Flex-Track"}
ORDER_EXPECTED = ("flex_track", "straight_track", "flex_calculate", "straight_calculate")  # increasing max depth
HIST_BIN_MM = 0.5
HIST_BINS = 16
OPTIONS = {
    "subjects": 10,
    "population_seed": 0,
    "faults": "none",
    # the paper's own geometry: tissue 740 mm, rod 600 mm, port 460 mm fit a horizontal rod exactly (a = 320, b = 280 mm)
    "rod_inclination_deg": 0.0,
    # the unknowns of the bench (docs/flexion-study.md, parameter table; swept by flexion-sensitivity)
    "lateral_stiffness_factor": 3.0,  # c of the silicone's k(d) = k_punch + c E d
    "tear_distance_mm": None,  # r_tear; None: one rod diameter (2.38 mm)
    "wrist_bandwidth_hz": 8.0,  # the wrist's PD inner loop (WristPDPlant natural frequency, zeta 1)
    "tracker_latency_ms": 0.0,  # rounded to whole tracker periods (6.94 ms), at most 4
    "noise_axes": "3d",  # the paper's rms noise as the 3-D rms ("3d") or per axis ("per_axis")
    "port_friction": 0.0,  # Coulomb coefficient of the rod in the Teflon port (0: frictionless)
    "wrist_stiffness_n_mm": 3.5,  # the servo's axial stiffness that lets the rod stick (used with port friction)
    "sensor_misalignment_deg": 0.0,
    "track_fit": "p_tip",
    "port_mismatch_mm": None,
    # EM tracker static errors: "ideal" = the paper's rms noise only (default, today's bench); "realistic" =
    # field distortion + mounting misalignment + an estimated registration (REALISTIC_MINIBIRD, docs section 4)
    "sensor_model": "ideal",
    "sensor_seed": 0,
    "em_position_bias_mm": None,  # override the realistic model's 3-D rms field (sensitivity runs)
    "em_orientation_bias_deg": None,
    "em_mount_deg": None,
    "registration_pointer_mm": None,
    # p_w of eq. (1): "em" (the EM wrist sensor; today's bench) or "robot" (the robot's encoders, the frame
    # of its PD loop; the EM wrist sensor then gives only the orientation); None: "em" for the ideal sensor
    # model, "robot" for the realistic one (docs section 4)
    "wrist_source": None,
}

SENSOR_MODELS = ("ideal", "realistic")

PAPER = {
    "time_in_region_pct": {"flex_track": "11 +- 5", "straight_track": "32 +- 10", "flex_calculate": "59 +- 13", "straight_calculate": "78 +- 10"},
    "max_depth_mm": {"flex_track": "1.0 +- 0.5", "straight_track": "2.0 +- 1.0", "flex_calculate": "4.3 +- 1.0", "straight_calculate": "6.0 +- 0.5"},
    "area_trapezoid_mm2": {"flex_track": "39 +- 21", "straight_track": "320 +- 330", "flex_calculate": "1500 +- 610", "straight_calculate": "3400 +- 1100"},
    "area_projection_mm2": {"flex_track": "15 +- 10", "straight_track": "86 +- 81", "flex_calculate": "230 +- 86", "straight_calculate": "352 +- 86"},
    "reduction_max_depth_pct": {"flex_calculate": 28, "straight_track": 67, "flex_track": 83},
    "reduction_damaged_outline_pct": {"flex_calculate": 35, "straight_track": 76, "flex_track": 96},
    "anova_p": "<= 0.001 (all measures)",
    "ordering_consistent_subjects": "9 of 10 (time in region and max depth)",
    "subjects": 10,
    "trial_s": 60,
}

TRACK_FITS = ("p_tip", "p_port")  # FlexionTipController(track_fit=...)

FAULT_SCHEDULES = {
    "none": (),
    # one of each tracker fault of the issue, and a wrist-sensor spike: the controller falls back or holds
    "tracker": (
        SensorFault("nan", 3.0, 3.1),
        SensorFault("freeze", 5.0, 5.2),
        SensorFault("gap", 7.0, 7.1),
        SensorFault("wrist_spike", 8.5, 8.51),
    ),
}


def grid(quick: bool, **options) -> dict:
    """Subjects x controllers (2 subjects x 10 s when ``quick``, else ``subjects`` x 60 s)."""
    n = 2 if quick else int(options.get("subjects", OPTIONS["subjects"]))
    if n < 1:
        raise ValueError(f"Expected subjects >= 1, got {n}")
    return {"subject": list(range(n)), "controller": list(CONTROLLERS), "trial_s": [10.0 if quick else 60.0]}


def check_options(params: dict) -> None:
    """Every option value checked before any trial runs (``Study.check_options``; raises ValueError)."""
    _config(params)
    if params.get("faults", "none") not in FAULT_SCHEDULES:
        raise ValueError(f"Expected faults in {tuple(FAULT_SCHEDULES)}, got {params.get('faults')!r}")
    if params.get("track_fit", "p_tip") not in TRACK_FITS:
        raise ValueError(f"Expected track_fit in {TRACK_FITS}, got {params.get('track_fit')!r}")
    mm = params.get("port_mismatch_mm")
    if mm is not None and not _number(params, "port_mismatch_mm") > 0.0:
        raise ValueError(f"Expected port_mismatch_mm > 0 (mm) or unset, got {mm!r}")
    _number(params, "population_seed", 0, int)


def _subject_traits(subject: int, population_seed: int):
    rng = np.random.default_rng(np.random.SeedSequence(int(population_seed), spawn_key=(int(subject),)))
    return sample_traits(rng)


def _number(params: dict, key: str, default=None, cast=float):
    """An option as a number, or a ValueError that names it."""
    v = params.get(key, default)
    try:
        return cast(v)
    except (TypeError, ValueError):
        raise ValueError(f"Expected option {key} to be a number, got {v!r}") from None


def sensor_error_model(params: dict) -> EMErrorModel | None:
    """The :class:`EMErrorModel` of a trial's options (``None`` for ``sensor_model="ideal"``)."""
    name = params.get("sensor_model", OPTIONS["sensor_model"]) or "ideal"
    if name not in SENSOR_MODELS:
        raise ValueError(f"Expected sensor_model in {SENSOR_MODELS}, got {name!r}")
    if name == "ideal":
        return None
    m = REALISTIC_MINIBIRD
    kw = {}
    for opt, attr, scale in (
        ("em_position_bias_mm", "position_bias_rms_m", 1e-3),
        ("em_orientation_bias_deg", "orientation_bias_rms_rad", math.pi / 180.0),
        ("em_mount_deg", "misalignment_rms_rad", math.pi / 180.0),
        ("registration_pointer_mm", "pointer_error_rms_m", 1e-3),
    ):
        if params.get(opt) is not None:
            kw[attr] = _number(params, opt) * scale
    return EMErrorModel(**{**m.__dict__, **kw}) if kw else m


def wrist_source(params: dict) -> str:
    """``p_w`` of eq. (1): the option, or ``"em"`` for the ideal sensor model and ``"robot"`` for the realistic one."""
    w = params.get("wrist_source")
    if w is None:
        return "robot" if (params.get("sensor_model") or "ideal") == "realistic" else "em"
    if w not in ("em", "robot"):
        raise ValueError(f"Expected wrist_source in ('em', 'robot'), got {w!r}")
    return str(w)


def _config(params: dict) -> BenchConfig:
    sensor_seed = 0 if params.get("sensor_seed") is None else _number(params, "sensor_seed", cast=int)
    noise_axes = params.get("noise_axes", OPTIONS["noise_axes"])
    if noise_axes not in ("3d", "per_axis"):
        raise ValueError(f"Expected noise_axes in ('3d', 'per_axis'), got {noise_axes!r}")
    return BenchConfig(
        rod_inclination_deg=_number(params, "rod_inclination_deg", OPTIONS["rod_inclination_deg"]),
        lateral_stiffness_factor=_number(params, "lateral_stiffness_factor", OPTIONS["lateral_stiffness_factor"]),
        tear_distance_m=BenchConfig.tear_distance_m if params.get("tear_distance_mm") is None else _number(params, "tear_distance_mm") / 1000.0,
        wrist_natural_frequency_hz=_number(params, "wrist_bandwidth_hz", OPTIONS["wrist_bandwidth_hz"]),
        tracker_latency_s=_number(params, "tracker_latency_ms", OPTIONS["tracker_latency_ms"]) / 1000.0,
        noise_axes=noise_axes,
        port_friction_coefficient=_number(params, "port_friction", OPTIONS["port_friction"]),
        wrist_axial_stiffness_n_m=1e3 * _number(params, "wrist_stiffness_n_mm", OPTIONS["wrist_stiffness_n_mm"]),
        sensor_misalignment_rad=math.radians(_number(params, "sensor_misalignment_deg", OPTIONS["sensor_misalignment_deg"])),
        sensor_errors=sensor_error_model(params),
        sensor_error_seed=sensor_seed,
        wrist_position_source=wrist_source(params),
    )


def run_trial_log(params: dict, rng: np.random.Generator):
    """The bench log of one trial (used by :func:`trial` and the report's trajectory figure)."""
    cfg = _config(params)
    geo = BenchGeometry.from_config(cfg)
    traits = _subject_traits(params["subject"], params.get("population_seed", 0))
    op_rng, sensor_rng = rng.spawn(2)
    op = SyntheticSubject(
        traits, op_rng, surface_center=geo.surface_center, normal_out=geo.normal_out, e_lateral=geo.e_lateral,
        e_vertical=geo.e_vertical, wall_depth_m=cfg.wall_depth_m, circle_radius_m=cfg.circle_diameter_m / 2, rate_hz=cfg.sensor_rate_hz,
    )  # fmt: skip
    faults = FAULT_SCHEDULES[params.get("faults", "none")]
    kw = {}
    if str(params["controller"]).startswith("flex"):
        kw["track_fit"] = params.get("track_fit", "p_tip")
        mm = params.get("port_mismatch_mm")
        kw["max_port_mismatch_m"] = None if mm is None else 1e-3 * float(mm)
    log = run_flexion_trial(params["controller"], op, sensor_rng, duration_s=float(params["trial_s"]), cfg=cfg, faults=faults, controller_kwargs=kw)
    return log, geo, cfg, traits


def _projection_area(u: np.ndarray, depth: np.ndarray, bin_m: float = 1e-4) -> float:
    """Area (m^2) between the wall and a path ``(u, depth)`` (depth beyond the wall > 0 inside), each u-bin once."""
    if u.size == 0:
        return 0.0
    lo = float(u.min())
    idx = np.floor((u - lo) / bin_m).astype(np.int64)
    best = np.zeros(int(idx.max()) + 1)
    np.maximum.at(best, idx, depth)
    return float(best.sum() * bin_m)


def trial_metrics(t_s, p_tip, depth_beyond, geo: BenchGeometry) -> dict:
    """Time in region, max depth, the two damaged areas and the depth histogram of one trajectory."""
    d = np.asarray(depth_beyond)
    inside = d > 0.0
    dt = float(np.median(np.diff(t_s))) if len(t_s) > 1 else 0.0
    lat = np.array([geo.lateral(p) for p in p_tip]) if len(p_tip) else np.zeros((0, 2))
    both = inside[:-1] & inside[1:]
    step = np.linalg.norm(np.diff(lat, axis=0), axis=1) if len(lat) > 1 else np.zeros(0)
    trap = float(np.sum(step[both] * 0.5 * (d[:-1][both] + d[1:][both])))
    # projections: densify the in-region segments so no 0.1 mm bin between two samples is skipped
    us, vs, ds = [], [], []
    for i in np.nonzero(both)[0]:
        n = max(2, int(math.ceil(step[i] / 5e-5)) + 1)
        f = np.linspace(0.0, 1.0, n)
        us.append(lat[i, 0] + f * (lat[i + 1, 0] - lat[i, 0]))
        vs.append(lat[i, 1] + f * (lat[i + 1, 1] - lat[i, 1]))
        ds.append(d[i] + f * (d[i + 1] - d[i]))
    if us:
        u, v, dd = np.concatenate(us), np.concatenate(vs), np.concatenate(ds)
        proj = _projection_area(u, dd) + _projection_area(v, dd)
    else:
        proj = 0.0
    hist = np.histogram(np.clip(d[inside] * 1e3, 0, HIST_BIN_MM * HIST_BINS - 1e-9), bins=HIST_BINS, range=(0.0, HIST_BIN_MM * HIST_BINS))[0] * dt
    out = {
        "time_in_region_pct": 100.0 * float(np.mean(inside)) if len(d) else 0.0,
        "max_depth_mm": 1e3 * max(float(d.max()), 0.0) if len(d) else 0.0,
        "area_trapezoid_mm2": 1e6 * trap,
        "area_projection_mm2": 1e6 * proj,
    }
    for k in range(HIST_BINS):
        out[f"hist_{k:02d}_s"] = float(hist[k])
    return out


#: the per-tick trace of a flexion trial (one row per 144 Hz EM update; SI units, world frame); a column the
#: bench's log does not carry (an older log) is left out
TRACE_COLUMNS = {
    "t_s": "simulation time of the outer-loop tick (s)",
    "p_tip_true_world_x/_y/_z": "true tip of the flexing rod (m)",
    "p_tip_measured_world_x/_y/_z": "tip as the EM tip tracker reported it, registered frame (m; NaN on a tracker fault)",
    "p_tip_desired_world_x/_y/_z": "desired tip after the forbidden-region fixture (m)",
    "p_master_world_x/_y/_z": "the subject's command before the fixture (m)",
    "p_wrist_world_x/_y/_z": "the true wrist, where the rod was solved (m)",
    "p_wrist_measured_world_x/_y/_z": "the wrist the controller used: EM sensor or encoders (m)",
    "p_wrist_setpoint_world_x/_y/_z": "the setpoint the safety monitor sent to the wrist's PD loop (m)",
    "p_wall_world_x/_y/_z": "a point of the virtual wall plane, 6 mm beneath the surface (m; constant)",
    "n_wall_world_x/_y/_z": "the wall plane's unit normal, out of the silicone (constant)",
    "depth_beyond_wall_m": "true tip beyond the wall (m; > 0 inside the forbidden region)",
    "tip_valid": "the tip tracker's sample was finite (bool)",
    "wrist_deflection_m": "port friction: the wrist's axial offset from the servo (m; 0 without friction)",
    "port_sticking": "the rod stuck in the port at that tick (bool)",
    "port_normal_force_n": "the port's normal force used for the friction limit (N)",
    "fallback": "the controller's fallback at that update ('' none; trocar.control.FALLBACKS)",
    "safety_state": "the safety monitor's state after that update (ENABLED, HOLD, FAULT)",
    "safety_event": "the safety monitor's event at that update ('' none)",
    "hold": "the controller held its previous setpoint (bool)",
}


def flexion_trace(log, geo: BenchGeometry, cfg: BenchConfig, params: dict) -> Trace:
    """The per-tick :class:`~trocar.runner.Trace` of a flexion bench log (:data:`TRACE_COLUMNS`)."""
    k = len(log.t_s)
    p_wall = geo.surface_center - cfg.wall_depth_m * geo.normal_out
    scene = {
        "study": "flexion", "controller": str(params.get("controller")), "rate_hz": float(cfg.sensor_rate_hz),
        "p_port_world": geo.p_port.tolist(), "surface_center_world": geo.surface_center.tolist(), "normal_out_world": geo.normal_out.tolist(),
        "wall_depth_m": float(cfg.wall_depth_m), "wall_moving": False, "rod_length_m": float(cfg.rod_length_m), "rod_diameter_m": float(cfg.rod_diameter_m),
    }  # fmt: skip
    return Trace.from_arrays(scene, {
        "t_s": log.t_s,
        "p_tip_true_world": log.p_tip_true, "p_tip_measured_world": log.p_tip_measured, "p_tip_desired_world": log.p_tip_desired,
        "p_master_world": log.p_master,
        "p_wrist_world": getattr(log, "p_wrist_world", None), "p_wrist_measured_world": getattr(log, "p_wrist_measured_world", None),
        "p_wrist_setpoint_world": getattr(log, "p_wrist_setpoint_world", None),
        "p_wall_world": np.tile(p_wall, (k, 1)), "n_wall_world": np.tile(geo.normal_out, (k, 1)),
        "depth_beyond_wall_m": log.depth_beyond_wall_m, "tip_valid": np.isfinite(log.p_tip_measured).all(axis=1),
        "wrist_deflection_m": log.wrist_deflection_m if log.wrist_deflection_m is not None else np.zeros(k),
        "port_sticking": log.port_sticking if log.port_sticking is not None else np.zeros(k, dtype=bool),
        "port_normal_force_n": log.port_normal_force_n if log.port_normal_force_n is not None else np.zeros(k),
        "fallback": getattr(log, "fallback", None), "safety_state": getattr(log, "safety_state", None),
        "safety_event": getattr(log, "safety_event", None), "hold": getattr(log, "hold", None),
    })  # fmt: skip


def trial(params: dict, rng: np.random.Generator, trace: bool = False):
    """One subject x one controller: run the bench and return flat per-trial scalars (with ``trace``: a
    :class:`~trocar.runner.TrialOutput` of the same record and the per-tick :func:`flexion_trace`)."""
    log, geo, cfg, traits = run_trial_log(params, rng)
    rec = trial_metrics(log.t_s, log.p_tip_true, log.depth_beyond_wall_m, geo)
    # the paper's metric: incursions as the tip tracker recorded them (in the registered frame)
    meas = log.p_tip_measured
    ok = np.isfinite(meas).all(axis=1)
    d_meas = np.array([geo.depth(p) for p in meas[ok]]) - cfg.wall_depth_m if ok.any() else np.zeros(0)
    rec["time_in_region_tracked_pct"] = 100.0 * float(np.mean(d_meas > 0.0)) if d_meas.size else 0.0
    rec["max_depth_tracked_mm"] = 1e3 * max(float(d_meas.max()), 0.0) if d_meas.size else 0.0
    rec["registration_fre_mm"] = 1e3 * log.registration_fre_m if math.isfinite(log.registration_fre_m) else None
    rec["static_tip_error_mm"] = 1e3 * float(np.linalg.norm(log.static_tip_error_m))
    rec["static_tip_error_depth_mm"] = 1e3 * float(-(log.static_tip_error_m @ geo.normal_out))
    lat_err = np.linalg.norm(log.p_tip_true - log.p_tip_desired, axis=1)
    rec.update(
        order_position=int(controller_order(int(params["subject"]), CONTROLLERS).index(params["controller"])),
        rms_tip_error_mm=1e3 * float(np.sqrt(np.mean(lat_err**2))),
        max_flexion_mm=1e3 * log.max_flexion_m,
        max_tip_force_n=log.max_tip_force_n,
        fallback_tip_invalid=int(log.fallbacks.get("tip_invalid", 0)),
        fallback_fit_failed=int(log.fallbacks.get("fit_failed", 0)),
        controller_holds=int(sum(v for k, v in log.fallbacks.items() if k not in ("tip_invalid", "fit_failed"))),
        safety_holds=int(log.safety_events.get("hold_stale", 0) + log.safety_events.get("hold_nonfinite", 0)),
        safety_faults=int(log.safety_events.get("fault", 0)),
        safety_state_final=log.safety_state_final,
        rod_not_converged=int(log.rod_not_converged),
        samples=int(len(log.t_s)),
        subject_speed_mm_s=1e3 * traits.speed_m_s,
        subject_press_mm=1e3 * traits.press_depth_m,
        subject_reaction_s=traits.reaction_time_s,
        port_stick_pct=100.0 * float(np.mean(log.port_sticking)) if log.port_sticking is not None and len(log.port_sticking) else 0.0,
        max_wrist_deflection_um=1e6 * float(np.max(np.abs(log.wrist_deflection_m))) if log.wrist_deflection_m is not None and len(log.wrist_deflection_m) else 0.0,
    )
    # the options, so that the report's re-run (Fig. 8) uses the same bench and controllers
    rec.update({k: params.get(k, v) for k, v in OPTIONS.items() if k != "subjects"})
    if trace:
        return TrialOutput(rec, flexion_trace(log, geo, cfg, params))
    return rec


# ------------------------------------------------------------------------------------------------ summary


def _by(rows: list[dict]) -> dict:
    table: dict = {}
    for r in rows:
        table.setdefault(int(r["subject"]), {})[r["controller"]] = r
    return {s: v for s, v in table.items() if all(c in v for c in CONTROLLERS)}


def _anova_p(rows_by_subject: dict, key: str) -> float | None:
    if len(rows_by_subject) < 2:
        return None
    try:
        import pandas as pd
        from statsmodels.stats.anova import AnovaRM
    except ImportError:  # summarize() records why (anova_unavailable) and the report says so
        return None
    data = [{"subject": s, "controller": c, "y": float(v[c][key])} for s, v in rows_by_subject.items() for c in CONTROLLERS]
    df = pd.DataFrame(data)
    if df["y"].std() == 0.0:
        return None
    try:
        res = AnovaRM(df, depvar="y", subject="subject", within=["controller"]).fit()
        p = float(res.anova_table["Pr > F"].iloc[0])
    except (ValueError, np.linalg.LinAlgError, ZeroDivisionError):
        return None
    return p if math.isfinite(p) else None


def summarize(rows: list[dict]) -> dict:
    """Per-controller means (sd over subjects), reductions vs Straight-Calculate, ordering count, ANOVA."""
    by = _by(rows)
    out: dict = {}
    for c in CONTROLLERS:
        rs = [r for r in rows if r["controller"] == c]
        if not rs:
            continue

        def col(k):
            return np.array([float(r[k]) for r in rs])

        md = col("max_depth_mm")
        out[c] = {
            "time_in_region_pct": float(col("time_in_region_pct").mean()),
            "time_in_region_pct_sd": float(col("time_in_region_pct").std(ddof=1)) if len(rs) > 1 else 0.0,
            "max_depth_mm_mean": float(md.mean()),
            "max_depth_mm_sd": float(md.std(ddof=1)) if len(rs) > 1 else 0.0,
            "area_trapezoid_mm2": float(col("area_trapezoid_mm2").mean()),
            "area_trapezoid_mm2_sd": float(col("area_trapezoid_mm2").std(ddof=1)) if len(rs) > 1 else 0.0,
            "area_projection_mm2": float(col("area_projection_mm2").mean()),
            "area_projection_mm2_sd": float(col("area_projection_mm2").std(ddof=1)) if len(rs) > 1 else 0.0,
            "rms_tip_error_mm": float(col("rms_tip_error_mm").mean()),
            **(
                {
                    "time_in_region_tracked_pct": float(col("time_in_region_tracked_pct").mean()),
                    "max_depth_tracked_mm_mean": float(col("max_depth_tracked_mm").mean()),
                    "max_depth_tracked_mm_sd": float(col("max_depth_tracked_mm").std(ddof=1)) if len(rs) > 1 else 0.0,
                }
                if all("max_depth_tracked_mm" in r for r in rs)
                else {}
            ),
            "subjects": len(rs),
            "fallback_tip_invalid": int(col("fallback_tip_invalid").sum()),
            "fallback_fit_failed": int(col("fallback_fit_failed").sum()),
            "controller_holds": int(col("controller_holds").sum()),
            "safety_faults": int(col("safety_faults").sum()),
        }
    base = out.get("straight_calculate")
    for c, v in out.items():
        if base and base["max_depth_mm_mean"] > 0:
            v["reduction_vs_straight_calculate_pct"] = 100.0 * (1.0 - v["max_depth_mm_mean"] / base["max_depth_mm_mean"])
            v["reduction_projection_area_vs_straight_calculate_pct"] = (
                100.0 * (1.0 - v["area_projection_mm2"] / base["area_projection_mm2"]) if base["area_projection_mm2"] > 0 else None
            )
        else:
            v["reduction_vs_straight_calculate_pct"] = None
            v["reduction_projection_area_vs_straight_calculate_pct"] = None
    consistent = sum(1 for v in by.values() if all(v[a]["max_depth_mm"] < v[b]["max_depth_mm"] for a, b in zip(ORDER_EXPECTED, ORDER_EXPECTED[1:])))
    consistent_time = sum(
        1 for v in by.values() if all(v[a]["time_in_region_pct"] < v[b]["time_in_region_pct"] for a, b in zip(ORDER_EXPECTED, ORDER_EXPECTED[1:]))
    )
    out["ordering_consistent_subjects"] = int(consistent)
    if by and all("max_depth_tracked_mm" in v[c] for v in by.values() for c in CONTROLLERS):
        out["ordering_consistent_subjects_tracked"] = sum(
            1 for v in by.values() if all(v[a]["max_depth_tracked_mm"] < v[b]["max_depth_tracked_mm"] for a, b in zip(ORDER_EXPECTED, ORDER_EXPECTED[1:]))
        )
    fres = [float(r["registration_fre_mm"]) for r in rows if r.get("registration_fre_mm") is not None]
    if fres:
        out["registration_fre_mm"] = float(np.mean(fres))
        out["static_tip_error_mm"] = float(np.mean([float(r["static_tip_error_mm"]) for r in rows]))
        out["static_tip_error_depth_mm"] = float(np.mean([float(r["static_tip_error_depth_mm"]) for r in rows]))
    out["ordering_consistent_subjects_time"] = int(consistent_time)
    out["subjects_complete"] = len(by)
    out["anova_p"] = {k: _anova_p(by, k) for k in ("time_in_region_pct", "max_depth_mm", "area_trapezoid_mm2", "area_projection_mm2")}
    if not (available("statsmodels") and available("pandas")):  # said in the report, never dropped silently
        out["anova_unavailable"] = str(missing_extra("statsmodels", "the repeated-measures ANOVA"))
    return out


# ------------------------------------------------------------------------------------------------ report


def _fmt(mean, sd=None, digits=1):
    if mean is None:
        return "n/a"
    return f"{mean:.{digits}f}" + (f" +- {sd:.{digits}f}" if sd is not None else "")


def report(rows: list[dict], summary: dict) -> ReportContent:
    """Tables beside the paper, Fig. 8/9/10/12/13 analogues, and notes on where we disagree."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    content = ReportContent()
    ctrls = [c for c in CONTROLLERS if c in summary]
    main_rows = []
    for c in ctrls:
        s = summary[c]
        main_rows.append([
            LABELS[c],
            _fmt(s["time_in_region_pct"], s.get("time_in_region_pct_sd"), 0), PAPER["time_in_region_pct"][c],
            _fmt(s["max_depth_mm_mean"], s["max_depth_mm_sd"], 2), PAPER["max_depth_mm"][c],
            _fmt(s["area_trapezoid_mm2"], s.get("area_trapezoid_mm2_sd"), 0), PAPER["area_trapezoid_mm2"][c],
            _fmt(s["area_projection_mm2"], s.get("area_projection_mm2_sd"), 0), PAPER["area_projection_mm2"][c],
        ])  # fmt: skip
    content.tables.append(
        ReportTable(
            "Forbidden-region incursions per controller (mean +- sd over subjects): ours vs Beasley & Howe",
            ["controller", "time in region % (ours)", "(paper)", "max depth mm (ours)", "(paper)", "area trapezoid mm^2 (ours)", "(paper)", "area projections mm^2 (ours)", "(paper)"],
            main_rows,
            note="Ours: simulated bench and synthetic subjects, true tip at 144 Hz. Paper: Section III.",
        )
    )
    red_rows = []
    for c in ("flex_calculate", "straight_track", "flex_track"):
        if c in summary:
            r = summary[c]["reduction_vs_straight_calculate_pct"]
            ra = summary[c].get("reduction_projection_area_vs_straight_calculate_pct")
            red_rows.append([LABELS[c], _fmt(r, None, 0), PAPER["reduction_max_depth_pct"][c], _fmt(ra, None, 0), PAPER["reduction_damaged_outline_pct"][c]])
    content.tables.append(
        ReportTable("Reduction vs Straight-Calculate", ["controller", "max depth % (ours)", "(paper)", "damaged outline % (ours)", "(paper)"], red_rows)
    )
    ap = summary.get("anova_p", {})
    unavailable = summary.get("anova_unavailable")
    if unavailable:
        content.notes.append(f"The repeated-measures ANOVA was not computed: {unavailable}.")
    content.tables.append(
        ReportTable(
            "Repeated-measures ANOVA (controller within subjects) and ordering",
            ["measure", "p (ours)", "paper"],
            [[k, ("not computed (statsmodels missing)" if unavailable else "n/a") if v is None else f"{v:.3g}", PAPER["anova_p"]] for k, v in ap.items()]
            + [["subjects with order FT < ST < FC < SC in max depth", f"{summary.get('ordering_consistent_subjects')} of {summary.get('subjects_complete')}", PAPER["ordering_consistent_subjects"]],
               ["... in time in region", f"{summary.get('ordering_consistent_subjects_time')} of {summary.get('subjects_complete')}", PAPER["ordering_consistent_subjects"]]],
        )  # fmt: skip
    )
    if all("max_depth_tracked_mm_mean" in summary[c] for c in ctrls):
        content.tables.append(
            ReportTable(
                "The paper's metric: incursions as the tip tracker recorded them (registered frame) vs the true tip",
                ["controller", "max depth mm, tracked (ours)", "max depth mm, true (ours)", "(paper, tracked)", "time %, tracked (ours)", "time %, true (ours)", "(paper, tracked)"],
                [
                    [LABELS[c], _fmt(summary[c]["max_depth_tracked_mm_mean"], summary[c]["max_depth_tracked_mm_sd"], 2), _fmt(summary[c]["max_depth_mm_mean"], summary[c]["max_depth_mm_sd"], 2), PAPER["max_depth_mm"][c],
                     _fmt(summary[c]["time_in_region_tracked_pct"], None, 0), _fmt(summary[c]["time_in_region_pct"], None, 0), PAPER["time_in_region_pct"][c]]
                    for c in ctrls
                ],
                note=f"Subjects with the paper's order in tracked max depth: {summary.get('ordering_consistent_subjects_tracked')} of {summary.get('subjects_complete')}.",
            )  # fmt: skip
        )
    fb_rows = [[LABELS[c], summary[c]["fallback_tip_invalid"], summary[c]["fallback_fit_failed"], summary[c]["controller_holds"], summary[c]["safety_faults"]] for c in ctrls]
    content.tables.append(ReportTable("Fallbacks and safety events (updates, summed over subjects)", ["controller", "tip invalid -> Straight-Calculate", "fit failed -> Straight", "holds", "safety faults"], fb_rows))

    by = _by(rows)
    colors = {"straight_calculate": "tab:red", "straight_track": "tab:orange", "flex_calculate": "tab:blue", "flex_track": "tab:green"}
    # Fig. 9: histogram of time at depth
    fig, ax = plt.subplots(figsize=(7, 4))
    edges = np.arange(HIST_BINS) * HIST_BIN_MM
    width = HIST_BIN_MM / (len(ctrls) + 1)
    for i, c in enumerate(ctrls):
        rs = [r for r in rows if r["controller"] == c]
        h = np.mean([[r[f"hist_{k:02d}_s"] for k in range(HIST_BINS)] for r in rs], axis=0)
        ax.bar(edges + i * width, h, width=width, label=LABELS[c], color=colors[c])
    ax.set_xlabel("incursion depth beyond the wall (mm)")
    ax.set_ylabel("mean time per trial (s)")
    ax.legend()
    content.figures.append(ReportFigure("fig9_depth_histogram", "Average time spent at incursion depths (cf. the paper's Fig. 9).", fig))
    # Fig. 10: max depth bars
    fig, ax = plt.subplots(figsize=(6, 4))
    for i, c in enumerate(ctrls):
        md = np.array([r["max_depth_mm"] for r in rows if r["controller"] == c])
        se = md.std(ddof=1) / math.sqrt(len(md)) if len(md) > 1 else 0.0
        ax.bar(i, md.mean(), yerr=se, color=colors[c], capsize=4)
        ax.plot([i, i], [md.min(), md.max()], "ko", mfc="none")
    ax.set_xticks(range(len(ctrls)), [LABELS[c] for c in ctrls], rotation=15)
    ax.set_ylabel("max incursion depth (mm)")
    content.figures.append(ReportFigure("fig10_max_depth", "Maximum incursion depth per controller: mean, one standard error, min/max (cf. Fig. 10).", fig))
    # Fig. 12-13: per subject, ordered by Straight-Calculate max depth
    subs = sorted(by, key=lambda s: by[s]["straight_calculate"]["max_depth_mm"]) if by else []
    for key, name, cap in (("time_in_region_pct", "fig12_time_per_subject", "Time in the forbidden region per subject (cf. Fig. 12)."), ("max_depth_mm", "fig13_depth_per_subject", "Maximum depth per subject, subjects ordered by Straight-Calculate (cf. Fig. 13).")):
        fig, ax = plt.subplots(figsize=(7, 4))
        for c in ctrls:
            ax.plot(range(len(subs)), [by[s][c][key] for s in subs], "o-", color=colors[c], label=LABELS[c])
        ax.set_xticks(range(len(subs)), [str(s) for s in subs])
        ax.set_xlabel("subject")
        ax.set_ylabel("time in region (%)" if key == "time_in_region_pct" else "max depth (mm)")
        ax.legend(fontsize=8)
        content.figures.append(ReportFigure(name, cap, fig))
    # Fig. 8: representative trajectories (re-run, 15 s, of the subject with the median Straight-Calculate depth)
    if subs:
        med = subs[len(subs) // 2]
        fig, ax = plt.subplots(figsize=(8, 4))
        for c in ctrls:
            rerun_s = min(15.0, float(by[med][c].get("trial_s", 15.0)))
            params = {**OPTIONS, **{k: by[med][c].get(k, OPTIONS.get(k)) for k in OPTIONS}, "subject": med, "controller": c, "trial_s": rerun_s}
            log, geo, cfg, _ = run_trial_log(params, np.random.default_rng(np.random.SeedSequence(0, spawn_key=(med, CONTROLLERS.index(c)))))
            lat = np.array([geo.lateral(p) for p in log.p_tip_true]) * 1e3
            ax.plot(lat[:, 1], -1e3 * log.depth_beyond_wall_m, color=colors[c], lw=0.8, label=LABELS[c])
        ax.axhline(0.0, color="k", lw=1)
        ax.set_xlabel("vertical position in the surface (mm)")
        ax.set_ylabel("height above the wall (mm)")
        ax.legend(fontsize=8)
        content.figures.append(ReportFigure("fig8_trajectories", f"Tip trajectories projected into the vertical plane, subject {med} (median), an illustrative {rerun_s:g} s re-run with seed 0 (cf. Fig. 8).", fig))

    # notes: our numbers against the paper's
    notes = []
    if "straight_calculate" in summary and "flex_track" in summary:
        reds = {c: summary[c]["reduction_vs_straight_calculate_pct"] for c in ("flex_calculate", "straight_track", "flex_track") if c in summary}
        notes.append(
            "Max-depth reductions vs Straight-Calculate, ours (paper): "
            + ", ".join(f"{LABELS[c]} {_fmt(v, None, 0)} % ({PAPER['reduction_max_depth_pct'][c]} %)" for c, v in reds.items())
            + "."
        )
        notes.append(
            f"Subjects with the paper's ordering (FT < ST < FC < SC) in max depth: {summary['ordering_consistent_subjects']} of {summary['subjects_complete']} (paper: 9 of 10)."
        )
    models = sorted({str(r.get("sensor_model") or "ideal") for r in rows})
    wsrc = sorted({wrist_source(r) for r in rows})
    sens = f"Sensor model: {', '.join(models)}; p_w of eq. (1) from: {', '.join(wsrc)}."
    if "registration_fre_mm" in summary:
        sens += (
            f" Static EM errors (field distortion, mounting, registration estimated from fiducials, sensor seed(s) "
            f"{', '.join(sorted({str(r.get('sensor_seed', 0)) for r in rows}))}): registration FRE {summary['registration_fre_mm']:.2f} mm; "
            f"static error of the tracked tip at the surface centre {summary['static_tip_error_mm']:.2f} mm "
            f"({summary['static_tip_error_depth_mm']:+.2f} mm along the depth: a tracked controller that converges puts the true tip "
            f"that much {'deeper' if summary['static_tip_error_depth_mm'] < 0 else 'shallower'} than the wall)."
        )
    nc = sum(int(r.get("rod_not_converged", 0) or 0) for r in rows)
    if nc:
        sens += (
            f" {nc} rod solve(s) missed their tolerance in {sum(1 for r in rows if r.get('rod_not_converged'))} trial(s); such a tick "
            "can hold a one-tick jump of the tip that sets that trial's max depth (docs/flexion-study.md, section 6)."
        )
    notes.append(sens)
    if "realistic" in models:
        notes.append(
            "With the realistic sensor model (docs/flexion-study.md, section 6): every static error is within published "
            "accuracy of 6-DOF EM trackers of the paper's era, drawn once per set-up; the numbers above are what the bench "
            "gives, not tuned. Flex-Track fitted from the tip (eq. (9)) is the most sensitive to orientation errors (the "
            "slope-fitted port moves by centimetres for a few mrad), so it falls behind Straight-Track; the tracked "
            "controllers' true tips sit off the wall by the tracked tip's static error, which the tracker's own record "
            "(the paper's metric) cannot see."
        )
    notes.append(
        "Where we disagree with the paper and why we believe it does (docs/flexion-study.md): (1) with the ideal sensor model our Flex-Calculate "
        "is about as good as the tracked controllers, not between them, because our simulated EM sensors have only "
        "the paper's rms noise (no field distortion, mounting misalignment or registration error, the factors the "
        "paper names for Flex-Calculate) and the port-based fit is well conditioned; (2) our Flex-Track is not better "
        "than Straight-Track: both converge on the tracked tip and what limits them is the tip lagging the subject "
        "while the silicone holds it, which neither Jacobian models, and the slope-fitted port (eq. (9)) makes the "
        "flexion Jacobian noisy; (3) the tracked controllers spend "
        + " and ".join(f"{_fmt(summary[c]['time_in_region_pct'], None, 0)} % ({LABELS[c]})" for c in ("straight_track", "flex_track") if c in summary)
        + " of the time beyond the wall, not 11-32 %, because the subjects press beyond it, the fixture puts the desired tip on the wall, and a "
        "converged controller leaves the true tip on either side of it (tracker noise 0.13 mm)."
    )
    content.notes.extend(notes)
    return content


STUDY = Study(
    name="flexion",
    description="Beasley & Howe: four Jacobian tip controllers x synthetic subjects, forbidden-region incursions (II-F, II-G, III)",
    grid=grid,
    trial=trial,
    summarize=summarize,
    report=report,
    options=OPTIONS,
    paper=PAPER,
    trial_timeout_s=300.0,
    check_options=check_options,
    trace_columns=TRACE_COLUMNS,
)
