"""The live bench: trocar's diagrams on the wall clock against devices, and a simulated bench to test them.

Every public name of the live bench is imported from here (``from trocar.bench import LiveLoop``); each is
defined once, in a private module of one concept:

- the live loop (``trocar live``; ``_live_loop``): :class:`LiveLoop` (Beasley & Howe's tip controller behind the
  forbidden-region fixture and the safety monitor, one outer-loop update per tracker sample, commanding a robot
  through the CRTK-named interface) and its start, stage by stage (:func:`wait_connected`,
  :func:`geometry_from_bench`, :class:`PeerError`), its exit codes (:data:`EXIT_OK`, :data:`EXIT_FAULT`);
- what it is told (``_live_config``): :class:`LiveOptions`, :class:`LiveGeometry`, :class:`StereoCalibration`,
  :func:`load_registration`;
- its diagram (``_live_diagram``): :class:`LiveFlexionBench` (the plant side of real devices),
  :func:`build_live_diagram`;
- the stereo-tracked wall (``_live_surface``): :class:`SurfaceFeed`, :class:`OpenCVStereoCamera`,
  :func:`parse_camera`;
- its results (``_live_results``): :data:`LIVE_COLUMNS` (the per-tick table; its stage stamps :data:`STAGE_COLUMNS`),
  :func:`live_table`,
  :func:`live_summary`;
- its watchers (``_live_watch``): :class:`LiveWatch` (the scene to 3D Slicer, the Foxglove view, the MCAP log);
  ``trocar live`` runs them in a child process (``trocar.bench._watch_process``, the child's program, which this
  package does not import: ``python -m`` runs it);
- the simulated bench (``trocar bench-sim``; ``_bench_sim``): :class:`BenchSim` (the flexion bench as a separate
  real-time process that speaks only OpenIGTLink: tracker samples out, ``servo_cp`` in, the truth on its own
  device), :class:`BenchSimOptions`, :func:`bench_sim_config`, :func:`pose_from_direction` and the rest of its
  wire; its endoscope (``_endoscope``): :class:`EndoscopeSystem`; the bench as a child of ``trocar live
  --bench-sim`` (``_bench_child``): :class:`BenchSimChild`;
- the haptic scenario (``trocar bench-sim --scenario haptic``; ``_haptic_bench``): :class:`HapticBenchSim` (the
  haptic interface with a hand on its tip at 1 kHz, ``measured_js`` out, ``servo_jf`` in), :func:`serve_haptic_bench`;
  and live (``trocar live --scenario haptic``; ``_haptic_live``): :class:`HapticLive` (the study's virtual wall
  rendered one round trip from the device, with a passivity observer), :func:`run_haptic_live`;
- the cooperative scenario (``trocar bench-sim --scenario cooperative``; ``_cooperative_bench``):
  :func:`serve_cooperative_bench` (Hager et al.'s admittance arm at 100 Hz with a biased handle sensor, a synthetic
  operator and its deadman; ``arm/measured_cp``, ``arm/measured_cf`` out, ``arm/servo_cv`` in); and live
  (``trocar live --scenario cooperative --fixture F``; ``_cooperative_live``): :func:`run_cooperative_live` (the
  sensor tared, the handle's weight compensated, the fixture's admittance law, the deadman respected),
  :data:`COOPERATIVE_FIXTURES`, :func:`check_fixture`, :class:`CooperativeLiveResult`; beside its in-process twin
  (``_cooperative_twin``): :func:`compare_cooperative_twin`;
- the OpenIGTLink device names both sides use (``_devices``): :data:`DEVICES`;
- :func:`open_robot` (``_open_robot``): ``"sim"``, ``"igtl://HOST:PORT"``, ``"dxl:/dev/ttyUSB0"`` -> a robot
  backend.

The robot interface (:class:`Robot`: ``measured_cp``, ``setpoint_cp``, ``servo_cp``, ``move_cp`` (a
:class:`MoveHandle` with ``wait()`` / ``is_busy``), ``measured_js``, ``servo_jp``, ``operating_state``
(:class:`OperatingState`: DISABLED / ENABLED / PAUSED / FAULT), ``enable``, ``disable``, ``home``,
``is_homed``; stamped values, timestamp 0 meaning invalid) is defined in :mod:`trocar.system`; its
backends live with their I/O: :class:`SimulatedWristRobot` (:mod:`trocar.sim.robot`, the bench's PD
wrist on a clock), :class:`IgtlRobot` (:mod:`trocar.io.igtl`, a robot behind an OpenIGTLink server),
:class:`DynamixelRobot` (:mod:`trocar.hardware.dxl_robot`, a chain of MX-106 joints, Cartesian commands
through a kinematics object such as :data:`trocar.hardware.kinematics.EXAMPLE_ARM`). All are
re-exported here. See ``docs/live.md``. The PyPI package named ``crtk`` is unrelated.
"""

