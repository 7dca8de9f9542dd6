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

Synthetic operator (assumptions, see ``docs/fixtures.md``)
----------------------------------------------------------
The operator sees the tool and the target directly and pushes toward a *perceived* goal,
like a spring through a neuromuscular low-pass:

    F_int = sat(K_h (g + b(t) - p), F_max),        tau_int = sat(K_r theta_b(t) w, tau_max)
    T_h dF/dt = F_int - F                          (and the same for the torque)
    F_handle = F + tremor + noise

``b(t)`` is the perception error of the goal: a per-axis Ornstein-Uhlenbeck process
(standard deviation ``depth_bias_sigma_m`` along the viewing direction, world ``z``, and
``lateral_bias_sigma_m`` across it; correlation time ``bias_time_s``). ``theta_b``/``w`` is
the rotation from the tool axis to the perceived target axis, which is the true one tilted
by an OU angle error of ``axis_bias_sigma_rad``. Tremor is physiological tremor, a
sinusoid per axis at a frequency drawn in 8-12 Hz with a random phase. Noise is white
Gaussian force and torque at every 100 Hz tick.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from trocar.control.fixtures import (
    FixtureGains,
    FreeMotion,
    PlaneSurface,
    SphereSurface,
    SurfaceFollowing,
    Targeting,
    TaskFixture,
    ToolAlignment,
    TransformedSurface,
    alignment_error,
)
from trocar.errors import ValidationError
from trocar.geometry import Plane, matrix_from_rotation_vector
from trocar._validation import check_positive
from trocar.system import Diagram, DiagramBuilder, GeneratorSnapshot, LeafSystem, Record, Recorder, SimulatedClock, all_finite, check_finite

