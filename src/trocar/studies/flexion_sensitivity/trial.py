"""Where does Beasley & Howe's ordering appear? The flexion study over the bench's unknowns (sections II-F, III).

The paper's result (Flex-Track < Straight-Track < Flex-Calculate < Straight-Calculate in max incursion depth,
9 of 10 subjects) does not appear on our default bench. The bench has parameters the paper does not give
(``docs/flexion-study.md``, parameter table); this study shows how the answer moves with each of them:

- **one-at-a-time sweeps** from the default bench (the flexion study's: the rod inclination, ``c`` and ``r_tear``
  identified from the paper's Straight-Calculate arm, an 8 Hz inner loop, no tracker latency, a frictionless port, the
  noise as a 3-D rms): rod inclination (the default's, 0, 15, 30 deg); the silicone's lateral stiffness factor ``c``
  1.5-12 (tip forces about 0.1-1 N); its tearing distance ``r_tear`` 1.19-4.76 mm; the inner-loop bandwidth 4-16 Hz; the
  tracker latency 0-4 periods (0-27.8 ms); Coulomb port friction 0-0.3; the noise per axis;
- **pairwise 3x3 maps** of the pairs that matter most: inclination x ``c``, ``c`` x ``r_tear``, inclination x
  latency, ``c`` x inner-loop bandwidth.

Every cell runs the same subjects (``subjects`` x ``trial_s`` with each of the four controllers) with
*common random numbers* (``paired_axes = ("cell", "controller")``: a subject's path draws and sensor noise
are the same in every cell and for every controller), so differences between controllers and between cells
are paired. Per cell (:func:`summarize`): the four mean max depths, the fraction of subjects in the paper's
order, and for each of the six pairs of controllers a paired t-test over subjects (two-sided), Holm-corrected
over the six pairs: an ordering "holds with support" when its adjusted p < 0.05 and the mean difference has
the paper's sign. (With 6 subjects a signed-rank test cannot reach p < 0.05 after Holm over 6 pairs: its
smallest two-sided p is 1/32.)

One cell's trials (port friction 0.3, subject 0) and the matching frictionless ones return a short trace
in their records (wrist deflection, stick/slip, tip depth, port normal force), from which the report draws
the stick-slip figure; every figure is built from the stored records alone.

``--quick``: 2 subjects x 6 s, the inclination x ``c`` map and the sweeps' extreme values (14 cells).
"""

from __future__ import annotations

import json

import numpy as np

from trocar.studies import flexion as fx

BASELINE = {
    **fx.BENCHES[fx.OPTIONS["bench"]],
    "wrist_bandwidth_hz": fx.OPTIONS["wrist_bandwidth_hz"],
    "tracker_latency_ms": fx.OPTIONS["tracker_latency_ms"],
    "port_friction": fx.OPTIONS["port_friction"],
    "noise_axes": fx.OPTIONS["noise_axes"],
}
"""The default bench of the flexion study (its options: the identified set of the three unknowns since issue 33),
the centre of every sweep."""


MAP_INCLINATIONS = tuple(sorted({BASELINE["rod_inclination_deg"], 0.0, 30.0}))
"""The maps' inclinations: the default bench's, the horizontal rod and the rod 30 deg down to the dish (the
flexion study's named benches)."""


PERIOD_MS = 1000.0 / 144.0


SWEEPS = {
    "rod_inclination_deg": tuple(sorted({BASELINE["rod_inclination_deg"], 0.0, 15.0, 30.0})),
    "lateral_stiffness_factor": (1.5, 3.0, 6.0, 12.0),
    "tear_distance_mm": (1.19, 2.38, 4.76),
    "wrist_bandwidth_hz": (4.0, 8.0, 16.0),
    "tracker_latency_ms": (0.0, round(PERIOD_MS, 3), round(2 * PERIOD_MS, 3), round(4 * PERIOD_MS, 3)),
    "port_friction": (0.0, 0.1, 0.3),
    "noise_axes": ("3d", "per_axis"),
}
"""One-at-a-time sweeps (full mode): each value with the other parameters at :data:`BASELINE`."""


QUICK_SWEEPS = {
    "tear_distance_mm": tuple(sorted({BASELINE["tear_distance_mm"], 4.76})),
    "wrist_bandwidth_hz": (4.0, 8.0),
    "tracker_latency_ms": (0.0, round(4 * PERIOD_MS, 3)),
    "port_friction": (0.0, 0.3),
    "noise_axes": ("3d", "per_axis"),
}