from trocar.bench._bench_child import BenchSimChild
from trocar.bench._bench_sim import (
    BENCH_SIM_VIEW_COLUMNS,
    DROP_STYLES,
    SENSOR_MODELS,
    SURFACES,
    BenchSim,
    BenchSimOptions,
    ClockTick,
    ServoSample,
    bench_sim_config,
    parse_window,
    pose_from_direction,
    wall_clock_wrist,
)
from trocar.bench._cooperative_bench import serve_cooperative_bench
from trocar.bench._cooperative_live import (
    COOPERATIVE_FIXTURES,
    CooperativeLiveResult,
    check_fixture,
    run_cooperative_live,
)
from trocar.bench._cooperative_twin import compare_cooperative_twin
from trocar.bench._devices import DEVICES
from trocar.bench._endoscope import EndoscopeSystem, StereoFrameSample, motion_period_s
from trocar.bench._haptic_bench import HAPTIC_DEVICES, HapticBenchOptions, HapticBenchSim, serve_haptic_bench
from trocar.bench._haptic_live import HAPTIC_LIVE_COLUMNS, HapticLive, open_haptic_robot, run_haptic_live
from trocar.bench._live_config import LiveGeometry, LiveOptions, StereoCalibration, load_registration
from trocar.bench._live_diagram import LiveFlexionBench, build_live_diagram
from trocar.bench._live_loop import EXIT_FAULT, EXIT_OK, LiveLoop, PeerError, geometry_from_bench, wait_connected
from trocar.bench._live_results import LIVE_COLUMNS, STAGE_COLUMNS, live_summary, live_table
from trocar.bench._live_surface import OpenCVStereoCamera, SurfaceFeed, parse_camera
from trocar.bench._live_watch import LiveWatch
from trocar.bench._open_robot import open_robot
from trocar.hardware.dxl_robot import DynamixelRobot
from trocar.io.igtl import IgtlRobot
from trocar.sim.robot import SimulatedWristRobot
from trocar.system import (
    JointState,
    MoveHandle,
    OperatingState,
    Robot,
    RobotCapabilityError,
    RobotError,
    RobotStateError,
    StampedPose,
    check_pose,
)

__all__ = [
    # the live loop
    "EXIT_FAULT",
    "EXIT_OK",
    "LIVE_COLUMNS",
    "STAGE_COLUMNS",
    "LiveFlexionBench",
    "LiveGeometry",
    "LiveLoop",
    "LiveOptions",
    "LiveWatch",
    "OpenCVStereoCamera",
    "PeerError",
    "StereoCalibration",
    "SurfaceFeed",
    "build_live_diagram",
    "geometry_from_bench",
    "live_summary",
    "live_table",
    "load_registration",
    "parse_camera",
    "wait_connected",
    # the simulated bench
    "BENCH_SIM_VIEW_COLUMNS",
    "DEVICES",
    "DROP_STYLES",
    "SENSOR_MODELS",
    "SURFACES",
    "BenchSim",
    "BenchSimChild",
    "BenchSimOptions",
    "ClockTick",
    "EndoscopeSystem",
    "ServoSample",
    "StereoFrameSample",
    "bench_sim_config",
    "motion_period_s",
    "parse_window",
    "pose_from_direction",
    "wall_clock_wrist",
    # the haptic scenario (bench-sim and live --scenario haptic)
    "HAPTIC_DEVICES",
    "HAPTIC_LIVE_COLUMNS",
    "HapticBenchOptions",
    "HapticBenchSim",
    "HapticLive",
    "open_haptic_robot",
    "run_haptic_live",
    "serve_haptic_bench",
    # the cooperative scenario (bench-sim and live --scenario cooperative)
    "COOPERATIVE_FIXTURES",
    "CooperativeLiveResult",
    "check_fixture",
    "compare_cooperative_twin",
    "run_cooperative_live",
    "serve_cooperative_bench",
    # the robot interface and its backends
    "DynamixelRobot",
    "IgtlRobot",
    "JointState",
    "MoveHandle",
    "OperatingState",
    "Robot",
    "RobotCapabilityError",
    "RobotError",
    "RobotStateError",
    "SimulatedWristRobot",
    "StampedPose",
    "check_pose",
    "open_robot",
]