__all__ = [
    "OperatorParams",
    "GoalInputs",
    "GoalOutputs",
    "TaskGoal",
    "VisionParams",
    "RobotParams",
    "OperatorInputs",
    "OperatorOutputs",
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

TASKS = ("surface_following", "alignment", "targeting")
SURFACES = ("plane", "concave")


# ----------------------------------------------------------------------------- parameters


@dataclass(frozen=True)
class OperatorParams:
    """Synthetic operator (all assumptions; see the module docstring).

    Attributes
    ----------
    stiffness_n_per_m : float
        ``K_h``: 200 N/m, so a 5 mm error gives 1 N.
    max_force_n : float
        Force saturation, 3 N.
    rot_stiffness_nm_per_rad, max_torque_nm : float
        ``K_r`` = 0.05 N m/rad, saturation 0.02 N m.
    time_constant_s : float
        Neuromuscular low-pass ``T_h``, 0.15 s.
    tremor_force_n, tremor_torque_nm : float
        Tremor amplitude per axis, 0.1 N and 0.002 N m, at a frequency in ``tremor_band_hz``.
    force_noise_n, torque_noise_nm : float
        White noise per tick, 0.05 N and 0.001 N m.
    depth_bias_sigma_m, lateral_bias_sigma_m : float
        Perception error of the goal along and across the viewing direction, 2 mm and 0.5 mm.
    axis_bias_sigma_rad : float
        Perception error of the target axis, 3 deg.
    bias_time_s : float
        Correlation time of the perception errors, 1.5 s.
    """

    stiffness_n_per_m: float = 200.0
    max_force_n: float = 3.0
    rot_stiffness_nm_per_rad: float = 0.05
    max_torque_nm: float = 0.02
    time_constant_s: float = 0.15
    tremor_force_n: float = 0.1
    tremor_torque_nm: float = 0.002
    tremor_band_hz: tuple[float, float] = (8.0, 12.0)
    force_noise_n: float = 0.05
    torque_noise_nm: float = 0.001
    depth_bias_sigma_m: float = 2e-3
    lateral_bias_sigma_m: float = 0.5e-3
    axis_bias_sigma_rad: float = float(np.radians(3.0))
    bias_time_s: float = 1.5


@dataclass(frozen=True)
class VisionParams:
    """Stereo vision of the eye testbed (paper: 10-15 Hz, ~3 mm per pixel of disparity).

    Attributes
    ----------
    rate_hz : float
        Frame rate, 12 Hz (inside the paper's 10-15 Hz).
    latency_s : float
        Capture-to-estimate latency, 0.08 s (one frame of processing; assumption).
    tip_noise_m : tuple of 3 floats
        Per-frame tool-tip noise (x, y lateral; z depth): 0.4, 0.4, 0.9 mm. The depth value is
        the quantisation of a 3 mm disparity step, ``3 / sqrt(12)``; lateral about one pixel.
    tip_bias_m : tuple of 3 floats
        Per-trial tool-tip bias (segmentation, calibration), same size as the noise.
    axis_noise_rad, axis_bias_rad : float
        Tool-axis noise per frame and bias per trial, 1 deg each (assumption).
    surface_noise_m : float
        Per-frame surface depth noise (many pixels averaged), 0.3 mm.
    surface_bias_m : float
        Per-trial surface depth bias (reconstruction), 1 mm.
    surface_tilt_rad : float
        Per-trial surface orientation error, 1 deg.
    calibration_rot_rad : float
        Robot-camera rotation error per trial, 1 deg (the paper's 2.5 mm transformation error
        mostly cancels because tool and surface are measured in the same camera frame).
    """

    rate_hz: float = 12.0
    latency_s: float = 0.08
    tip_noise_m: tuple[float, float, float] = (0.4e-3, 0.4e-3, 0.9e-3)
    tip_bias_m: tuple[float, float, float] = (0.4e-3, 0.4e-3, 0.9e-3)
    axis_noise_rad: float = float(np.radians(1.0))
    axis_bias_rad: float = float(np.radians(1.0))
    surface_noise_m: float = 0.3e-3
    surface_bias_m: float = 1e-3
    surface_tilt_rad: float = float(np.radians(1.0))
    calibration_rot_rad: float = float(np.radians(1.0))


@dataclass(frozen=True)
class RobotParams:
    """Kinematic admittance robot and its handle sensor.

    Attributes
    ----------
    rate_hz : float
        Control rate, 100 Hz (paper).
    max_speed_m_s, max_rate_rad_s : float
        Twist saturation, 20 mm/s and 1 rad/s (assumption); the twist is scaled as a whole,
        so its direction (and the fixture's constraint) is kept.
    force_noise_n, torque_noise_nm : float
        Handle F/T sensor noise, 0.01 N and 0.0005 N m (Nano17-class sensor; assumption).
    """

    rate_hz: float = 100.0
    max_speed_m_s: float = 0.02
    max_rate_rad_s: float = 1.0
    force_noise_n: float = 0.01
    torque_noise_nm: float = 0.0005


# ----------------------------------------------------------------------------- operator


@dataclass(frozen=True)
class OperatorInputs(Record):
    """What the operator sees: the true tool pose and the task goal.

    ``a_goal_world`` is the target tool axis (alignment); ``None`` means no torque intent.
    """

    p_tip_world: np.ndarray
    z_tool_world: np.ndarray
    p_goal_world: np.ndarray
    a_goal_world: np.ndarray | None = None


@dataclass(frozen=True)
class OperatorOutputs(Record):
    """Wrench the operator applies to the handle (N, N m, world frame)."""

    force_world: np.ndarray
    torque_world: np.ndarray


def _rotate_toward(a: np.ndarray, tilt: np.ndarray) -> np.ndarray:
    """Axis ``a`` tilted by the small rotation vector ``tilt`` (its part perpendicular to ``a``)."""
    tilt = tilt - (tilt @ a) * a
    return matrix_from_rotation_vector(tilt) @ a


class SyntheticOperator(LeafSystem):
    """Operator pushing toward a perceived goal with tremor and noise (module docstring).

    Stepped every ``dt`` (``rate_hz = 1 / dt``). The initial perception errors and the tremor
    frequencies and phases are drawn in the constructor; ``reset()`` keeps them (same trial).
    A non-finite input is refused with a ``ValidationError`` naming it (a broken simulation,
    not a situation a person would meet).

    Parameters
    ----------
    params : OperatorParams
    rng : numpy.random.Generator
    dt : float
        Tick, s.
    """

    Inputs = OperatorInputs
    Outputs = OperatorOutputs

    def __init__(self, params: OperatorParams, rng: np.random.Generator, dt: float):
        self.params = params
        self.rng = rng
        self.dt = check_positive(dt, "dt")
        self.rate_hz = 1.0 / self.dt
        p = params
        self._sigma_b = np.array([p.lateral_bias_sigma_m, p.lateral_bias_sigma_m, p.depth_bias_sigma_m])
        self._b0 = rng.normal(0.0, 1.0, 3) * self._sigma_b
        self._b_axis0 = rng.normal(0.0, p.axis_bias_sigma_rad, 3)
        self._phi = np.exp(-self.dt / p.bias_time_s)
        lo, hi = p.tremor_band_hz
        self._f_tr = rng.uniform(lo, hi, 6)
        self._ph_tr = rng.uniform(0.0, 2 * np.pi, 6)
        self._rng0 = GeneratorSnapshot(rng)
        self.reset()

    def reset(self) -> None:
        self._rng0.restore()
        self._b = self._b0.copy()
        self._b_axis = self._b_axis0.copy()
        self._F = np.zeros(3)
        self._tau = np.zeros(3)

    def initial_output(self) -> OperatorOutputs:
        return OperatorOutputs(np.zeros(3), np.zeros(3))

    def step(self, t: float, inputs: OperatorInputs) -> OperatorOutputs:
        check_finite(inputs, "p_tip_world", "z_tool_world", "p_goal_world", "a_goal_world")
        p, rng = self.params, self.rng
        q = np.sqrt(1.0 - self._phi**2)
        self._b = self._phi * self._b + q * rng.normal(0.0, 1.0, 3) * self._sigma_b
        self._b_axis = self._phi * self._b_axis + q * rng.normal(0.0, p.axis_bias_sigma_rad, 3)
        e = inputs.p_goal_world + self._b - inputs.p_tip_world
        F_int = p.stiffness_n_per_m * e
        nF = float(np.sqrt(F_int @ F_int))
        if nF > p.max_force_n:
            F_int *= p.max_force_n / nF
        tau_int = np.zeros(3)
        if inputs.a_goal_world is not None:
            a = _rotate_toward(inputs.a_goal_world, self._b_axis)
            z = inputs.z_tool_world
            w = np.cross(z, a)
            s = float(np.sqrt(w @ w))
            if s > 1e-12:
                theta = float(np.arctan2(s, z @ a))
                tau_int = min(p.rot_stiffness_nm_per_rad * theta, p.max_torque_nm) * w / s
        alpha = self.dt / (p.time_constant_s + self.dt)
        self._F += alpha * (F_int - self._F)
        self._tau += alpha * (tau_int - self._tau)
        tr = np.sin(2 * np.pi * self._f_tr * t + self._ph_tr)
        F = self._F + p.tremor_force_n * tr[:3] + rng.normal(0.0, p.force_noise_n, 3)
        tau = self._tau + p.tremor_torque_nm * tr[3:] + rng.normal(0.0, p.torque_noise_nm, 3)
        return OperatorOutputs(F, tau)


class HandleSensor(LeafSystem):
    """6-DOF force/torque sensor on the handle: the applied wrench plus Gaussian noise.

    At the robot rate; a non-finite wrench propagates (the controller refuses it).
    """

    Inputs = OperatorOutputs
    Outputs = OperatorOutputs

    def __init__(self, params: RobotParams, rng: np.random.Generator):
        self.params = params
        self.rng = rng
        self.rate_hz = check_positive(params.rate_hz, "rate_hz")
        self._rng0 = GeneratorSnapshot(rng)

    def reset(self) -> None:
        self._rng0.restore()

    def initial_output(self) -> OperatorOutputs:
        return OperatorOutputs(np.zeros(3), np.zeros(3))

    def step(self, t: float, inputs: OperatorOutputs) -> OperatorOutputs:
        return OperatorOutputs(
            inputs.force_world + self.rng.normal(0.0, self.params.force_noise_n, 3),
            inputs.torque_world + self.rng.normal(0.0, self.params.torque_noise_nm, 3),
        )


# ----------------------------------------------------------------------------- vision


@dataclass(frozen=True)
class VisionInputs(Record):
    """True tool pose at the current tick (the camera samples it)."""

    p_tip_world: np.ndarray
    z_tool_world: np.ndarray


@dataclass(frozen=True)
class VisionOutputs(Record):
    """Latest vision estimate available at the current tick.

    Attributes
    ----------
    t_capture_s : float
        Capture time of the frame the estimate comes from (``-inf`` before the first).
    p_tip_world, z_tool_world : ndarray, shape (3,)
        Estimated tool tip and axis.
    R_surface, t_surface_m : ndarray
        Rigid error of the reconstructed surface (estimate = ``R true + t``).
    new : bool
        A new frame arrived at this tick.
    """

    t_capture_s: float
    p_tip_world: np.ndarray
    z_tool_world: np.ndarray
    R_surface: np.ndarray
    t_surface_m: np.ndarray
    new: bool


class VisionSystem(LeafSystem):
    """Camera + tool tracker + surface tracker at ``rate_hz`` with latency, noise and bias.

    Stepped at the robot rate (``step_rate_hz``, 100 Hz): it captures a frame at the first step
    at or after each frame instant ``k / rate_hz`` and delivers it ``latency_s`` later; between
    deliveries the last estimate is held, with ``new = False``. The per-trial biases are drawn
    in the constructor (kept by ``reset()``); per-frame noise at each capture. Until the first
    frame arrives, the estimate is the true initial pose (an initial registration before the
    task starts), with ``t_capture_s = -inf``. A non-finite true pose is refused with a
    ``ValidationError`` naming it (the camera sees the true tool, which is always finite).
    """

    Inputs = VisionInputs
    Outputs = VisionOutputs

    def __init__(self, params: VisionParams, rng: np.random.Generator, p0: np.ndarray, z0: np.ndarray, *, step_rate_hz: float = 100.0):
        self.params = params
        self.rng = rng
        self.rate_hz = check_positive(step_rate_hz, "step_rate_hz")
        v = params
        self._tip_bias = rng.normal(0.0, 1.0, 3) * np.asarray(v.tip_bias_m)
        self._axis_bias = rng.normal(0.0, v.axis_bias_rad, 3)
        self._surf_bias = np.array([0.0, 0.0, rng.normal(0.0, v.surface_bias_m)])
        self._surf_tilt = rng.normal(0.0, v.surface_tilt_rad, 3)
        self._surf_tilt[2] = 0.0  # a tilt, not a spin about the viewing axis
        self._period = 1.0 / check_positive(v.rate_hz, "rate_hz")
        self._first = VisionOutputs(-np.inf, np.array(p0, dtype=float), np.array(z0, dtype=float), np.eye(3), np.zeros(3), False)
        self._rng0 = GeneratorSnapshot(rng)
        self.reset()

    def reset(self) -> None:
        self._rng0.restore()
        self._next_capture = 0.0
        self._queue: deque = deque()
        self._last = self._first

    def initial_output(self) -> VisionOutputs:
        return self._first

    def step(self, t: float, inputs: VisionInputs) -> VisionOutputs:
        check_finite(inputs, "p_tip_world", "z_tool_world")
        v, rng = self.params, self.rng
        if t + 1e-12 >= self._next_capture:
            self._next_capture += self._period
            p = inputs.p_tip_world + self._tip_bias + rng.normal(0.0, 1.0, 3) * np.asarray(v.tip_noise_m)
            z = _rotate_toward(inputs.z_tool_world, self._axis_bias + rng.normal(0.0, v.axis_noise_rad, 3))
            R = matrix_from_rotation_vector(self._surf_tilt)
            ts = self._surf_bias + np.array([0.0, 0.0, rng.normal(0.0, v.surface_noise_m)])
            self._queue.append((t + v.latency_s, VisionOutputs(t, p, z, R, ts, True)))
        new = False
        while self._queue and self._queue[0][0] <= t + 1e-12:
            self._last = self._queue.popleft()[1]
            new = True
        out = self._last
        return VisionOutputs(out.t_capture_s, out.p_tip_world, out.z_tool_world, out.R_surface, out.t_surface_m, new)


# ----------------------------------------------------------------------------- robot


@dataclass(frozen=True)
class RobotInputs(Record):
    """Commanded tool-tip twist, robot base frame (m/s, rad/s)."""

    v_world: np.ndarray
    omega_world: np.ndarray


@dataclass(frozen=True)
class RobotOutputs(Record):
    """Tool pose after the step: tip (m) and orientation; ``z_tool_world`` is its third column."""

    p_tip_world: np.ndarray
    R_world_tool: np.ndarray
    z_tool_world: np.ndarray = field(init=False)

    def __post_init__(self):
        object.__setattr__(self, "z_tool_world", np.asarray(self.R_world_tool)[:, 2])
        super().__post_init__()


class AdmittanceRobot(LeafSystem):
    """Purely kinematic Cartesian robot (paper IV-A): integrates the commanded tip twist.

    Each step advances one control period ``1 / rate_hz``; the twist is saturated as a whole
    (direction kept) at ``max_speed_m_s`` / ``max_rate_rad_s``. A non-finite commanded twist is
    refused with a ``ValidationError`` naming it (a real robot faults; it never moves on NaN).
    """

    Inputs = RobotInputs
    Outputs = RobotOutputs

    def __init__(self, params: RobotParams, p0: np.ndarray, R0: np.ndarray):
        self.params = params
        self.rate_hz = check_positive(params.rate_hz, "rate_hz")
        self.dt = 1.0 / self.rate_hz
        self._p0 = np.array(p0, dtype=float)
        self._R0 = np.array(R0, dtype=float)
        self.reset()

    def reset(self) -> None:
        self.p = self._p0.copy()
        self.R = self._R0.copy()

    def initial_output(self) -> RobotOutputs:
        return RobotOutputs(self._p0, self._R0)

    def outputs(self) -> RobotOutputs:
        return RobotOutputs(self.p.copy(), self.R.copy())

    def step(self, t: float, inputs: RobotInputs) -> RobotOutputs:
        pr, dt = self.params, self.dt
        v, w = inputs.v_world, inputs.omega_world
        if not (all_finite(v) and all_finite(w)):
            raise ValidationError(f"Expected a finite commanded twist (v_world, omega_world), got v_world={v.tolist()}, omega_world={w.tolist()}")
        sv = float(np.sqrt(v @ v)) / pr.max_speed_m_s
        sw = float(np.sqrt(w @ w)) / pr.max_rate_rad_s
        k = dt / max(1.0, sv, sw)
        self.p = self.p + k * v
        if np.any(w):
            self.R = matrix_from_rotation_vector(k * w) @ self.R
        return self.outputs()


# ----------------------------------------------------------------------------- scenes


def make_surface(kind: str):
    """The two phantoms of V-B: a slanted plane and a concave cap (15 cm across).

    - ``"plane"``: through the origin, slanted 30 deg about world x (assumption; the paper
      gives no angle), normal toward the camera above.
    - ``"concave"``: the inside of a sphere of radius 75 mm (15 cm diameter) with its lowest
      point at the origin, open upward; domain the lower hemisphere.
    """
    if kind == "plane":
        a = np.radians(30.0)
        return PlaneSurface(Plane(np.array([0.0, -np.sin(a), np.cos(a)]), 0.0))
    if kind == "concave":
        R = 0.075
        return SphereSurface(np.array([0.0, 0.0, R]), R, concave=True, axis=np.array([0.0, 0.0, -1.0]), max_angle_rad=np.pi / 2)
    raise ValidationError(f"Expected surface kind in {SURFACES}, got {kind!r}")


@dataclass
class TaskScene:
    """A task on a surface: the operator's goal over time and the initial tool pose."""

    task: str
    surface: object
    duration_s: float
    p0: np.ndarray
    R0: np.ndarray
    offset_m: float
    target_m: np.ndarray | None = None
    path: tuple[np.ndarray, np.ndarray, float, float] | None = None  # (start point, tangent, speed, length)

    def goal(self, t: float, p_tip: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Operator's goal position and target axis at time ``t``."""
        if self.task == "surface_following":
            start, tangent, speed, length = self.path
            s = min(speed * t, length)
            q, n = self.surface.closest_point_and_normal(start + s * tangent)
            return q + self.offset_m * n, None
        if self.task == "targeting":
            return self.target_m, None
        q, n = self.surface.closest_point_and_normal(p_tip)
        q0, n0 = self.surface.closest_point_and_normal(self.p0)
        return q0 + self.offset_m * n0, -n  # alignment: tip to the offset surface, tool into the surface

    def error(self, p: np.ndarray, z: np.ndarray) -> tuple[float, float]:
        """True task error and true distance to the surface (both m; alignment: rad, m)."""
        q, n = self.surface.closest_point_and_normal(p)
        dist = float(n @ (p - q))
        if self.task == "surface_following":
            return abs(dist - self.offset_m), dist
        if self.task == "targeting":
            return float(np.linalg.norm(p - self.target_m)), dist
        return alignment_error(z, -n), dist


def _tool_rotation(z: np.ndarray) -> np.ndarray:
    """A tool orientation whose third column is ``z``."""
    e = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = e - (e @ z) * z
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def make_scene(task: str, surface_kind: str, rng: np.random.Generator, offset_m: float = 3e-3) -> TaskScene:
    """Random initial conditions of one trial (all draws from ``rng``).

    - surface following: start 8-12 mm above the surface, goal moving 60 mm along the
      surface at 5 mm/s (a line on the plane, a meridian of the cap), 15 s;
    - alignment: tip on the offset surface + 0-2 mm, tool tilted 20-30 deg from the surface
      normal in a random azimuth, 8 s;
    - targeting: target on the offset surface 10 mm from the surface's middle, tip 15-25 mm
      from it above the surface, 8 s.
    """
    if task not in TASKS:
        raise ValidationError(f"Expected task in {TASKS}, got {task!r}")
    surface = make_surface(surface_kind)
    q0, n0 = surface.closest_point_and_normal(np.array([0.0, 0.0, 0.01]))
    e1 = np.array([1.0, 0.0, 0.0])
    tangent = e1 - (e1 @ n0) * n0
    tangent /= np.linalg.norm(tangent)
    down = _tool_rotation(-n0)
    if task == "surface_following":
        length, speed = 0.06, 0.005
        start, ns = surface.closest_point_and_normal(q0 - 0.5 * length * tangent + 0.01 * n0)
        h0 = rng.uniform(0.008, 0.012)
        lateral = rng.normal(0.0, 1e-3, 3)
        lateral -= (lateral @ ns) * ns
        p0 = start + h0 * ns + lateral
        return TaskScene(task, surface, 15.0, p0, down, offset_m, path=(start, tangent, speed, length))
    if task == "alignment":
        p0 = q0 + (offset_m + rng.uniform(0.0, 0.002)) * n0
        tilt = np.radians(rng.uniform(20.0, 30.0))
        az = rng.uniform(0.0, 2 * np.pi)
        axis = np.cos(az) * tangent + np.sin(az) * np.cross(n0, tangent)
        z0 = matrix_from_rotation_vector(tilt * axis) @ (-n0)
        return TaskScene(task, surface, 8.0, p0, _tool_rotation(z0), offset_m)
    # targeting
    qt, nt = surface.closest_point_and_normal(q0 + 0.01 * tangent + 0.01 * n0)
    target = qt + offset_m * nt
    r = rng.uniform(0.015, 0.025)
    d = rng.normal(0.0, 1.0, 3)
    d /= np.linalg.norm(d)
    if d @ nt < 0.3:  # keep the start above the surface
        d = d - (d @ nt - 0.3) * nt
        d /= np.linalg.norm(d)
    p0 = target + r * d
    return TaskScene(task, surface, 8.0, p0, down, offset_m, target_m=target)


# ----------------------------------------------------------------------------- the loop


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


def _fixture_for(scene: TaskScene, gains: FixtureGains) -> TaskFixture:
    if scene.task == "surface_following":
        return SurfaceFollowing(scene.surface, offset_m=scene.offset_m, gains=gains)
    if scene.task == "alignment":
        return ToolAlignment(surface=scene.surface, offset_m=scene.offset_m, gains=gains)
    return Targeting(target_m=scene.target_m, gains=gains)


@dataclass(frozen=True)
class GoalInputs(Record):
    """The true tool tip (m, world): the alignment task's goal axis depends on it."""

    p_tip_world: np.ndarray


@dataclass(frozen=True)
class GoalOutputs(Record):
    """The operator's goal: position (m, world) and target tool axis (``None``: no axis)."""

    p_goal_world: np.ndarray
    a_goal_world: np.ndarray | None = None


class TaskGoal(LeafSystem):
    """The task's goal at each tick (:meth:`TaskScene.goal`): what the operator aims at.

    Deterministic, no state; at ``rate_hz`` (the robot rate). A non-finite tip is refused with a
    ``ValidationError`` naming it.
    """

    Inputs = GoalInputs
    Outputs = GoalOutputs

    def __init__(self, scene: TaskScene, rate_hz: float = 100.0):
        self.scene = scene
        self.rate_hz = check_positive(rate_hz, "rate_hz")

    def reset(self) -> None:
        pass

    def initial_output(self) -> GoalOutputs:
        return GoalOutputs(*self.scene.goal(0.0, self.scene.p0))

    def step(self, t: float, inputs: GoalInputs) -> GoalOutputs:
        check_finite(inputs, "p_tip_world")
        return GoalOutputs(*self.scene.goal(t, inputs.p_tip_world))


@dataclass(frozen=True)
class ControllerInputs(Record):
    """Handle wrench (robot frame), latest vision estimate, and the robot's own tip position."""

    wrench: OperatorOutputs
    vision: VisionOutputs | None
    p_robot_world: np.ndarray


@dataclass(frozen=True)
class ControllerOutputs(Record):
    """Commanded twist (robot frame) and whether the gain switch attenuated it."""

    v_world: np.ndarray
    omega_world: np.ndarray
    switched: bool


def _finite(*arrays) -> bool:
    return all(all_finite(a) for a in arrays)


class FixtureController(LeafSystem):
    """The 100 Hz fixture controller of the testbed (``fixture=None``: free motion ``v = c f``).

    With a fixture, the surface/target estimate is refreshed at each new vision frame and held
    in between; the rule runs in the camera frame on the estimated tool pose, and the handle
    wrench and the commanded twist cross the robot-camera calibration ``R_cal`` (robot-from-
    camera rotation as calibrated; the true one is the identity).

    Documented input behaviour (checked by ``tests/conformance``):

    - a vision estimate is used until a newer one arrives (held: stale by up to a frame period
      plus the latency, as on the testbed);
    - a frame captured before the one in use (out of order) or with a non-finite pose or
      surface is ignored, the estimate in use is kept;
    - a non-finite handle wrench or robot position gives a zero twist (the robot holds still).
    """

    Inputs = ControllerInputs
    Outputs = ControllerOutputs

    def __init__(self, scene: TaskScene, gains: FixtureGains, fixture: bool, R_cal: np.ndarray, pose_source: str, *, rate_hz: float = 100.0):
        self.scene = scene
        self.R_cal = R_cal
        self.pose_source = pose_source
        self.rate_hz = check_positive(rate_hz, "rate_hz")
        self._base = _fixture_for(scene, gains) if fixture else None
        self._free = FreeMotion(gains=gains)
        self.reset()

    def reset(self) -> None:
        self._fx = self._base
        self._est: VisionOutputs | None = None  # the estimate in use
        self._history: deque = deque(maxlen=64)  # (t, p_robot) for the kinematic propagation

    def initial_output(self) -> ControllerOutputs:
        return ControllerOutputs(np.zeros(3), np.zeros(3), False)

    def _accept(self, est: VisionOutputs | None) -> bool:
        if est is None or not _finite(est.p_tip_world, est.z_tool_world, est.R_surface, est.t_surface_m):
            return False
        return self._est is None or est.t_capture_s >= self._est.t_capture_s

    def step(self, t: float, inputs: ControllerInputs) -> ControllerOutputs:
        w = inputs.wrench
        if not _finite(w.force_world, w.torque_world, inputs.p_robot_world):
            return ControllerOutputs(np.zeros(3), np.zeros(3), False)
        if self._base is None:
            cmd = self._free.command_unchecked(inputs.p_robot_world, np.array([0.0, 0.0, -1.0]), w.force_world, w.torque_world)
            return ControllerOutputs(cmd.v_world, cmd.omega_world, False)
        self._history.append((t, inputs.p_robot_world))
        est = inputs.vision
        if self._accept(est):
            if est.new:
                if self.scene.task == "targeting":
                    self._fx = self._base.with_target(target_m=est.R_surface @ self.scene.target_m + est.t_surface_m)
                else:
                    self._fx = self._base.with_target(surface=TransformedSurface(self.scene.surface, est.R_surface, est.t_surface_m))
            self._est = est
        est = self._est
        if est is None:  # no usable estimate yet: hold still
            return ControllerOutputs(np.zeros(3), np.zeros(3), False)
        p_est = est.p_tip_world
        if self.pose_source == "vision+kinematics" and np.isfinite(est.t_capture_s):
            for th, ph in self._history:
                if th >= est.t_capture_s - 1e-12:
                    p_est = p_est + (inputs.p_robot_world - ph)
                    break
        cmd = self._fx.command_unchecked(p_est, est.z_tool_world, self.R_cal.T @ w.force_world, self.R_cal.T @ w.torque_world)
        return ControllerOutputs(self.R_cal @ cmd.v_world, self.R_cal @ cmd.omega_world, cmd.switched)


# ----------------------------------------------------------------------------- the diagram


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
    pose_source: Literal["vision", "vision+kinematics"] = "vision",
) -> CooperativeBench:
    """Draw one trial's scene and build its blocks (all draws from ``rng``, in a fixed order:
    scene, operator, vision biases, calibration error)."""
    gains = gains or FixtureGains()
    op_p = operator or OperatorParams()
    vis_p = vision or VisionParams()
    rob_p = robot or RobotParams()
    if pose_source not in ("vision", "vision+kinematics"):
        raise ValidationError(f"Expected pose_source in ('vision', 'vision+kinematics'), got {pose_source!r}")
    scene = make_scene(task, surface_kind, rng, offset_m)
    rate = rob_p.rate_hz
    op = SyntheticOperator(op_p, rng, 1.0 / rate)
    sensor = HandleSensor(rob_p, rng)
    cam = VisionSystem(vis_p, rng, scene.p0, scene.R0[:, 2], step_rate_hz=rate) if fixture else None
    bot = AdmittanceRobot(rob_p, scene.p0, scene.R0)
    R_cal = matrix_from_rotation_vector(rng.normal(0.0, vis_p.calibration_rot_rad, 3))
    ctrl = FixtureController(scene, gains, fixture, R_cal, pose_source, rate_hz=rate)
    return CooperativeBench(scene, TaskGoal(scene, rate), op, sensor, cam, ctrl, bot, rate)


def build_cooperative_diagram(bench: CooperativeBench) -> Diagram:
    """Wire the bench's blocks (causal order within a tick: record, goal, operator, sensor,
    vision, controller, robot -- the recorder logs the pose the tick starts from)."""
    b = DiagramBuilder()
    b.add("record", Recorder({"p_tip_world": np.ndarray, "z_tool_world": np.ndarray, "switched": bool}, rate_hz=bench.rate_hz))
    b.add("goal", bench.goal)
    b.add("operator", bench.operator)
    b.add("sensor", bench.sensor)
    if bench.vision is not None:
        b.add("vision", bench.vision)
    b.add("controller", bench.controller)
    b.add("robot", bench.robot)

    b.connect("robot.p_tip_world", "record.p_tip_world")
    b.connect("robot.z_tool_world", "record.z_tool_world")
    b.connect("controller.switched", "record.switched")
    b.connect("robot.p_tip_world", "goal.p_tip_world")
    b.connect("robot", "operator")  # p_tip_world, z_tool_world
    b.connect("goal", "operator")  # p_goal_world, a_goal_world
    b.connect("operator", "sensor")  # force_world, torque_world
    if bench.vision is not None:
        b.connect("robot", "vision")  # the true pose the camera sees
        b.connect("vision", "controller.vision")
    else:
        b.fix_input("controller.vision", None)
    b.connect("sensor", "controller.wrench")
    b.connect("robot.p_tip_world", "controller.p_robot_world")
    b.connect("controller", "robot")  # v_world, omega_world
    return b.build()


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
    pose_source: Literal["vision", "vision+kinematics"] = "vision",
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
        task, surface_kind, rng, fixture=fixture, gains=gains, operator=operator, vision=vision, robot=robot, offset_m=offset_m, pose_source=pose_source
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
