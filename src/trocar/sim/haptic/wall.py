"""A 1 kHz virtual wall rendered by the haptic interface as a master device.

The operator's hand holds the tool and is modelled as a mass-spring-damper attached to the tip
(hand mass ``m_h`` added to the tip, grip stiffness ``k_h`` and damping ``b_h`` to a reference
point that the operator moves into the wall, holds, and pulls back). The virtual organ
surface is a plane ``n . p = d``: when the tip (computed by forward kinematics from the
*quantised encoder readings*) penetrates by ``pen > 0``, the wall force is ``F = K pen n``
(pushing out, zero-order held for 1 ms), mapped to joint torques through ``J^T``
(:func:`trocar.devices.haptic.render_wrench`) and saturated at the actuator limits. The
joints are the same two-mass drives with backlash and friction as in
:mod:`trocar.sim.haptic.tracking` (pitch, yaw, insertion; roll fixed).

Stability and passivity are judged from the simulation:

- ``passive``: the work done by the hand on the device, ``W(t) = int F_hand . v_tip dt``, never
  drops below ``-passivity_tol_j`` (a passive device cannot return more energy than it received;
  it starts at rest, so ``W(t) >= 0`` for an ideal passive system).
- ``stable``: the tip stays bounded and, during the hold phase, the penetration's peak-to-peak
  oscillation is below ``oscillation_tol_m`` and the wall force's peak-to-peak ripple is at most
  ``ripple_tol`` times its mean (no buzzing limit cycle).

The friction-free sampled-data bound of Colgate & Schenkel, ``K < 2 b / T`` with ``b`` the
viscous damping at the tip, is computed by :func:`colgate_bound` for comparison.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np

from trocar._validation import check_positive, check_unit_vector
from trocar.devices.haptic import HapticInterface
from trocar.errors import ValidationError
from trocar.sim.haptic.tracking import (
    JointDrive,
    _encoder,
    backlash_cable_torque,
    default_drives,
)
from trocar.system import (
    Diagram,
    DiagramBuilder,
    LeafSystem,
    Record,
    Recorder,
    SimulatedClock,
    check_rate,
    freeze_array,
)

__all__ = [
    "WallConfig",
    "WallResult",
    "simulate_wall",
    "simulate_wall_kernel",
    "largest_stable_stiffness",
    "colgate_bound",
    "HandReference",
    "RendererInputs",
    "WallCommand",
    "HandPlantInputs",
    "HandDeviceState",
    "HandReferenceSource",
    "VirtualWallRenderer",
    "HandDevicePlant",
    "WallBench",
    "make_wall_bench",
    "build_wall_diagram",
]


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


@numba.njit(cache=True)
def _tip_and_jac(q1, q2, l, r):
    c1, s1, c2, s2 = np.cos(q1), np.sin(q1), np.cos(q2), np.sin(q2)
    e = c1 * c1 * s2 * s2 + c2 * c2
    rs = np.sqrt(e)
    n0, n1, n2 = c1 * s2, -s1 * c2, c1 * c2
    de1 = -2.0 * c1 * s1 * s2 * s2
    de2 = -2.0 * s1 * s1 * s2 * c2
    p = np.empty(3)
    Jp = np.empty((3, 3))  # columns: q1, q2, q4 (pinion angle)
    u = np.array([n0 / rs, n1 / rs, n2 / rs])
    d1 = np.array([-s1 * s2, -c1 * c2, -s1 * c2])
    d2 = np.array([c1 * c2, s1 * s2, -c1 * s2])
    nn = np.array([n0, n1, n2])
    for i in range(3):
        p[i] = l * u[i]
        Jp[i, 0] = l * (d1[i] / rs - nn[i] * de1 / (2.0 * e * rs))
        Jp[i, 1] = l * (d2[i] / rs - nn[i] * de2 / (2.0 * e * rs))
        Jp[i, 2] = r * u[i]
    return p, Jp


@numba.njit(cache=True)
def _simulate_wall(x0, P, r, K, nrm, dwall, ref, hand, dt, substeps, counts, tau_lim):
    n = ref.shape[0]
    xm = x0.copy()
    xl = x0.copy()
    vm = np.zeros(3)
    vl = np.zeros(3)
    tau = np.zeros(3)
    pen_log = np.empty(n)
    f_log = np.empty(n)
    w_log = np.empty(n)
    sat_log = np.zeros(n, dtype=np.bool_)
    eout_log = np.empty(n)
    work = 0.0
    eout = 0.0
    h = dt / substeps
    veps = 1e-3
    mh, kh, bh = hand[0], hand[1], hand[2]
    for k in range(n):
        # --- encoder, FK, wall force, J^T, saturation (1 kHz)
        qm = np.empty(3)
        for j in range(3):
            qz = 2.0 * np.pi / counts[j]
            qm[j] = np.floor(xm[j] / qz) * qz
        p, Jp = _tip_and_jac(qm[0], qm[1], r * qm[2], r)
        pen = dwall - (nrm[0] * p[0] + nrm[1] * p[1] + nrm[2] * p[2])
        fmag = K * pen if pen > 0.0 else 0.0
        worst = 1.0
        for j in range(3):
            tj = (Jp[0, j] * nrm[0] + Jp[1, j] * nrm[1] + Jp[2, j] * nrm[2]) * fmag
            tau[j] = tj
            ratio = abs(tj) / tau_lim[j]
            if ratio > worst:
                worst = ratio
        if worst > 1.0:
            sat_log[k] = True
            for j in range(3):
                tau[j] = tau[j] / worst
        # true penetration for the log
        pt, _ = _tip_and_jac(xl[0], xl[1], r * xl[2], r)
        pen_log[k] = dwall - (nrm[0] * pt[0] + nrm[1] * pt[1] + nrm[2] * pt[2])
        f_log[k] = fmag / worst
        # --- plant
        for _ in range(substeps):
            pt, Jt = _tip_and_jac(xl[0], xl[1], r * xl[2], r)
            vt = np.zeros(3)
            for i in range(3):
                for j in range(3):
                    vt[i] += Jt[i, j] * vl[j]
            Fh = np.empty(3)
            for i in range(3):
                Fh[i] = kh * (ref[k, i] - pt[i]) - bh * vt[i]
            work += h * (Fh[0] * vt[0] + Fh[1] * vt[1] + Fh[2] * vt[2])
            l = r * xl[2]
            for j in range(3):
                Jm, Jl, kk, dd, delta = P[j, 0], P[j, 1], P[j, 2], P[j, 3], P[j, 4]
                Fm, Fl, bm, bl = P[j, 5], P[j, 6], P[j, 7], P[j, 8]
                Qh = Jt[0, j] * Fh[0] + Jt[1, j] * Fh[1] + Jt[2, j] * Fh[2]
                Jl = Jl + mh * (l * l if j < 2 else r * r)
                tt = backlash_cable_torque(xm[j] - xl[j], vm[j] - vl[j], 0.5 * delta, kk, dd)
                am = (tau[j] - tt - bm * vm[j] - Fm * np.tanh(vm[j] / veps)) / Jm
                al = (tt + Qh - bl * vl[j] - Fl * np.tanh(vl[j] / veps)) / Jl
                vm[j] += h * am
                vl[j] += h * al
                eout += h * tau[j] * vm[j]
                xm[j] += h * vm[j]
                xl[j] += h * vl[j]
        w_log[k] = work
        eout_log[k] = eout
    return pen_log, f_log, w_log, sat_log, eout_log


def _reference(cfg: WallConfig, p0: np.ndarray, n_vec: np.ndarray, dwall: float):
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
    P = np.zeros((3, 10))
    counts = np.zeros(3)
    for j, name in enumerate(JOINTS):
        d: JointDrive = cfg.drives[name]
        P[j, :9] = [
            d.motor_inertia,
            d.link_inertia,
            d.stiffness,
            d.damping,
            d.backlash,
            d.coulomb_motor,
            d.coulomb_link,
            d.viscous_motor,
            d.viscous_link,
        ]
        counts[j] = d.counts_per_rev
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


def _verdicts(cfg: WallConfig, prep: dict, pen, f, w, sat, eout) -> WallResult:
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
    """Run the virtual-wall demo once as the block diagram of :func:`build_wall_diagram` (deterministic: no random draws)."""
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


# ----------------------------------------------------------------------------- the demo as blocks

JOINTS = ("pitch", "yaw", "insertion")


@numba.njit(cache=True)
def _true_penetration(xl_rows, r, nrm, dwall):
    """True penetration ``d - n . p(x_l)`` of each link-side joint row (the log of :func:`_simulate_wall`)."""
    n = xl_rows.shape[0]
    out = np.empty(n)
    for k in range(n):
        pt, _ = _tip_and_jac(xl_rows[k, 0], xl_rows[k, 1], r * xl_rows[k, 2], r)
        out[k] = dwall - (nrm[0] * pt[0] + nrm[1] * pt[1] + nrm[2] * pt[2])
    return out


@numba.njit(cache=True)
def _render(qm, r, K, nrm, dwall, tau_lim):
    """The wall at the encoder pose (the renderer half of :func:`_simulate_wall`): forward kinematics,
    penetration, ``F = K pen n``, ``tau = J^T F``, scaled as a whole to the torque limits. Returns
    (tau, commanded force magnitude, saturated); a non-finite reading gives zero torque."""
    tau = np.zeros(3)
    for j in range(3):
        if not np.isfinite(qm[j]):
            return tau, 0.0, False
    p, Jp = _tip_and_jac(qm[0], qm[1], r * qm[2], r)
    pen = dwall - (nrm[0] * p[0] + nrm[1] * p[1] + nrm[2] * p[2])
    fmag = K * pen if pen > 0.0 else 0.0
    worst = 1.0
    for j in range(3):
        tj = (Jp[0, j] * nrm[0] + Jp[1, j] * nrm[1] + Jp[2, j] * nrm[2]) * fmag
        tau[j] = tj
        ratio = abs(tj) / tau_lim[j]
        if ratio > worst:
            worst = ratio
    sat = False
    if worst > 1.0:
        sat = True
        for j in range(3):
            tau[j] = tau[j] / worst
    return tau, fmag / worst, sat


@numba.njit(cache=True)
def _hand_plant_period(xm, xl, vm, vl, tau, ref, P, r, hand, h, substeps, acc):
    """One rendering period of the joints with the hand on the tip (the plant half of
    :func:`_simulate_wall`); updates the state and ``acc = [hand work, wall energy out]`` in place."""
    veps = 1e-3
    mh, kh, bh = hand[0], hand[1], hand[2]
    for _ in range(substeps):
        pt, Jt = _tip_and_jac(xl[0], xl[1], r * xl[2], r)
        vt = np.zeros(3)
        for i in range(3):
            for j in range(3):
                vt[i] += Jt[i, j] * vl[j]
        Fh = np.empty(3)
        for i in range(3):
            Fh[i] = kh * (ref[i] - pt[i]) - bh * vt[i]
        acc[0] += h * (Fh[0] * vt[0] + Fh[1] * vt[1] + Fh[2] * vt[2])
        l = r * xl[2]
        for j in range(3):
            Jm, Jl, kk, dd, delta = P[j, 0], P[j, 1], P[j, 2], P[j, 3], P[j, 4]
            Fm, Fl, bm, bl = P[j, 5], P[j, 6], P[j, 7], P[j, 8]
            Qh = Jt[0, j] * Fh[0] + Jt[1, j] * Fh[1] + Jt[2, j] * Fh[2]
            Jl = Jl + mh * (l * l if j < 2 else r * r)
            tt = backlash_cable_torque(xm[j] - xl[j], vm[j] - vl[j], 0.5 * delta, kk, dd)
            am = (tau[j] - tt - bm * vm[j] - Fm * np.tanh(vm[j] / veps)) / Jm
            al = (tt + Qh - bl * vl[j] - Fl * np.tanh(vl[j] / veps)) / Jl
            vm[j] += h * am
            vl[j] += h * al
            acc[1] += h * tau[j] * vm[j]
            xm[j] += h * vm[j]
            xl[j] += h * vl[j]


@dataclass(frozen=True)
class HandReference(Record):
    """Where the operator's hand pulls the tip to (the grip's rest point), m, base frame."""

    p_hand_ref_world: np.ndarray


@dataclass(frozen=True)
class RendererInputs(Record):
    q_encoder_rad: np.ndarray


@dataclass(frozen=True)
class WallCommand(Record):
    """The renderer's output: joint torques (N*m), the commanded wall force's magnitude after
    saturation (N), and whether the torques were scaled down to the limits."""

    tau_nm: np.ndarray
    force_n: float
    saturated: bool


@dataclass(frozen=True)
class HandPlantInputs(Record):
    tau_nm: np.ndarray
    p_hand_ref_world: np.ndarray


@dataclass(frozen=True)
class HandDeviceState(Record):
    """The device with the hand after a period: motor and link angles ``(q1, q2, q4)``, the encoder
    readings (rad), the hand's work on the device and the energy the wall's torques put in (J, since the start)."""

    x_motor_rad: np.ndarray
    x_link_rad: np.ndarray
    q_encoder_rad: np.ndarray
    work_hand_j: float
    wall_energy_out_j: float


class HandReferenceSource(LeafSystem):
    """The hand's reference (approach, hold, withdraw, rest) as a periodic source: row
    ``round(t * rate)`` of the table, the last row held after its end. No inputs."""

    Outputs = HandReference

    def __init__(self, ref_world: np.ndarray, rate_hz: float) -> None:
        ref = np.array(ref_world, dtype=float)
        if ref.ndim != 2 or ref.shape[1] != 3 or not np.all(np.isfinite(ref)):
            raise ValidationError(f"Expected ref_world finite, shape (n, 3), got shape {ref.shape}")
        ref.flags.writeable = False
        self.ref_world = ref
        self.rate_hz = check_rate(rate_hz)

    def initial_output(self) -> HandReference:
        return HandReference(self.ref_world[0])

    def reset(self) -> None:
        pass

    def step(self, t: float, inputs=None) -> HandReference:
        return HandReference(self.ref_world[min(int(round(t * self.rate_hz)), len(self.ref_world) - 1)])


class VirtualWallRenderer(LeafSystem):
    """The 1 kHz virtual wall ``n . p = d`` rendered on the encoders (stateless, one step per period).

    Forward kinematics of the quantised encoder readings, penetration, ``F = K pen n`` (zero-order
    held for the period), ``tau = J^T F`` (:func:`trocar.devices.haptic.render_wrench` in closed
    form for pitch, yaw and the insertion pinion), scaled as a whole to the joint torque limits.
    Encoder readings are synchronous (no sample times, so none is stale or out of order); a
    non-finite reading gives zero torque.
    """

    Inputs = RendererInputs
    Outputs = WallCommand

    def __init__(
        self,
        stiffness_n_per_m: float,
        normal_world: np.ndarray,
        d_wall_m: float,
        r_m: float,
        tau_limit_nm: np.ndarray,
        rate_hz: float,
    ) -> None:
        self.stiffness_n_per_m = check_positive(stiffness_n_per_m, "stiffness_n_per_m", allow_zero=True)
        self.normal_world = check_unit_vector(normal_world, "normal_world")
        self.d_wall_m = float(d_wall_m)
        self.r_m = float(r_m)
        self.tau_limit_nm = np.array(tau_limit_nm, dtype=float).reshape(3)
        self.rate_hz = check_rate(rate_hz)

    def initial_output(self) -> WallCommand:
        return WallCommand(np.zeros(3), 0.0, False)

    def reset(self) -> None:
        pass

    def step(self, t: float, inputs: RendererInputs) -> WallCommand:
        tau, f, sat = _render(
            inputs.q_encoder_rad, self.r_m, self.stiffness_n_per_m, self.normal_world, self.d_wall_m, self.tau_limit_nm
        )
        tau.flags.writeable = False  # fresh from this step: the record keeps it without a copy
        return WallCommand(tau, float(f), bool(sat))


class HandDevicePlant(LeafSystem):
    """The three joint drives with the operator's hand on the tip (a mass on the tip, a grip spring
    and damper to the hand's reference), integrated over one period in ``substeps`` (one numba call,
    :func:`_hand_plant_period`), then the encoders read (no homing offset in this demo). It also
    integrates the hand's work ``int F_hand . v_tip dt`` and the wall's energy ``int tau . dq_m``.
    A NaN input propagates (a plant model has no fallback). ``reset()`` returns to the start state.
    """

    Inputs = HandPlantInputs
    Outputs = HandDeviceState

    def __init__(
        self,
        x0_rad: np.ndarray,
        P: np.ndarray,
        r_m: float,
        hand: np.ndarray,
        substeps: int,
        counts: np.ndarray,
        rate_hz: float,
    ) -> None:
        self.x0_rad = np.array(x0_rad, dtype=float).reshape(3)
        self.P = np.array(P, dtype=float)
        self.r_m = float(r_m)
        self.hand = np.array(hand, dtype=float).reshape(3)
        self.substeps = int(substeps)
        self.counts = np.array(counts, dtype=float).reshape(3)
        self.rate_hz = check_rate(rate_hz)
        if self.rate_hz is None or self.substeps < 1:
            raise ValidationError(
                f"Expected a periodic plant (rate_hz > 0) with substeps >= 1, got {rate_hz!r}, {substeps!r}"
            )
        self.h_s = (1.0 / self.rate_hz) / self.substeps
        self._no_offset = np.zeros(3)
        self.reset()

    def _out(self) -> HandDeviceState:
        enc = _encoder(self._xm, self._no_offset, self.counts)
        enc.flags.writeable = False
        return HandDeviceState(
            freeze_array(self._xm), freeze_array(self._xl), enc, float(self._acc[0]), float(self._acc[1])
        )

    def initial_output(self) -> HandDeviceState:
        return self._init

    def reset(self) -> None:
        self._xm = self.x0_rad.copy()
        self._xl = self.x0_rad.copy()
        self._vm = np.zeros(3)
        self._vl = np.zeros(3)
        self._acc = np.zeros(2)
        self._init = self._out()

    def step(self, t: float, inputs: HandPlantInputs) -> HandDeviceState:
        _hand_plant_period(
            self._xm,
            self._xl,
            self._vm,
            self._vl,
            np.asarray(inputs.tau_nm, dtype=float),
            np.asarray(inputs.p_hand_ref_world, dtype=float),
            self.P,
            self.r_m,
            self.hand,
            self.h_s,
            self.substeps,
            self._acc,
        )
        return self._out()


@dataclass
class WallBench:
    """The blocks of one virtual-wall run (built by :func:`make_wall_bench`)."""

    cfg: WallConfig
    prep: dict
    reference: HandReferenceSource
    renderer: VirtualWallRenderer
    plant: HandDevicePlant


def make_wall_bench(cfg: WallConfig = WallConfig(), device: HapticInterface | None = None) -> WallBench:
    dev = device or HapticInterface()
    prep = _prepare(cfg, dev)
    rate = cfg.rate_hz
    return WallBench(
        cfg,
        prep,
        HandReferenceSource(prep["ref"], rate),
        VirtualWallRenderer(float(cfg.stiffness_n_per_m), prep["n_vec"], prep["dwall"], prep["r"], prep["lim"], rate),
        HandDevicePlant(prep["x0"], prep["P"], prep["r"], prep["hand"], int(cfg.substeps), prep["counts"], rate),
    )


def build_wall_diagram(bench: WallBench) -> Diagram:
    """The virtual-wall demo as a diagram::

        reference --p_hand_ref_world---------------> plant
        plant     --q_encoder_rad------------------> renderer
        renderer  --tau_nm-------------------------> plant
        plant, renderer --x_link_rad, force_n, saturated--> log     (the state the period starts from)
        plant     --work_hand_j, wall_energy_out_j--> energy  (after the period)

    Order within a rendering period: the hand's reference, the renderer on the encoders, the log,
    the plant (device and hand) over the period, the energy log.
    """
    rate = bench.cfg.rate_hz
    b = DiagramBuilder()
    b.add("reference", bench.reference)
    b.add("renderer", bench.renderer)
    b.add("log", Recorder({"x_link_rad": np.ndarray, "force_n": float, "saturated": bool}, rate_hz=rate))
    b.add("plant", bench.plant)
    b.add("energy", Recorder({"work_hand_j": float, "wall_energy_out_j": float}, rate_hz=rate))
    b.connect("reference", "plant")
    b.connect("plant", "renderer")
    b.connect("renderer", "plant")
    b.connect("plant", "log")
    b.connect("renderer", "log")
    b.connect("plant", "energy")
    return b.build()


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
