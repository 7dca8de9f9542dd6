"""The 5-DOF haptic interface for large-organ laparoscopy (haptic interface paper): reproduction.

``trocar reproduce haptic [--quick] --out DIR`` runs, as independent trials (axis ``case``):

- ``isotropy``: condition-number map of the rotational Jacobian over the Table 1 workspace at
  1 deg (Fig. 7), the singular-point check (eq. (16)) and the maximum condition number for
  several workspace shapes (DESIGN.md erratum: ours 3.73 vs the paper's "about 2");
- ``synthesis``: eq. (18) minimised with scipy under the documented collision model;
- ``torque``: eq. (19)-(20) scanned at 1 deg for five roll angles (Fig. 8) plus the decoupled
  insertion and grasp torques, and the margin against the chosen actuators;
- ``tracking:<k>``: the offset-circle experiment under a 1 kg payload, replicate ``k``
  (Figs. 10-11);
- ``wall:<K>``: the 1 kHz virtual wall at stiffness ``K`` N/mm.

``summary.json`` keys: ``max_condition_number``, ``singular_points_in_workspace``,
``optimal_link_lengths_mm``, ``required_torque_nm`` (by joint), ``tracking_rms_mm`` and
``tracking_max_mm`` (actual tip, measured by the simulated tracker, against the desired
circle: the paper's 1.8 / 2.8 mm), plus the other measured numbers.
"""

from __future__ import annotations

import json

import numpy as np

from trocar.devices.haptic import (
    PAPER_LINK_LENGTHS,
    HapticInterface,
    TABLE1_WORKSPACE,
    actuator_margins,
    binding_constraint,
    condition_number_map,
    max_condition_by_shape,
    required_torques,
    singular_points_inside,
    synthesis_cost,
    synthesize,
    torque_scan,
)
from trocar.runner import ReportContent, ReportFigure, ReportTable, Study

__all__ = ["STUDY", "grid", "trial", "summarize", "report"]

OPTIONS = {"tracking_replicates": 5, "laps": 2, "step_deg": 1.0}

PAPER = {
    "max_condition_number": "about 2 (at the boundaries of q1 and q2, q3 = 0; Fig. 7)",
    "singular_points_in_workspace": 0,
    "optimal_link_lengths_mm": {"l1": 135.0, "l2": 50.0, "l3": 135.0, "l4": 50.0, "l5": 300.0},
    "initial_link_lengths_mm": {"l1": 141.0, "l2": 63.0, "l3": 141.0, "l4": 63.0, "l5": 300.0},
    "required_torque_nm": {"pitch": 8.4, "yaw": 8.2, "roll": 1.05, "insertion": 0.21, "grasp": 0.06},
    "joint_max_error_deg": {"pitch": 0.3, "yaw": 0.4, "insertion": 1.8},
    "control_vs_actual_mm": {"max": 2.0, "rms": 0.9},
    "tracking_max_mm": 2.8,
    "tracking_rms_mm": 1.8,
}

QUICK_WALL_N_PER_MM = (1.0, 8.0, 64.0)
FULL_WALL_N_PER_MM = tuple(float(2.0**k) for k in range(-2, 11))
TRACE_HZ = 10.0


def grid(quick: bool, **options) -> dict:
    """One axis ``case``; ``quick`` keeps one tracking replicate and three wall stiffnesses."""
    reps = 1 if quick else int(options.get("tracking_replicates", OPTIONS["tracking_replicates"]))
    walls = QUICK_WALL_N_PER_MM if quick else FULL_WALL_N_PER_MM
    cases = ["isotropy", "synthesis", "torque"] + [f"tracking:{k}" for k in range(reps)] + [f"wall:{k:g}" for k in walls]
    return {"case": cases}


