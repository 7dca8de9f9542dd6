"""The report of the haptic study, built from the stored records and the summary alone."""

from __future__ import annotations

import json

import numpy as np

from trocar.devices.haptic import (
    TABLE1_WORKSPACE,
    condition_number_map,
    torque_scan,
)
from trocar.runner import ReportContent, ReportFigure, ReportTable
from trocar.studies._common import pyplot
from trocar.studies.haptic.summary import case_record
from trocar.studies.haptic.trial import PAPER


def _f(x, fmt="{:.2f}"):
    return "-" if x is None else fmt.format(x)


def _fig7():
    """Like Fig. 7: the condition number (eq. (17)) over q1, q2 at 1 deg, the kappa = 2 contour in white."""
    plt = pyplot()

    cm = condition_number_map(TABLE1_WORKSPACE, 1.0)
    fig, ax = plt.subplots(figsize=(5.2, 4.2))
    Q2, Q1 = np.meshgrid(cm.q2_deg, cm.q1_deg)
    cs = ax.contourf(Q1, Q2, cm.kappa, levels=np.linspace(1.0, 3.8, 15), cmap="viridis")
    ax.contour(Q1, Q2, cm.kappa, levels=[2.0], colors="w", linewidths=1.0)
    fig.colorbar(cs, ax=ax, label="condition number (eq. 17)")
    ax.set_xlabel("q1 (pitch) [deg]")
    ax.set_ylabel("q2 (yaw) [deg]")
    ax.set_title("Condition number over the workspace (any q3)")
    fig.tight_layout()
    return fig


def _fig8():
    """Like Fig. 8: the pitch and yaw torques per roll angle, each the maximum over the other joint angle."""
    plt = pyplot()

    scan = torque_scan(step_deg=1.0)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for j, (ax, name) in enumerate(zip(axes, ("pitch", "yaw"))):
        for k, r in enumerate(scan.roll_deg):
            # the worst torque along q2 for each q1 (pitch) or along q1 for each q2 (yaw)
            tau = scan.tau_nm[k, ..., j]
            x, y = (scan.q1_deg, tau.max(axis=1)) if j == 0 else (scan.q2_deg, tau.max(axis=0))
            ax.plot(x, y, linestyle=("-", "--", ":", "-.", (0, (1, 3)))[k % 5], lw=1.5, label=f"q3 = {r:+.0f} deg")
        ax.set_xlabel("q1 [deg]" if j == 0 else "q2 [deg]")
        ax.set_ylabel(f"{name} torque [N m]")
        ax.set_title(f"({'ab'[j]}) {name} actuator, max over the other angle")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    return fig


def _fig10_11(rows):
    """Like Figs. 10 and 11 from replicate 0's stored trajectory: the joints (desired, encoder) and the tip
    (desired, control, actual); ``(None, None)`` when no trajectory was stored."""
    plt = pyplot()

    r0 = case_record(rows, "tracking:0")
    if r0 is None or not r0.get("trajectory_json"):
        return None, None
    tr = json.loads(r0["trajectory_json"])
    t = np.array(tr["t_s"])
    qd, qe = np.array(tr["q_des_deg"]), np.array(tr["q_enc_deg"])
    fig10, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    for ax, d, e, lab in zip(
        axes,
        (qd[:, 0], qd[:, 1], np.array(tr["l_des_mm"])),
        (qe[:, 0], qe[:, 1], np.array(tr["l_enc_mm"])),
        ("pitch q1 [deg]", "yaw q2 [deg]", "insertion l [mm]"),
    ):
        ax.plot(t, d, "-", label="desired (IK)")
        ax.plot(t, e, "--", label="encoder")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig10.tight_layout()
    pd_, pc, pa = (np.array(tr[k]) for k in ("p_des_mm", "p_control_mm", "p_actual_mm"))
    fig11, ax = plt.subplots(figsize=(5, 5))
    ax.plot(pd_[:, 0], pd_[:, 1], "k-", label="desired")
    ax.plot(pc[:, 0], pc[:, 1], "b--", label="control (FK of encoders)")
    ax.plot(pa[:, 0], pa[:, 1], "r.", ms=2, label="actual (optical tracker)")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_aspect("equal")
    ax.legend(fontsize=8)
    ax.set_title("Offset circle at z = 180 mm, 1 kg payload")
    fig11.tight_layout()
    return fig10, fig11


