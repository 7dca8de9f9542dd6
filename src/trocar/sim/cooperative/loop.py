"""Hager et al.'s cooperative loop built once, its plant side a parameter (Drake's simulator/hardware swap)::

    plant side: sensing (wrench, pose, deadman) -> fixture controller -> [deadman gate] -> plant side: actuation

- the study (:class:`SimulatedCooperativePlant`, :func:`~trocar.sim.cooperative.bench.build_cooperative_diagram`):
  the simulated operator, handle sensor, stereo vision and admittance arm, all at 100 Hz in simulated time; no
  deadman;
- the bench in process (:class:`SimulatedArmPlant`, the live run's twin): the same arm and operator as bench-sim
  serves (:func:`make_cooperative_arm`), the handle sensor with its bias and the handle's weight, tared and
  gravity-compensated (:class:`~trocar.sim.cooperative.handle.HandleCompensation`), the operator gripping (the
  deadman held) after ``grip_s``, the fixture on the arm's kinematics;
- on the wall clock (:class:`RobotArmPlant`): boundary blocks over a :class:`trocar.system.Robot` with
  ``measured_cp``, ``measured_cf`` and ``servo_cv`` (``trocar live --scenario cooperative``), the same
  compensation, controller and gate.

:func:`task_measure` is the study's task measure (``docs/fixtures.md``, "Study") of a recorded run.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple, Protocol

import numpy as np

from trocar._validation import check_positive
from trocar.errors import ValidationError
from trocar.sim.cooperative.controller import FixtureController
from trocar.sim.cooperative.handle import BiasedHandleSensor, HandleCompensation, HandleModel, tare_bias
from trocar.sim.cooperative.operator import OperatorParams, SyntheticOperator
from trocar.sim.cooperative.robot import AdmittanceRobot, RobotParams
from trocar.sim.cooperative.scene import TaskGoal, TaskScene, make_scene
from trocar.system import (
    Diagram,
    DiagramBuilder,
    LeafSystem,
    Record,
    Recorder,
    SimulatedClock,
    all_finite,
    check_finite,
)

if TYPE_CHECKING:
    from trocar.sim.cooperative.bench import CooperativeBench
    from trocar.system import Robot

__all__ = [
    "FIXTURES",
    "CooperativeSources",
    "CooperativePlantSide",
    "build_cooperative_loop",
    "DeadmanInputs",
    "DeadmanGate",
    "SimulatedCooperativePlant",
    "CooperativeArm",
    "make_cooperative_arm",
    "GripInputs",
    "GripOutputs",
    "GrippingOperator",
    "SimulatedArmPlant",
    "ArmSample",
    "ArmSensing",
    "ArmServoCv",
    "RobotArmPlant",
    "controller_for_fixture",
    "task_measure",
    "run_cooperative_twin",
]

FIXTURES = ("free", "surface_following", "alignment", "targeting")
"""The live loop's fixtures: free motion (``v = c f``) or one of the study's task fixtures."""

SETTLE_TOL = {"surface_following": 1.0, "alignment": 2.0, "targeting": 1.0}  # mm, deg, mm (the study's)


class CooperativeSources(NamedTuple):
    """Where the controller's inputs come from (``"system"`` or ``"system.port"``)."""

    wrench: str  # the operator's wrench as the controller takes it (HandWrench)
    vision: str | None  # the vision estimate (None: no camera; fixed at None)
    p_robot: str  # the robot's tip, m, world
    z_robot: str  # the robot's tool axis, world
    deadman: str | None  # the enable (bool; None: no deadman, the study)


class CooperativePlantSide(Protocol):
    """What closes the cooperative loop around the fixture controller: simulated blocks or boundary blocks."""

    def add_sensing(self, b: DiagramBuilder) -> CooperativeSources:
        """Add the blocks the controller reads (and sinks that step first); return where its inputs come from."""

    def add_actuation(self, b: DiagramBuilder, twist: str) -> None:
        """Add what follows the twist command ``twist`` (a system with ``v_world``, ``omega_world``) and the
        sinks that read the controller."""


