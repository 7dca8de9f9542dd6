"""The component contract and the diagrams that wire components (Drake-style block diagrams).

- Records: :class:`Record` -- frozen port records with read-only arrays.
- Systems: :class:`LeafSystem` -- typed ``Inputs``/``Outputs``, ``rate_hz`` (or event-driven,
  :data:`EVENT`), ``initial_output()``, ``reset()``, ``step(t, inputs) -> outputs``, and the
  declarations ``on_nan`` (:data:`ON_NAN`) and ``on_stale`` (:data:`ON_STALE`).
- Checks: :mod:`trocar.system.testing` -- ``check_leaf_system(system, inputs)``, the contract's
  conformance checks, with ``parametrize_with_checks`` and ``discover_leaf_systems`` for test suites.
- Wiring: :class:`DiagramBuilder` (``connect("a.x", "b.y")``, checked by ``build()``),
  :class:`Diagram`, :class:`WiringError`.
- Executors: :class:`SimulatedClock` and :class:`RealTimeExecutor` (the wall clock), both
  :class:`Executor`.
- Robots: :class:`Robot`, the CRTK-named robot interface (``measured_cp``, ``servo_cp``, ``move_cp``,
  ``measured_js``, ``servo_jp``, ``servo_jf``, ``measured_cf``, ``servo_cf``, ``servo_cv``, ``operating_state``,
  ...; ``Robot.capabilities`` says which a backend offers), its stamped values (:class:`StampedPose`,
  :class:`JointState`, :class:`StampedWrench`, :class:`StampedTwist`) and states; the robot as blocks of a diagram
  on the wall clock, :class:`RobotStateSource` and :class:`RobotCommandSink`; the backends live with their I/O
  (:class:`trocar.sim.robot.SimulatedWristRobot`, :class:`trocar.io.igtl.IgtlRobot`,
  :class:`trocar.hardware.dxl_robot.DynamixelRobot`), :func:`trocar.bench.open_robot` picks one.
- Sinks and sources: :class:`Recorder`, :class:`ConstantSource`, :class:`FunctionSource`,
  :class:`ExternalSource` (samples injected by an executor: the wall clock's boundary inputs).

See ``docs/architecture.md`` for the contract in full and a diagram walked through.
"""

from trocar._contract import (
    EVENT,
    ON_NAN,
    ON_STALE,
    GeneratorSnapshot,
    LeafSystem,
    Record,
    all_finite,
    check_finite,
    check_rate,
    freeze_array,
    is_contract_record,
    is_record_type,
    record_fields,
    records_equal,
    type_fits,
)
from trocar.system._diagram import FRAME_AND_UNIT_TOKENS, Diagram, DiagramBuilder, WiringError
from trocar.system._executor import Executor, PeriodicSchedule, SimulatedClock
from trocar.system._realtime import TIMING_KEYS, RealTimeExecutor, read_steal_ticks
from trocar.system._recorder import ConstantSource, ExternalSource, FunctionSource, NoOutputs, Recorder
from trocar.system._robot import MoveHandle, Robot, check_pose
from trocar.system._robot_values import (
    JointState,
    OperatingState,
    RobotCapabilityError,
    RobotError,
    RobotStateError,
    StampedPose,
    StampedTwist,
    StampedWrench,
)

#: The robot's boundary blocks, imported when first asked for: they read the safety monitor's state
#: (``trocar.control``), which ``import trocar.system`` alone need not load (0.25 s against 0.8 s).
_ROBOT_BLOCKS = (
    "RobotStateSource",
    "RobotReadRequest",
    "RobotStateOutputs",
    "RobotCommandSink",
    "RobotCommandInputs",
    "ServoReport",
    "RobotJointCommandSink",
    "JointCommandInputs",
)


__all__ = [
    "Robot",
    "MoveHandle",
    "check_pose",
    "JointState",
    "OperatingState",
    "RobotCapabilityError",
    "RobotError",
    "RobotStateError",
    "StampedPose",
    "StampedTwist",
    "StampedWrench",
    *_ROBOT_BLOCKS,
    "Record",
    "all_finite",
    "check_finite",
    "freeze_array",
    "is_contract_record",
    "is_record_type",
    "record_fields",
    "records_equal",
    "type_fits",
    "LeafSystem",
    "EVENT",
    "ON_NAN",
    "ON_STALE",
    "GeneratorSnapshot",
    "check_rate",
    "DiagramBuilder",
    "Diagram",
    "WiringError",
    "FRAME_AND_UNIT_TOKENS",
    "Executor",
    "PeriodicSchedule",
    "SimulatedClock",
    "RealTimeExecutor",
    "TIMING_KEYS",
    "read_steal_ticks",
    "Recorder",
    "NoOutputs",
    "ConstantSource",
    "FunctionSource",
    "ExternalSource",
]


def __getattr__(name: str):
    if name in _ROBOT_BLOCKS:
        from trocar.system import _robot_blocks

        return getattr(_robot_blocks, name)
    raise AttributeError(f"module 'trocar.system' has no attribute {name!r}")
