"""The cooperative arm's handle on a bench: its force/torque sensor's bias and the handle's weight, and how the
controller's side removes both (the tare at start and gravity compensation).

A 6-axis sensor between the arm's flange and the handle measures, in its own (the tool's) frame ``s``, what the
handle applies to it: the operator's wrench, the handle's weight ``m g`` (at the handle's centre of mass
``c_tool``, so with the torque ``(R c_tool) x m g`` about the sensor's origin) and the sensor's own bias ``b_s``
(a constant offset, 6 values)::

    w_s = R' (F_op + m g,  tau_op + (R c) x m g) + b_s + noise          (R = R_world_tool)

On the wire (``arm/measured_cf``) the wrench is in the robot's base frame, ``w_b = R w_s`` (force and torque each
rotated). The client, knowing the handle's mass and centre of mass, removes the weight at the current pose,
``G(R) = (m g, (R c) x m g)``, and the bias it tared with the operator's hand off at a pose ``R_0``::

    b_s = R_0' (mean w_b - G(R_0)),        w_op = w_b - R b_s - G(R)

:func:`gravity_wrench`, :func:`tare_bias` and :func:`compensate_wrench` are that arithmetic; :class:`HandleModel`
holds the handle's numbers, :class:`BiasedHandleSensor` is the bench's sensor (a :class:`trocar.system` block) and
:class:`HandleCompensation` the controller side's block.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trocar._validation import check_array, check_positive
from trocar.errors import ValidationError
from trocar.sim.cooperative.operator import HandWrench
from trocar.sim.cooperative.robot import RobotParams
from trocar.system import GeneratorSnapshot, LeafSystem, Record, all_finite

__all__ = [
    "GRAVITY_WORLD_M_S2",
    "HandleModel",
    "gravity_wrench",
    "tare_bias",
    "compensate_wrench",
    "HandleReading",
    "BiasedHandleSensor",
    "HandleCompensationInputs",
    "HandleCompensation",
]

GRAVITY_WORLD_M_S2 = np.array([0.0, 0.0, -9.81])
"""Gravity in the bench's world frame (z up: the camera looks down the world's -z), m/s^2."""
GRAVITY_WORLD_M_S2.setflags(write=False)


@dataclass(frozen=True)
class HandleModel:
    """The handle on the force/torque sensor (assumptions: a Steady-Hand-sized handle).

    Attributes
    ----------
    mass_kg : float
        The handle's mass below the sensor, 0.12 kg (its weight, 1.18 N, is about what the operator pushes with).
    p_com_tool_m : tuple of 3 floats
        Its centre of mass in the tool (sensor) frame, m: 30 mm up the tool axis from the sensor's origin.
    bias_sensor : tuple of 6 floats
        The sensor's bias in its own frame, N and N*m (a strain-gauge sensor's zero offset, drifting with
        temperature: a few tenths of a newton is common).
    """

    mass_kg: float = 0.12
    p_com_tool_m: tuple[float, float, float] = (0.0, 0.0, -0.03)
    bias_sensor: tuple[float, float, float, float, float, float] = (0.35, -0.22, 0.6, 0.012, -0.008, 0.004)

    def __post_init__(self):
        check_positive(self.mass_kg, "mass_kg", allow_zero=True)
        check_array(self.p_com_tool_m, "p_com_tool_m", (3,))
        check_array(self.bias_sensor, "bias_sensor", (6,))


def gravity_wrench(R_world_tool: np.ndarray, handle: HandleModel) -> tuple[np.ndarray, np.ndarray]:
    """The handle's weight on the sensor at orientation ``R_world_tool``: force (N) and torque about the sensor's
    origin (N*m), world frame: ``(m g, (R c) x m g)``."""
    F = handle.mass_kg * GRAVITY_WORLD_M_S2
    return F, np.cross(R_world_tool @ np.asarray(handle.p_com_tool_m, dtype=float), F)


def tare_bias(force_world_n, torque_world_nm, R_world_tool, handle: HandleModel) -> np.ndarray:
    """The sensor's bias, 6 values in its own frame, from readings taken with the operator's hand off.

    Parameters
    ----------
    force_world_n, torque_world_nm : array-like, shape (N, 3)
        The wire's readings (base frame), N >= 1.
    R_world_tool : array-like, shape (N, 3, 3) or (3, 3)
        The tool's orientation at each reading (or one for all: a still arm).
    handle : HandleModel
        The handle whose weight the readings include.

    Returns
    -------
    ndarray, shape (6,)
        ``mean over readings of R' (w_b - G(R))``, force then torque (N, N*m), sensor frame.
    """
    F = np.atleast_2d(np.asarray(force_world_n, dtype=float))
    T = np.atleast_2d(np.asarray(torque_world_nm, dtype=float))
    if F.ndim != 2 or F.shape[1] != 3 or F.shape[0] < 1 or T.shape != F.shape:
        raise ValidationError(
            f"Expected force_world_n and torque_world_nm of shape (N, 3), N >= 1, got {F.shape} and {T.shape}"
        )
    if not (np.all(np.isfinite(F)) and np.all(np.isfinite(T))):
        raise ValidationError("Expected finite readings to tare, got a non-finite force or torque")
    R = np.asarray(R_world_tool, dtype=float)
    Rs = np.broadcast_to(R, (len(F), 3, 3)) if R.shape == (3, 3) else R
    if Rs.shape != (len(F), 3, 3):
        raise ValidationError(f"Expected R_world_tool of shape (3, 3) or ({len(F)}, 3, 3), got {R.shape}")
    out = np.zeros(6)
    for Ri, Fi, Ti in zip(Rs, F, T):
        Fg, Tg = gravity_wrench(Ri, handle)
        out[:3] += Ri.T @ (Fi - Fg)
        out[3:] += Ri.T @ (Ti - Tg)
    return out / len(F)


def compensate_wrench(force_world_n, torque_world_nm, R_world_tool, bias_sensor, handle: HandleModel):
    """The operator's wrench from a reading: ``w_b - R b_s - G(R)`` (force N, torque N*m, world frame)."""
    Fg, Tg = gravity_wrench(R_world_tool, handle)
    b = np.asarray(bias_sensor, dtype=float)
    return (
        np.asarray(force_world_n, dtype=float) - R_world_tool @ b[:3] - Fg,
        np.asarray(torque_world_nm, dtype=float) - R_world_tool @ b[3:] - Tg,
    )


