"""The summary of the haptic study: aggregates of the stored trial records (The 5-DOF haptic interface for large-organ
laparoscopy (haptic interface paper): reproduction)."""

from __future__ import annotations

import numpy as np


def case_record(rows: list[dict], case: str) -> dict | None:
    """The record of trial case ``case`` (``"isotropy"``, ``"torque"``, ``"tracking:0"``, ...); ``None`` without one."""
    for r in rows:
        if r.get("case") == case:
            return r
    return None


def summarize(rows: list[dict]) -> dict:
    """Headline numbers (see the module docstring); missing cases give ``None``."""
    out: dict = {}
    iso = case_record(rows, "isotropy")
    out["max_condition_number"] = iso["max_condition_number"] if iso else None
    out["singular_points_in_workspace"] = iso["singular_points_in_workspace"] if iso else None
    if iso:
        out["condition_number_by_shape"] = {k: v for k, v in iso.items() if k.startswith("kappa_")}
        out["max_condition_at_deg"] = [iso["argmax_q1_deg"], iso["argmax_q2_deg"]]
    syn = case_record(rows, "synthesis")
    out["optimal_link_lengths_mm"] = {k: syn[f"{k}_mm"] for k in ("l1", "l2", "l3", "l4", "l5")} if syn else None
    if syn:
        out["deciding_constraints"] = {k: syn[f"decides_{k}"] for k in ("l1", "l2", "l3", "l4", "l5")}
        out["synthesis_cost"] = syn["cost"]
        out["paper_lengths_cost"] = syn["paper_lengths_cost"]
    tq = case_record(rows, "torque")
    out["required_torque_nm"] = (
        {j: tq[f"required_nm_{j}"] for j in ("pitch", "yaw", "roll", "insertion", "grasp")} if tq else None
    )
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
    walls = sorted(
        (r for r in rows if str(r.get("case", "")).startswith("wall:")), key=lambda r: r["wall_stiffness_n_per_mm"]
    )
    if walls:
        ok = [r["wall_stiffness_n_per_mm"] for r in walls if r["wall_stable"] and r["wall_passive"]]
        out["largest_stable_stiffness_n_per_mm"] = max(ok) if ok else None
        at1 = [r for r in walls if r["wall_stiffness_n_per_mm"] == 1.0]
        out["wall_1n_per_mm_stable_and_passive"] = (
            bool(at1[0]["wall_stable"] and at1[0]["wall_passive"]) if at1 else None
        )
        out["colgate_bound_n_per_mm"] = walls[0]["colgate_bound_n_per_mm"]
        out["wall_stiffnesses_scanned_n_per_mm"] = [r["wall_stiffness_n_per_mm"] for r in walls]
    return out