@dataclass(frozen=True)
class DeadmanInputs(Record):
    """The commanded twist (m/s, rad/s, world) and the operator's enable."""

    v_world: np.ndarray
    omega_world: np.ndarray
    deadman: bool


@dataclass(frozen=True)
class _Twist(Record):
    v_world: np.ndarray
    omega_world: np.ndarray


class DeadmanGate(LeafSystem):
    """No motion without the enable: the twist passes while ``deadman`` is held, else zero."""

    Inputs = DeadmanInputs
    Outputs = _Twist

    def __init__(self, rate_hz: float = 100.0):
        self.rate_hz = check_positive(rate_hz, "rate_hz")

    def reset(self) -> None:
        pass

    def initial_output(self) -> _Twist:
        return _Twist(np.zeros(3), np.zeros(3))

    def step(self, t: float, inputs: DeadmanInputs) -> _Twist:
        if inputs.deadman:
            return _Twist(inputs.v_world, inputs.omega_world)
        return _Twist(np.zeros(3), np.zeros(3))


def build_cooperative_loop(controller: FixtureController, plant: CooperativePlantSide) -> Diagram:
    """The cooperative loop: ``plant``'s sensing, ``controller`` (the fixture law), the deadman gate when the plant
    has a deadman, ``plant``'s actuation.

    Returns
    -------
    Diagram
        Blocks in stepping order: the sensing (and its sinks), ``controller``, ``deadman`` (if any), the actuation.
    """
    b = DiagramBuilder()
    src = plant.add_sensing(b)
    b.add("controller", controller)
    b.connect(src.wrench, "controller.wrench")
    if src.vision is None:
        b.fix_input("controller.vision", None)
    else:
        b.connect(src.vision, "controller.vision")
    b.connect(src.p_robot, "controller.p_robot_world")
    b.connect(src.z_robot, "controller.z_robot_world")
    twist = "controller"
    if src.deadman is not None:
        b.add("deadman", DeadmanGate(controller.rate_hz))
        b.connect("controller.v_world", "deadman.v_world")
        b.connect("controller.omega_world", "deadman.omega_world")
        b.connect(src.deadman, "deadman.deadman")
        twist = "deadman"
    plant.add_actuation(b, twist)
    return b.build()


def _pose_recorder(rate_hz: float, extra: dict | None = None) -> Recorder:
    return Recorder(
        {"p_tip_world": np.ndarray, "z_tool_world": np.ndarray, "switched": bool, **(extra or {})}, rate_hz=rate_hz
    )


class SimulatedCooperativePlant:
    """The study's plant side: the recorder (true pose), goal, operator, handle sensor, vision (blocks of
    ``bench``, :func:`~trocar.sim.cooperative.bench.make_cooperative_bench`) and the admittance robot."""

    def __init__(self, bench: CooperativeBench):
        self.bench = bench

    def add_sensing(self, b: DiagramBuilder) -> CooperativeSources:
        bench = self.bench
        b.add("record", _pose_recorder(bench.rate_hz))
        b.add("goal", bench.goal)
        b.add("operator", bench.operator)
        b.add("sensor", bench.sensor)
        b.connect("robot.p_tip_world", "goal.p_tip_world")
        b.connect("robot", "operator")  # p_tip_world, z_tool_world
        b.connect("goal", "operator")  # p_goal_world, a_goal_world
        b.connect("operator", "sensor")  # force_world, torque_world
        vision = None
        if bench.vision is not None:
            b.add("vision", bench.vision)
            b.connect("robot", "vision")  # the true pose the camera sees
            vision = "vision"
        return CooperativeSources("sensor", vision, "robot.p_tip_world", "robot.z_tool_world", None)

    def add_actuation(self, b: DiagramBuilder, twist: str) -> None:
        b.add("robot", self.bench.robot)
        b.connect(twist, "robot")  # v_world, omega_world
        b.connect("robot.p_tip_world", "record.p_tip_world")
        b.connect("robot.z_tool_world", "record.z_tool_world")
        b.connect("controller.switched", "record.switched")


