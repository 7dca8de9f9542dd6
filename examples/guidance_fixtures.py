"""Guidance virtual fixtures of Hager et al. (IJRR 2008, sections IV-A and V-B) as block diagrams.

Part 1 -- the fixture alone: a hard surface-following fixture (eq. (11)-(13), c_tau = 0) between
a constant hand force and a kinematic admittance robot. The hand pushes down into the surface
and sideways; the fixture lets the tool slide along the surface and pulls it onto the plane
3 mm above it (the paper's offset), so the tool ends 3 mm from the surface whatever the push.

Part 2 -- the eye testbed (V-B): operator, handle sensor, 12 Hz stereo vision with 80 ms latency,
the 100 Hz fixture controller and the robot, wired by port name, for the three tasks with and
without the fixture. One seeded trial each (the study `trocar reproduce fixtures` runs the grid).

Run: python examples/guidance_fixtures.py
"""

from dataclasses import dataclass

import numpy as np

from trocar.control.fixtures import FixtureGains, GuidanceFixtureSystem, PlaneSurface, SurfaceFollowing
from trocar.geometry import Plane
from trocar.sim import cooperative as coop
from trocar.system import ConstantSource, DiagramBuilder, Record, Recorder, SimulatedClock

# ----------------------------------------------------------------------------- part 1

surface = PlaneSurface(Plane(np.array([0.0, 0.0, 1.0]), 0.0))  # the plane z = 0, normal up
OFFSET_M = 3e-3


@dataclass(frozen=True)
class Hand(Record):
    force_world: np.ndarray  # N
    torque_world: np.ndarray  # N m


robot = coop.AdmittanceRobot(coop.RobotParams(), p0=np.array([0.0, 0.0, 0.012]), R0=np.diag([1.0, -1.0, -1.0]))  # tool axis down
b = DiagramBuilder()
b.add("hand", ConstantSource(Hand(np.array([0.5, 0.0, -1.0]), np.zeros(3)), rate_hz=100.0))
b.add("fixture", GuidanceFixtureSystem(SurfaceFollowing(surface, offset_m=OFFSET_M), rate_hz=100.0))
b.add("robot", robot)
b.add("log", Recorder({"p_tip_world": np.ndarray, "switched": bool}, rate_hz=100.0))
b.connect("robot", "fixture")  # p_tip_world, z_tool_world
b.connect("hand", "fixture")  # force_world, torque_world
b.connect("fixture", "robot")  # v_world, omega_world
b.connect("robot.p_tip_world", "log.p_tip_world")
b.connect("fixture.switched", "log.switched")
diagram = b.build()
SimulatedClock(diagram).run(3.0)

log = diagram.system("log").arrays()
height_mm = log["p_tip_world"][:, 2] * 1e3
print("Part 1: hard surface-following fixture, constant push (0.5, 0, -1) N")
print(f"  height above the surface: start {height_mm[0]:.2f} mm, after 1 s {height_mm[100]:.3f} mm, end {height_mm[-1]:.3f} mm (offset {OFFSET_M * 1e3:.0f} mm)")
c = FixtureGains().c  # admittance gain, m / (N s)
print(f"  slid along x: {log['p_tip_world'][-1, 0] * 1e3:.1f} mm (free sliding would give c F_x T = {c * 0.5 * 3.0 * 1e3:.1f} mm)")
print(f"  gain switch active on {log['switched'].mean() * 100:.0f}% of ticks")

# ----------------------------------------------------------------------------- part 2


def eye_testbed(task: str, fixture: bool, seed: int):
    """One trial of the eye testbed, wired here block by block (as build_cooperative_diagram does)."""
    bench = coop.make_cooperative_bench(task, "plane", np.random.default_rng(seed), fixture=fixture, gains=FixtureGains())
    b = DiagramBuilder()
    b.add("record", Recorder({"p_tip_world": np.ndarray, "z_tool_world": np.ndarray, "switched": bool}, rate_hz=bench.rate_hz))
    b.add("goal", bench.goal)  # where the operator aims
    b.add("operator", bench.operator)  # pushes toward the perceived goal, with tremor
    b.add("sensor", bench.sensor)  # handle force/torque sensor
    if fixture:
        b.add("vision", bench.vision)  # 12 Hz stereo: tool pose and surface, 80 ms late
    b.add("controller", bench.controller)  # the fixture (or free motion v = c f)
    b.add("robot", bench.robot)  # kinematic admittance robot, 100 Hz

    b.connect("robot.p_tip_world", "record.p_tip_world")
    b.connect("robot.z_tool_world", "record.z_tool_world")
    b.connect("controller.switched", "record.switched")
    b.connect("robot.p_tip_world", "goal.p_tip_world")
    b.connect("robot", "operator")
    b.connect("goal", "operator")
    b.connect("operator", "sensor")
    if fixture:
        b.connect("robot", "vision")
        b.connect("vision", "controller.vision")
    else:
        b.fix_input("controller.vision", None)
    b.connect("sensor", "controller.wrench")
    b.connect("robot.p_tip_world", "controller.p_robot_world")
    b.connect("controller", "robot")
    diagram = b.build()
    n = int(round(bench.scene.duration_s * bench.rate_hz)) + 1
    SimulatedClock(diagram, bench.rate_hz).run(n / bench.rate_hz)
    return coop.cooperative_result(bench.scene, diagram.system("record"))


print("\nPart 2: eye testbed (plane phantom), one seeded trial per row")
print("| task | condition | mean task error | final task error | same as run_cooperative_task |")
print("|---|---|---|---|---|")
for task in coop.TASKS:
    unit, scale = ("deg", np.degrees(1.0)) if task == "alignment" else ("mm", 1e3)
    for fixture in (True, False):
        res = eye_testbed(task, fixture, seed=1)
        ref = coop.run_cooperative_task(task, "plane", np.random.default_rng(1), fixture=fixture)
        same = bool(np.array_equal(res.error, ref.error))
        final = res.error[res.t_s >= res.t_s[-1] - 1.0].mean()
        print(f"| {task} | {'fixture' if fixture else 'free'} | {res.error.mean() * scale:.2f} {unit} | {final * scale:.2f} {unit} | {same} |")