def report(rows: list[dict], summary: dict) -> ReportContent:
    """Tables of ours beside the paper's, figures like Figs. 7, 8, 10 and 11."""
    tables = [
        _isotropy_table(rows),
        _synthesis_table(rows),
        *_torque_tables(rows),
        _tracking_table(summary),
        _wall_table(rows, summary),
    ]
    tables = [t for t in tables if t is not None]
    return ReportContent(tables=tables, figures=_figures(rows), notes=_notes())


def _isotropy_table(rows: list[dict]) -> ReportTable | None:
    """Isotropy (eq. (17)): the condition number's maxima over the Table 1 square, the +-45 deg square and
    the 60 deg cone, and the singular points; ``None`` without the ``isotropy`` record."""
    iso = case_record(rows, "isotropy")
    if not iso:
        return None
    return ReportTable(
        "Isotropy (eq. (17), rotational 3x3 Jacobian; independent of roll)",
        ["quantity", "ours", "paper"],
        [
            [
                "max condition number, +-60 deg square (Table 1)",
                _f(iso["max_condition_number"], "{:.3f}"),
                "about 2",
            ],
            [
                "  located at (q1, |q2|) [deg]",
                f"({iso['argmax_q1_deg']:.0f}, {iso['argmax_q2_deg']:.0f})",
                "at the boundaries",
            ],
            ["  at the corners (+-60, +-60)", _f(iso["kappa_corner_square60"], "{:.3f}"), "-"],
            ["  at the pitch edge (+-60, 0)", _f(iso["kappa_pitch_edge_square60"], "{:.3f}"), "-"],
            ["max condition number, +-45 deg square", _f(iso["kappa_max_square45"], "{:.3f}"), "-"],
            ["  at the corners (+-45, +-45)", _f(iso["kappa_corner_square45"], "{:.3f}"), "-"],
            ["max condition number, 60 deg cone", _f(iso["kappa_max_cone60"], "{:.3f}"), "-"],
            ["poses in the 1 deg map", str(iso["n_poses"]), "-"],
            ["singular points inside the workspace", str(iso["singular_points_in_workspace"]), "0"],
        ],
        note="kappa(0, q2) = (1 + |sin q2|) / cos q2 along the yaw edge: 2.41 at 45 deg, 3.73 at 60 deg; it is 2 only "
        "where |q2| <= 36.9 deg, or along the pitch edge (q2 = 0). The paper's 'about 2' matches the pitch-only edge, "
        "not the Table 1 square or cone (see docs/haptic.md).",
    )


def _synthesis_table(rows: list[dict]) -> ReportTable | None:
    """The link lengths of eq. (18) beside Table 2's, with the constraint that decides each; ``None``
    without the ``synthesis`` record."""
    syn = case_record(rows, "synthesis")
    if not syn:
        return None
    p = PAPER["optimal_link_lengths_mm"]
    return ReportTable(
        "Link-length synthesis (eq. (18), equal weights, normalised by Table 2's initial lengths)",
        ["link", "ours [mm]", "paper optimised [mm]", "paper initial [mm]", "decided by (our collision model)"],
        [
            [
                k,
                f"{syn[f'{k}_mm']:.1f}",
                f"{p[k]:.0f}",
                f"{PAPER['initial_link_lengths_mm'][k]:.0f}",
                syn[f"decides_{k}"],
            ]
            for k in ("l1", "l2", "l3", "l4", "l5")
        ],
        note=f"Cost ours {syn['cost']:.3f}; Table 2's optimised lengths cost {syn['paper_lengths_cost']:.3f} and are "
        f"collision free in our model (tightest: {syn['paper_lengths_tightest']}, "
        f"{syn['paper_lengths_tightest_margin_mm']:.1f} mm); Table 2's initial lengths are not (l5 - l2 - l4 = 174 mm "
        "< the 200 mm stroke). The paper's collision model is not printed: ours (docs/haptic.md) decides the numbers.",
    )


