"""The virtual-wall demo's set-up: its configuration, the wall plane, the hand's reference
(approach, hold, withdraw, rest) and the drives' table."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from trocar._validation import check_positive, check_unit_vector
from trocar.devices.haptic import HapticInterface
from trocar.errors import ValidationError
from trocar.sim.haptic.drives import default_drives, drive_table


@dataclass(frozen=True)
class WallConfig:
    """The virtual-wall demo.

    Attributes
    ----------
    stiffness_n_per_m : float
        Wall stiffness ``K`` (1 N/mm = 1000 N/m by default).
    wall_normal : (3,) unit vector, base frame, pointing out of the wall (towards free space).
    wall_offset_m : the wall is ``n . p = n . p0 - wall_offset_m`` (``p0`` the start tip).
    start_q : start joints (q1, q2, q3, l in m); tip 150 mm from the centre on the home axis.
    push_depth_m : how far beyond the surface the hand's reference goes (10 mm).
    hand_mass_kg, hand_stiffness_n_per_m, hand_damping_ns_per_m :
        A relaxed grasp (0.3 kg, 200 N/m, 4 N*s/m): the low end of the hand impedances used in
        haptic stability studies (Hogan; Kuchenbecker et al.), the harder case for a wall.
    rate_hz, substeps : 1 kHz rendering, plant at 20 kHz.
    phases_s : (approach, hold, withdraw, rest) durations.
    torque_limits_nm : joint torque limits for saturation (continuous joint ratings).
    """

    stiffness_n_per_m: float = 1000.0
    wall_normal: tuple = (-1.0, 0.0, 0.0)
    wall_offset_m: float = 0.005
    start_q: tuple = (0.0, 0.0, 0.0, 0.150)
    push_depth_m: float = 0.010
    hand_mass_kg: float = 0.3
    hand_stiffness_n_per_m: float = 200.0
    hand_damping_ns_per_m: float = 4.0
    rate_hz: float = 1000.0
    substeps: int = 20
    phases_s: tuple = (1.0, 2.0, 1.0, 0.5)
    torque_limits_nm: tuple = (8.88, 8.88, 1.36, 0.34)
    passivity_tol_j: float = 1e-4
    oscillation_tol_m: float = 0.2e-3
    ripple_tol: float = 0.5
    drives: dict = field(default_factory=default_drives)

    def __post_init__(self):
        check_positive(self.stiffness_n_per_m, "stiffness_n_per_m", allow_zero=True)
        check_unit_vector(self.wall_normal, "wall_normal")
        for name in ("rate_hz", "hand_mass_kg"):
            check_positive(getattr(self, name), name)
        if len(self.phases_s) != 4:
            raise ValidationError(f"Expected phases_s = (approach, hold, withdraw, rest), got {self.phases_s!r}")


def _reference(cfg: WallConfig, p0: np.ndarray, n_vec: np.ndarray, dwall: float):
    """The hand's reference: times (s), rest points (n, 3) m (pushed ``wall_offset_m + push_depth_m``
    along ``-n`` with smoothstep ramps) and the mask of the hold phase's second half, where the verdicts look."""
    ta, th, tw, tr = cfg.phases_s
    T = ta + th + tw + tr
    t = np.arange(int(round(T * cfg.rate_hz)) + 1) / cfg.rate_hz
    # depth of the reference beyond the start point along -n (into the wall)
    depth_goal = cfg.wall_offset_m + cfg.push_depth_m

    def smooth(u):
        u = np.clip(u, 0.0, 1.0)
        return u * u * (3 - 2 * u)

    s = np.where(t < ta, smooth(t / ta), np.where(t < ta + th, 1.0, 1.0 - smooth((t - ta - th) / tw)))
    s = np.where(t >= ta + th + tw, 0.0, s)
    ref = p0[None, :] - (depth_goal * s)[:, None] * n_vec[None, :]
    hold = (t >= ta + 0.5 * th) & (t < ta + th)
    return t, ref, hold


def _prepare(cfg: WallConfig, dev: HapticInterface) -> dict:
    """The demo's fixed parts: start state, wall plane, the hand's reference, the drives' table."""
    r = dev.transmission_ratio
    q_start = np.array(cfg.start_q, float)
    x0 = np.array([q_start[0], q_start[1], q_start[3] / r])
    _, p0 = dev.forward(np.array([q_start[0], q_start[1], 0.0, x0[2]]))
    n_vec = check_unit_vector(cfg.wall_normal, "wall_normal")
    dwall = float(n_vec @ p0) - cfg.wall_offset_m
    t, ref, hold = _reference(cfg, p0, n_vec, dwall)
    P, counts = drive_table(cfg.drives)
    hand = np.array([cfg.hand_mass_kg, cfg.hand_stiffness_n_per_m, cfg.hand_damping_ns_per_m])
    lim = np.array(cfg.torque_limits_nm, float)[[0, 1, 3]]
    return {
        "r": r,
        "x0": x0,
        "n_vec": n_vec,
        "dwall": dwall,
        "t": t,
        "ref": ref,
        "hold": hold,
        "P": P,
        "counts": counts,
        "hand": hand,
        "lim": lim,
    }
