"""The robot's inner loop: a wrist that follows its setpoint through a PD loop, and its encoders.

Beasley & Howe (Fig. 2) assume an existing joint-level controller that positions the wrist
precisely; we model it in Cartesian space as a unit point mass per axis under PD control,
``x'' = w_n^2 (x_sp - x) - 2 zeta w_n x'``, integrated with semi-implicit Euler at the
component's servo rate, and a speed limit. Defaults (assumptions, documented in
``docs/simulation.md``): ``w_n = 2 pi 8 Hz``, ``zeta = 1`` (critically damped),
``max_speed = 0.2 m/s``.

Both are leaf systems (:mod:`trocar.system`):

- :class:`WristPDPlant`: ``step(t, WristInputs) -> WristOutputs``. The one PD wrist block of the
  package: periodic at its servo rate in the simulated diagrams (the flexion, image-guided and demo
  benches), or event-driven with catch-up on the wall clock (``event_driven=True``, bench-sim).
- :class:`WristSensor`: the robot's kinematics reading the wrist with encoder-grade noise,
  ``step(t, WristOutputs) -> WristSensorOutputs``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trocar._contract import freeze_array
from trocar._validation import check_positive, check_vector
from trocar.errors import ValidationError
from trocar.system import GeneratorSnapshot, LeafSystem, Record

#: Event-driven wrist: the most servo steps one call catches up (0.2 s at 1 kHz); the rest of a longer
#: stall is dropped and counted (:attr:`WristPDPlant.dropped_substeps`).
MAX_SUBSTEPS = 200


@dataclass(frozen=True)
class WristInputs(Record):
    """Wrist setpoint, m, world frame."""

    p_wrist_setpoint_world: np.ndarray


@dataclass(frozen=True)
class WristTickInputs(Record):
    """Inputs of the event-driven wrist: the setpoint (m, world) and a clock tick (s) whose only role is to
    trigger a step (its value is not read)."""

    p_wrist_setpoint_world: np.ndarray
    t_tick_s: float = -math.inf


@dataclass(frozen=True)
class WristOutputs(Record):
    """True wrist position and velocity (m, m/s, world frame)."""

    p_wrist_world: np.ndarray
    v_wrist_world: np.ndarray


class WristPDPlant(LeafSystem):
    """Wrist position tracking its setpoint through a critically damped PD loop.

    Two schedules, one plant (the same integration step ``1 / rate_hz``, bitwise the same numbers for the
    same setpoints):

    - periodic (default): a leaf system at ``rate_hz``; each step integrates once under the input's setpoint.
    - ``event_driven=True`` (the wall clock, bench-sim): ``rate_hz`` of the block is ``None`` and its
      inputs are :class:`WristTickInputs` (wire a clock to ``t_tick_s`` so that it steps at each tick,
      and the command source to the setpoint). A step at ``t`` first advances the plant to ``t`` under
      the setpoint in effect (the plant has then made ``floor(t rate_hz) + 1`` steps), then adopts the
      input's setpoint: a zero-order hold of each command from its arrival, whatever the executor's
      lateness. At most ``max_substeps`` steps are made per call; the rest of a longer stall is dropped
      and counted in :attr:`dropped_substeps`.

    A non-finite setpoint propagates into the state (a plant model has no fallback; the safety monitor
    upstream never sends one). ``reset()`` puts the wrist back at rest at its initial position (and the
    event-driven schedule back to its first step).

    Parameters
    ----------
    p_wrist_initial_world : array-like, shape (3,), m
    natural_frequency_hz : float
    damping_ratio : float
    max_speed_m_s : float
    rate_hz : float
        The servo rate: the integration step is ``1 / rate_hz`` (and, periodic, the rate it is stepped at).
    event_driven : bool
        Step on events and catch up to the servo grid (above) instead of periodically.
    max_substeps : int
        Event-driven: the most servo steps one call makes (:data:`MAX_SUBSTEPS`).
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
        event_driven: bool = False,
        max_substeps: int = MAX_SUBSTEPS,
    ):
        self._p0 = check_vector(p_wrist_initial_world, "p_wrist_initial_world").copy()
        self.wn = 2 * np.pi * check_positive(natural_frequency_hz, "natural_frequency_hz")
        self.zeta = check_positive(damping_ratio, "damping_ratio")
        self.max_speed = check_positive(max_speed_m_s, "max_speed_m_s")
        self.servo_rate_hz = check_positive(rate_hz, "rate_hz")
        self.dt = 1.0 / self.servo_rate_hz
        self.event_driven = bool(event_driven)
        self.rate_hz = None if self.event_driven else self.servo_rate_hz
        if int(max_substeps) != max_substeps or max_substeps < 1:
            raise ValidationError(f"Expected max_substeps an integer >= 1, got {max_substeps!r}")
        self.max_substeps = int(max_substeps)
        self.reset()

    def input_type(self) -> type:
        """:class:`WristInputs`, or :class:`WristTickInputs` when event-driven."""
        return WristTickInputs if self.event_driven else WristInputs

    def reset(self) -> None:
        """At rest at the initial position (event-driven: no step made yet, the initial position held)."""
        self.p = self._p0.copy()
        self.v = np.zeros(3)
        self.steps_done = 0
        self.dropped_substeps = 0
        self._setpoint = self._p0.copy()
        self._last = self.initial_output()

    def initial_output(self) -> WristOutputs:
        return WristOutputs(freeze_array(self._p0), freeze_array(np.zeros(3), copy=False))

    def outputs(self) -> WristOutputs:
        """The current state, its arrays handed on without a copy.

        Safe because :meth:`_integrate` never writes into the state arrays it leaves: each step makes new ones
        (``v + a dt``, then the speed limit on that new array, then ``p + v dt``), so the arrays frozen here are
        never changed again, and nothing else holds them writeable.
        """
        return WristOutputs(freeze_array(self.p, copy=False), freeze_array(self.v, copy=False))

    def _integrate(self, p_wrist_setpoint_world: np.ndarray) -> None:
        """One servo step (semi-implicit Euler, then the speed limit), into new state arrays."""
        a = self.wn**2 * (p_wrist_setpoint_world - self.p) - 2 * self.zeta * self.wn * self.v
        self.v = self.v + a * self.dt
        speed = float(np.sqrt(self.v @ self.v))
        if speed > self.max_speed:
            self.v *= self.max_speed / speed
        self.p = self.p + self.v * self.dt

    def step(self, t: float, inputs: WristInputs | WristTickInputs) -> WristOutputs:
        if not self.event_driven:
            self._integrate(inputs.p_wrist_setpoint_world)
            return self.outputs()
        target = math.floor(t * self.servo_rate_hz + 1e-6) + 1
        n = target - self.steps_done
        if n > self.max_substeps:
            self.dropped_substeps += n - self.max_substeps
            n = self.max_substeps
        self.steps_done = max(self.steps_done, target)
        for _ in range(max(0, n)):
            self._integrate(self._setpoint)
        if n > 0:
            self._last = self.outputs()
        self._setpoint = np.array(inputs.p_wrist_setpoint_world, dtype=float)
        return self._last


