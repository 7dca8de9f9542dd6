"""Reproduction of Yi's home-position study (report section 5, Table 1, Fig. 5.1-5.12).

3 sheath shapes x 3 contact angles x 6 trials from random start positions; in every trial both
methods (the report's threshold/midpoint baseline and trocar's improved onset + lag-compensated
method) home the *same* simulated test bed from the *same* start, error = experimental minus true
home. Each homing runs the diagram ``trocar home`` runs on the MX-106
(:func:`trocar.hardware.homing_run.build_homing_diagram`: servo read, log, state machine, servo
write, supervisor) with the simulated bench as the servo (:class:`trocar.sim.homing.bench.BenchServo`,
the same raw register quantisation the pty emulator serves); the end-to-end pty path is exercised by
the tests and by ``trocar home --emulate``.

Each configuration (a re-arrangement of the sheath) gets its own tendon asymmetries, drawn from a
generator seeded by the ``setup_seed`` option and the configuration, so the two methods and all
six trials of a configuration share one physical setup.
"""

from __future__ import annotations

import json
import math

import numpy as np

from trocar.calibration.homing import HomingConfig
from trocar.devices.dynamixel import amps_from_current_raw
from trocar.hardware.homing_run import run_homing
from trocar.instruments.tendon import SHEATH_SHAPES
from trocar.sim.homing.bench import (
    CONTACT_ANGLES_DEG,
    REPORT_CONTACT_CURRENT_A,
    BenchServo,
    TendonBench,
    setup_seeded,
)

SHEATHS = SHEATH_SHAPES


METHOD_NAMES = ("baseline", "improved")


#: The report's name of each sheath shape (Yi's).
SHEATH_LABELS = {"straight": "Straight", "half-sine": "Sin(0.5x)", "sine": "Sin(x)"}


#: The study's options and their defaults. ``no_load_current_true_a``: the bench's actual no-load current I0 (the
#: algorithm always assumes the report's 0.4 A).
OPTIONS = {
    "setup_seed": 2024,
    "current_noise_a": 0.02,
    "pairs": 3,
    "trials": 6,
    "wall_stiffness_nm_per_rad": 30.0,
    "no_load_current_true_a": 0.4,
}


# Yi, Table 1 and Tables 2-10 (theta_err per trial, its average and population sigma), degrees.
PAPER = {
    "table1_theta_err_deg": {
        "straight/52.7": [2.75, 3.24, 3.01, 2.73, 3.27, 3.01],
        "straight/53.3": [1.45, 2.16, 4.07, 1.45, 2.13, 4.1],
        "straight/53.9": [0.1, 0.14, 1.5, 0.1, 0.14, 1.5],
        "half-sine/52.7": [2.2, 5.68, 4.51, 2.3, 5.59, 4.51],
        "half-sine/53.3": [1.45, 2.16, 6.07, 1.46, 2.16, 6.06],
        "half-sine/53.9": [0.85, 0.97, 1.06, 1.84, 0.97, 0.06],
        "sine/52.7": [0.93, 2.16, 7.7, 0.93, 2.16, 7.7],
        "sine/53.3": [1.89, 2.33, 3.56, 2.09, 2.33, 3.36],
        "sine/53.9": [1.06, 1.23, 1.11, 1.05, 1.24, 1.11],
    },
    "average_error_deg": {
        "straight/52.7": 3.00,
        "straight/53.3": 2.56,
        "straight/53.9": 0.58,
        "half-sine/52.7": 4.13,
        "half-sine/53.3": 3.23,
        "half-sine/53.9": 0.96,
        "sine/52.7": 3.60,
        "sine/53.3": 2.60,
        "sine/53.9": 1.14,
    },
    "sigma_deg": {
        "straight/52.7": 0.23,
        "straight/53.3": 1.22,
        "straight/53.9": 0.71,
        "half-sine/52.7": 1.54,
        "half-sine/53.3": 2.22,
        "half-sine/53.9": 0.57,
        "sine/52.7": 3.23,
        "sine/53.3": 0.96,
        "sine/53.9": 0.08,
    },
}


def log_plot_data(analysis, max_points: int = 200) -> dict:
    """JSON-ready data of a :class:`trocar.calibration.homing.LogAnalysis` figure: per contact sweep the
    (downsampled) motor position and direction-signed current of the sweep, the fitted span, the fit."""
    q, i = analysis.position_deg, analysis.current_a
    sweeps = {s.index: s for s in analysis.sweeps}
    out = []
    for c in analysis.contacts:
        sw = sweeps[c.sweep]
        idx = np.arange(sw.start, sw.end + 1)
        if idx.size > max_points:
            idx = idx[np.linspace(0, idx.size - 1, max_points).astype(int)]
        d = c.direction
        out.append(
            {
                "sweep": c.sweep,
                "direction": d,
                "q": np.round(q[idx], 4).tolist(),
                "y": np.round(d * analysis.current_sign * i[idx], 4).tolist(),
                "fit_q": [float(q[c.fit_start]), float(q[c.fit_end])],
                "onset_deg": c.onset_deg,
                "contact_deg": c.contact_deg,
                "level_a": c.baseline_level_a,
                "slope_a_per_deg": c.baseline_slope_a_per_deg,
                "rise_a_per_deg": c.rise_slope_a_per_deg,
            }
        )
    return {
        "home_deg": analysis.home_deg,
        "home_uncertainty_deg": analysis.home_uncertainty_deg,
        "coverage_factor": analysis.coverage_factor,
        "sweeps": out,
    }