def _torque_tables(rows: list[dict]) -> list[ReportTable]:
    """The required actuator torques (eqs. (19)-(20)) beside the paper's and the chosen actuators, and
    the pitch/yaw maxima per roll angle (Fig. 8); none without the ``torque`` record."""
    tq = case_record(rows, "torque")
    if not tq:
        return []
    p = PAPER["required_torque_nm"]
    required = ReportTable(
        "Required actuator torques (Table 1 handle loads + 5 %, eqs. (19)-(20), 1 deg scan, 5 roll angles)",
        ["joint", "ours [N m]", "paper [N m]", "chosen actuator", "continuous at joint [N m]", "margin"],
        [
            [
                j,
                f"{tq[f'required_nm_{j}']:.3f}",
                f"{p[j]:.2f}",
                tq[f"actuator_{j}"],
                f"{tq[f'continuous_nm_{j}']:.3f}",
                f"{tq[f'margin_{j}']:+.0%}",
            ]
            for j in ("pitch", "yaw", "roll", "insertion", "grasp")
        ],
        note="Pitch/yaw: worst case over moment signs |J3^T t_e|; the yaw maximum is 5.25 * max(c1/e) * sqrt(2) at q3 "
        "= +-45 deg. Insertion: 31.5 N on the 6.5 mm pinion; grasp: 15.75 N on a 40 mm finger lever through a 10:1 "
        "capstan (assumed geometry).",
    )
    rolls = sorted(
        {k.split("_roll_")[1] for k in tq if k.startswith("pitch_nm_roll_")},
        key=lambda s: float(s[1:]) * (1 if s[0] == "p" else -1),
    )
    per_roll = ReportTable(
        "Maximum pitch/yaw torque per roll angle (Fig. 8)",
        ["roll q3 [deg]", "pitch [N m]", "yaw [N m]"],
        [
            [
                ("" if s[0] == "p" else "-") + s[1:],
                f"{tq[f'pitch_nm_roll_{s}']:.3f}",
                f"{tq[f'yaw_nm_roll_{s}']:.3f}",
            ]
            for s in rolls
        ],
    )
    load = _load_case_table(tq)
    return [required, per_roll] + ([load] if load is not None else [])


#: Why the 1 kg weight and Table 1's moments do not act together (docs/haptic.md, "The 1 kg load case").
LOAD_CASE_DECISION = (
    "The 1 kg weight and Table 1's moments do not act together in the paper. The sizing (Sec. 2.3) maps 'the external "
    "payload' onto the drives 'by applying the maximum desired moments on the tool handle' (Table 1), and its 5 % is "
    "the robot's own weight: 'Using a rough estimation of the actuators' weights and the design requirements (Table "
    "1), it was estimated that, with the designed counterbalanced configuration, gravity consumed less than 5% of the "
    "total actuator output torques.' The 1 kg appears only in the tracking test (Sec. 2.4), position-controlled by 'a "
    "simple independent-joint PID tracking control scheme' with the tip 'subjected to a 1 kg hanging weight', a "
    "stand-in for the 'relatively large payloads that occur during functioning': no handle moment is rendered there, "
    "so the weight is the test's external payload, to be compared with Table 1's moments (which bound it), not with "
    "the 0.25 N m gravity allowance."
)