def _isotropy(step: float) -> dict:
    cm = condition_number_map(TABLE1_WORKSPACE, step)
    rec = {
        "max_condition_number": cm.max_kappa,
        "argmax_q1_deg": cm.argmax_deg[0],
        "argmax_q2_deg": abs(cm.argmax_deg[1]),
        "n_poses": int(cm.kappa.size),
        "min_abs_det_j3": float(np.min(np.abs(cm.det))),
        "singular_points_in_workspace": singular_points_inside(TABLE1_WORKSPACE, step),
    }
    for row in max_condition_by_shape((45.0, 60.0), step):
        key = f"{row['shape']}{int(row['half_range_deg'])}"
        rec[f"kappa_max_{key}"] = row["max_kappa"]
        if row["shape"] == "square":
            rec[f"kappa_corner_{key}"] = row["kappa_at_corner"]
            rec[f"kappa_pitch_edge_{key}"] = row["kappa_pitch_edge"]
            rec[f"kappa_yaw_edge_{key}"] = row["kappa_yaw_edge"]
    return rec


def _synthesis() -> dict:
    res = synthesize()
    rec = {f"{k}_mm": float(v) * 1e3 for k, v in zip(("l1", "l2", "l3", "l4", "l5"), res.lengths.as_array())}
    rec.update({f"decides_{k}": ",".join(v) for k, v in res.deciding.items()})
    rec["cost"] = res.cost
    rec["feasible"] = res.feasible
    rec["paper_lengths_cost"] = synthesis_cost(PAPER_LINK_LENGTHS)
    name, margin = binding_constraint(PAPER_LINK_LENGTHS)
    rec["paper_lengths_tightest"] = name
    rec["paper_lengths_tightest_margin_mm"] = margin * 1e3
    for k, v in res.margins.items():
        rec[f"margin_mm_{k}"] = v * 1e3
    return rec


def _torque(step: float) -> dict:
    req = required_torques(step_deg=step)
    scan = torque_scan(step_deg=step)
    rec = {f"required_nm_{k}": v for k, v in req.items()}
    for r, row in zip(scan.roll_deg, scan.max_by_roll_nm()):
        tag = f"{int(r):+d}".replace("+", "p").replace("-", "m")
        rec[f"pitch_nm_roll_{tag}"] = float(row[0])
        rec[f"yaw_nm_roll_{tag}"] = float(row[1])
    for joint, m in actuator_margins(req).items():
        rec[f"margin_{joint}"] = m["margin"]
        rec[f"continuous_nm_{joint}"] = m["continuous_nm"]
        rec[f"actuator_{joint}"] = m["actuator"]
    return rec


def _tracking(params: dict, rng: np.random.Generator) -> dict:
    from trocar.sim.haptic.tracking import TrackingConfig, simulate_tracking

    cfg = TrackingConfig(n_laps=int(params.get("laps", OPTIONS["laps"])))
    device = HapticInterface()
    r_mm = device.transmission_ratio * 1e3
    res = simulate_tracking(cfg, rng, device)
    rec = dict(res.metrics)
    if params["case"].endswith(":0"):
        step = max(1, int(round(cfg.control_rate_hz / TRACE_HZ)))
        tr = {
            "t_s": res.t_s[::step].round(3).tolist(),
            "q_des_deg": np.rad2deg(res.q_des[::step, :2]).round(4).tolist(),
            "q_enc_deg": np.rad2deg(res.q_enc[::step, :2]).round(4).tolist(),
            "l_des_mm": (res.q_des[::step, 2] * r_mm).round(4).tolist(),
            "l_enc_mm": (res.q_enc[::step, 2] * r_mm).round(4).tolist(),
            "p_des_mm": (res.p_des_tracker * 1e3).round(3).tolist(),
            "p_control_mm": (res.p_control_tracker * 1e3).round(3).tolist(),
            "p_actual_mm": (res.p_tracker * 1e3).round(3).tolist(),
        }
        rec["trajectory_json"] = json.dumps(tr, separators=(",", ":"))
    else:
        rec["trajectory_json"] = None
    return rec


