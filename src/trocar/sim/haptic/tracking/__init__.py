"""Offset-circle tracking of the haptic interface under a 1 kg payload (Sec. 2.4, Figs. 10-11).

The experiment: a desired offset circle for the tool tip, joint trajectories from inverse
kinematics (eq. (9)), an independent-joint PID per actuator on its encoder, a 1 kg weight
hanging at the tip, the joints measured by the encoders ("control trajectory" = forward
kinematics of the encoder readings) and the tip measured by an optical tracker ("actual
trajectory").

Plant (per joint, pitch q1, yaw q2, insertion q4; roll held at 0 and not simulated): a two-mass
model reflected to the joint side,

    J_m  x_m'' = tau_u - tau_t - b_m x_m' - F_m tanh(x_m' / v_eps)
    J_l  x_l'' = tau_t + Q_g(x_l) - b_l x_l' - F_l tanh(x_l' / v_eps)
    tau_t = k dz(x_m - x_l, delta/2) + d (x_m' - x_l') [engaged]

with ``dz`` the backlash dead zone (total play ``delta``), the cable stiffness ``k`` and the
payload's generalised gravity force ``Q_g = m g dz_p/dq`` (gravity along base +z, the home
tool direction). The encoder sits on the motor (``x_m``, quantised); the true tip follows the
link side ``x_l`` plus the shaft's bending under the payload's lateral weight component, and
the tracker sees it through a registration error and its noise. Couplings between joints
other than gravity, and inertial coupling, are neglected (slow motion, Sec. 2.3).

Every parameter's source is listed in :class:`TrackingConfig` and ``docs/haptic.md``; none is
fitted to the paper's numbers. Randomness (tracker noise, registration, homing offsets) comes
only from the ``numpy.random.Generator`` passed to :func:`simulate_tracking`.

This package is the tracking test's one import path (one concept); each name is defined in one private module:
the set-up (``_setup``: :class:`TrackingConfig`, :func:`offset_circle`, :func:`true_tip_world`), the blocks and
their diagram (``_blocks``: the records, :class:`JointTrajectorySource`, :class:`JointPIDController`,
:class:`JointDrivePlant`, :class:`OpticalTracker`, :func:`make_tracking_bench`, :func:`build_tracking_diagram`)
and the trial (``_trial``: :class:`TrackingResult`, its metrics, :func:`simulate_tracking` and the single kernel
it is checked against, :func:`simulate_tracking_kernel`). The drives' parameters are in
:mod:`trocar.sim.haptic.drives` (shared with the wall), the numba kernels in :mod:`trocar.sim.haptic.kernels`.
"""

from trocar.sim.haptic.tracking._blocks import (
    DriveState,
    JointDrivePlant,
    JointPIDController,
    JointSetpoint,
    JointTorques,
    JointTrajectorySource,
    OpticalTipSample,
    OpticalTracker,
    PIDInputs,
    TipTrackerInputs,
    TrackingBench,
    build_tracking_diagram,
    make_tracking_bench,
)
from trocar.sim.haptic.tracking._setup import TrackingConfig, offset_circle, true_tip_world
from trocar.sim.haptic.tracking._trial import (
    PAPER_TRACKING,
    TrackingResult,
    simulate_tracking,
    simulate_tracking_kernel,
)

__all__ = [
    "TrackingConfig",
    "TrackingResult",
    "offset_circle",
    "simulate_tracking",
    "simulate_tracking_kernel",
    "true_tip_world",
    "PAPER_TRACKING",
    "JointSetpoint",
    "DriveState",
    "JointTorques",
    "PIDInputs",
    "TipTrackerInputs",
    "OpticalTipSample",
    "JointTrajectorySource",
    "JointPIDController",
    "JointDrivePlant",
    "OpticalTracker",
    "TrackingBench",
    "make_tracking_bench",
    "build_tracking_diagram",
]