# ----------------------------------------------------------------------------------------------- the bench's arm


@dataclass
class CooperativeArm:
    """What bench-sim's cooperative arm is made of (and its in-process twin): the task's scene, the operator and
    its goal, the admittance arm, the biased handle sensor (built by :func:`make_cooperative_arm`)."""

    scene: TaskScene
    operator: GrippingOperator
    robot: AdmittanceRobot
    sensor: BiasedHandleSensor
    handle: HandleModel
    rate_hz: float


def make_cooperative_arm(
    task: str,
    phantom: str,
    seed: int,
    *,
    grip_s: float = 0.0,
    handle: HandleModel | None = None,
    operator: OperatorParams | None = None,
    robot: RobotParams | None = None,
    offset_m: float = 3e-3,
) -> CooperativeArm:
    """One trial's arm and operator from ``seed``: the scene and the operator from one stream, the sensor's noise
    from another (``numpy.random.SeedSequence(seed).spawn(2)``), so the operator's draws do not depend on how many
    ticks the arm ran before the grip."""
    ss_scene, ss_sensor = np.random.SeedSequence(int(seed)).spawn(2)
    rng = np.random.default_rng(ss_scene)
    scene = make_scene(task, phantom, rng, offset_m)
    rob_p = robot or RobotParams()
    op = SyntheticOperator(operator or OperatorParams(), rng, 1.0 / rob_p.rate_hz)
    hold = GrippingOperator(TaskGoal(scene, rob_p.rate_hz), op, grip_s)
    handle = handle or HandleModel()
    sensor = BiasedHandleSensor(rob_p, handle, np.random.default_rng(ss_sensor), scene.R0)
    return CooperativeArm(scene, hold, AdmittanceRobot(rob_p, scene.p0, scene.R0), sensor, handle, rob_p.rate_hz)


@dataclass(frozen=True)
class GripInputs(Record):
    """The true tool pose (what the operator sees)."""

    p_tip_world: np.ndarray
    z_tool_world: np.ndarray


@dataclass(frozen=True)
class GripOutputs(Record):
    """The operator's wrench on the handle (N, N*m, world) and whether the enable is held."""

    force_world: np.ndarray
    torque_world: np.ndarray
    deadman: bool


class GrippingOperator(LeafSystem):
    """The synthetic operator with a deadman: hands off (zero wrench, enable released) until ``grip_s``, then the
    task's goal and the operator (:class:`~trocar.sim.cooperative.operator.SyntheticOperator`) on the task's clock
    ``t - grip_s``, the enable held. ``grip_s`` may be set later (:meth:`grip`), e.g. when the robot is enabled."""

    Inputs = GripInputs
    Outputs = GripOutputs
    on_nan = "raise"

    def __init__(self, goal: TaskGoal, operator: SyntheticOperator, grip_s: float | None = 0.0):
        self.goal, self.operator = goal, operator
        self.rate_hz = operator.rate_hz
        self._grip0 = grip_s
        self.reset()

    def reset(self) -> None:
        self.goal.reset()
        self.operator.reset()
        self.grip_s = self._grip0

    def grip(self, t_s: float) -> None:
        """The operator takes the handle (and holds the enable) from ``t_s`` on."""
        self.grip_s = float(t_s)

    def initial_output(self) -> GripOutputs:
        return GripOutputs(np.zeros(3), np.zeros(3), False)

    def step(self, t: float, inputs: GripInputs) -> GripOutputs:
        check_finite(inputs, "p_tip_world", "z_tool_world")
        if self.grip_s is None or t + 1e-9 < self.grip_s:
            return GripOutputs(np.zeros(3), np.zeros(3), False)
        tt = max(t - self.grip_s, 0.0)
        g = self.goal.step(tt, self.goal.Inputs(inputs.p_tip_world))
        w = self.operator.step(
            tt, self.operator.Inputs(inputs.p_tip_world, inputs.z_tool_world, g.p_goal_world, g.a_goal_world)
        )
        return GripOutputs(w.force_world, w.torque_world, True)


