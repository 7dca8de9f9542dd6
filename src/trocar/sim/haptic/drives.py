"""The joint drives of the haptic interface, shared by the tracking test and the virtual wall (Sec. 2.3-2.4).

Each actuated joint (pitch q1, yaw q2, insertion pinion angle q4; roll is held and not simulated) is a
two-mass drive reflected to the joint side: motor, cable transmission with a backlash gap, link. This
module holds its parameters (:class:`JointDrive`, :func:`default_drives`, the kernels' table
:func:`drive_table`) and the two pieces of it both benches' numba kernels share: the transmission
torque :func:`backlash_cable_torque` and the motor encoder's quantised reading, defined in
:mod:`~trocar.sim.haptic.kernels` beside the kernels that call them (numba's cache), and imported from there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# re-exported: the kernel lives with the kernels that call it

__all__ = ["JOINTS", "JointDrive", "default_drives", "drive_table"]

#: The simulated joints, in the order of the kernels' rows.
JOINTS = ("pitch", "yaw", "insertion")


@dataclass(frozen=True)
class JointDrive:
    """One actuated joint, reflected to the joint side (rad, N*m, kg*m^2; insertion in pinion angle q4).

    Attributes
    ----------
    name : str
    motor_inertia : float
        Rotor inertia times reduction squared, kg*m^2.
    link_inertia : float
        Link-side inertia without the payload, kg*m^2.
    stiffness : float
        Transmission stiffness at the joint, N*m/rad.
    damping : float
        Transmission (cable) damping, N*m*s/rad.
    backlash : float
        Total play at the joint, rad.
    coulomb_motor, coulomb_link : float
        Coulomb friction, N*m, motor and link side.
    viscous_motor, viscous_link : float
        Viscous friction, N*m*s/rad.
    counts_per_rev : float
        Encoder counts per joint revolution (quadrature counts x reduction).
    torque_limit : float
        Peak joint torque the amplifier allows, N*m.
    bandwidth : float
        PID design bandwidth, rad/s (triple closed-loop pole of the rigid model).
    """

    name: str
    motor_inertia: float
    link_inertia: float
    stiffness: float
    damping: float
    backlash: float
    coulomb_motor: float
    coulomb_link: float
    viscous_motor: float
    viscous_link: float
    counts_per_rev: float
    torque_limit: float
    bandwidth: float

    def gains(self, payload_inertia: float = 0.0) -> tuple[float, float, float]:
        """PID gains ``(kp, ki, kd)`` placing a triple pole at ``-bandwidth`` for the rigid
        joint ``(J_m + J_l + J_payload) s^3 + kd s^2 + kp s + ki``."""
        J = self.motor_inertia + self.link_inertia + payload_inertia
        w = self.bandwidth
        return 3.0 * J * w * w, J * w**3, 3.0 * J * w


def default_drives() -> dict[str, JointDrive]:
    """The documented drive parameters (sources in ``docs/haptic.md``, "Tracking simulation").

    - Pitch/yaw: maxon EC 90 flat (rotor 3060 g cm^2) through a 20:1 cable capstan
      (``J_m = 3.06e-4 * 400``); two preloaded 7x19 1.6 mm steel strands (EA ~ 1e5 N each)
      over 0.15 m to a 100 mm drum: ``k = 2 EA / L * R^2 = 1.3e4 N*m/rad``; play 0.1 mm
      of the shaft in the 50 mm-high yoke slot (a clearance fit): ``delta = 2 mrad``;
      encoder 500 CPT x 4 x 20; bandwidth a tenth of the ~500 rad/s transmission resonance.
    - Insertion (pinion angle q4): maxon RE 40 (rotor 134 g cm^2) with a 2:1 cable to the
      pinion; cable over 0.1 m to a 10 mm drum (``k = 200 N*m/rad``); rack backlash 0.1 mm
      at the 6.5 mm pinion (``delta = 15 mrad``); linear bushing + rack friction 1 N;
      encoder 500 CPT x 4 x 2; shaft, handle and carriage 0.5 kg.
    """
    return {
        "pitch": JointDrive(
            "pitch", 3.06e-4 * 400, 0.010, 1.33e4, 2.0, 2e-3, 0.10, 0.05, 0.02, 0.01, 2000 * 20, 26.6, 50.0
        ),
        "yaw": JointDrive(
            "yaw", 3.06e-4 * 400, 0.010, 1.33e4, 2.0, 2e-3, 0.10, 0.05, 0.02, 0.01, 2000 * 20, 26.6, 50.0
        ),
        "insertion": JointDrive(
            "insertion",
            1.34e-5 * 4,
            0.5 * 0.0065**2,
            200.0,
            0.005,
            0.1e-3 / 0.0065,
            0.004,
            1.0 * 0.0065,
            1e-4,
            1e-4,
            2000 * 2,
            1.0,
            50.0,
        ),
    }


def drive_table(drives: dict[str, JointDrive]) -> tuple[np.ndarray, np.ndarray]:
    """The drives as the kernels read them, rows in :data:`JOINTS` order.

    Returns
    -------
    P : (3, 10) ndarray
        Rows of ``[J_m, J_l, k, d, delta, F_m, F_l, b_m, b_l, unused]``.
    counts : (3,) ndarray
        Encoder counts per joint revolution.
    """
    P = np.zeros((3, 10))
    counts = np.zeros(3)
    for j, name in enumerate(JOINTS):
        d: JointDrive = drives[name]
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
    return P, counts
