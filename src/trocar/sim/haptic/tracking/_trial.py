"""The offset-circle tracking trial (Sec. 2.4, Figs. 10-11): its result and metrics, and the two ways to run it.

:func:`simulate_tracking` runs the block diagram of ``_blocks`` on the simulated clock;
:func:`simulate_tracking_kernel` runs the single numba loop it is checked against. The model is described in
:mod:`trocar.sim.haptic.tracking`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trocar.devices.haptic import HapticInterface
from trocar.sim.haptic.drives import JOINTS
from trocar.sim.haptic.kernels import _simulate
from trocar.sim.haptic.tracking._blocks import (
    build_tracking_diagram,
    make_tracking_bench,
)
from trocar.sim.haptic.tracking._setup import TrackingConfig, _full, _prepare, true_tip_world
from trocar.system import SimulatedClock

#: The paper's measured numbers (Sec. 3), for the report only.
PAPER_TRACKING = {
    "joint_max_error_deg": {"pitch": 0.3, "yaw": 0.4, "insertion": 1.8},
    "control_vs_actual_mm": {"max": 2.0, "rms": 0.9},
    "actual_vs_desired_mm": {"max": 2.8, "rms": 1.8},
}


@dataclass
class TrackingResult:
    """Trajectories (control rate unless noted) and the metrics of the experiment.

    Attributes
    ----------
    t_s : (n,) ; q_des, q_enc, q_link : (n, 3) joint (q1, q2, q4) desired / encoder / link side
    p_des, p_control, p_true : (n, 3) m ; t_tracker_s, p_tracker : tracker samples, m
    tau_nm : (n, 3) joint torque commands
    metrics : dict of floats (deg and mm), see :func:`simulate_tracking`
    """

    t_s: np.ndarray
    q_des: np.ndarray
    q_enc: np.ndarray
    q_link: np.ndarray
    p_des: np.ndarray
    p_control: np.ndarray
    p_true: np.ndarray
    t_tracker_s: np.ndarray
    p_tracker: np.ndarray
    p_des_tracker: np.ndarray
    p_control_tracker: np.ndarray
    tau_nm: np.ndarray
    metrics: dict


def _result(cfg: TrackingConfig, dev: HapticInterface, prep: dict, enc, link, u, p_tracker) -> TrackingResult:
    """Trajectories and metrics from the logged encoder, link and torque rows (control rate) and the
    tracker samples (every ``tracker_step``-th control instant)."""
    t, q_des, p_des, r, n = prep["t"], prep["q_des"], prep["p_des"], prep["r"], prep["n"]
    _, p_control = dev.forward(_full(enc))
    p_true = true_tip_world(cfg, dev, link)
    idx = np.arange(0, n, prep["tracker_step"])
    after = t[idx] >= cfg.ramp_s
    after_c = t >= cfg.ramp_s

    def dist_stats(a, b):
        d = np.linalg.norm(a - b, axis=1)
        return float(d.max() * 1e3), float(np.sqrt(np.mean(d * d)) * 1e3)

    metrics = {}
    jerr = np.abs(q_des - enc)[after_c]
    for j, name in enumerate(JOINTS):
        metrics[f"joint_max_error_deg_{name}"] = float(np.rad2deg(jerr[:, j].max()))
        metrics[f"joint_rms_error_deg_{name}"] = float(np.rad2deg(np.sqrt(np.mean(jerr[:, j] ** 2))))
        metrics[f"max_torque_nm_{name}"] = float(np.abs(u[after_c, j]).max())
    metrics["insertion_max_error_mm"] = float(jerr[:, 2].max() * r * 1e3)
    pairs = {
        "control_vs_actual": (p_control[idx][after], p_tracker[after]),
        "actual_vs_desired": (p_tracker[after], p_des[idx][after]),
        "control_vs_desired": (p_control[idx][after], p_des[idx][after]),
        "true_vs_desired": (p_true[idx][after], p_des[idx][after]),
    }
    for key, (a, b) in pairs.items():
        mx, rms = dist_stats(a, b)
        metrics[f"{key}_max_mm"] = mx
        metrics[f"{key}_rms_mm"] = rms
    return TrackingResult(
        t, q_des, enc, link, p_des, p_control, p_true, t[idx], p_tracker, p_des[idx], p_control[idx], u, metrics
    )


def simulate_tracking_kernel(
    cfg: TrackingConfig, rng: np.random.Generator, device: HapticInterface | None = None
) -> TrackingResult:
    """The offset-circle experiment in one numba kernel (:func:`_simulate`: controller and plant
    substeps in one loop, tracker samples afterwards): the reference the block diagram of
    :func:`simulate_tracking` is tested against (same encoder, link and torque rows bitwise) and
    benchmarked beside."""
    dev = device or HapticInterface()
    prep = _prepare(cfg, rng, dev)
    enc, link, _mot, u = _simulate(
        prep["q_des"],
        prep["x0"],
        prep["P"],
        prep["r"],
        cfg.payload_kg,
        prep["dt"],
        int(cfg.substeps),
        prep["counts"],
        prep["zero_off"],
        prep["tau_lim"],
        prep["gains"],
        prep["deriv_cut"],
    )
    idx = np.arange(0, prep["n"], prep["tracker_step"])
    p_true = true_tip_world(cfg, dev, link[idx])
    p_tracker = (p_true @ prep["reg_R"].T) + prep["reg_t"] + rng.normal(0.0, prep["sigma_axis"], (len(idx), 3))
    return _result(cfg, dev, prep, enc, link, u, p_tracker)


def simulate_tracking(
    cfg: TrackingConfig, rng: np.random.Generator, device: HapticInterface | None = None
) -> TrackingResult:
    """Run the offset-circle experiment once, as the block diagram of :func:`build_tracking_diagram`.

    Metrics (after the start ramp): ``joint_max_error_deg_{pitch,yaw,insertion}`` (|desired -
    encoder|, insertion as the pinion angle q4), ``control_vs_actual_{max,rms}_mm``,
    ``actual_vs_desired_{max,rms}_mm``, ``control_vs_desired_{max,rms}_mm`` (tip distances,
    at the tracker samples), ``true_vs_desired_{max,rms}_mm`` (noise-free), ``max_torque_nm_*``.
    """
    dev = device or HapticInterface()
    bench = make_tracking_bench(cfg, rng, dev)
    diagram = build_tracking_diagram(bench)
    SimulatedClock(diagram, cfg.control_rate_hz).run(bench.prep["n"] / cfg.control_rate_hz)
    log = diagram.system("log").columns()
    tracker = diagram.system("tracker_log").columns()
    enc, link, u = (np.array(log[k]) for k in ("q_encoder_rad", "x_link_rad", "tau_nm"))
    p_tracker = np.array(tracker["p_tip_tracker"]).reshape(-1, 3)
    return _result(cfg, dev, bench.prep, enc, link, u, p_tracker)