@dataclass(frozen=True)
class WristSensorOutputs(Record):
    """A timestamped wrist measurement (m, world frame; s)."""

    p_wrist_world: np.ndarray
    t_sample_s: float


class WristSensor(LeafSystem):
    """The robot's kinematics: samples the true wrist position with isotropic Gaussian noise (``noise_m`` rms
    per axis), stamped with the step's time.

    A leaf system itself (it was a ``step(t, ...)`` class wrapped by the demo's block): its only state is its
    generator, saved at construction and put back by ``reset()``. Non-finite true positions propagate into the
    sample (the controller downstream refuses them). Before its first step it reads the initial wrist, at time
    ``-inf``.

    Parameters
    ----------
    rng : numpy.random.Generator
        The noise's source.
    p_wrist_initial_world : array-like, shape (3,), m
        The wrist before the first sample (the initial output).
    noise_m : float
        Noise rms per axis, m (0: exact).
    rate_hz : float
        The rate it samples at (the outer loop's, 100 Hz in the demo).
    """

    Inputs = WristOutputs
    Outputs = WristSensorOutputs
    on_nan = {"*": "propagate", "v_wrist_world": "ignore"}

    def __init__(
        self, rng: np.random.Generator, p_wrist_initial_world, *, noise_m: float = 1e-5, rate_hz: float = 100.0
    ):
        self.rng = rng
        self.noise_m = check_positive(noise_m, "noise_m", allow_zero=True)
        self._p0 = check_vector(p_wrist_initial_world, "p_wrist_initial_world").copy()
        self.rate_hz = check_positive(rate_hz, "rate_hz")
        self._rng0 = GeneratorSnapshot(rng)

    def reset(self) -> None:
        self._rng0.restore()

    def initial_output(self) -> WristSensorOutputs:
        return WristSensorOutputs(self._p0, -np.inf)

    def step(self, t: float, inputs: WristOutputs) -> WristSensorOutputs:
        noise = self.rng.normal(0.0, self.noise_m, 3) if self.noise_m > 0 else np.zeros(3)
        return WristSensorOutputs(inputs.p_wrist_world + noise, t)