@dataclass(frozen=True)
class HandleReading(Record):
    """What the arm reports: the sensor's wrench as the wire carries it (base frame, bias and weight included)."""

    force_world: np.ndarray
    torque_world: np.ndarray


@dataclass(frozen=True)
class _SensorInputs(Record):
    force_world: np.ndarray
    torque_world: np.ndarray
    R_world_tool: np.ndarray


class BiasedHandleSensor(LeafSystem):
    """The bench's handle sensor: the operator's wrench, the handle's weight, the bias and noise (module docstring),
    reported in the base frame as ``arm/measured_cf`` carries it.

    At the robot rate; the noise (``RobotParams.force_noise_n``, ``torque_noise_nm``, sensor frame) from ``rng``.
    """

    Inputs = _SensorInputs
    Outputs = HandleReading

    def __init__(self, params: RobotParams, handle: HandleModel, rng: np.random.Generator, R0: np.ndarray):
        self.params, self.handle, self.rng = params, handle, rng
        self.rate_hz = check_positive(params.rate_hz, "rate_hz")
        self._R0 = np.array(R0, dtype=float)
        self._rng0 = GeneratorSnapshot(rng)

    def reset(self) -> None:
        self._rng0.restore()

    def initial_output(self) -> HandleReading:
        return self.reading(np.zeros(3), np.zeros(3), self._R0, noise=False)

    def reading(self, force_world, torque_world, R_world_tool, *, noise: bool = True) -> HandleReading:
        """The base-frame reading for the operator's wrench ``(force_world, torque_world)`` at ``R_world_tool``."""
        Fg, Tg = gravity_wrench(R_world_tool, self.handle)
        b = np.asarray(self.handle.bias_sensor, dtype=float)
        f_s = R_world_tool.T @ (force_world + Fg) + b[:3]
        t_s = R_world_tool.T @ (torque_world + Tg) + b[3:]
        if noise:
            f_s = f_s + self.rng.normal(0.0, self.params.force_noise_n, 3)
            t_s = t_s + self.rng.normal(0.0, self.params.torque_noise_nm, 3)
        return HandleReading(R_world_tool @ f_s, R_world_tool @ t_s)

    def step(self, t: float, inputs: _SensorInputs) -> HandleReading:
        return self.reading(inputs.force_world, inputs.torque_world, inputs.R_world_tool)


@dataclass(frozen=True)
class HandleCompensationInputs(Record):
    """A reading of the handle sensor (base frame) and the tool's orientation when it was taken."""

    force_world: np.ndarray
    torque_world: np.ndarray
    R_world_tool: np.ndarray


class HandleCompensation(LeafSystem):
    """The controller side's sensor processing: the tared bias and the handle's weight removed
    (:func:`compensate_wrench`); the operator's wrench out, as :class:`HandWrench` (what the fixture law takes).

    A non-finite reading or orientation passes on as NaN (the fixture controller then commands a zero twist).
    """

    Inputs = HandleCompensationInputs
    Outputs = HandWrench

    def __init__(self, handle: HandleModel, bias_sensor, *, rate_hz: float = 100.0):
        self.handle = handle
        self.bias_sensor = check_array(bias_sensor, "bias_sensor", (6,)).copy()
        self.rate_hz = check_positive(rate_hz, "rate_hz")

    def reset(self) -> None:
        pass

    def initial_output(self) -> HandWrench:
        return HandWrench(np.zeros(3), np.zeros(3))

    def step(self, t: float, inputs: HandleCompensationInputs) -> HandWrench:
        if not (all_finite(inputs.force_world) and all_finite(inputs.torque_world) and all_finite(inputs.R_world_tool)):
            nan = np.full(3, np.nan)
            return HandWrench(nan, nan.copy())
        F, T = compensate_wrench(
            inputs.force_world, inputs.torque_world, inputs.R_world_tool, self.bias_sensor, self.handle
        )
        return HandWrench(F, T)