def _load_case_table(tq: dict) -> ReportTable | None:
    """The tracking test's 1 kg weight held at full insertion beside the sizing and the chosen drives;
    ``None`` for a ``torque`` record without the ``payload_*`` fields."""
    if "payload_nm_pitch" not in tq:
        return None
    kg, l_mm = tq["payload_kg"], tq["payload_insertion_mm"]
    cont = {j: tq[f"continuous_nm_{j}"] for j in ("pitch", "yaw", "insertion")}

    def both(j):
        need = tq[f"payload_plus_table1_nm_{j}"]
        return f"{need:.2f} ({cont[j] / need - 1:+.0%})"

    return ReportTable(
        f"The {kg:g} kg load case (Sec. 2.4) against the torque sizing (Sec. 2.3)",
        ["quantity", "pitch", "yaw", "insertion (pinion)"],
        [
            [
                f"holding {kg:g} kg at full insertion (l = {l_mm:.0f} mm), max over the Table 1 square [N m]",
                *(f"{tq[f'payload_nm_{j}']:.3f}" for j in ("pitch", "yaw", "insertion")),
            ],
            ["sizing: Table 1 handle loads + 5 % [N m]", *(f"{tq[f'required_nm_{j}']:.3f}" for j in cont)],
            ["chosen drive, continuous at the joint [N m]", *(f"{cont[j]:.3f}" for j in cont)],
            [
                f"drive margin with the {kg:g} kg load alone",
                *(f"{cont[j] / tq[f'payload_nm_{j}'] - 1:+.0%}" for j in cont),
            ],
            [
                f"drive margin with the {kg:g} kg load and Table 1's moments together",
                "not a load case of the paper (note)",
                "-",
                "-",
            ],
            ["  were they added anyway: required [N m] (margin)", both("pitch"), both("yaw"), "-"],
        ],
        note=f"{LOAD_CASE_DECISION} The weight's moment about the gimbal centre is at most "
        f"{tq['payload_max_moment_nm']:.2f} N m over the Table 1 square, inside the sizing's "
        f"{tq['sizing_handle_moment_nm']:.2f} N m handle moments at every pose and roll: "
        f"{tq['payload_within_sizing']}; the gravity allowance is {tq['gravity_allowance_nm']:.2f} N m per handle "
        "moment (5 % of Table 1's 5 N m). Gravity along base +z (the tool hangs tip down at home: our assumption, "
        "the paper does not say how the weight hung); 9.81 m/s^2.",
    )


def _tracking_table(summary: dict) -> ReportTable | None:
    """Offset-circle tracking under the 1 kg payload (Sec. 2.4): joint and tip errors beside the paper's;
    ``None`` when the summary has no tracking replicate."""
    if summary.get("tracking_rms_mm") is None:
        return None
    je = summary["joint_max_error_deg"]
    pj = PAPER["joint_max_error_deg"]
    return ReportTable(
        f"Offset-circle tracking under a 1 kg payload ({summary['tracking_replicates']} simulated replicate(s))",
        ["quantity", "ours", "paper"],
        [
            ["max joint error, pitch [deg]", f"{je['pitch']:.3f}", f"{pj['pitch']}"],
            ["max joint error, yaw [deg]", f"{je['yaw']:.3f}", f"{pj['yaw']}"],
            ["max joint error, insertion q4 [deg]", f"{je['insertion']:.3f}", f"{pj['insertion']}"],
            [
                "control vs actual, max / RMS [mm]",
                f"{summary['control_vs_actual_max_mm']:.2f} / {summary['control_vs_actual_rms_mm']:.2f}",
                f"{PAPER['control_vs_actual_mm']['max']:.1f} / {PAPER['control_vs_actual_mm']['rms']:.1f}",
            ],
            [
                "actual vs desired, max / RMS [mm]",
                f"{summary['tracking_max_mm']:.2f} / {summary['tracking_rms_mm']:.2f}",
                f"{PAPER['tracking_max_mm']:.1f} / {PAPER['tracking_rms_mm']:.1f}",
            ],
            [
                "control vs desired, max / RMS [mm]",
                f"{summary['control_vs_desired_max_mm']:.2f} / {summary['control_vs_desired_rms_mm']:.2f}",
                "-",
            ],
        ],
        note="Parameters from datasheets and stated tolerances (docs/haptic.md), not fitted. Our mechanics error "
        "comes from slot/rack backlash, cable stretch, shaft bending, homing offsets, tracker registration and 0.25 "
        "mm RMS tracker noise; the prototype's larger errors include manufacturing faults we do not model.",
    )


def _wall_table(rows: list[dict], summary: dict) -> ReportTable | None:
    """The 1 kHz virtual wall per stiffness (stable, passive, ripple, penetration, energy, saturation) and
    the Colgate bound; ``None`` without ``wall:<K>`` records."""
    walls = sorted(
        (r for r in rows if str(r.get("case", "")).startswith("wall:")), key=lambda r: r["wall_stiffness_n_per_mm"]
    )
    if not walls:
        return None
    return ReportTable(
        "1 kHz virtual wall (the interface as a master device; friction, backlash, encoder quantisation)",
        [
            "K [N/mm]",
            "stable",
            "passive (hand port)",
            "hold oscillation [mm]",
            "force ripple",
            "max penetration [mm]",
            "wall energy out, max [mJ]",
            "saturated",
        ],
        [
            [
                f"{r['wall_stiffness_n_per_mm']:g}",
                str(r["wall_stable"]),
                str(r["wall_passive"]),
                f"{r['wall_hold_oscillation_mm']:.3f}",
                f"{r['wall_hold_force_ripple']:.2f}",
                f"{r['wall_max_penetration_mm']:.2f}",
                f"{r['wall_max_energy_out_mj']:.3f}",
                f"{r['wall_saturation_fraction']:.1%}",
            ]
            for r in walls
        ],
        note="Largest stable and passive stiffness found: "
        f"{_f(summary.get('largest_stable_stiffness_n_per_mm'), '{:g}')} N/mm. Friction-free sampled-data bound 2b/T "
        f"(Colgate & Schenkel) with the drives' viscous damping: {walls[0]['colgate_bound_n_per_mm']:.2f} N/mm; "
        "Coulomb friction absorbs the zero-order hold's energy above it. The paper reports no wall experiment.",
    )