class SimulatedArmPlant:
    """The live run's twin in process: :class:`CooperativeArm`'s operator, biased sensor and arm, the sensor tared
    (``bias_sensor``) and gravity-compensated, the deadman the operator's."""

    def __init__(self, arm: CooperativeArm, bias_sensor):
        self.arm, self.bias_sensor = arm, bias_sensor

    def add_sensing(self, b: DiagramBuilder) -> CooperativeSources:
        arm = self.arm
        b.add("record", _pose_recorder(arm.rate_hz, {"deadman": bool}))
        b.add("hand", arm.operator)
        b.add("sensor", arm.sensor)
        b.add("compensation", HandleCompensation(arm.handle, self.bias_sensor, rate_hz=arm.rate_hz))
        b.connect("robot", "hand")  # p_tip_world, z_tool_world
        b.connect("hand.force_world", "sensor.force_world")
        b.connect("hand.torque_world", "sensor.torque_world")
        b.connect("robot.R_world_tool", "sensor.R_world_tool")
        b.connect("sensor", "compensation")  # force_world, torque_world
        b.connect("robot.R_world_tool", "compensation.R_world_tool")
        return CooperativeSources("compensation", None, "robot.p_tip_world", "robot.z_tool_world", "hand.deadman")

    def add_actuation(self, b: DiagramBuilder, twist: str) -> None:
        b.add("robot", self.arm.robot)
        b.connect(twist, "robot")
        b.connect("robot.p_tip_world", "record.p_tip_world")
        b.connect("robot.z_tool_world", "record.z_tool_world")
        b.connect("controller.switched", "record.switched")
        b.connect("hand.deadman", "record.deadman")


# ----------------------------------------------------------------------------------------------- the wall clock


@dataclass(frozen=True)
class ArmSample(Record):
    """One read of the arm: the measured tool pose (m, world), the handle sensor's wrench as reported (bias and
    weight included; N, N*m, world), the enable, and the samples' times (robot clock, s; 0: invalid)."""

    p_tip_world: np.ndarray
    R_world_tool: np.ndarray
    z_tool_world: np.ndarray
    force_world: np.ndarray
    torque_world: np.ndarray
    deadman: bool
    t_pose_s: float
    t_wrench_s: float


class ArmSensing(LeafSystem):
    """Boundary block: each tick, the robot's ``measured_cp`` and ``measured_cf`` and the enable (``deadman()``).

    A robot error (a lost peer, a silent device) propagates out of the executor (the caller disables the robot).
    An invalid sample is NaN (the compensation and the controller then give a zero twist).
    """

    Inputs = None  # a periodic source: what it reads comes from the robot
    Outputs = ArmSample
    on_nan = "none"

    def __init__(self, robot: Robot, deadman: Callable[[], bool], *, rate_hz: float = 100.0):
        self.robot, self.deadman = robot, deadman
        self.rate_hz = check_positive(rate_hz, "rate_hz")

    def reset(self) -> None:
        pass

    def initial_output(self) -> ArmSample:
        nan = np.full(3, np.nan)
        return ArmSample(nan, np.full((3, 3), np.nan), nan, nan, nan, False, 0.0, 0.0)

    def step(self, t: float, inputs=None) -> ArmSample:
        cp = self.robot.measured_cp()
        cf = self.robot.measured_cf()
        T = cp.T_world_tool
        return ArmSample(
            T[:3, 3].copy(),
            T[:3, :3].copy(),
            T[:3, 2].copy(),
            np.array(cf.force_world_n, dtype=float),
            np.array(cf.torque_world_nm, dtype=float),
            bool(self.deadman()),
            float(cp.t_s),
            float(cf.t_s),
        )


