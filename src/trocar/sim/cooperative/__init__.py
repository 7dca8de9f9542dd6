"""Cooperative (Steady-Hand) robot with vision-based guidance fixtures (Hager et al. V-B), a
:mod:`trocar.system` diagram: :mod:`~trocar.sim.cooperative.bench` wires and runs it, one module per
block (operator, vision, robot, scene, controller)."""

from trocar.sim.cooperative.bench import (
    CooperativeBench,
    CooperativeResult,
    build_cooperative_diagram,
    cooperative_result,
    make_cooperative_bench,
    run_cooperative_task,
)
from trocar.sim.cooperative.controller import ControllerInputs, ControllerOutputs, FixtureController
from trocar.sim.cooperative.operator import HandWrench, OperatorParams, OperatorView, SyntheticOperator
from trocar.sim.cooperative.robot import AdmittanceRobot, HandleSensor, RobotInputs, RobotOutputs, RobotParams
from trocar.sim.cooperative.scene import (
    SURFACES,
    TASKS,
    GoalInputs,
    GoalOutputs,
    TaskGoal,
    TaskScene,
    make_scene,
    make_surface,
)
from trocar.sim.cooperative.vision import VisionInputs, VisionOutputs, VisionParams, VisionSystem

__all__ = [
    "OperatorParams",
    "GoalInputs",
    "GoalOutputs",
    "TaskGoal",
    "VisionParams",
    "RobotParams",
    "OperatorView",
    "HandWrench",
    "SyntheticOperator",
    "HandleSensor",
    "VisionInputs",
    "VisionOutputs",
    "VisionSystem",
    "RobotInputs",
    "RobotOutputs",
    "AdmittanceRobot",
    "ControllerInputs",
    "ControllerOutputs",
    "FixtureController",
    "TaskScene",
    "make_surface",
    "make_scene",
    "CooperativeBench",
    "make_cooperative_bench",
    "build_cooperative_diagram",
    "CooperativeResult",
    "cooperative_result",
    "run_cooperative_task",
    "TASKS",
    "SURFACES",
]