def _figures(rows: list[dict]) -> list[ReportFigure]:
    """Figures like Figs. 7 and 8, and like Figs. 10 and 11 when replicate 0 stored its trajectory."""
    figures = [
        ReportFigure(
            "fig7_condition_number",
            "Condition number of the rotational Jacobian over q1, q2 at 1 deg (like Fig. 7); white: kappa = 2.",
            _fig7(),
        ),
        ReportFigure(
            "fig8_torques",
            "Pitch and yaw actuator torques for five roll angles (like Fig. 8), maximum over the other joint angle; "
            "q3 = 0 and +-90 deg coincide, as do +-45 deg (the worst case over moment signs is symmetric).",
            _fig8(),
        ),
    ]
    f10, f11 = _fig10_11(rows)
    if f10 is not None:
        figures.append(
            ReportFigure(
                "fig10_joint_tracking", "Desired (IK) and encoder joint trajectories, replicate 0 (like Fig. 10).", f10
            )
        )
        figures.append(
            ReportFigure(
                "fig11_tip_tracking",
                "Desired, control (FK of encoders) and actual (tracker) tip trajectories (like Fig. 11).",
                f11,
            )
        )
    return figures


def _notes() -> list[str]:
    """The errata applied and the choice of Jacobian for the condition number."""
    return [
        "Errata applied (docs/haptic.md): eq. (7) entry (3,1) = s1 s3 - c1^2 s2 c3/sqrt(e); rotation built from eq. "
        "(1) with alpha = atan2(c1 s2, c2); eq. (8)'s tip is l (c1 s2, -s1 c2, c1 c2)/sqrt(e); eq. (9): q2 = "
        "atan2(x_p, z_p).",
        "The condition number of the full 4x4 Jacobian of eq. (15) mixes rad/s with m/s (kappa ~ 1/r); Fig. 7 is "
        "reproduced with the 3x3 rotational block.",
    ]


def headline(summary: dict, paper) -> list[tuple]:
    """``index.html``'s numbers (``Study.headline``): isotropy, the required torques and the 1 kg tracking errors,
    ours beside the paper's."""
    out = [
        (
            "max condition number, +-60 deg square, q3 = 0",
            summary["max_condition_number"],
            paper["max_condition_number"],
        ),
        (
            "singular points in the workspace",
            summary["singular_points_in_workspace"],
            paper["singular_points_in_workspace"],
        ),
    ]
    torque, paper_torque = summary.get("required_torque_nm", {}), paper["required_torque_nm"]
    out += [(f"required torque, {j} (N m)", torque[j], paper_torque[j]) for j in ("pitch", "yaw") if j in torque]
    if summary.get("tracking_rms_mm") is not None:
        out.append(
            (
                "1 kg tracking, actual vs desired, max / RMS (mm)",
                f"{summary['tracking_max_mm']:.2f} / {summary['tracking_rms_mm']:.2f}",
                f"{paper['tracking_max_mm']:.1f} / {paper['tracking_rms_mm']:.1f}",
            )
        )
        out.append(
            (
                "1 kg tracking, control vs actual, max / RMS (mm)",
                f"{summary['control_vs_actual_max_mm']:.2f} / {summary['control_vs_actual_rms_mm']:.2f}",
                f"{paper['control_vs_actual_mm']['max']:.1f} / {paper['control_vs_actual_mm']['rms']:.1f}",
            )
        )
    return out