MAPS = {
    "inclination_x_stiffness": ("rod_inclination_deg", MAP_INCLINATIONS, "lateral_stiffness_factor", (3.0, 6.0, 12.0)),
    "stiffness_x_tearing": ("lateral_stiffness_factor", (3.0, 6.0, 12.0), "tear_distance_mm", (1.19, 2.38, 4.76)),
    "inclination_x_latency": (
        "rod_inclination_deg",
        MAP_INCLINATIONS,
        "tracker_latency_ms",
        (0.0, round(2 * PERIOD_MS, 3), round(4 * PERIOD_MS, 3)),
    ),
    "stiffness_x_bandwidth": ("lateral_stiffness_factor", (3.0, 6.0, 12.0), "wrist_bandwidth_hz", (4.0, 8.0, 16.0)),
}
"""Pairwise 3x3 maps (full mode): ``name -> (row parameter, values, column parameter, values)``."""


QUICK_MAPS = {"inclination_x_stiffness": MAPS["inclination_x_stiffness"]}


LABEL = {
    "rod_inclination_deg": "rod inclination (deg)",
    "lateral_stiffness_factor": "silicone lateral stiffness factor c",
    "tear_distance_mm": "tearing distance r_tear (mm)",
    "wrist_bandwidth_hz": "inner-loop bandwidth (Hz)",
    "tracker_latency_ms": "tracker latency (ms)",
    "port_friction": "port friction coefficient",
    "noise_axes": "tracker noise convention",
}


TRACE_FRICTION = 0.3  # the stick-slip trace: the port-friction cell with this coefficient, and the baseline


TRACE_WINDOW_S = 3.0


OPTIONS = {"subjects": 6, "trial_duration_s": 20.0, "population_seed": 0, "sensor_model": "ideal"}
"""``sensor_model``: the flexion study's tracker error model for every cell (``"ideal"``: the paper's rms noise;
``"realistic"``: plus static field distortion, mounting and registration errors, ``p_w`` from the robot)."""


CONTROLLERS = fx.CONTROLLERS


ORDER = fx.ORDER_EXPECTED  # increasing max depth in the paper


SHORT = {"flex_track": "FT", "straight_track": "ST", "flex_calculate": "FC", "straight_calculate": "SC"}


PAIRS = tuple((ORDER[i], ORDER[j]) for i in range(4) for j in range(i + 1, 4))  # the paper: first < second


ALPHA = 0.05


PAPER = {
    "order": "Flex-Track < Straight-Track < Flex-Calculate < Straight-Calculate (max depth)",
    "ordering_consistent_subjects": "9 of 10",
    "max_depth_mm": fx.PAPER["max_depth_mm"],
}


# ------------------------------------------------------------------------------------------------ cells


def value_text(v) -> str:
    """A cell parameter's value as text: a string as it is, a number as ``%g`` (cell names, axis labels)."""
    return v if isinstance(v, str) else f"{float(v):g}"


def cell_id(overrides: dict) -> str:
    """A cell's name from its departures from :data:`BASELINE` (``"baseline"`` for none), sorted by parameter."""
    diff = {k: v for k, v in overrides.items() if BASELINE[k] != v}
    if not diff:
        return "baseline"
    return ";".join(f"{k}={value_text(diff[k])}" for k in sorted(diff))


def cell_overrides(cid: str) -> dict:
    """The full parameter set of a cell named by :func:`cell_id` (the baseline plus its departures)."""
    out = dict(BASELINE)
    if cid == "baseline":
        return out
    for part in cid.split(";"):
        k, _, v = part.partition("=")
        if k not in BASELINE:
            raise ValueError(f"Expected a cell parameter among {tuple(BASELINE)}, got {k!r} in cell {cid!r}")
        out[k] = v if isinstance(BASELINE[k], str) else float(v)
    return out


def _cells(quick: bool) -> list[str]:
    sweeps, maps = (QUICK_SWEEPS, QUICK_MAPS) if quick else (SWEEPS, MAPS)
    ids: list[str] = []
    for _, (r, rv, c, cv) in maps.items():
        for a in rv:
            for b in cv:
                ids.append(cell_id({**BASELINE, r: a, c: b}))
    for k, vals in sweeps.items():
        for v in vals:
            ids.append(cell_id({**BASELINE, k: v}))
    seen: list[str] = []
    for i in ids:
        if i not in seen:
            seen.append(i)
    return seen


