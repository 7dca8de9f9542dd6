"""The report of the homing study, built from the stored records and the summary alone."""

from __future__ import annotations

import json

import numpy as np

from trocar.runner import ReportContent, ReportFigure, ReportTable
from trocar.sim.homing.bench import (
    CONTACT_ANGLES_DEG,
)
from trocar.studies._common import fmt, pyplot
from trocar.studies.homing.trial import METHOD_NAMES, PAPER, SHEATH_LABELS, SHEATHS, configuration_key


def log_analysis_figure(data: dict, title: str | None = None):
    """Current against position for each contact sweep: samples, fitted free-motion line and rise, the
    onset (dashed), the lag-corrected contact (dotted) and the home (green band: expanded uncertainty).

    ``data`` is :func:`log_plot_data`'s output. Returns a matplotlib ``Figure``.
    """
    plt = pyplot()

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


_SHEATH_COLORS = ("tab:green", "tab:purple", "tab:red")
_METHOD_COLORS = (("baseline", "tab:blue"), ("improved", "tab:orange"))
_NOTES = (
    "Physics: capstan friction identified from the report's baseline currents (0.5/0.7/0.8 A), stiffness, backlash, "
    "asymmetries and noise are documented assumptions (docs/homing.md). The report's sin(x) threshold is 1.5 A, "
    "not 1.7 A (erratum).",
    "The baseline's error comes from the threshold offset (I_th - I_b)/slope differing between the two directions "
    "(direction-dependent friction and stiffness); the improved method fits the onset and compensates the lag.",
)


def _configuration_table(summary: dict) -> ReportTable:
    """Yi Table 1 / Tables 2-10 (mean error and sigma per configuration) beside both methods' summaries."""
    trows = []
    for sh in SHEATHS:
        for ca in CONTACT_ANGLES_DEG:
            k = configuration_key(sh, ca)
            b = summary["baseline"]["per_configuration"].get(k, {})
            im = summary["improved"]["per_configuration"].get(k, {})
            trows.append(
                [
                    SHEATH_LABELS[sh],
                    f"{ca:.1f}",
                    fmt(PAPER["average_error_deg"][k]),
                    fmt(PAPER["sigma_deg"][k]),
                    fmt(b.get("mean_abs_error_deg")),
                    fmt(b.get("std_error_deg")),
                    fmt(im.get("mean_abs_error_deg"), 3),
                    fmt(im.get("std_error_deg"), 3),
                ]
            )
    return ReportTable(
        title="Home-position error per configuration: Yi Table 1 / Tables 2-10 beside ours (degrees)",
        columns=[
            "sheath",
            "contact angle",
            "report mean err",
            "report sigma",
            "baseline mean |err|",
            "baseline sd",
            "improved mean |err|",
            "improved sd",
        ],
        rows=trows,
        note="Report values are its own measurements (all its errors are positive, so mean = mean |err|). "
        "Ours: simulated test bed, same trials for both methods; sd is the population SD of the signed error.",
    )


def _trial_table(rows: list[dict]) -> ReportTable:
    """Each trial's theta_err beside Yi Table 1's trial of the same configuration and number."""
    trial_rows = []
    for r in sorted(rows, key=lambda r: (SHEATHS.index(r["sheath"]), r["contact_deg"], r["trial"])):
        k = configuration_key(r["sheath"], float(r["contact_deg"]))
        paper_trials = PAPER["table1_theta_err_deg"][k]
        pt = paper_trials[int(r["trial"])] if int(r["trial"]) < len(paper_trials) else None
        trial_rows.append(
            [
                SHEATH_LABELS[r["sheath"]],
                f"{float(r['contact_deg']):.1f}",
                int(r["trial"]) + 1,
                fmt(pt),
                fmt(r.get("baseline_error_deg")),
                fmt(r.get("improved_error_deg"), 3),
                fmt(r.get("start_offset_deg"), 1),
            ]
        )
    return ReportTable(
        title="Per-trial theta_err (Yi Table 1 beside ours, degrees)",
        columns=["sheath", "contact angle", "trial", "report", "baseline", "improved", "start offset"],
        rows=trial_rows,
    )