def check_options(options: dict) -> None:
    """Every option value checked before any trial runs (``Study.check_options``; raises ValueError)."""
    for sheath in SHEATHS:
        setup_seeded(
            sheath,
            CONTACT_ANGLES_DEG[0],
            int(options.get("setup_seed", OPTIONS["setup_seed"])),
            current_noise_a=float(options.get("current_noise_a", OPTIONS["current_noise_a"])),
            wall_stiffness_nm_per_rad=float(
                options.get("wall_stiffness_nm_per_rad", OPTIONS["wall_stiffness_nm_per_rad"])
            ),
            no_load_current_a=float(options.get("no_load_current_true_a", OPTIONS["no_load_current_true_a"])),
        )
        HomingConfig(
            method=METHOD_NAMES[0],
            contact_current_a=REPORT_CONTACT_CURRENT_A[sheath],
            pairs=int(options.get("pairs", OPTIONS["pairs"])),
        )
    if int(options.get("trials", OPTIONS["trials"])) < 1:
        raise ValueError(f"Expected trials >= 1, got {options.get('trials')!r}")


def grid(quick: bool = False, **options) -> dict:
    """Sheath x contact angle x trial (2 trials per configuration in the quick grid)."""
    return {
        "sheath": list(SHEATHS),
        "contact_deg": list(CONTACT_ANGLES_DEG),
        "trial": list(range(2 if quick else int(options.get("trials", OPTIONS["trials"])))),
    }


def configuration_key(sheath: str, contact_deg: float) -> str:
    """A configuration's key in the summary and in :data:`PAPER`: ``"<sheath>/<contact angle, deg, 1 decimal>"``."""
    return f"{sheath}/{contact_deg:.1f}"


def _downsample(x, n: int = 500):
    x = np.asarray(x, dtype=float)
    if x.size <= n:
        return x
    idx = np.linspace(0, x.size - 1, n).astype(int)
    return x[idx]


def trial(params: dict, rng: np.random.Generator) -> dict:
    """Home one simulated test bed from one random start with both methods."""
    sheath = str(params["sheath"])
    contact = float(params["contact_deg"])
    cfg = setup_seeded(
        sheath,
        contact,
        int(params.get("setup_seed", OPTIONS["setup_seed"])),
        current_noise_a=float(params.get("current_noise_a", OPTIONS["current_noise_a"])),
        wall_stiffness_nm_per_rad=float(params.get("wall_stiffness_nm_per_rad", OPTIONS["wall_stiffness_nm_per_rad"])),
        no_load_current_a=float(params.get("no_load_current_true_a", OPTIONS["no_load_current_true_a"])),
    )
    start_deg = float(rng.uniform(-0.8, 0.8) * contact)
    lag_deg = math.degrees(cfg.transmission().lag_rad(+1))
    distal_lag_deg = float(rng.uniform(-1.0, 1.0) * lag_deg)
    seeds = rng.integers(0, 2**63 - 1, size=len(METHOD_NAMES))
    record: dict = {
        "start_offset_deg": start_deg,
        "stiffness_asymmetry": cfg.stiffness_asymmetry,
        "friction_asymmetry": cfg.friction_asymmetry,
    }
    traces = {}
    for method, s in zip(METHOD_NAMES, seeds):
        hc = HomingConfig(
            method=method,
            contact_current_a=REPORT_CONTACT_CURRENT_A[sheath],
            pairs=int(params.get("pairs", OPTIONS["pairs"])),
        )
        bench = TendonBench.at_start(cfg, start_deg, distal_lag_deg)
        bench.goal_current_a = hc.contact_current_a
        run = run_homing(BenchServo(bench, np.random.default_rng(int(s)), hc.sample_period_s), hc, raise_errors=False)
        ok = run.result is not None and run.error is None
        record[f"{method}_failed"] = not ok
        record[f"{method}_failure"] = None if ok else f"{type(run.error).__name__}: {run.error}"
        if ok:
            res = run.result
            record[f"{method}_error_deg"] = res.home_deg - cfg.home_motor_deg
            cp, cm = res.contact_deg
            record[f"{method}_contact_plus_deg"] = cp - cfg.home_motor_deg
            record[f"{method}_contact_minus_deg"] = cm - cfg.home_motor_deg
            record[f"{method}_duration_s"] = res.duration_s
            record[f"{method}_retries"] = res.retries
        else:
            for f in ("error_deg", "contact_plus_deg", "contact_minus_deg", "duration_s", "retries"):
                record[f"{method}_{f}"] = None
        if int(params["trial"]) == 0 and method == "improved" and ok:
            try:
                from trocar.calibration.homing import HomingError, analyse_log

                rows_a = np.asarray(run.rows, dtype=float)
                la = analyse_log(
                    {
                        "time_s": rows_a[:, 0],
                        "position": rows_a[:, 1],
                        "current": rows_a[:, 2],
                        "goal_position": rows_a[:, 3],
                    },
                    units="raw",
                )
                record["log_plot_json"] = json.dumps(
                    {
                        **log_plot_data(la, 150),
                        "true_home_deg": cfg.home_motor_deg,
                        "replay_home_deg": run.result.home_deg,
                    }
                )
            except HomingError as exc:  # shown in the report's note, not a trial failure
                record["log_plot_json"] = json.dumps({"error": f"{type(exc).__name__}: {exc}"})
        if int(params["trial"]) == 0:
            t = [r[0] for r in run.rows]
            i = [amps_from_current_raw(r[2]) for r in run.rows]
            contacts = [] if run.result is None else [c.time_s for c in run.result.contacts]
            traces[method] = {
                "t": np.round(_downsample(t), 4).tolist(),
                "i": np.round(_downsample(i), 4).tolist(),
                "contacts_t": contacts,
            }
    record["trace_json"] = json.dumps(traces) if traces else None
    record.setdefault("log_plot_json", None)
    return record