def _wall(k_n_per_mm: float) -> dict:
    from dataclasses import replace

    from trocar.sim.haptic.wall import WallConfig, colgate_bound, simulate_wall

    cfg = replace(WallConfig(), stiffness_n_per_m=k_n_per_mm * 1e3)
    res = simulate_wall(cfg)
    return {
        "wall_stiffness_n_per_mm": k_n_per_mm,
        "wall_stable": res.stable,
        "wall_passive": res.passive,
        "wall_hold_oscillation_mm": res.hold_oscillation_m * 1e3,
        "wall_hold_force_ripple": res.hold_force_ripple,
        "wall_max_penetration_mm": res.max_penetration_m * 1e3,
        "wall_min_hand_work_mj": res.min_work_j * 1e3,
        "wall_max_energy_out_mj": res.max_wall_energy_out_j * 1e3,
        "wall_saturation_fraction": res.saturation_fraction,
        "colgate_bound_n_per_mm": colgate_bound(cfg) / 1e3,
    }


def trial(params: dict, rng: np.random.Generator) -> dict:
    """One case (see the module docstring); the record is flat (scalars and one JSON string)."""
    case = str(params["case"])
    step = float(params.get("step_deg", OPTIONS["step_deg"]))
    if case == "isotropy":
        return _isotropy(step)
    if case == "synthesis":
        return _synthesis()
    if case == "torque":
        return _torque(step)
    if case.startswith("tracking:"):
        return _tracking(params, rng)
    if case.startswith("wall:"):
        return _wall(float(case.split(":", 1)[1]))
    raise ValueError(f"Expected case in isotropy, synthesis, torque, tracking:<k>, wall:<K>, got {case!r}")


def _one(rows, case):
    for r in rows:
        if r.get("case") == case:
            return r
    return None


def summarize(rows: list[dict]) -> dict:
    """Headline numbers (see the module docstring); missing cases give ``None``."""
    out: dict = {}
    iso = _one(rows, "isotropy")
    out["max_condition_number"] = iso["max_condition_number"] if iso else None
    out["singular_points_in_workspace"] = iso["singular_points_in_workspace"] if iso else None
    if iso:
        out["condition_number_by_shape"] = {k: v for k, v in iso.items() if k.startswith("kappa_")}
        out["max_condition_at_deg"] = [iso["argmax_q1_deg"], iso["argmax_q2_deg"]]
    syn = _one(rows, "synthesis")
    out["optimal_link_lengths_mm"] = {k: syn[f"{k}_mm"] for k in ("l1", "l2", "l3", "l4", "l5")} if syn else None
    if syn:
        out["deciding_constraints"] = {k: syn[f"decides_{k}"] for k in ("l1", "l2", "l3", "l4", "l5")}
        out["synthesis_cost"] = syn["cost"]
        out["paper_lengths_cost"] = syn["paper_lengths_cost"]
    tq = _one(rows, "torque")
    out["required_torque_nm"] = {j: tq[f"required_nm_{j}"] for j in ("pitch", "yaw", "roll", "insertion", "grasp")} if tq else None
    if tq:
        out["actuator_margin"] = {j: tq[f"margin_{j}"] for j in ("pitch", "yaw", "roll", "insertion", "grasp")}
    trk = [r for r in rows if str(r.get("case", "")).startswith("tracking:")]
    if trk:
        def agg(key, how):
            vals = np.array([r[key] for r in trk], float)
            return float(vals.max() if how == "max" else vals.mean())

        out["tracking_rms_mm"] = agg("actual_vs_desired_rms_mm", "mean")
        out["tracking_max_mm"] = agg("actual_vs_desired_max_mm", "max")
        out["control_vs_actual_rms_mm"] = agg("control_vs_actual_rms_mm", "mean")
        out["control_vs_actual_max_mm"] = agg("control_vs_actual_max_mm", "max")
        out["control_vs_desired_rms_mm"] = agg("control_vs_desired_rms_mm", "mean")
        out["control_vs_desired_max_mm"] = agg("control_vs_desired_max_mm", "max")
        out["joint_max_error_deg"] = {j: agg(f"joint_max_error_deg_{j}", "max") for j in ("pitch", "yaw", "insertion")}
        out["tracking_replicates"] = len(trk)
    else:
        out["tracking_rms_mm"] = None
        out["tracking_max_mm"] = None
    walls = sorted((r for r in rows if str(r.get("case", "")).startswith("wall:")), key=lambda r: r["wall_stiffness_n_per_mm"])
    if walls:
        ok = [r["wall_stiffness_n_per_mm"] for r in walls if r["wall_stable"] and r["wall_passive"]]
        out["largest_stable_stiffness_n_per_mm"] = max(ok) if ok else None
        at1 = [r for r in walls if r["wall_stiffness_n_per_mm"] == 1.0]
        out["wall_1n_per_mm_stable_and_passive"] = bool(at1[0]["wall_stable"] and at1[0]["wall_passive"]) if at1 else None
        out["colgate_bound_n_per_mm"] = walls[0]["colgate_bound_n_per_mm"]
        out["wall_stiffnesses_scanned_n_per_mm"] = [r["wall_stiffness_n_per_mm"] for r in walls]
    return out