def _overall_table(summary: dict) -> ReportTable:
    """Both methods over all configurations: mean |error|, SD, failures, the longest run."""
    return ReportTable(
        title="Overall",
        columns=["method", "mean |err| (deg)", "sd (deg)", "failures", "max duration (s)"],
        rows=[
            [
                m,
                fmt(summary[m]["mean_abs_error_deg"], 3),
                fmt(summary[m]["std_error_deg"], 3),
                summary[m]["failures"],
                fmt(summary[m].get("max_duration_s"), 1),
            ]
            for m in METHOD_NAMES
        ],
    )


def _current_traces_figure(rows: list[dict]) -> ReportFigure:
    """Fig. 5.1-5.9: motor current against time, trial 1 of each configuration, with the detected contacts."""
    plt = pyplot()
    fig, axes = plt.subplots(3, 3, figsize=(13, 9), sharex=False)
    for a, sh in enumerate(SHEATHS):
        for b, ca in enumerate(CONTACT_ANGLES_DEG):
            ax = axes[a][b]
            tr = [
                r
                for r in rows
                if r["sheath"] == sh and abs(float(r["contact_deg"]) - ca) < 1e-6 and r.get("trace_json")
            ]
            if tr:
                traces = json.loads(tr[0]["trace_json"])
                for m, color in _METHOD_COLORS:
                    if m in traces:
                        d = traces[m]
                        ax.plot(d["t"], d["i"], color=color, lw=0.7, label=m)
                        ti = np.interp(d["contacts_t"], d["t"], d["i"]) if d["contacts_t"] else []
                        ax.plot(d["contacts_t"], ti, "v", color=color, ms=5)
            ax.set_title(f"{SHEATH_LABELS[sh]}, {ca:.1f} deg", fontsize=9)
            ax.set_xlabel("time (s)")
            ax.set_ylabel("current (A)")
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    return ReportFigure(
        "current_traces",
        "Motor current vs time, trial 1 of each configuration, with the detected contacts (cf. Yi Fig. 5.1-5.9).",
        fig,
    )


def _error_bars(ax, summary: dict) -> None:
    """Fig. 5.10-5.11: mean |error| (bars, SD as error bars) per configuration, the report's beside ours."""
    labels = [f"{SHEATH_LABELS[sh]}\n{ca:.1f}" for sh in SHEATHS for ca in CONTACT_ANGLES_DEG]
    x = np.arange(len(labels))
    keys = [configuration_key(sh, ca) for sh in SHEATHS for ca in CONTACT_ANGLES_DEG]
    w = 0.27
    ax.bar(x - w, [PAPER["average_error_deg"][k] for k in keys], w, label="report", color="0.6")
    for off, (m, color) in zip((0.0, w), _METHOD_COLORS):
        vals = [summary[m]["per_configuration"].get(k, {}).get("mean_abs_error_deg") or 0.0 for k in keys]
        sds = [summary[m]["per_configuration"].get(k, {}).get("std_error_deg") or 0.0 for k in keys]
        ax.bar(x + off, vals, w, yerr=sds, label=m, color=color)
    ax.set_xticks(x, labels, fontsize=7)
    ax.set_ylabel("mean |error| (deg)")
    ax.set_title("Error per configuration (cf. Fig. 5.10, 5.11)")
    ax.legend()


def _error_vs_contact_angle(ax, summary: dict) -> None:
    """Fig. 5.12: mean |error| against the contact angle per sheath, both methods and the report (log scale)."""
    for m, marker in (("baseline", "o"), ("improved", "s")):
        for sh, color in zip(SHEATHS, _SHEATH_COLORS):
            vals = [
                summary[m]["per_configuration"].get(configuration_key(sh, ca), {}).get("mean_abs_error_deg")
                for ca in CONTACT_ANGLES_DEG
            ]
            ax.plot(
                CONTACT_ANGLES_DEG,
                [np.nan if v is None else v for v in vals],
                marker=marker,
                color=color,
                ls="-" if m == "baseline" else "--",
                label=f"{m} {SHEATH_LABELS[sh]}",
            )
    for sh, color in zip(SHEATHS, _SHEATH_COLORS):
        ax.plot(
            CONTACT_ANGLES_DEG,
            [PAPER["average_error_deg"][configuration_key(sh, ca)] for ca in CONTACT_ANGLES_DEG],
            marker="x",
            color=color,
            ls=":",
            alpha=0.6,
            label=f"report {SHEATH_LABELS[sh]}",
        )
    ax.set_xlabel("contact angle (deg)")
    ax.set_ylabel("mean |error| (deg)")
    ax.set_yscale("log")
    ax.set_title("Error vs contact angle (cf. Fig. 5.12)")
    ax.legend(fontsize=7)