def grid(quick: bool, **options) -> dict:
    """Cells x subjects x controllers (quick: 14 cells x 2 subjects x 6 s)."""
    n = 2 if quick else int(options.get("subjects", OPTIONS["subjects"]))
    if n < 2:
        raise ValueError(f"Expected subjects >= 2 (paired tests), got {n}")
    trial_s = 6.0 if quick else float(options.get("trial_duration_s", OPTIONS["trial_duration_s"]))
    return {"cell": _cells(quick), "subject": list(range(n)), "controller": list(CONTROLLERS), "trial_s": [trial_s]}


def check_options(params: dict) -> None:
    """Option values checked before any trial runs."""
    n = fx.option_number(params, "subjects", OPTIONS["subjects"], int)
    if n < 2:
        raise ValueError(f"Expected subjects >= 2 (paired tests), got {n}")
    if not fx.option_number(params, "trial_duration_s", OPTIONS["trial_duration_s"]) > 0.0:
        raise ValueError(f"Expected trial_duration_s > 0 (s), got {params.get('trial_duration_s')!r}")
    fx.option_number(params, "population_seed", 0, int)
    if params.get("sensor_model", "ideal") not in fx.SENSOR_MODELS:
        raise ValueError(f"Expected sensor_model in {fx.SENSOR_MODELS}, got {params.get('sensor_model')!r}")


# ------------------------------------------------------------------------------------------------ trial


def _is_trace_trial(cid: str, subject: int) -> bool:
    return int(subject) == 0 and cid in ("baseline", cell_id({**BASELINE, "port_friction": TRACE_FRICTION}))


def trial(params: dict, rng: np.random.Generator) -> dict:
    """One subject x one controller on the bench of one cell."""
    cid = str(params["cell"])
    bench = cell_overrides(cid)
    p = {
        **fx.OPTIONS,
        **bench,
        "subject": int(params["subject"]),
        "controller": params["controller"],
        "trial_s": float(params["trial_s"]),
        "population_seed": int(params.get("population_seed", 0)),
        "sensor_model": params.get("sensor_model", "ideal"),
    }
    log, geo, cfg, traits = fx.run_trial_log(p, rng)
    m = fx.trial_metrics(log.t_s, log.p_tip_true, log.depth_beyond_wall_m, geo)
    rec = {
        "max_depth_mm": m["max_depth_mm"],
        "time_in_region_pct": m["time_in_region_pct"],
        "area_projection_mm2": m["area_projection_mm2"],
        "rms_tip_error_mm": 1e3 * float(np.sqrt(np.mean(np.sum((log.p_tip_true - log.p_tip_desired) ** 2, axis=1)))),
        "max_flexion_mm": 1e3 * log.max_flexion_m,
        "max_tip_force_n": log.max_tip_force_n,
        "port_stick_pct": 100.0 * float(np.mean(log.port_sticking))
        if log.port_sticking is not None and len(log.port_sticking)
        else 0.0,
        "max_wrist_deflection_um": 1e6 * float(np.max(np.abs(log.wrist_deflection_m)))
        if log.wrist_deflection_m is not None and len(log.wrist_deflection_m)
        else 0.0,
        "fallbacks": int(sum(log.fallbacks.values())),
        "safety_events": int(sum(v for k, v in log.safety_events.items() if k != "speed_limited")),
        "rod_not_converged": int(log.rod_not_converged),
        "trace": None,
    }
    if _is_trace_trial(cid, params["subject"]):
        t0 = 0.4 * float(params["trial_s"])
        sel = (log.t_s >= t0) & (log.t_s < t0 + TRACE_WINDOW_S)
        depth = geo.depth  # depth beneath the surface of the true tip
        rec["trace"] = json.dumps(
            {
                "t_s": [round(float(x), 4) for x in log.t_s[sel]],
                "wrist_deflection_um": [round(1e6 * float(x), 3) for x in log.wrist_deflection_m[sel]],
                "sticking": [int(x) for x in log.port_sticking[sel]],
                "normal_force_n": [round(float(x), 5) for x in log.port_normal_force_n[sel]],
                "tip_depth_mm": [round(1e3 * depth(p_), 4) for p_ in log.p_tip_true[sel]],
            }
        )
    return rec
