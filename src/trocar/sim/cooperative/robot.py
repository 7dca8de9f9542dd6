"""The kinematic admittance robot of the eye testbed (Hager et al. IV-A) and its handle F/T sensor."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from trocar._validation import check_positive
from trocar.errors import ValidationError
from trocar.geometry import matrix_from_rotation_vector
from trocar.sim.cooperative.operator import HandWrench
from trocar.system import GeneratorSnapshot, LeafSystem, Record, all_finite

__all__ = ["RobotParams", "HandleSensor", "RobotInputs", "RobotOutputs", "AdmittanceRobot"]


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


class HandleSensor(LeafSystem):
    """6-DOF force/torque sensor on the handle: the applied wrench plus Gaussian noise.

    At the robot rate; a non-finite wrench propagates (the controller refuses it).
    """

    Inputs = HandWrench
    Outputs = HandWrench

    def __init__(self, params: RobotParams, rng: np.random.Generator):
        self.params = params
        self.rng = rng
        self.rate_hz = check_positive(params.rate_hz, "rate_hz")
        self._rng0 = GeneratorSnapshot(rng)

    def reset(self) -> None:
        self._rng0.restore()

    def initial_output(self) -> HandWrench:
        return HandWrench(np.zeros(3), np.zeros(3))

    def step(self, t: float, inputs: HandWrench) -> HandWrench:
        return HandWrench(
            inputs.force_world + self.rng.normal(0.0, self.params.force_noise_n, 3),
            inputs.torque_world + self.rng.normal(0.0, self.params.torque_noise_nm, 3),
        )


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
    on_nan = "raise"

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
            raise ValidationError(
                f"Expected a finite commanded twist (v_world, omega_world), got v_world={v.tolist()}, "
                f"omega_world={w.tolist()}"
            )
        sv = float(np.sqrt(v @ v)) / pr.max_speed_m_s
        sw = float(np.sqrt(w @ w)) / pr.max_rate_rad_s
        k = dt / max(1.0, sv, sw)
        self.p = self.p + k * v
        if np.any(w):
            self.R = matrix_from_rotation_vector(k * w) @ self.R
        return self.outputs()