class ArmServoCv(LeafSystem):
    """Boundary block: the gated twist to the robot's ``servo_cv`` each tick (a non-finite one as zero)."""

    Inputs = _Twist
    Outputs = _Twist
    on_nan = "fallback"

    def __init__(self, robot: Robot, *, rate_hz: float = 100.0):
        self.robot = robot
        self.rate_hz = check_positive(rate_hz, "rate_hz")

    def reset(self) -> None:
        pass

    def initial_output(self) -> _Twist:
        return _Twist(np.zeros(3), np.zeros(3))

    def step(self, t: float, inputs: _Twist) -> _Twist:
        v, w = inputs.v_world, inputs.omega_world
        if not (all_finite(v) and all_finite(w)):
            v, w = np.zeros(3), np.zeros(3)
        self.robot.servo_cv(v, w)
        return _Twist(v, w)


class RobotArmPlant:
    """The wall clock's plant side: :class:`ArmSensing` and :class:`ArmServoCv` over ``robot``, the tared and
    gravity-compensated wrench, a recorder of the measured pose (the task measure) and of the command."""

    def __init__(self, robot: Robot, deadman: Callable[[], bool], handle: HandleModel, bias_sensor, rate_hz=100.0):
        self.robot, self.deadman, self.handle, self.bias_sensor = robot, deadman, handle, bias_sensor
        self.rate_hz = check_positive(rate_hz, "rate_hz")

    def add_sensing(self, b: DiagramBuilder) -> CooperativeSources:
        b.add("arm", ArmSensing(self.robot, self.deadman, rate_hz=self.rate_hz))
        b.add("compensation", HandleCompensation(self.handle, self.bias_sensor, rate_hz=self.rate_hz))
        b.connect("arm.force_world", "compensation.force_world")
        b.connect("arm.torque_world", "compensation.torque_world")
        b.connect("arm.R_world_tool", "compensation.R_world_tool")
        return CooperativeSources("compensation", None, "arm.p_tip_world", "arm.z_tool_world", "arm.deadman")

    def add_actuation(self, b: DiagramBuilder, twist: str) -> None:
        b.add("servo", ArmServoCv(self.robot, rate_hz=self.rate_hz))
        b.connect(twist, "servo")
        fields = {"deadman": bool, "v_world": np.ndarray, "force_world": np.ndarray, "t_pose_s": float}
        b.add("record", _pose_recorder(self.rate_hz, fields))
        b.connect("arm.p_tip_world", "record.p_tip_world")
        b.connect("arm.z_tool_world", "record.z_tool_world")
        b.connect("controller.switched", "record.switched")
        b.connect("arm.deadman", "record.deadman")
        b.connect("servo.v_world", "record.v_world")
        b.connect("compensation.force_world", "record.force_world")
        b.connect("arm.t_pose_s", "record.t_pose_s")


# ----------------------------------------------------------------------------------------------- measure and twin


