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
from trocar.hardware.dynamixel import amps_from_current_raw
from trocar.hardware.homing_run import run_homing
from trocar.instruments.tendon import SHEATH_SHAPES
from trocar.runner import ReportContent, ReportFigure, ReportTable, Study
from trocar.sim.homing.bench import (
    CONTACT_ANGLES_DEG,
    REPORT_CONTACT_CURRENT_A,
    BenchServo,
    TendonBench,
    setup_seeded,
)

__all__ = ["STUDY", "grid", "trial", "summarize", "report", "PAPER", "log_plot_data", "log_analysis_figure"]

SHEATHS = SHEATH_SHAPES
METHOD_NAMES = ("baseline", "improved")
_SHEATH_LABEL = {"straight": "Straight", "half-sine": "Sin(0.5x)", "sine": "Sin(x)"}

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
        "straight/52.7": 3.00, "straight/53.3": 2.56, "straight/53.9": 0.58,
        "half-sine/52.7": 4.13, "half-sine/53.3": 3.23, "half-sine/53.9": 0.96,
        "sine/52.7": 3.60, "sine/53.3": 2.60, "sine/53.9": 1.14,
    },
    "sigma_deg": {
        "straight/52.7": 0.23, "straight/53.3": 1.22, "straight/53.9": 0.71,
        "half-sine/52.7": 1.54, "half-sine/53.3": 2.22, "half-sine/53.9": 0.57,
        "sine/52.7": 3.23, "sine/53.3": 0.96, "sine/53.9": 0.08,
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
        out.append({"sweep": c.sweep, "direction": d, "q": np.round(q[idx], 4).tolist(),
                    "y": np.round(d * analysis.current_sign * i[idx], 4).tolist(),
                    "fit_q": [float(q[c.fit_start]), float(q[c.fit_end])], "onset_deg": c.onset_deg,
                    "contact_deg": c.contact_deg, "level_a": c.baseline_level_a, "slope_a_per_deg": c.baseline_slope_a_per_deg,
                    "rise_a_per_deg": c.rise_slope_a_per_deg})
    return {"home_deg": analysis.home_deg, "home_uncertainty_deg": analysis.home_uncertainty_deg,
            "coverage_factor": analysis.coverage_factor, "sweeps": out}


def log_analysis_figure(data: dict, title: str | None = None):
    """Current against position for each contact sweep: samples, fitted free-motion line and rise, the
    onset (dashed), the lag-corrected contact (dotted) and the home (green band: expanded uncertainty).

    ``data`` is :func:`log_plot_data`'s output. Returns a matplotlib ``Figure``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sw = data["sweeps"]
    plus = [s for s in sw if s["direction"] > 0]
    minus = [s for s in sw if s["direction"] < 0]
    nrow = max(len(plus), len(minus), 1)
    fig, axes = plt.subplots(nrow, 2, figsize=(11, 2.6 * nrow + 0.6), squeeze=False)
    home, unc = data["home_deg"], data["home_uncertainty_deg"]
    for col, group in enumerate((plus, minus)):
        for row in range(nrow):
            ax = axes[row][col]
            if row >= len(group):
                ax.axis("off")
                continue
            s = group[row]
            d = s["direction"]
            q = np.asarray(s["q"])
            ax.plot(q, s["y"], ".", ms=2, color="0.6", label="samples")
            lo, hi = s["fit_q"]
            uq = np.linspace(min(lo, hi), max(lo, hi), 200)
            u = d * uq
            c = d * s["onset_deg"]
            level = s["level_a"] + s["slope_a_per_deg"] * (u - c)
            rise = s["level_a"] + s["rise_a_per_deg"] * (u - c)
            ax.plot(uq, np.where(u <= c, level, rise), "k-", lw=1.2, label="hinge fit")
            ax.plot(uq[u > c], level[u > c], "k:", lw=0.8, label="free-motion line")
            ax.axvline(s["onset_deg"], color="tab:red", ls="--", lw=1, label=f"onset {s['onset_deg']:.2f}")
            ax.axvline(s["contact_deg"], color="tab:orange", ls=":", lw=1.2, label=f"contact {s['contact_deg']:.2f}")
            ax.axvspan(home - unc, home + unc, color="tab:green", alpha=0.25)
            ax.axvline(home, color="tab:green", lw=1.2, label=f"home {home:.2f}")
            ax.set_title(f"sweep {s['sweep']} toward {'+' if d > 0 else '-'}", fontsize=9)
            ax.set_xlabel("motor position (deg)")
            ax.set_ylabel("current in sweep direction (A)")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=6, loc="upper left" if d > 0 else "upper right")
    fig.suptitle(title or f"home {home:.3f} +- {unc:.3f} deg (k = {data['coverage_factor']:g})", fontsize=10)
    fig.tight_layout()
    return fig


def check_options(options: dict) -> None:
    """Every option value checked before any trial runs (``Study.check_options``; raises ValueError)."""
    for sheath in SHEATHS:
        setup_seeded(sheath, CONTACT_ANGLES_DEG[0], int(options.get("setup_seed", 2024)), current_noise_a=float(options.get("current_noise_a", 0.02)),
                     wall_stiffness_nm_per_rad=float(options.get("wall_stiffness_nm_per_rad", 30.0)),
                     no_load_current_a=float(options.get("no_load_current_true_a", 0.4)))
        HomingConfig(method=METHOD_NAMES[0], contact_current_a=REPORT_CONTACT_CURRENT_A[sheath], pairs=int(options.get("pairs", 3)))
    if int(options.get("trials", 6)) < 1:
        raise ValueError(f"Expected trials >= 1, got {options.get('trials')!r}")


def grid(quick: bool = False, **options) -> dict:
    """Sheath x contact angle x trial (2 trials per configuration in the quick grid)."""
    return {
        "sheath": list(SHEATHS),
        "contact_deg": list(CONTACT_ANGLES_DEG),
        "trial": list(range(2 if quick else int(options.get("trials", 6)))),
    }


def _key(sheath: str, contact_deg: float) -> str:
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
    cfg = setup_seeded(sheath, contact, int(params.get("setup_seed", 2024)), current_noise_a=float(params.get("current_noise_a", 0.02)),
                       wall_stiffness_nm_per_rad=float(params.get("wall_stiffness_nm_per_rad", 30.0)),
                       no_load_current_a=float(params.get("no_load_current_true_a", 0.4)))
    start_deg = float(rng.uniform(-0.8, 0.8) * contact)
    lag_deg = math.degrees(cfg.transmission().lag_rad(+1))
    distal_lag_deg = float(rng.uniform(-1.0, 1.0) * lag_deg)
    seeds = rng.integers(0, 2**63 - 1, size=len(METHOD_NAMES))
    record: dict = {"start_offset_deg": start_deg, "stiffness_asymmetry": cfg.stiffness_asymmetry,
                    "friction_asymmetry": cfg.friction_asymmetry}
    traces = {}
    for method, s in zip(METHOD_NAMES, seeds):
        hc = HomingConfig(method=method, contact_current_a=REPORT_CONTACT_CURRENT_A[sheath],
                          pairs=int(params.get("pairs", 3)))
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
                la = analyse_log({"time_s": rows_a[:, 0], "position": rows_a[:, 1], "current": rows_a[:, 2],
                                  "goal_position": rows_a[:, 3]}, units="raw")
                record["log_plot_json"] = json.dumps({**log_plot_data(la, 150), "true_home_deg": cfg.home_motor_deg,
                                                      "replay_home_deg": run.result.home_deg})
            except HomingError as exc:  # shown in the report's note, not a trial failure
                record["log_plot_json"] = json.dumps({"error": f"{type(exc).__name__}: {exc}"})
        if int(params["trial"]) == 0:
            t = [r[0] for r in run.rows]
            i = [amps_from_current_raw(r[2]) for r in run.rows]
            contacts = [] if run.result is None else [c.time_s for c in run.result.contacts]
            traces[method] = {"t": np.round(_downsample(t), 4).tolist(), "i": np.round(_downsample(i), 4).tolist(),
                              "contacts_t": contacts}
    record["trace_json"] = json.dumps(traces) if traces else None
    record.setdefault("log_plot_json", None)
    return record


def _stats(errs: list[float]) -> dict:
    a = np.asarray(errs, dtype=float)
    if a.size == 0:
        return {"mean_abs_error_deg": None, "std_error_deg": None}
    return {"mean_abs_error_deg": float(np.mean(np.abs(a))), "std_error_deg": float(np.std(a))}


def summarize(rows: list[dict]) -> dict:
    """``{"baseline": M, "improved": M}``; M has the overall and per-configuration statistics."""
    out = {}
    for m in METHOD_NAMES:
        errs = [r[f"{m}_error_deg"] for r in rows if not r.get(f"{m}_failed") and r.get(f"{m}_error_deg") is not None]
        fails = sum(1 for r in rows if r.get(f"{m}_failed"))
        per = {}
        for sh in SHEATHS:
            for ca in CONTACT_ANGLES_DEG:
                e = [r[f"{m}_error_deg"] for r in rows if r["sheath"] == sh and abs(float(r["contact_deg"]) - ca) < 1e-6
                     and not r.get(f"{m}_failed") and r.get(f"{m}_error_deg") is not None]
                if e:
                    per[_key(sh, ca)] = _stats(e)
        durs = [r[f"{m}_duration_s"] for r in rows if r.get(f"{m}_duration_s") is not None]
        out[m] = {**_stats(errs), "failures": int(fails), "per_configuration": per,
                  "max_duration_s": float(max(durs)) if durs else None}
    return out


def _fmt(x, nd=2):
    return "-" if x is None else f"{x:.{nd}f}"


def report(rows: list[dict], summary: dict) -> ReportContent:
    """Table 1 beside ours, current traces (Fig. 5.1-5.9), error vs configuration (Fig. 5.10-5.12)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tables, figures = [], []
    trows = []
    for sh in SHEATHS:
        for ca in CONTACT_ANGLES_DEG:
            k = _key(sh, ca)
            b = summary["baseline"]["per_configuration"].get(k, {})
            im = summary["improved"]["per_configuration"].get(k, {})
            trows.append([_SHEATH_LABEL[sh], f"{ca:.1f}", _fmt(PAPER["average_error_deg"][k]), _fmt(PAPER["sigma_deg"][k]),
                          _fmt(b.get("mean_abs_error_deg")), _fmt(b.get("std_error_deg")),
                          _fmt(im.get("mean_abs_error_deg"), 3), _fmt(im.get("std_error_deg"), 3)])
    tables.append(ReportTable(
        title="Home-position error per configuration: Yi Table 1 / Tables 2-10 beside ours (degrees)",
        columns=["sheath", "contact angle", "report mean err", "report sigma", "baseline mean |err|", "baseline sd",
                 "improved mean |err|", "improved sd"],
        rows=trows,
        note="Report values are its own measurements (all its errors are positive, so mean = mean |err|). "
             "Ours: simulated test bed, same trials for both methods; sd is the population SD of the signed error."))
    trial_rows = []
    for r in sorted(rows, key=lambda r: (SHEATHS.index(r["sheath"]), r["contact_deg"], r["trial"])):
        k = _key(r["sheath"], float(r["contact_deg"]))
        paper_trials = PAPER["table1_theta_err_deg"][k]
        pt = paper_trials[int(r["trial"])] if int(r["trial"]) < len(paper_trials) else None
        trial_rows.append([_SHEATH_LABEL[r["sheath"]], f"{float(r['contact_deg']):.1f}", int(r["trial"]) + 1, _fmt(pt),
                           _fmt(r.get("baseline_error_deg")), _fmt(r.get("improved_error_deg"), 3),
                           _fmt(r.get("start_offset_deg"), 1)])
    tables.append(ReportTable(title="Per-trial theta_err (Yi Table 1 beside ours, degrees)",
                              columns=["sheath", "contact angle", "trial", "report", "baseline", "improved", "start offset"],
                              rows=trial_rows))
    tables.append(ReportTable(
        title="Overall", columns=["method", "mean |err| (deg)", "sd (deg)", "failures", "max duration (s)"],
        rows=[[m, _fmt(summary[m]["mean_abs_error_deg"], 3), _fmt(summary[m]["std_error_deg"], 3), summary[m]["failures"],
               _fmt(summary[m].get("max_duration_s"), 1)] for m in METHOD_NAMES]))

    # Fig. 5.1-5.9: current vs time with the detected contacts
    fig, axes = plt.subplots(3, 3, figsize=(13, 9), sharex=False)
    for a, sh in enumerate(SHEATHS):
        for b, ca in enumerate(CONTACT_ANGLES_DEG):
            ax = axes[a][b]
            tr = [r for r in rows if r["sheath"] == sh and abs(float(r["contact_deg"]) - ca) < 1e-6 and r.get("trace_json")]
            if tr:
                traces = json.loads(tr[0]["trace_json"])
                for m, color in (("baseline", "tab:blue"), ("improved", "tab:orange")):
                    if m in traces:
                        d = traces[m]
                        ax.plot(d["t"], d["i"], color=color, lw=0.7, label=m)
                        ti = np.interp(d["contacts_t"], d["t"], d["i"]) if d["contacts_t"] else []
                        ax.plot(d["contacts_t"], ti, "v", color=color, ms=5)
            ax.set_title(f"{_SHEATH_LABEL[sh]}, {ca:.1f} deg", fontsize=9)
            ax.set_xlabel("time (s)")
            ax.set_ylabel("current (A)")
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    figures.append(ReportFigure("current_traces", "Motor current vs time, trial 1 of each configuration, with the detected "
                                "contacts (cf. Yi Fig. 5.1-5.9).", fig))

    # Fig. 5.10-5.12: error vs configuration and contact angle
    fig2, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5))
    labels = [f"{_SHEATH_LABEL[sh]}\n{ca:.1f}" for sh in SHEATHS for ca in CONTACT_ANGLES_DEG]
    x = np.arange(len(labels))
    keys = [_key(sh, ca) for sh in SHEATHS for ca in CONTACT_ANGLES_DEG]
    w = 0.27
    ax1.bar(x - w, [PAPER["average_error_deg"][k] for k in keys], w, label="report", color="0.6")
    for off, m, color in ((0.0, "baseline", "tab:blue"), (w, "improved", "tab:orange")):
        vals = [summary[m]["per_configuration"].get(k, {}).get("mean_abs_error_deg") or 0.0 for k in keys]
        sds = [summary[m]["per_configuration"].get(k, {}).get("std_error_deg") or 0.0 for k in keys]
        ax1.bar(x + off, vals, w, yerr=sds, label=m, color=color)
    ax1.set_xticks(x, labels, fontsize=7)
    ax1.set_ylabel("mean |error| (deg)")
    ax1.set_title("Error per configuration (cf. Fig. 5.10, 5.11)")
    ax1.legend()
    for m, marker in (("baseline", "o"), ("improved", "s")):
        for sh, color in zip(SHEATHS, ("tab:green", "tab:purple", "tab:red")):
            vals = [summary[m]["per_configuration"].get(_key(sh, ca), {}).get("mean_abs_error_deg") for ca in CONTACT_ANGLES_DEG]
            ax2.plot(CONTACT_ANGLES_DEG, [np.nan if v is None else v for v in vals], marker=marker, color=color,
                     ls="-" if m == "baseline" else "--", label=f"{m} {_SHEATH_LABEL[sh]}")
    for sh, color in zip(SHEATHS, ("tab:green", "tab:purple", "tab:red")):
        ax2.plot(CONTACT_ANGLES_DEG, [PAPER["average_error_deg"][_key(sh, ca)] for ca in CONTACT_ANGLES_DEG], marker="x",
                 color=color, ls=":", alpha=0.6, label=f"report {_SHEATH_LABEL[sh]}")
    ax2.set_xlabel("contact angle (deg)")
    ax2.set_ylabel("mean |error| (deg)")
    ax2.set_yscale("log")
    ax2.set_title("Error vs contact angle (cf. Fig. 5.12)")
    ax2.legend(fontsize=7)
    fig2.tight_layout()
    figures.append(ReportFigure("error_vs_configuration", "Mean absolute home error by configuration and contact angle; "
                                "report beside our baseline and improved methods.", fig2))
    # the log analyser (analyse_log) on one recorded improved-method log
    plotted = [r for r in rows if r.get("log_plot_json")]
    plotted.sort(key=lambda r: (r["sheath"] != "sine", abs(float(r["contact_deg"]) - 53.3)))
    log_note = None
    for r in plotted:
        data = json.loads(r["log_plot_json"])
        if "error" in data:
            continue
        lbl = f"{_SHEATH_LABEL[r['sheath']]}, {float(r['contact_deg']):.1f} deg, trial 1"
        fig3 = log_analysis_figure(data, title=f"{lbl}: analyse_log home {data['home_deg']:.3f} +- "
                                               f"{data['home_uncertainty_deg']:.3f} deg; state machine "
                                               f"{data['replay_home_deg']:.3f} deg; true {data['true_home_deg']:.3f} deg")
        figures.append(ReportFigure("log_analysis", "The procedure-independent log analyser on the improved method's "
                                    f"recorded log ({lbl}): current against position per sweep, the hinge fit (free-motion "
                                    "line and rise), onsets, lag-corrected contacts and the home with its expanded "
                                    "uncertainty.", fig3))
        log_note = (f"Log analyser on {lbl}: home {data['home_deg']:.3f} deg (expanded uncertainty "
                    f"{data['home_uncertainty_deg']:.3f} deg, k = {data['coverage_factor']:g}), the state machine's "
                    f"{data['replay_home_deg']:.3f} deg, true {data['true_home_deg']:.3f} deg.")
        break
    notes = [
        "Physics: capstan friction identified from the report's baseline currents (0.5/0.7/0.8 A), stiffness, backlash, "
        "asymmetries and noise are documented assumptions (docs/homing.md). The report's sin(x) threshold is 1.5 A, "
        "not 1.7 A (erratum).",
        "The baseline's error comes from the threshold offset (I_th - I_b)/slope differing between the two directions "
        "(direction-dependent friction and stiffness); the improved method fits the onset and compensates the lag.",
    ]
    if log_note:
        notes.append(log_note)
    return ReportContent(tables=tables, figures=figures, notes=notes)


STUDY = Study(
    name="homing",
    description="Yi: sensorless home-position calibration, 3 sheaths x 3 contact angles x 6 trials, baseline vs improved",
    grid=grid,
    trial=trial,
    summarize=summarize,
    report=report,
    # no_load_current_true_a: the bench's actual I0 (the algorithm always assumes the report's 0.4 A)
    options={"setup_seed": 2024, "current_noise_a": 0.02, "pairs": 3, "trials": 6,
             "wall_stiffness_nm_per_rad": 30.0, "no_load_current_true_a": 0.4},
    paper=PAPER,
    trial_timeout_s=120.0,
    check_options=check_options,
)
