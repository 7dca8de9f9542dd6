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

Bench options (sources and ranges in ``docs/flexion-study.md``, swept by ``trocar reproduce
flexion-sensitivity``): ``bench`` names a set of the three unknowns the paper does not give (:data:`BENCHES`:
``"identified"``, the default, fitted to the paper's Straight-Calculate arm alone by ``trocar reproduce
flexion-identification``; ``"horizontal"``, the rod read as horizontal from the paper's distances;
``"inclined_30"``), each overridden by its own option when given: ``rod_inclination_deg``,
``lateral_stiffness_factor``, ``tear_distance_mm``; then ``wrist_bandwidth_hz`` (8),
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

from trocar.runner import (
    Trace,
    TrialOutput,
)
from trocar.sim.flexion.bench import run_flexion_trial
from trocar.sim.flexion.operator import SubjectTraits, SyntheticSubject, controller_order, sample_traits
from trocar.sim.flexion.plant import BenchConfig, BenchGeometry, SensorFault
from trocar.sim.flexion.sensors import REALISTIC_MINIBIRD, EMErrorModel

CONTROLLERS = ("straight_calculate", "straight_track", "flex_calculate", "flex_track")


LABELS = {
    "straight_calculate": "Straight-Calculate",
    "straight_track": "Straight-Track",
    "flex_calculate": "Flex-Calculate",
    "flex_track": "Flex-Track",
}


ORDER_EXPECTED = ("flex_track", "straight_track", "flex_calculate", "straight_calculate")  # increasing max depth


HIST_BIN_MM = 0.5


HIST_BINS = 16