def task_measure(scene: TaskScene, t_s, p_tip_world, z_tool_world) -> dict:
    """The study's task measure of a run (``docs/fixtures.md``, "Study"; errors mm, alignment deg).

    ``mean_error``: surface following after the tool first comes within 1 mm of the offset surface, otherwise over
    the whole run; ``final_error``: the last second; ``settling_time_s``: the first time after which the error
    stays within 1 mm (2 deg), None if it never does. Times are from the first sample given (the grip).
    """
    t = np.asarray(t_s, dtype=float)
    P = np.asarray(p_tip_world, dtype=float).reshape(-1, 3)
    Z = np.asarray(z_tool_world, dtype=float).reshape(-1, 3)
    if len(t) < 2 or len(P) != len(t) or len(Z) != len(t):
        raise ValidationError(f"Expected at least 2 samples of t_s, p_tip_world, z_tool_world, got {len(t)}")
    ok = np.all(np.isfinite(P), axis=1) & np.all(np.isfinite(Z), axis=1)
    t, P, Z = t[ok] - t[ok][0], P[ok], Z[ok]
    scale = np.degrees(1.0) if scene.task == "alignment" else 1e3
    e = np.array([scene.error(p, z)[0] for p, z in zip(P, Z)]) * scale
    tol = SETTLE_TOL[scene.task]
    i0 = 0
    if scene.task == "surface_following":
        near = np.nonzero(e <= tol)[0]
        i0 = int(near[0]) if near.size else e.size // 2
    above = np.nonzero(e > tol)[0]
    settling = 0.0 if above.size == 0 else (None if above[-1] == e.size - 1 else float(t[above[-1] + 1]))
    return {
        "task": scene.task,
        "unit": "deg" if scene.task == "alignment" else "mm",
        "mean_error": float(e[i0:].mean()),
        "final_error": float(e[t >= t[-1] - 1.0].mean()),
        "max_error": float(e.max()),
        "settling_time_s": settling,
        "samples": int(e.size),
        "duration_s": float(t[-1]),
    }


def run_cooperative_twin(
    task: str,
    fixture: str,
    *,
    phantom: str = "plane",
    seed: int = 0,
    duration_s: float | None = None,
    tare_samples: int = 50,
    gains=None,
) -> dict:
    """The live run's in-process twin: bench-sim's arm and operator (:func:`make_cooperative_arm`, same ``seed``),
    the sensor tared on ``tare_samples`` hands-off readings at the start pose, the loop of
    :func:`build_cooperative_loop` with ``fixture`` on the arm's kinematics, the operator gripping at t = 0, for
    the task's duration; returns :func:`task_measure` and the tare."""
    from trocar.control.fixtures import FixtureGains

    if fixture not in FIXTURES:
        raise ValidationError(f"Expected fixture in {FIXTURES}, got {fixture!r}")
    arm = make_cooperative_arm(task, phantom, seed, grip_s=0.0)
    readings = [arm.sensor.reading(np.zeros(3), np.zeros(3), arm.scene.R0) for _ in range(int(tare_samples))]
    bias = tare_bias([r.force_world for r in readings], [r.torque_world for r in readings], arm.scene.R0, arm.handle)
    ctrl = controller_for_fixture(arm.scene, fixture, gains or FixtureGains(), rate_hz=arm.rate_hz)
    diagram = build_cooperative_loop(ctrl, SimulatedArmPlant(arm, bias))
    T = arm.scene.duration_s if duration_s is None else float(duration_s)
    SimulatedClock(diagram, arm.rate_hz).run(T)
    cols = diagram.system("record").columns()
    return {
        "measure": task_measure(arm.scene, cols["t_s"], cols["p_tip_world"], cols["z_tool_world"]),
        "bias_sensor": bias.tolist(),
    }


def controller_for_fixture(scene: TaskScene, fixture: str, gains, *, rate_hz: float = 100.0) -> FixtureController:
    """The live loop's controller: ``fixture`` (:data:`FIXTURES`) on the robot's kinematics against ``scene``'s
    known surface or target (the fixture must be free motion or the scene's task)."""
    if fixture not in FIXTURES:
        raise ValidationError(f"Expected fixture in {FIXTURES}, got {fixture!r}")
    if fixture != "free" and fixture != scene.task:
        raise ValidationError(
            f"Expected fixture 'free' or the bench's task {scene.task!r}, got {fixture!r} "
            f"(start the bench with task {fixture!r} for this fixture)"
        )
    return FixtureController(scene, gains, fixture != "free", np.eye(3), "kinematics", rate_hz=rate_hz)
