"""The 5-DOF gimbal haptic interface of the haptic interface paper (pure maths).

Kinematics (eqs. (1)-(16)), isotropy maps (eq. (17), Fig. 7), link-length synthesis
(eq. (18)), actuator torque sizing (eqs. (19)-(20), Fig. 8) and force rendering through
``J^T``. See ``docs/haptic.md`` for the conventions and the errata.
"""

from trocar.devices.haptic._kinematics import (
    DEFAULT_TRANSMISSION_RATIO,
    PAPER_LINK_LENGTHS,
    HapticInterface,
    JointLimits,
    LinkLengths,
    rotation_condition_number,
    rotation_jacobian,
    rotation_jacobian_det,
    rotation_singular_values,
    tool_axis,
)
from trocar.devices.haptic._rendering import RenderedWrench, joint_torques_from_wrench, render_wrench
from trocar.devices.haptic._synthesis import (
    INITIAL_LINK_LENGTHS,
    CollisionModel,
    SynthesisResult,
    binding_constraint,
    design_margins,
    sampled_design_margins,
    synthesis_cost,
    synthesize,
)
from trocar.devices.haptic._torque import (
    DEFAULT_ACTUATORS,
    DEFAULT_ROLL_ANGLES_DEG,
    GRAVITY_ALLOWANCE,
    Actuator,
    HandleGeometry,
    PayloadLoadCase,
    TorqueScan,
    actuator_margins,
    payload_load_case,
    required_torques,
    torque_scan,
    torque_scan_loop,
)
from trocar.devices.haptic._workspace import (
    TABLE1_WORKSPACE,
    ConditionMap,
    DesiredWorkspace,
    condition_number_map,
    max_condition_by_shape,
    singular_points_inside,
)

__all__ = [
    "DEFAULT_TRANSMISSION_RATIO",
    "PAPER_LINK_LENGTHS",
    "HapticInterface",
    "JointLimits",
    "LinkLengths",
    "rotation_condition_number",
    "rotation_jacobian",
    "rotation_jacobian_det",
    "rotation_singular_values",
    "tool_axis",
    "RenderedWrench",
    "joint_torques_from_wrench",
    "render_wrench",
    "INITIAL_LINK_LENGTHS",
    "CollisionModel",
    "SynthesisResult",
    "binding_constraint",
    "design_margins",
    "sampled_design_margins",
    "synthesis_cost",
    "synthesize",
    "DEFAULT_ACTUATORS",
    "DEFAULT_ROLL_ANGLES_DEG",
    "GRAVITY_ALLOWANCE",
    "Actuator",
    "HandleGeometry",
    "PayloadLoadCase",
    "TorqueScan",
    "actuator_margins",
    "payload_load_case",
    "required_torques",
    "torque_scan",
    "torque_scan_loop",
    "TABLE1_WORKSPACE",
    "ConditionMap",
    "DesiredWorkspace",
    "condition_number_map",
    "max_condition_by_shape",
    "singular_points_inside",
]
