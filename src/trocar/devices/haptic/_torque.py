"""Actuator torque sizing through the reduced transpose Jacobian, eqs. (19)-(20) (Fig. 8)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trocar._validation import check_in_range, check_positive
from trocar.devices.haptic._kinematics import DEFAULT_TRANSMISSION_RATIO, HapticInterface, _k_entries
from trocar.devices.haptic._workspace import TABLE1_WORKSPACE, DesiredWorkspace
from trocar.errors import ValidationError

#: Sec. 2.3: gravity was estimated to take < 5 % of the actuator torques, so the handle
#: moments are increased by 5 %.
GRAVITY_ALLOWANCE = 0.05

#: Five roll angles 45 deg apart inside the 280 deg roll range (Fig. 8: "step size of 45 degrees").
DEFAULT_ROLL_ANGLES_DEG = (-90.0, -45.0, 0.0, 45.0, 90.0)


@dataclass(frozen=True)
class HandleGeometry:
    """Decoupled insertion and grasp drive geometry (not printed in the paper: assumptions).

    Attributes
    ----------
    insertion_radius_m : float
        Pinion pitch radius of the rack and pinion (``r`` of eq. (2)), default 6.5 mm.
    grasp_lever_m : float
        Finger-holder lever arm from the grasp pivot to the thumb contact: 40 mm (assumed,
        a thumb ring about 4 cm from the pivot of a laparoscopic handle).
    grasp_reduction : float
        Cable reduction from the grasp motor to the finger holder: 10 (assumed capstan ratio).
    """

    insertion_radius_m: float = DEFAULT_TRANSMISSION_RATIO
    grasp_lever_m: float = 0.040
    grasp_reduction: float = 10.0


@dataclass(frozen=True)
class Actuator:
    """A motor with its transmission: continuous torque at the joint = ``continuous_torque_nm * reduction``.

    Attributes
    ----------
    name : str
    continuous_torque_nm : float
        Motor's max. continuous (nominal) torque, N*m, from the maker's catalogue.
    reduction : float
        Cable capstan (or gear) reduction between motor and joint.
    source : str
    """

    name: str
    continuous_torque_nm: float
    reduction: float
    source: str = ""

    def __post_init__(self):
        check_positive(self.continuous_torque_nm, "continuous_torque_nm")
        check_positive(self.reduction, "reduction")

    @property
    def joint_continuous_torque_nm(self) -> float:
        return self.continuous_torque_nm * self.reduction


#: A chosen set of actuators (the paper only says "Maxon DC brushed and brushless motors").
#: Nominal (max. continuous) torques are approximate maxon catalogue values quoted from memory,
#: not re-checked against a datasheet in this work: verify before building. Cable reductions
#: are our assumptions. The grasp requirement is already at the motor (HandleGeometry
#: includes its 10:1 capstan), hence reduction 1 there.
DEFAULT_ACTUATORS = {
    "pitch": Actuator(
        "maxon EC 90 flat 90 W, 24 V + 20:1 cable capstan",
        0.444,
        20.0,
        "maxon catalogue (nominal torque); reduction assumed",
    ),
    "yaw": Actuator(
        "maxon EC 90 flat 90 W, 24 V + 20:1 cable capstan",
        0.444,
        20.0,
        "maxon catalogue (nominal torque); reduction assumed",
    ),
    "roll": Actuator(
        "maxon RE 40 150 W, 24 V + 8:1 cable capstan", 0.170, 8.0, "maxon catalogue (nominal torque); reduction assumed"
    ),
    "insertion": Actuator(
        "maxon RE 40 150 W, 24 V + 2:1 cable to the pinion",
        0.170,
        2.0,
        "maxon catalogue (nominal torque); reduction assumed",
    ),
    "grasp": Actuator(
        "maxon RE 30 60 W, 24 V (capstan in HandleGeometry)",
        0.085,
        1.0,
        "maxon catalogue (nominal torque, approximate)",
    ),
}


@dataclass(frozen=True)
class TorqueScan:
    """Worst-case pitch/yaw/roll actuator torques over a pitch/yaw grid per roll angle (Fig. 8).

    Attributes
    ----------
    roll_deg : ndarray, shape (n_roll,)
    q1_deg, q2_deg : ndarray
    tau_nm : ndarray, shape (n_roll, n1, n2, 3)
        ``max over moment signs |J3^T t_e|`` per joint (pitch, yaw, roll).
    handle_moments_nm : ndarray, shape (3,)
        The applied ``t_e`` magnitudes (Table 1 plus the gravity allowance).
    """

    roll_deg: np.ndarray
    q1_deg: np.ndarray
    q2_deg: np.ndarray
    tau_nm: np.ndarray
    handle_moments_nm: np.ndarray

    @property
    def max_by_joint_nm(self) -> np.ndarray:
        """Required torque per joint (pitch, yaw, roll), the maxima over the scan."""
        return self.tau_nm.reshape(-1, 3).max(axis=0)

    def max_by_roll_nm(self) -> np.ndarray:
        """shape (n_roll, 3)."""
        return self.tau_nm.reshape(self.tau_nm.shape[0], -1, 3).max(axis=1)


def _moments(workspace: DesiredWorkspace, allowance: float) -> np.ndarray:
    return workspace.handle_moments_nm * (1.0 + allowance)


def torque_scan(
    workspace: DesiredWorkspace = TABLE1_WORKSPACE,
    roll_deg=DEFAULT_ROLL_ANGLES_DEG,
    step_deg: float = 1.0,
    gravity_allowance: float = GRAVITY_ALLOWANCE,
) -> TorqueScan:
    """Scan eq. (19) ``t_q = J3^T t_e`` over the workspace for several roll angles.

    The handle moments ``t_e = (m_x, m_y, m_z)`` (tool frame) have the magnitudes of Table 1
    times ``1 + gravity_allowance`` and any signs; the worst case of a linear map over a box is
    ``|t_q,i| = sum_k |J3[k, i]| m_k``. Vectorised closed form: ``J3 = diag(Rz(q3)^T, 1) K``.
    """
    m = _moments(workspace, gravity_allowance)
    Q1, Q2 = workspace.grid(step_deg)
    ca, sa, g, h, _ = _k_entries(Q1, Q2)
    rolls = np.deg2rad(np.asarray(roll_deg, float)).reshape(-1, 1, 1)
    c3, s3 = np.cos(rolls), np.sin(rolls)
    # Columns of J3: pitch (c3 ca + s3 g, -s3 ca + c3 g, sa), yaw (s3 h, c3 h, 0), roll (0, 0, 1).
    tau = np.empty((rolls.shape[0],) + Q1.shape + (3,))
    tau[..., 0] = np.abs(c3 * ca + s3 * g) * m[0] + np.abs(-s3 * ca + c3 * g) * m[1] + np.abs(sa) * m[2]
    tau[..., 1] = np.abs(h) * (np.abs(s3) * m[0] + np.abs(c3) * m[1])
    tau[..., 2] = m[2]
    if workspace.shape == "cone":
        tau = np.where(workspace.contains(Q1, Q2)[None, ..., None], tau, 0.0)
    return TorqueScan(np.asarray(roll_deg, float), np.rad2deg(Q1[:, 0]), np.rad2deg(Q2[0, :]), tau, m)


def torque_scan_loop(
    workspace: DesiredWorkspace = TABLE1_WORKSPACE,
    roll_deg=DEFAULT_ROLL_ANGLES_DEG,
    step_deg: float = 1.0,
    gravity_allowance: float = GRAVITY_ALLOWANCE,
):
    """Reference implementation: per pose, build J3 (eq. (20)) and take ``|J3|^T m``. Slow; for tests/benchmarks."""
    from trocar.devices.haptic._kinematics import rotation_jacobian

    m = _moments(workspace, gravity_allowance)
    Q1, Q2 = workspace.grid(step_deg)
    out = np.empty((len(roll_deg),) + Q1.shape + (3,))
    for k, r in enumerate(roll_deg):
        for i in range(Q1.shape[0]):
            for j in range(Q1.shape[1]):
                J = rotation_jacobian(np.array([Q1[i, j], Q2[i, j], np.deg2rad(r)]))
                out[k, i, j] = np.abs(J).T @ m
    return out


def required_torques(
    workspace: DesiredWorkspace = TABLE1_WORKSPACE,
    handle: HandleGeometry = HandleGeometry(),
    roll_deg=DEFAULT_ROLL_ANGLES_DEG,
    step_deg: float = 1.0,
    gravity_allowance: float = GRAVITY_ALLOWANCE,
) -> dict[str, float]:
    """Required torque per actuator, N*m: pitch/yaw/roll from the scan, insertion and grasp decoupled.

    Insertion: ``F (1 + a) r``; grasp: ``F (1 + a) lever / reduction``.
    """
    scan = torque_scan(workspace, roll_deg, step_deg, gravity_allowance)
    mx = scan.max_by_joint_nm
    k = 1.0 + gravity_allowance
    return {
        "pitch": float(mx[0]),
        "yaw": float(mx[1]),
        "roll": float(mx[2]),
        "insertion": float(workspace.insertion_force_n * k * handle.insertion_radius_m),
        "grasp": float(workspace.grasp_force_n * k * handle.grasp_lever_m / handle.grasp_reduction),
    }


def actuator_margins(
    required_nm: dict[str, float], actuators: dict[str, Actuator] = DEFAULT_ACTUATORS
) -> dict[str, dict]:
    """Continuous-rating margin per joint: ``joint continuous torque / required - 1`` (>= 0 passes)."""
    out = {}
    for joint, need in required_nm.items():
        if joint not in actuators:
            raise ValidationError(f"Expected an actuator for joint {joint!r}; have {sorted(actuators)}")
        act = actuators[joint]
        avail = act.joint_continuous_torque_nm
        out[joint] = {
            "actuator": act.name,
            "required_nm": float(need),
            "continuous_nm": float(avail),
            "margin": float(avail / need - 1.0),
            "ok": bool(avail >= need),
        }
    return out


@dataclass(frozen=True)
class PayloadLoadCase:
    """A weight hanging at the tool's tip, held by the drives, beside the Table 1 sizing (Sec. 2.3, 2.4).

    Gravity points along base ``+z`` (the tool hangs tip down at home, as in the tracking test).
    The weight acts on the tool axis, so about the gimbal centre it is a moment perpendicular to
    the tool (no roll component) plus an axial force: its pitch/yaw/roll torques are eq. (19)
    applied to that moment, ``tau[:3] = J3^T moment_tool_nm``, the same map the sizing applies
    to Table 1's handle moments.

    Attributes
    ----------
    mass_kg, insertion_m, gravity_m_s2 : float
        The weight, the tip's distance ``l`` from the gimbal centre, and ``g``.
    q1_deg, q2_deg : ndarray, shape (n1,), (n2,)
        The pitch/yaw grid of the workspace.
    tau_nm : ndarray, shape (n1, n2, 4)
        Joint torques holding the weight, ``Jp^T F`` with ``F = (0, 0, -m g)`` the force the
        device applies (q1, q2, q3 in N*m; q4: pinion torque ``r F_axial``, N*m); zero outside
        a cone workspace.
    moment_tool_nm : ndarray, shape (n1, n2, 3)
        The moment the drives hold about the gimbal centre, ``p x F``, in the tool frame at roll 0
        (its magnitude does not depend on roll).
    handle_moments_nm : ndarray, shape (3,)
        The handle moments the sizing applies: Table 1 times ``1 + gravity_allowance``.
    gravity_allowance_nm : ndarray, shape (3,)
        Their gravity share: Table 1 times ``gravity_allowance`` (5 % of 5 N*m = 0.25 N*m).
    combined_nm : ndarray, shape (2,)
        Pitch and yaw maxima were the weight added to the sizing's worst case (Table 1 + 5 %, any
        moment signs, the sizing's roll angles): ``max (|J3^T|^T m + |tau|)``; not a load case of
        the paper (docs/haptic.md, "The 1 kg load case").
    """

    mass_kg: float
    insertion_m: float
    gravity_m_s2: float
    q1_deg: np.ndarray
    q2_deg: np.ndarray
    tau_nm: np.ndarray
    moment_tool_nm: np.ndarray
    handle_moments_nm: np.ndarray
    gravity_allowance_nm: np.ndarray
    combined_nm: np.ndarray

    @property
    def max_by_joint_nm(self) -> dict[str, float]:
        """Largest holding torque per joint over the workspace: pitch, yaw (N*m), insertion (pinion, N*m)."""
        mx = np.abs(self.tau_nm).reshape(-1, 4).max(axis=0)
        return {"pitch": float(mx[0]), "yaw": float(mx[1]), "insertion": float(mx[3])}

    @property
    def max_moment_nm(self) -> float:
        """Largest magnitude of the weight's moment about the gimbal centre, N*m (``m g`` times the
        tip's largest horizontal distance from the vertical through the centre)."""
        return float(np.linalg.norm(self.moment_tool_nm, axis=-1).max())

    @property
    def within_sizing(self) -> bool:
        """Whether the weight's moment lies inside the sizing's handle-moment box at every pose and
        roll: its magnitude is at most the smaller of the pitch and yaw handle moments."""
        return self.max_moment_nm <= float(min(self.handle_moments_nm[0], self.handle_moments_nm[1]))