def _error_vs_configuration_figure(summary: dict) -> ReportFigure:
    """Fig. 5.10-5.12 side by side: :func:`_error_bars` and :func:`_error_vs_contact_angle`."""
    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5))
    _error_bars(ax1, summary)
    _error_vs_contact_angle(ax2, summary)
    fig.tight_layout()
    return ReportFigure(
        "error_vs_configuration",
        "Mean absolute home error by configuration and contact angle; report beside our baseline and improved methods.",
        fig,
    )


def _log_analysis_section(rows: list[dict]) -> tuple[ReportFigure | None, str | None]:
    """The log analyser (``analyse_log``) on one recorded improved-method log: its figure and its note.

    The log is the first usable one of a sin(x) sheath nearest 53.3 deg; ``(None, None)`` when no record
    holds a usable log."""
    plotted = [r for r in rows if r.get("log_plot_json")]
    plotted.sort(key=lambda r: (r["sheath"] != "sine", abs(float(r["contact_deg"]) - 53.3)))
    for r in plotted:
        data = json.loads(r["log_plot_json"])
        if "error" in data:
            continue
        lbl = f"{SHEATH_LABELS[r['sheath']]}, {float(r['contact_deg']):.1f} deg, trial 1"
        fig = log_analysis_figure(
            data,
            title=f"{lbl}: analyse_log home {data['home_deg']:.3f} +- "
            f"{data['home_uncertainty_deg']:.3f} deg; state machine "
            f"{data['replay_home_deg']:.3f} deg; true {data['true_home_deg']:.3f} deg",
        )
        figure = ReportFigure(
            "log_analysis",
            "The procedure-independent log analyser on the improved method's "
            f"recorded log ({lbl}): current against position per sweep, the hinge fit (free-motion "
            "line and rise), onsets, lag-corrected contacts and the home with its expanded "
            "uncertainty.",
            fig,
        )
        note = (
            f"Log analyser on {lbl}: home {data['home_deg']:.3f} deg (expanded uncertainty "
            f"{data['home_uncertainty_deg']:.3f} deg, k = {data['coverage_factor']:g}), the state machine's "
            f"{data['replay_home_deg']:.3f} deg, true {data['true_home_deg']:.3f} deg."
        )
        return figure, note
    return None, None


def report(rows: list[dict], summary: dict) -> ReportContent:
    """Table 1 beside ours, current traces (Fig. 5.1-5.9), error vs configuration (Fig. 5.10-5.12).

    Built from the stored records and the summary alone; the figures are closed by the runner once saved."""
    tables = [_configuration_table(summary), _trial_table(rows), _overall_table(summary)]
    figures = [_current_traces_figure(rows), _error_vs_configuration_figure(summary)]
    log_figure, log_note = _log_analysis_section(rows)
    notes = list(_NOTES)
    if log_figure is not None:
        figures.append(log_figure)
        notes.append(log_note)
    return ReportContent(tables=tables, figures=figures, notes=notes)


def headline(summary: dict, paper) -> list[tuple]:
    """``index.html``'s numbers (``Study.headline``): each method's mean |error| over the configurations and its
    failures; the report's (Yi's, the baseline method) is the mean of its Table 1 configuration averages."""
    averages = list(paper.get("average_error_deg", {}).values())
    yi = (
        f"{sum(averages) / len(averages):.2f} (mean of its {len(averages)} configuration averages)"
        if averages
        else None
    )
    out = []
    for m in (m for m in METHOD_NAMES if m in summary):
        out.append(
            (
                f"{m}: mean |error| over all configurations (deg)",
                summary[m]["mean_abs_error_deg"],
                yi if m == "baseline" else None,
            )
        )
        out.append((f"{m}: failures", summary[m]["failures"], None))
    return out
