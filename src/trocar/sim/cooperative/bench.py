"""Cooperative (Steady-Hand) robot simulation with vision-based guidance fixtures.

Models the eye testbed of Hager et al. V-B: a kinematic Cartesian admittance robot at
100 Hz with a 6-DOF force/torque handle, a synthetic operator, and a stereo vision system
delivering the tool pose and the surface at 10-15 Hz with noise and latency (the update-rate
mismatch that makes the steps of Fig. 19). The fixtures are hard (``c_tau = 0``), as in the paper.

The bench is a :mod:`trocar.system` diagram (``docs/architecture.md`` walks through it)::

    goal -> operator -> sensor -> controller -> robot -> (goal, operator, vision, controller, record)
                        vision -> controller

Every block is a :class:`trocar.system.LeafSystem` at the robot rate (100 Hz) with typed,
frozen input and output records; a :class:`trocar.system.Recorder` logs the true pose. Every
random draw comes from the ``numpy.random.Generator`` passed in (one generator shared by the
blocks, drawn in the diagram's order, so a trial's numbers are fixed by its seed).

The blocks live in one module each: :mod:`~trocar.sim.cooperative.operator` (the synthetic
operator), :mod:`~trocar.sim.cooperative.vision`, :mod:`~trocar.sim.cooperative.robot` (robot and
handle sensor), :mod:`~trocar.sim.cooperative.scene` (tasks, phantoms, goal) and
:mod:`~trocar.sim.cooperative.controller`; this module builds and runs the diagram.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from trocar.control.fixtures import FixtureGains
from trocar.errors import ValidationError
from trocar.geometry import matrix_from_rotation_vector
from trocar.sim.cooperative.controller import FixtureController
from trocar.sim.cooperative.loop import SimulatedCooperativePlant, build_cooperative_loop
from trocar.sim.cooperative.operator import OperatorParams, SyntheticOperator
from trocar.sim.cooperative.robot import AdmittanceRobot, HandleSensor, RobotParams
from trocar.sim.cooperative.scene import TaskGoal, TaskScene, make_scene
from trocar.sim.cooperative.vision import VisionParams, VisionSystem
from trocar.system import Diagram, Recorder, SimulatedClock

__all__ = [
    "POSE_SOURCES",
    "CooperativeBench",
    "make_cooperative_bench",
    "build_cooperative_diagram",
    "CooperativeResult",
    "cooperative_result",
    "run_cooperative_task",
]


POSE_SOURCES = ("vision", "vision+kinematics", "kinematics")
"""Where the fixture controller takes the tool pose from: the held vision estimate (the paper's), the estimate
propagated with the robot's motion, or the robot's own kinematics (the live bench: no camera in the loop)."""


@dataclass
class CooperativeResult:
    """Time series of one simulated trial (100 Hz).

    Attributes
    ----------
    t_s : ndarray, shape (N,)
    error : ndarray, shape (N,)
        True task error (m; rad for alignment).
    distance_m : ndarray, shape (N,)
        True signed distance of the tip from the surface.
    switched : ndarray of bool, shape (N,)
        Ticks where the gain switch (force against the error) attenuated the motion.
    p_tip_world : ndarray, shape (N, 3)
    """

    t_s: np.ndarray
    error: np.ndarray
    distance_m: np.ndarray
    switched: np.ndarray
    p_tip_world: np.ndarray


@dataclass
class CooperativeBench:
    """The blocks of one cooperative trial (built by :func:`make_cooperative_bench`)."""

    scene: TaskScene
    goal: TaskGoal
    operator: SyntheticOperator
    sensor: HandleSensor
    vision: VisionSystem | None
    controller: FixtureController
    robot: AdmittanceRobot
    rate_hz: float


def make_cooperative_bench(
    task: str,
    surface_kind: str,
    rng: np.random.Generator,
    *,
    fixture: bool = True,
    gains: FixtureGains | None = None,
    operator: OperatorParams | None = None,
    vision: VisionParams | None = None,
    robot: RobotParams | None = None,
    offset_m: float = 3e-3,
    pose_source: Literal["vision", "vision+kinematics", "kinematics"] = "vision",
) -> CooperativeBench:
    """Draw one trial's scene and build its blocks (all draws from ``rng``, in a fixed order:
    scene, operator, vision biases, calibration error)."""
    gains = gains or FixtureGains()
    op_p = operator or OperatorParams()
    vis_p = vision or VisionParams()
    rob_p = robot or RobotParams()
    if pose_source not in POSE_SOURCES:
        raise ValidationError(f"Expected pose_source in {POSE_SOURCES}, got {pose_source!r}")
    scene = make_scene(task, surface_kind, rng, offset_m)
    rate = rob_p.rate_hz
    op = SyntheticOperator(op_p, rng, 1.0 / rate)
    sensor = HandleSensor(rob_p, rng)
    with_camera = fixture and pose_source != "kinematics"
    cam = VisionSystem(vis_p, rng, scene.p0, scene.R0[:, 2], step_rate_hz=rate) if with_camera else None
    bot = AdmittanceRobot(rob_p, scene.p0, scene.R0)
    R_cal = matrix_from_rotation_vector(rng.normal(0.0, vis_p.calibration_rot_rad, 3))
    ctrl = FixtureController(scene, gains, fixture, R_cal, pose_source, rate_hz=rate)
    return CooperativeBench(scene, TaskGoal(scene, rate), op, sensor, cam, ctrl, bot, rate)


def build_cooperative_diagram(bench: CooperativeBench) -> Diagram:
    """The study's diagram: :func:`~trocar.sim.cooperative.loop.build_cooperative_loop` with the simulated arm,
    operator, sensor and vision (:class:`~trocar.sim.cooperative.loop.SimulatedCooperativePlant`) as its plant side
    (causal order within a tick: record, goal, operator, sensor, vision, controller, robot -- the recorder logs the
    pose the tick starts from)."""
    return build_cooperative_loop(bench.controller, SimulatedCooperativePlant(bench))


def run_cooperative_task(
    task: str,
    surface_kind: str,
    rng: np.random.Generator,
    *,
    fixture: bool = True,
    gains: FixtureGains | None = None,
    operator: OperatorParams | None = None,
    vision: VisionParams | None = None,
    robot: RobotParams | None = None,
    offset_m: float = 3e-3,
    pose_source: Literal["vision", "vision+kinematics", "kinematics"] = "vision",
    duration_s: float | None = None,
) -> CooperativeResult:
    """Simulate one cooperative trial with (``fixture=True``) or without a guidance fixture.

    The diagram of :func:`build_cooperative_diagram` (blocks of :func:`make_cooperative_bench`)
    under a :class:`trocar.system.SimulatedClock` at the robot rate (100 Hz), in causal order each
    tick: recorder (true pose), goal, operator (true pose, perceived goal), handle sensor, vision
    (frames at ``vision.rate_hz``, delivered after ``latency_s``, held in between), fixture
    controller, robot. Without a fixture the controller is free motion, ``v = c f``.

    ``pose_source="vision+kinematics"`` propagates the held vision estimate of the tip with the
    robot's own motion since the frame's capture (an alternative to the paper's plain hold).
    """
    bench = make_cooperative_bench(
        task,
        surface_kind,
        rng,
        fixture=fixture,
        gains=gains,
        operator=operator,
        vision=vision,
        robot=robot,
        offset_m=offset_m,
        pose_source=pose_source,
    )
    diagram = build_cooperative_diagram(bench)
    dt = 1.0 / bench.rate_hz
    T = bench.scene.duration_s if duration_s is None else float(duration_s)
    N = int(round(T / dt)) + 1
    SimulatedClock(diagram, bench.rate_hz).run(N * dt)
    return cooperative_result(bench.scene, diagram.system("record"))


def cooperative_result(scene: TaskScene, record: Recorder) -> CooperativeResult:
    """True task error, distance and gain-switch flags from the bench's recorder."""
    cols = record.columns()
    P = np.array(cols["p_tip_world"])
    Z = cols["z_tool_world"]
    N = len(P)
    err = np.empty(N)
    dist = np.empty(N)
    for i in range(N):
        err[i], dist[i] = scene.error(P[i], Z[i])
    sw = np.array(cols["switched"][1:] + [False], dtype=bool)  # the controller's flag of the tick it was computed
    return CooperativeResult(np.array(cols["t_s"]), err, dist, sw, P)