def _f(x, fmt="{:.2f}"):
    return "-" if x is None else fmt.format(x)


def _fig7():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r0 = _one(rows, "tracking:0")
    if r0 is None or not r0.get("trajectory_json"):
        return None, None
    tr = json.loads(r0["trajectory_json"])
    t = np.array(tr["t_s"])
    qd, qe = np.array(tr["q_des_deg"]), np.array(tr["q_enc_deg"])
    fig10, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    for ax, d, e, lab in zip(axes, (qd[:, 0], qd[:, 1], np.array(tr["l_des_mm"])), (qe[:, 0], qe[:, 1], np.array(tr["l_enc_mm"])), ("pitch q1 [deg]", "yaw q2 [deg]", "insertion l [mm]")):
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
    tables = []
    iso = _one(rows, "isotropy")
    if iso:
        tables.append(
            ReportTable(
                "Isotropy (eq. (17), rotational 3x3 Jacobian; independent of roll)",
                ["quantity", "ours", "paper"],
                [
                    ["max condition number, +-60 deg square (Table 1)", _f(iso["max_condition_number"], "{:.3f}"), "about 2"],
                    ["  located at (q1, |q2|) [deg]", f"({iso['argmax_q1_deg']:.0f}, {iso['argmax_q2_deg']:.0f})", "at the boundaries"],
                    ["  at the corners (+-60, +-60)", _f(iso["kappa_corner_square60"], "{:.3f}"), "-"],
                    ["  at the pitch edge (+-60, 0)", _f(iso["kappa_pitch_edge_square60"], "{:.3f}"), "-"],
                    ["max condition number, +-45 deg square", _f(iso["kappa_max_square45"], "{:.3f}"), "-"],
                    ["  at the corners (+-45, +-45)", _f(iso["kappa_corner_square45"], "{:.3f}"), "-"],
                    ["max condition number, 60 deg cone", _f(iso["kappa_max_cone60"], "{:.3f}"), "-"],
                    ["poses in the 1 deg map", str(iso["n_poses"]), "-"],
                    ["singular points inside the workspace", str(iso["singular_points_in_workspace"]), "0"],
                ],
                note="kappa(0, q2) = (1 + |sin q2|) / cos q2 along the yaw edge: 2.41 at 45 deg, 3.73 at 60 deg; it is 2 only where "
                "|q2| <= 36.9 deg, or along the pitch edge (q2 = 0). The paper's 'about 2' matches the pitch-only edge, not the "
                "Table 1 square or cone (see docs/haptic.md).",
            )
        )
    syn = _one(rows, "synthesis")
    if syn:
        p = PAPER["optimal_link_lengths_mm"]
        tables.append(
            ReportTable(
                "Link-length synthesis (eq. (18), equal weights, normalised by Table 2's initial lengths)",
                ["link", "ours [mm]", "paper optimised [mm]", "paper initial [mm]", "decided by (our collision model)"],
                [[k, f"{syn[f'{k}_mm']:.1f}", f"{p[k]:.0f}", f"{PAPER['initial_link_lengths_mm'][k]:.0f}", syn[f"decides_{k}"]] for k in ("l1", "l2", "l3", "l4", "l5")],
                note=f"Cost ours {syn['cost']:.3f}; Table 2's optimised lengths cost {syn['paper_lengths_cost']:.3f} and are collision free in our model "
                f"(tightest: {syn['paper_lengths_tightest']}, {syn['paper_lengths_tightest_margin_mm']:.1f} mm); Table 2's initial lengths are not "
                "(l5 - l2 - l4 = 174 mm < the 200 mm stroke). The paper's collision model is not printed: ours (docs/haptic.md) decides the numbers.",
            )
        )
    tq = _one(rows, "torque")
    if tq:
        p = PAPER["required_torque_nm"]
        tables.append(
            ReportTable(
                "Required actuator torques (Table 1 handle loads + 5 %, eqs. (19)-(20), 1 deg scan, 5 roll angles)",
                ["joint", "ours [N m]", "paper [N m]", "chosen actuator", "continuous at joint [N m]", "margin"],
                [[j, f"{tq[f'required_nm_{j}']:.3f}", f"{p[j]:.2f}", tq[f"actuator_{j}"], f"{tq[f'continuous_nm_{j}']:.3f}", f"{tq[f'margin_{j}']:+.0%}"] for j in ("pitch", "yaw", "roll", "insertion", "grasp")],
                note="Pitch/yaw: worst case over moment signs |J3^T t_e|; the yaw maximum is 5.25 * max(c1/e) * sqrt(2) at q3 = +-45 deg. "
                "Insertion: 31.5 N on the 6.5 mm pinion; grasp: 15.75 N on a 40 mm finger lever through a 10:1 capstan (assumed geometry).",
            )
        )
        rolls = sorted({k.split("_roll_")[1] for k in tq if k.startswith("pitch_nm_roll_")}, key=lambda s: float(s[1:]) * (1 if s[0] == "p" else -1))
        tables.append(
            ReportTable(
                "Maximum pitch/yaw torque per roll angle (Fig. 8)",
                ["roll q3 [deg]", "pitch [N m]", "yaw [N m]"],
                [[("" if s[0] == "p" else "-") + s[1:], f"{tq[f'pitch_nm_roll_{s}']:.3f}", f"{tq[f'yaw_nm_roll_{s}']:.3f}"] for s in rolls],
            )
        )
    if summary.get("tracking_rms_mm") is not None:
        je = summary["joint_max_error_deg"]
        pj = PAPER["joint_max_error_deg"]
        tables.append(
            ReportTable(
                f"Offset-circle tracking under a 1 kg payload ({summary['tracking_replicates']} simulated replicate(s))",
                ["quantity", "ours", "paper"],
                [
                    ["max joint error, pitch [deg]", f"{je['pitch']:.3f}", f"{pj['pitch']}"],
                    ["max joint error, yaw [deg]", f"{je['yaw']:.3f}", f"{pj['yaw']}"],
                    ["max joint error, insertion q4 [deg]", f"{je['insertion']:.3f}", f"{pj['insertion']}"],
                    ["control vs actual, max / RMS [mm]", f"{summary['control_vs_actual_max_mm']:.2f} / {summary['control_vs_actual_rms_mm']:.2f}", f"{PAPER['control_vs_actual_mm']['max']:.1f} / {PAPER['control_vs_actual_mm']['rms']:.1f}"],
                    ["actual vs desired, max / RMS [mm]", f"{summary['tracking_max_mm']:.2f} / {summary['tracking_rms_mm']:.2f}", f"{PAPER['tracking_max_mm']:.1f} / {PAPER['tracking_rms_mm']:.1f}"],
                    ["control vs desired, max / RMS [mm]", f"{summary['control_vs_desired_max_mm']:.2f} / {summary['control_vs_desired_rms_mm']:.2f}", "-"],
                ],
                note="Parameters from datasheets and stated tolerances (docs/haptic.md), not fitted. Our mechanics error comes from "
                "slot/rack backlash, cable stretch, shaft bending, homing offsets, tracker registration and 0.25 mm RMS tracker noise; "
                "the prototype's larger errors include manufacturing faults we do not model.",
            )
        )
    walls = sorted((r for r in rows if str(r.get("case", "")).startswith("wall:")), key=lambda r: r["wall_stiffness_n_per_mm"])
    if walls:
        tables.append(
            ReportTable(
                "1 kHz virtual wall (the interface as a master device; friction, backlash, encoder quantisation)",
                ["K [N/mm]", "stable", "passive (hand port)", "hold oscillation [mm]", "force ripple", "max penetration [mm]", "wall energy out, max [mJ]", "saturated"],
                [[f"{r['wall_stiffness_n_per_mm']:g}", str(r["wall_stable"]), str(r["wall_passive"]), f"{r['wall_hold_oscillation_mm']:.3f}", f"{r['wall_hold_force_ripple']:.2f}", f"{r['wall_max_penetration_mm']:.2f}", f"{r['wall_max_energy_out_mj']:.3f}", f"{r['wall_saturation_fraction']:.1%}"] for r in walls],
                note=f"Largest stable and passive stiffness found: {_f(summary.get('largest_stable_stiffness_n_per_mm'), '{:g}')} N/mm. "
                f"Friction-free sampled-data bound 2b/T (Colgate & Schenkel) with the drives' viscous damping: {walls[0]['colgate_bound_n_per_mm']:.2f} N/mm; "
                "Coulomb friction absorbs the zero-order hold's energy above it. The paper reports no wall experiment.",
            )
        )
    figures = [
        ReportFigure("fig7_condition_number", "Condition number of the rotational Jacobian over q1, q2 at 1 deg (like Fig. 7); white: kappa = 2.", _fig7()),
        ReportFigure("fig8_torques", "Pitch and yaw actuator torques for five roll angles (like Fig. 8), maximum over the other joint angle; "
                     "q3 = 0 and +-90 deg coincide, as do +-45 deg (the worst case over moment signs is symmetric).", _fig8()),
    ]
    f10, f11 = _fig10_11(rows)
    if f10 is not None:
        figures.append(ReportFigure("fig10_joint_tracking", "Desired (IK) and encoder joint trajectories, replicate 0 (like Fig. 10).", f10))
        figures.append(ReportFigure("fig11_tip_tracking", "Desired, control (FK of encoders) and actual (tracker) tip trajectories (like Fig. 11).", f11))
    notes = [
        "Errata applied (docs/haptic.md): eq. (7) entry (3,1) = s1 s3 - c1^2 s2 c3/sqrt(e); rotation built from eq. (1) with alpha = atan2(c1 s2, c2); "
        "eq. (8)'s tip is l (c1 s2, -s1 c2, c1 c2)/sqrt(e); eq. (9): q2 = atan2(x_p, z_p).",
        "The condition number of the full 4x4 Jacobian of eq. (15) mixes rad/s with m/s (kappa ~ 1/r); Fig. 7 is reproduced with the 3x3 rotational block.",
    ]
    return ReportContent(tables=tables, figures=figures, notes=notes)


STUDY = Study(
    name="haptic",
    description="5-DOF gimbal haptic interface: isotropy, link synthesis, torque sizing, 1 kg tracking, virtual wall (haptic interface paper)",
    grid=grid,
    trial=trial,
    summarize=summarize,
    report=report,
    options=OPTIONS,
    paper=PAPER,
    trial_timeout_s=300.0,
)
