"""The virtual-wall trial: its result and verdicts, the two ways to run it, and the stiffness scan.

:func:`simulate_wall` runs the block diagram of ``_blocks`` on the simulated clock; :func:`simulate_wall_kernel`
runs the single numba loop it is checked against; :func:`largest_stable_stiffness` scans the wall stiffness and
:func:`colgate_bound` gives the friction-free sampled-data bound; :func:`simulate_observed_wall` is the study's
run with the passivity observer at the wall's port (the in-process twin of ``trocar live --scenario haptic``). The
model is described in :mod:`trocar.sim.haptic.wall`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trocar.devices.haptic import HapticInterface
from trocar.sim.haptic.kernels import _simulate_wall, _true_penetration
from trocar.sim.haptic.wall._blocks import (
    build_wall_diagram,
    make_wall_bench,
)
from trocar.sim.haptic.wall._setup import WallConfig, _prepare
from trocar.sim.haptic.wall_loop import SimulatedWallSide, build_wall_loop
from trocar.system import DiagramBuilder, Recorder, SimulatedClock


@dataclass
class WallResult:
    """Trajectories at the rendering rate and the verdicts.

    Attributes
    ----------
    t_s, penetration_m, force_n (wall force magnitude commanded), work_j (hand work W(t)),
    saturated (bool per sample), stable, passive, hold_oscillation_m, max_penetration_m, min_work_j,
    saturation_fraction, hold_force_ripple (peak-to-peak / mean wall force in the hold phase),
    wall_energy_out_j (energy the sampled wall delivered into the device, ``int tau . dq_m``: an
    ideal spring starting at rest keeps this <= 0; the zero-order hold makes it grow, and the
    device's friction must absorb it), max_wall_energy_out_j
    """

    t_s: np.ndarray
    penetration_m: np.ndarray
    force_n: np.ndarray
    work_j: np.ndarray
    saturated: np.ndarray
    stable: bool
    passive: bool
    hold_oscillation_m: float
    max_penetration_m: float
    min_work_j: float
    saturation_fraction: float
    hold_force_ripple: float
    wall_energy_out_j: np.ndarray
    max_wall_energy_out_j: float


def _verdicts(cfg: WallConfig, prep: dict, pen, f, w, sat, eout) -> WallResult:
    """The result and its verdicts (stable, passive) from the logged series at the rendering rate."""
    t, hold = prep["t"], prep["hold"]
    finite = bool(np.all(np.isfinite(pen)) and np.all(np.abs(pen) < 1.0))
    osc = float(np.ptp(pen[hold])) if finite else float("inf")
    f_hold = f[hold]
    ripple = float(np.ptp(f_hold) / max(np.mean(f_hold), 1e-9)) if finite else float("inf")
    stable = finite and osc < cfg.oscillation_tol_m and ripple <= cfg.ripple_tol
    min_w = float(np.min(w)) if finite else float("-inf")
    passive = finite and min_w >= -cfg.passivity_tol_j
    return WallResult(
        t,
        pen,
        f,
        w,
        sat,
        bool(stable),
        bool(passive),
        osc,
        float(np.max(pen)) if finite else float("inf"),
        min_w,
        float(np.mean(sat)),
        ripple,
        eout,
        float(np.max(eout)) if finite else float("inf"),
    )


def simulate_wall_kernel(cfg: WallConfig = WallConfig(), device: HapticInterface | None = None) -> WallResult:
    """The virtual-wall demo in one numba kernel (:func:`_simulate_wall`): the reference the block
    diagram of :func:`simulate_wall` is tested against (every logged series bitwise) and benchmarked beside."""
    dev = device or HapticInterface()
    prep = _prepare(cfg, dev)
    pen, f, w, sat, eout = _simulate_wall(
        prep["x0"],
        prep["P"],
        prep["r"],
        float(cfg.stiffness_n_per_m),
        prep["n_vec"],
        prep["dwall"],
        prep["ref"],
        prep["hand"],
        1.0 / cfg.rate_hz,
        int(cfg.substeps),
        prep["counts"],
        prep["lim"],
    )
    return _verdicts(cfg, prep, pen, f, w, sat, eout)


def simulate_wall(cfg: WallConfig = WallConfig(), device: HapticInterface | None = None) -> WallResult:
    """Run the virtual-wall demo once as the block diagram of :func:`build_wall_diagram` (deterministic: no
    random draws)."""
    dev = device or HapticInterface()
    bench = make_wall_bench(cfg, dev)
    diagram = build_wall_diagram(bench)
    n = len(bench.prep["t"])
    SimulatedClock(diagram, cfg.rate_hz).run(n / cfg.rate_hz)
    log = diagram.system("log").columns()
    energy = diagram.system("energy").columns()
    xl = np.array(log["x_link_rad"])
    pen = _true_penetration(xl, bench.prep["r"], bench.prep["n_vec"], bench.prep["dwall"])
    f = np.array(log["force_n"], dtype=float)
    sat = np.array(log["saturated"], dtype=np.bool_)
    w = np.array(energy["work_hand_j"], dtype=float)
    eout = np.array(energy["wall_energy_out_j"], dtype=float)
    return _verdicts(cfg, bench.prep, pen, f, w, sat, eout)


def largest_stable_stiffness(
    cfg: WallConfig = WallConfig(), stiffnesses_n_per_m=None, device: HapticInterface | None = None
) -> tuple[float, list[dict]]:
    """Scan wall stiffness; return the largest value that is both stable and passive, and the rows.

    Default scan: 0.25 .. 64 N/mm in factors of 2.
    """
    from dataclasses import replace

    ks = stiffnesses_n_per_m if stiffnesses_n_per_m is not None else 1000.0 * 2.0 ** np.arange(-2, 7)
    rows = []
    best = 0.0
    for K in ks:
        res = simulate_wall(replace(cfg, stiffness_n_per_m=float(K)), device)
        rows.append(
            {
                "stiffness_n_per_mm": float(K) / 1000.0,
                "stable": res.stable,
                "passive": res.passive,
                "hold_oscillation_mm": res.hold_oscillation_m * 1e3,
                "hold_force_ripple": res.hold_force_ripple,
                "max_penetration_mm": res.max_penetration_m * 1e3,
                "min_work_mj": res.min_work_j * 1e3,
                "max_wall_energy_out_mj": res.max_wall_energy_out_j * 1e3,
                "saturation_fraction": res.saturation_fraction,
            }
        )
        if res.stable and res.passive:
            best = max(best, float(K))
    return best, rows


def colgate_bound(cfg: WallConfig = WallConfig(), device: HapticInterface | None = None) -> float:
    """Friction-free passivity bound ``K < 2 b / T`` (Colgate & Schenkel), N/m, along the wall normal.

    ``b`` is the device's viscous damping seen at the tip along the normal at the start pose:
    ``b = 1 / (n^T Jp B^-1 Jp^T n)`` with ``B = diag(b_motor + b_link)`` per joint. Coulomb
    friction, which the simulation includes, is ignored here, so the bound is conservative.
    """
    dev = device or HapticInterface()
    r = dev.transmission_ratio
    q = np.array(cfg.start_q, float)
    order = ("pitch", "yaw", "insertion")
    b = np.array([cfg.drives[k].viscous_motor + cfg.drives[k].viscous_link for k in order])
    Jp = dev.position_jacobian(np.array([q[0], q[1], 0.0, q[3] / r]))[:, [0, 1, 3]]
    n = np.asarray(cfg.wall_normal, float)
    mob = float(n @ Jp @ np.diag(1.0 / b) @ Jp.T @ n)
    return 2.0 * (1.0 / mob) * cfg.rate_hz


class _ObservedSide(SimulatedWallSide):
    """The study's plant side with the observer's energy and the encoders the period ends on recorded too."""

    def add_actuation(self, b: DiagramBuilder, command: str) -> None:
        super().add_actuation(b, command)
        b.add("observed", Recorder({"energy_in_j": float, "q_encoder_rad": np.ndarray}, rate_hz=self.rate_hz))
        b.connect("passivity.energy_in_j", "observed.energy_in_j")
        b.connect("plant.q_encoder_rad", "observed.q_encoder_rad")


def simulate_observed_wall(cfg=None) -> dict:
    """The study's virtual-wall run (:func:`~trocar.sim.haptic.wall.simulate_wall`'s diagram, the same records)
    with the passivity observer at the wall's port: the in-process twin of ``trocar live --scenario haptic``.

    Returns
    -------
    dict
        ``max_penetration_mm`` (true: the link angles), ``max_penetration_encoder_mm`` (on the encoders, as the
        renderer sees it), ``energy_final_mj`` / ``energy_min_mj`` (the observer's ``E``), ``wall_energy_out_mj``
        (the plant's ``int tau . dq_m`` at the end), ``samples``.
    """
    cfg = WallConfig() if cfg is None else cfg
    bench = make_wall_bench(cfg)
    side = _ObservedSide(bench.reference, bench.plant, cfg.rate_hz)
    diagram = build_wall_loop(bench.renderer, side, observer=True)
    n = len(bench.prep["t"])
    SimulatedClock(diagram, cfg.rate_hz).run(n / cfg.rate_hz)
    p = bench.prep
    xl = np.array(diagram.system("log").columns()["x_link_rad"])
    obs = diagram.system("observed").columns()
    enc = np.array(obs["q_encoder_rad"])
    e = np.array(obs["energy_in_j"], dtype=float)
    eout = np.array(diagram.system("energy").columns()["wall_energy_out_j"], dtype=float)
    return {
        "max_penetration_mm": 1e3 * float(np.max(_true_penetration(xl, p["r"], p["n_vec"], p["dwall"]))),
        "max_penetration_encoder_mm": 1e3 * float(np.max(_true_penetration(enc, p["r"], p["n_vec"], p["dwall"]))),
        "energy_final_mj": 1e3 * float(e[-1]),
        "energy_min_mj": 1e3 * float(np.min(e)),
        "wall_energy_out_mj": 1e3 * float(eout[-1]),
        "samples": int(len(e)),
    }
