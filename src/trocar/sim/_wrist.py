"""The robot's inner loop: a wrist that follows its setpoint through a PD loop.

Beasley & Howe (Fig. 2) assume an existing joint-level controller that positions the wrist
precisely; we model it in Cartesian space as a unit point mass per axis under PD control,
``x'' = w_n^2 (x_sp - x) - 2 zeta w_n x'``, integrated with semi-implicit Euler at the
component's rate, and a speed limit. Defaults (assumptions, documented in
``docs/simulation.md``): ``w_n = 2 pi 8 Hz``, ``zeta = 1`` (critically damped),
``max_speed = 0.2 m/s``.

:class:`WristPDPlant` is a leaf system (:mod:`trocar.system`): ``step(t, WristInputs) -> WristOutputs``
at its declared rate (the integration step is ``1 / rate_hz``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trocar._validation import check_positive, check_vector
from trocar.system import LeafSystem, Record

__all__ = ["WristInputs", "WristOutputs", "WristPDPlant", "WristSensor", "WristSensorOutputs"]


@dataclass(frozen=True)
class WristInputs(Record):
    """Wrist setpoint, m, world frame."""

    p_wrist_setpoint_world: np.ndarray


@dataclass(frozen=True)
class WristOutputs(Record):
    """True wrist position and velocity (m, m/s, world frame)."""

    p_wrist_world: np.ndarray
    v_wrist_world: np.ndarray


def _frozen_copy(a: np.ndarray) -> np.ndarray:
    a = a.copy()
    a.flags.writeable = False
    return a


class WristPDPlant(LeafSystem):
    """Wrist position tracking its setpoint through a critically damped PD loop.

    A periodic leaf system at ``rate_hz``. A non-finite setpoint propagates into the state (a plant
    model has no fallback; the safety monitor upstream never sends one). ``reset()`` puts the wrist back
    at rest at its initial position.

    Parameters
    ----------
    p_wrist_initial_world : array-like, shape (3,), m
    natural_frequency_hz : float
    damping_ratio : float
    max_speed_m_s : float
    rate_hz : float
        The rate the loop steps this component at (integration step ``1 / rate_hz``).
    """

    Inputs = WristInputs
    Outputs = WristOutputs

    def __init__(
        self,
        p_wrist_initial_world,
        *,
        natural_frequency_hz: float = 8.0,
        damping_ratio: float = 1.0,
        max_speed_m_s: float = 0.2,
        rate_hz: float = 1000.0,
    ):
        self._p0 = check_vector(p_wrist_initial_world, "p_wrist_initial_world").copy()
        self.p = self._p0.copy()
        self.v = np.zeros(3)
        self.wn = 2 * np.pi * check_positive(natural_frequency_hz, "natural_frequency_hz")
        self.zeta = check_positive(damping_ratio, "damping_ratio")
        self.max_speed = check_positive(max_speed_m_s, "max_speed_m_s")
        self.rate_hz = check_positive(rate_hz, "rate_hz")
        self.dt = 1.0 / self.rate_hz

    def reset(self) -> None:
        """At rest at the initial position."""
        self.p = self._p0.copy()
        self.v = np.zeros(3)

    def initial_output(self) -> WristOutputs:
        return WristOutputs(_frozen_copy(self._p0), _frozen_copy(np.zeros(3)))

    def outputs(self) -> WristOutputs:
        """The current state (read-only copies)."""
        return WristOutputs(_frozen_copy(self.p), _frozen_copy(self.v))

    def step(self, t: float, inputs: WristInputs) -> WristOutputs:
        a = self.wn**2 * (inputs.p_wrist_setpoint_world - self.p) - 2 * self.zeta * self.wn * self.v
        self.v = self.v + a * self.dt
        speed = float(np.sqrt(self.v @ self.v))
        if speed > self.max_speed:
            self.v *= self.max_speed / speed
        self.p = self.p + self.v * self.dt
        return self.outputs()


@dataclass(frozen=True)
class WristSensorOutputs:
    """A timestamped wrist measurement (m, world frame)."""

    p_wrist_world: np.ndarray
    t_sample_s: float


class WristSensor:
    """Samples the true wrist position with isotropic Gaussian noise (``noise_m`` rms per axis)."""

    def __init__(self, rng: np.random.Generator, *, noise_m: float = 1e-5):
        self.rng = rng
        self.noise_m = check_positive(noise_m, "noise_m", allow_zero=True)

    def step(self, t: float, inputs: WristOutputs) -> WristSensorOutputs:
        noise = self.rng.normal(0.0, self.noise_m, 3) if self.noise_m > 0 else np.zeros(3)
        return WristSensorOutputs(inputs.p_wrist_world + noise, t)