def payload_load_case(
    device: HapticInterface | None = None,
    mass_kg: float = 1.0,
    insertion_m: float | None = None,
    workspace: DesiredWorkspace = TABLE1_WORKSPACE,
    step_deg: float = 1.0,
    gravity_m_s2: float = 9.81,
    roll_deg=DEFAULT_ROLL_ANGLES_DEG,
    gravity_allowance: float = GRAVITY_ALLOWANCE,
) -> PayloadLoadCase:
    """Torques holding a hanging weight at the tip over the workspace, beside the Table 1 sizing.

    Parameters
    ----------
    device : HapticInterface, optional
        Default: Table 2 lengths, ``r = 6.5 mm``.
    mass_kg : float
        The weight, kg (Sec. 2.4: 1 kg), > 0.
    insertion_m : float, optional
        Tip distance from the gimbal centre, m, inside ``device.insertion_range_m``; default the
        full insertion ``l5 - l2`` (250 mm with Table 2's lengths).
    workspace, step_deg, roll_deg, gravity_allowance
        As in :func:`torque_scan` (for ``combined_nm`` and the handle moments).
    gravity_m_s2 : float
        ``g``, m/s^2 (9.81, the tracking simulation's value).
    """
    device = HapticInterface() if device is None else device
    mass = check_positive(mass_kg, "mass_kg")
    g = check_positive(gravity_m_s2, "gravity_m_s2")
    lo, hi = device.insertion_range_m
    l_m = hi if insertion_m is None else check_in_range(insertion_m, "insertion_m", lo, hi)
    Q1, Q2 = workspace.grid(step_deg)
    q = np.stack([Q1, Q2, np.zeros_like(Q1), np.full_like(Q1, l_m / device.transmission_ratio)], axis=-1)
    q = q.reshape(-1, 4)  # the device takes (N, 4) batches
    F_hold = np.zeros((q.shape[0], 3))
    F_hold[:, 2] = -mass * g
    R, p = device.forward(q)
    tau = np.einsum("nki,nk->ni", device.position_jacobian(q), F_hold).reshape(Q1.shape + (4,))
    moment_tool = np.einsum("nki,nk->ni", R, np.cross(p, F_hold)).reshape(Q1.shape + (3,))
    if workspace.shape == "cone":
        inside = workspace.contains(Q1, Q2)[..., None]
        tau, moment_tool = np.where(inside, tau, 0.0), np.where(inside, moment_tool, 0.0)
    scan = torque_scan(workspace, roll_deg, step_deg, gravity_allowance)
    combined = (scan.tau_nm[..., :2] + np.abs(tau[None, ..., :2])).reshape(-1, 2).max(axis=0)
    return PayloadLoadCase(
        mass,
        float(l_m),
        g,
        np.rad2deg(Q1[:, 0]),
        np.rad2deg(Q2[0, :]),
        tau,
        moment_tool,
        scan.handle_moments_nm,
        workspace.handle_moments_nm * gravity_allowance,
        combined,
    )
