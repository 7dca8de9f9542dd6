"""The 5-DOF haptic interface for large-organ laparoscopy (haptic interface paper): reproduction.

``trocar reproduce haptic [--quick] --out DIR`` runs, as independent trials (axis ``case``):

- ``isotropy``: condition-number map of the rotational Jacobian over the Table 1 workspace at
  1 deg (Fig. 7), the singular-point check (eq. (16)) and the maximum condition number for
  several workspace shapes (DESIGN.md erratum: ours 3.73 vs the paper's "about 2");
- ``synthesis``: eq. (18) minimised with scipy under the documented collision model;
- ``torque``: eq. (19)-(20) scanned at 1 deg for five roll angles (Fig. 8) plus the decoupled
  insertion and grasp torques, and the margin against the chosen actuators; beside them the
  1 kg load case (``payload_*``: the torques holding the tracking test's weight at full
  insertion, its moment against the sizing's handle moments, docs/haptic.md);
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
    TABLE1_WORKSPACE,
    HapticInterface,
    actuator_margins,
    binding_constraint,
    condition_number_map,
    max_condition_by_shape,
    payload_load_case,
    required_torques,
    singular_points_inside,
    synthesis_cost,
    synthesize,
    torque_scan,
)

OPTIONS = {"tracking_replicates": 5, "laps": 2, "step_deg": 1.0}

#: The hanging weight of the tracking tests (Sec. 2.4), kg.
PAYLOAD_KG = 1.0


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
    cases = (
        ["isotropy", "synthesis", "torque"] + [f"tracking:{k}" for k in range(reps)] + [f"wall:{k:g}" for k in walls]
    )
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
    rec.update(_payload_case(step))
    return rec


def _payload_case(step: float) -> dict:
    """The tracking test's 1 kg weight held at full insertion (Sec. 2.4) beside the sizing (Sec. 2.3)."""
    load = payload_load_case(mass_kg=PAYLOAD_KG, step_deg=step)
    rec = {
        "payload_kg": load.mass_kg,
        "payload_insertion_mm": load.insertion_m * 1e3,
        "payload_max_moment_nm": load.max_moment_nm,
        "payload_within_sizing": load.within_sizing,
        "gravity_allowance_nm": float(load.gravity_allowance_nm[0]),
        "sizing_handle_moment_nm": float(load.handle_moments_nm[0]),
    }
    for j, need in load.max_by_joint_nm.items():
        rec[f"payload_nm_{j}"] = need
    for k, j in enumerate(("pitch", "yaw")):
        rec[f"payload_plus_table1_nm_{j}"] = float(load.combined_nm[k])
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
