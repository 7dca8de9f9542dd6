"""The per-sample log of an image-guided trial (:class:`ImageGuidedLog`), built from the diagram's recorder
after the run (:func:`log_from_diagram`): the true tip against the true moving wall, the errors of the wall and
the tip in use, the counters of the fixture, the fusion and the tool tracker.

The bench that records it is :mod:`trocar.sim.image_guided.bench` (which re-exports :class:`ImageGuidedLog`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from trocar.control import SafetyState, TrackedSurfaceSystem
from trocar.instruments import RigidShaft
from trocar.sim.flexion.bench import BenchConfig, BenchGeometry, _first_seen_counts
from trocar.sim.image_guided.config import ImageGuidedConfig
from trocar.sim.image_guided.scene import BreathingSurface
from trocar.system import Diagram

__all__ = ["ImageGuidedLog", "log_from_diagram"]


@dataclass
class ImageGuidedLog:
    """Per-sample record at the EM rate (m, s) plus counters.

    Per-tick traces (one row per EM update): ``t_s`` to ``conservative`` and ``p_tip_desired_world`` to
    ``fixture_mode``; the other fields are summaries of the trial.
    """

    t_s: np.ndarray
    p_tip_true: np.ndarray
    p_tip_used: np.ndarray  # the tip the controller used (NaN on hold)
    p_master: np.ndarray
    depth_beyond_wall_m: np.ndarray  # true tip beyond the true moving wall
    wall_error_m: np.ndarray  # how much deeper the wall in use is than the true wall at the true tip (> 0 unsafe)
    tip_error_normal_m: np.ndarray  # how much deeper the true tip is than the tip in use (> 0 unsafe)
    conservative: np.ndarray  # bool, fixture in conservative mode
    fallbacks: dict = field(default_factory=dict)
    safety_events: dict = field(default_factory=dict)
    safety_state_final: str = "ENABLED"
    rod_not_converged: int = 0
    max_tip_force_n: float = 0.0
    max_flexion_m: float = 0.0
    surface_bad_frames: int = 0
    surface_frames: int = 0
    surface_rmse_px: float = math.nan
    fusion_counts: dict = field(default_factory=dict)
    variant_used: str = ""
    p_tip_desired_world: np.ndarray | None = None  # (K, 3) the command after the fixture, m, world
    p_wrist_world: np.ndarray | None = None  # (K, 3) the true wrist (where the rod was solved), m, world
    p_wrist_measured_world: np.ndarray | None = None  # (K, 3) the wrist the controller used, m, world
    p_wrist_setpoint_world: np.ndarray | None = (
        None  # (K, 3) the setpoint the safety monitor sent to the wrist's PD loop, m, world
    )
    fallback: np.ndarray | None = None  # (K,) str: the controller's fallback at that update ("" none)
    safety_state: np.ndarray | None = None  # (K,) str: the safety monitor's state after that update
    safety_event: np.ndarray | None = None  # (K,) str: the monitor's event at that update ("" none)
    hold: np.ndarray | None = None  # (K,) bool: the controller held its previous setpoint
    fixture_mode: np.ndarray | None = (
        None  # (K,) str: "tracking" / "conservative" (tracked surface), "moving" / "fixed" (true surface)
    )


def log_from_diagram(
    diagram: Diagram, controller: str, variant_used: str, cfg: BenchConfig, scene: ImageGuidedConfig
) -> ImageGuidedLog:
    """The log of a run image-guided diagram (:func:`~trocar.sim.image_guided.bench.build_image_guided_diagram`),
    from its recorder's columns and its blocks' counters; the true wall is the one of ``scene`` on the bench of
    ``cfg``, ``variant_used`` the Beasley & Howe controller the trial ran."""
    geo = BenchGeometry.from_config(cfg)
    surf = BreathingSurface.for_bench(
        geo, scene.surface, respiration_amp_m=scene.respiration_amp_m, heart_amp_m=scene.heart_amp_m
    )
    wall = cfg.wall_depth_m
    c = diagram.system("record").columns()
    K = len(c["t_s"])

    def vec(name):
        return np.asarray(c[name], dtype=float).reshape(K, 3)

    t_s = np.asarray(c["t_s"], dtype=float)
    p_true, p_used, p_wrist = vec("p_tip_true_world"), vec("p_tip_used_world"), vec("p_wrist_world")
    n_in = -geo.normal_out  # into the tissue
    true_beyond = np.array([surf.depth(t, p) - wall for t, p in zip(c["t_s"], p_true)])
    # the wall in use at the true tip (ForbiddenRegionFixture.depth_beyond of the recorded wall)
    wall_err = np.array(
        [
            tb - float(o - (p @ n))
            for tb, p, n, o in zip(true_beyond, p_true, c["wall_normal_world"], c["wall_offset_m"])
        ]
    )
    tip_err = np.array([float((p_true[k] - p_used[k]) @ n_in) for k in range(K)])
    shaft = RigidShaft(cfg.rod_length_m)
    flex = [
        float(np.linalg.norm(p_true[k] - shaft.tip_position(p_wrist[k], geo.p_port))) for k in range(K)
    ]  # eq. (4): a rigid rod's tip
    conservative = np.asarray(c["conservative"], dtype=bool).reshape(K)
    fixture = diagram.system("fixture")
    tracked = isinstance(fixture, TrackedSurfaceSystem)
    if tracked:
        mode = np.where(conservative, "conservative", "tracking")
    else:
        mode = np.full(K, fixture.mode)
    seq = diagram.system("surface").seq if "surface" in diagram.names else None
    states = [s.value for s in c["safety_state"]]
    return ImageGuidedLog(
        t_s=t_s, p_tip_true=p_true, p_tip_used=p_used, p_master=vec("p_master_world"),
        depth_beyond_wall_m=true_beyond, wall_error_m=wall_err, tip_error_normal_m=tip_err,
        conservative=conservative, fallbacks=_first_seen_counts(c["fallback"]), safety_events=_first_seen_counts(c["safety_event"]),
        safety_state_final=states[-1] if states else SafetyState.ENABLED.value,
        rod_not_converged=int(sum(not ok for ok in c["rod_converged"])),
        max_tip_force_n=functools.reduce(max, c["tip_force_n"], 0.0), max_flexion_m=functools.reduce(max, flex, 0.0),
        surface_bad_frames=fixture.n_bad_frames if tracked else 0, surface_frames=fixture.n_frames if tracked else 0,
        surface_rmse_px=math.nan if seq is None else seq.disparity_rmse_px,
        fusion_counts=_fusion_counts(diagram) if controller == "flex_fused" else {}, variant_used=variant_used,
        p_tip_desired_world=vec("p_tip_desired_world"), p_wrist_world=p_wrist, p_wrist_measured_world=vec("p_wrist_measured_world"),
        p_wrist_setpoint_world=vec("p_wrist_setpoint_world"), fallback=np.array(c["fallback"], dtype=str),
        safety_state=np.array(states, dtype=str), safety_event=np.array(c["safety_event"], dtype=str),
        hold=np.asarray(c["hold"], dtype=bool).reshape(K), fixture_mode=mode,
    )  # fmt: skip


def _fusion_counts(diagram: Diagram) -> dict:
    """Flex-Fused's counters: samples accepted and rejected per tip source, and the tool tracker's dropped
    frames (rendered tracker or measurement model; 0 with vision off)."""
    counts = {}
    fusion = diagram.system("fusion").fusion
    for name in ("em", "vision", "kinematics"):
        counts[f"{name}_accepted"] = fusion.accepted[name]
        counts[f"{name}_rejected"] = fusion.rejected[name]
    tt = diagram.system("tool_tracker") if "tool_tracker" in diagram.names else None
    counts["vision_frames_dropped"] = (
        0 if tt is None else (tt.tracker.n_rejected if hasattr(tt, "tracker") else tt.model.n_rejected)
    )
    return counts