OPTIONS = {
    "subjects": 10,
    "population_seed": 0,
    "faults": "none",
    # the bench's three unknowns (docs/flexion-study.md, parameter table): a named set of BENCHES ("identified":
    # fitted to the paper's Straight-Calculate by `trocar reproduce flexion-identification`), each of the three
    # overridden by its own option when that is given (not None)
    "bench": "identified",
    "rod_inclination_deg": None,  # psi, deg: > 0 the rod runs down to the dish, < 0 up to it
    "lateral_stiffness_factor": None,  # c of the silicone's k(d) = k_punch + c E d
    "tear_distance_mm": None,  # r_tear, mm
    "wrist_bandwidth_hz": 8.0,  # the wrist's PD inner loop (WristPDPlant natural frequency, zeta 1)
    "tracker_latency_ms": 0.0,  # rounded to whole tracker periods (6.94 ms), at most 4
    "noise_axes": "3d",  # the paper's rms noise as the 3-D rms ("3d") or per axis ("per_axis")
    "port_friction": 0.0,  # Coulomb coefficient of the rod in the Teflon port (0: frictionless)
    "wrist_stiffness_n_mm": 3.5,  # the servo's axial stiffness that lets the rod stick (used with port friction)
    "sensor_misalignment_deg": 0.0,
    "track_fit": "p_tip",
    "port_mismatch_mm": None,
    # Flex-Track's port prior: the sd of a (mm; docs/flexion-model.md, "Port prior"); None: eq. (9) alone
    "track_prior_mm": 7.5,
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


BENCH_PARAMETERS = ("rod_inclination_deg", "lateral_stiffness_factor", "tear_distance_mm")


BENCHES = {
    # identified from the paper's Straight-Calculate alone (max depth, time in region; the areas held out):
    # `trocar reproduce flexion-identification --seed 0`, docs/flexion-study.md section 4b
    "identified": {"rod_inclination_deg": -30.0, "lateral_stiffness_factor": 3.0, "tear_distance_mm": 1.19},
    # the paper's distances read as a horizontal rod (a = 320, b = 280 mm): the default until issue 33
    "horizontal": {"rod_inclination_deg": 0.0, "lateral_stiffness_factor": 3.0, "tear_distance_mm": 2.38},
    # the rod 30 deg down to the dish (BenchConfig's own default; the first bench of this study)
    "inclined_30": {"rod_inclination_deg": 30.0, "lateral_stiffness_factor": 3.0, "tear_distance_mm": 2.38},
}
"""Named sets of the bench's three unknowns (option ``bench``); each can be overridden by its own option."""


def bench_parameters(params: dict) -> dict:
    """The bench's three unknowns of a trial's options: the named ``bench`` (:data:`BENCHES`), then each of
    :data:`BENCH_PARAMETERS` given explicitly (not None) instead of the set's value."""
    name = params.get("bench", OPTIONS["bench"]) or OPTIONS["bench"]
    if name not in BENCHES:
        raise ValueError(f"Expected bench in {tuple(BENCHES)}, got {name!r}")
    out = dict(BENCHES[name])
    for k in BENCH_PARAMETERS:
        if params.get(k) is not None:
            out[k] = option_number(params, k)
    return out


PAPER = {
    "time_in_region_pct": {
        "flex_track": "11 +- 5",
        "straight_track": "32 +- 10",
        "flex_calculate": "59 +- 13",
        "straight_calculate": "78 +- 10",
    },
    "max_depth_mm": {
        "flex_track": "1.0 +- 0.5",
        "straight_track": "2.0 +- 1.0",
        "flex_calculate": "4.3 +- 1.0",
        "straight_calculate": "6.0 +- 0.5",
    },
    "area_trapezoid_mm2": {
        "flex_track": "39 +- 21",
        "straight_track": "320 +- 330",
        "flex_calculate": "1500 +- 610",
        "straight_calculate": "3400 +- 1100",
    },
    "area_projection_mm2": {
        "flex_track": "15 +- 10",
        "straight_track": "86 +- 81",
        "flex_calculate": "230 +- 86",
        "straight_calculate": "352 +- 86",
    },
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
    # one of each tracker fault (NaN, frozen, gap) and a wrist-sensor spike: the controller falls back or holds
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
    if mm is not None and not option_number(params, "port_mismatch_mm") > 0.0:
        raise ValueError(f"Expected port_mismatch_mm > 0 (mm) or unset, got {mm!r}")
    tp = params.get("track_prior_mm", OPTIONS["track_prior_mm"])
    if tp is not None and not option_number(params, "track_prior_mm") > 0.0:
        raise ValueError(f"Expected track_prior_mm > 0 (mm) or null (eq. (9) alone), got {tp!r}")
    option_number(params, "population_seed", 0, int)


def subject_traits(subject: int, population_seed: int) -> SubjectTraits:
    """The traits of synthetic subject ``subject`` of population ``population_seed``: the same subject in every
    trial, controller and study that names it (drawn from ``SeedSequence(population_seed, spawn_key=(subject,))``)."""
    rng = np.random.default_rng(np.random.SeedSequence(int(population_seed), spawn_key=(int(subject),)))
    return sample_traits(rng)


def synthetic_subject(
    traits: SubjectTraits, rng: np.random.Generator, geo: BenchGeometry, cfg: BenchConfig
) -> SyntheticSubject:
    """The subject with ``traits`` at work on the bench (``geo``, ``cfg``): inside its circle on the silicone,
    relying on the virtual wall, at the tracker's rate; ``rng`` draws its path."""
    return SyntheticSubject(
        traits,
        rng,
        surface_center=geo.surface_center,
        normal_out=geo.normal_out,
        e_lateral=geo.e_lateral,
        e_vertical=geo.e_vertical,
        wall_depth_m=cfg.wall_depth_m,
        circle_radius_m=cfg.circle_diameter_m / 2,
        rate_hz=cfg.sensor_rate_hz,
    )


def option_number(params: dict, key: str, default=None, cast=float):
    """Option ``key`` of ``params`` (``default`` when absent) as ``cast`` of it, or a ValueError that names it
    (the flexion studies' option checks: this study's and ``flexion-sensitivity``'s)."""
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
            kw[attr] = option_number(params, opt) * scale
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
    sensor_seed = 0 if params.get("sensor_seed") is None else option_number(params, "sensor_seed", cast=int)
    noise_axes = params.get("noise_axes", OPTIONS["noise_axes"])
    if noise_axes not in ("3d", "per_axis"):
        raise ValueError(f"Expected noise_axes in ('3d', 'per_axis'), got {noise_axes!r}")
    bench = bench_parameters(params)
    return BenchConfig(
        rod_inclination_deg=bench["rod_inclination_deg"],
        lateral_stiffness_factor=bench["lateral_stiffness_factor"],
        # mm -> m by a decimal shift (one rounding): 2.38 mm is BenchConfig's 2.38e-3 m exactly
        tear_distance_m=float(f"{bench['tear_distance_mm']!r}e-3"),
        wrist_natural_frequency_hz=option_number(params, "wrist_bandwidth_hz", OPTIONS["wrist_bandwidth_hz"]),
        tracker_latency_s=option_number(params, "tracker_latency_ms", OPTIONS["tracker_latency_ms"]) / 1000.0,
        noise_axes=noise_axes,
        port_friction_coefficient=option_number(params, "port_friction", OPTIONS["port_friction"]),
        wrist_axial_stiffness_n_m=1e3 * option_number(params, "wrist_stiffness_n_mm", OPTIONS["wrist_stiffness_n_mm"]),
        sensor_misalignment_rad=math.radians(
            option_number(params, "sensor_misalignment_deg", OPTIONS["sensor_misalignment_deg"])
        ),
        sensor_errors=sensor_error_model(params),
        sensor_error_seed=sensor_seed,
        wrist_position_source=wrist_source(params),
    )


def fit_metrics(log) -> dict:
    """What the controller's fit did over the trial, so that a silent fallback cannot pass for a fit: the port
    prior's mean and least weight (1: ``a`` from the known port, 0: from the end slopes, eq. (9)), the model tip's
    error against the true tip (mm; the model's tip also for the Track variants, which steer the tracked one) and
    the model's port distance (mm). NaN without an update."""
    ok = ~np.asarray(log.hold, dtype=bool) if log.hold is not None else np.zeros(0, dtype=bool)
    if log.port_prior_weight is None or not ok.any():
        nan = math.nan
        return dict(
            port_prior_weight_mean=nan,
            port_prior_weight_min=nan,
            model_tip_error_mm_median=nan,
            model_tip_error_mm_p95=nan,
            port_distance_mm_median=nan,
        )
    err = np.linalg.norm(log.p_tip_model_world[ok] - log.p_tip_true[ok], axis=1)
    err = err[np.isfinite(err)]
    w = log.port_prior_weight[ok]
    return dict(
        port_prior_weight_mean=float(np.nanmean(w)),
        port_prior_weight_min=float(np.nanmin(w)),
        model_tip_error_mm_median=1e3 * float(np.median(err)) if err.size else math.nan,
        model_tip_error_mm_p95=1e3 * float(np.percentile(err, 95)) if err.size else math.nan,
        port_distance_mm_median=1e3 * float(np.nanmedian(log.port_distance_m[ok])),
    )


def run_trial_log(params: dict, rng: np.random.Generator):
    """The bench log of one trial (used by :func:`trial` and the report's trajectory figure)."""
    cfg = _config(params)
    geo = BenchGeometry.from_config(cfg)
    traits = subject_traits(params["subject"], params.get("population_seed", 0))
    op_rng, sensor_rng = rng.spawn(2)
    op = synthetic_subject(traits, op_rng, geo, cfg)
    faults = FAULT_SCHEDULES[params.get("faults", "none")]
    kw = {}
    if str(params["controller"]).startswith("flex"):
        kw["track_fit"] = params.get("track_fit", "p_tip")
        mm = params.get("port_mismatch_mm")
        kw["max_port_mismatch_m"] = None if mm is None else 1e-3 * float(mm)
        tp = params.get("track_prior_mm", OPTIONS["track_prior_mm"])
        kw["port_prior_sigma_m"] = None if tp is None else 1e-3 * float(tp)
    log = run_flexion_trial(
        params["controller"],
        op,
        sensor_rng,
        duration_s=float(params["trial_s"]),
        cfg=cfg,
        faults=faults,
        controller_kwargs=kw,
    )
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
    hist = (
        np.histogram(
            np.clip(d[inside] * 1e3, 0, HIST_BIN_MM * HIST_BINS - 1e-9),
            bins=HIST_BINS,
            range=(0.0, HIST_BIN_MM * HIST_BINS),
        )[0]
        * dt
    )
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
    "p_tip_measured_world_x/_y/_z": "tip as the EM tip tracker reported it, registered frame (m; NaN on a tracker "
    "fault)",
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
        "study": "flexion",
        "controller": str(params.get("controller")),
        "rate_hz": float(cfg.sensor_rate_hz),
        "p_port_world": geo.p_port.tolist(),
        "surface_center_world": geo.surface_center.tolist(),
        "normal_out_world": geo.normal_out.tolist(),
        "wall_depth_m": float(cfg.wall_depth_m),
        "wall_moving": False,
        "rod_length_m": float(cfg.rod_length_m),
        "rod_diameter_m": float(cfg.rod_diameter_m),
    }
    return Trace.from_arrays(
        scene,
        {
            "t_s": log.t_s,
            "p_tip_true_world": log.p_tip_true,
            "p_tip_measured_world": log.p_tip_measured,
            "p_tip_desired_world": log.p_tip_desired,
            "p_master_world": log.p_master,
            "p_wrist_world": getattr(log, "p_wrist_world", None),
            "p_wrist_measured_world": getattr(log, "p_wrist_measured_world", None),
            "p_wrist_setpoint_world": getattr(log, "p_wrist_setpoint_world", None),
            "p_wall_world": np.tile(p_wall, (k, 1)),
            "n_wall_world": np.tile(geo.normal_out, (k, 1)),
            "depth_beyond_wall_m": log.depth_beyond_wall_m,
            "tip_valid": np.isfinite(log.p_tip_measured).all(axis=1),
            "wrist_deflection_m": log.wrist_deflection_m if log.wrist_deflection_m is not None else np.zeros(k),
            "port_sticking": log.port_sticking if log.port_sticking is not None else np.zeros(k, dtype=bool),
            "port_normal_force_n": log.port_normal_force_n if log.port_normal_force_n is not None else np.zeros(k),
            "fallback": getattr(log, "fallback", None),
            "safety_state": getattr(log, "safety_state", None),
            "safety_event": getattr(log, "safety_event", None),
            "hold": getattr(log, "hold", None),
        },
    )


#: Fig. 8 of the report: the tip's path in the vertical plane over the first seconds of a trial, stored in
#: the record (decimated) so that the report needs no re-run
FIG8_WINDOW_S = 15.0
FIG8_EVERY = 4  # every 4th 144 Hz update: 36 Hz, smooth at the figure's scale


def fig8_fields(log, geo: BenchGeometry) -> dict:
    """The record fields of the report's Fig. 8: ``fig8_vertical_mm`` (the tip's vertical position in the
    surface) and ``fig8_height_mm`` (its height above the wall), comma-separated, over the first
    :data:`FIG8_WINDOW_S` of the trial, every :data:`FIG8_EVERY`-th update."""
    t = np.asarray(log.t_s)
    keep = np.nonzero(t <= t[0] + FIG8_WINDOW_S + 1e-9)[0][::FIG8_EVERY] if t.size else np.zeros(0, dtype=int)
    vertical_mm = [1e3 * float(geo.lateral(log.p_tip_true[i])[1]) for i in keep]
    height_mm = [-1e3 * float(log.depth_beyond_wall_m[i]) for i in keep]
    return {
        "fig8_vertical_mm": ",".join(f"{v:.3f}" for v in vertical_mm),
        "fig8_height_mm": ",".join(f"{v:.3f}" for v in height_mm),
    }


def fig8_path(record: dict):
    """``(vertical_mm, height_mm)`` arrays from a record's :func:`fig8_fields`; ``None`` when it has none."""
    v, h = record.get("fig8_vertical_mm"), record.get("fig8_height_mm")
    if not isinstance(v, str) or not isinstance(h, str) or not v or not h:
        return None
    return np.array([float(x) for x in v.split(",")]), np.array([float(x) for x in h.split(",")])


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
        **fit_metrics(log),
        controller_holds=int(sum(v for k, v in log.fallbacks.items() if k not in ("tip_invalid", "fit_failed"))),
        safety_holds=int(log.safety_events.get("hold_stale", 0) + log.safety_events.get("hold_nonfinite", 0)),
        safety_faults=int(log.safety_events.get("fault", 0)),
        safety_state_final=log.safety_state_final,
        rod_not_converged=int(log.rod_not_converged),
        samples=int(len(log.t_s)),
        subject_speed_mm_s=1e3 * traits.speed_m_s,
        subject_press_mm=1e3 * traits.press_depth_m,
        subject_reaction_s=traits.reaction_time_s,
        port_stick_pct=100.0 * float(np.mean(log.port_sticking))
        if log.port_sticking is not None and len(log.port_sticking)
        else 0.0,
        max_wrist_deflection_um=1e6 * float(np.max(np.abs(log.wrist_deflection_m)))
        if log.wrist_deflection_m is not None and len(log.wrist_deflection_m)
        else 0.0,
    )
    rec.update(fig8_fields(log, geo))
    # the options the trial ran with (the report and the sensitivity study read them)
    rec.update({k: params.get(k, v) for k, v in OPTIONS.items() if k != "subjects"})
    rec.update(bench_parameters(params))  # the three unknowns as the trial ran them (the set's or overridden)
    if trace:
        return TrialOutput(rec, flexion_trace(log, geo, cfg, params))
    return rec
