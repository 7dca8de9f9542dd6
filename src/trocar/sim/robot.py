"""The simulated wrist as a robot: the bench's PD plant advancing on a clock.

:class:`~trocar.sim._wrist.WristPDPlant` (the robot's inner loop of Beasley & Howe Fig. 2: a
critically damped PD loop with a speed limit, ``docs/simulation.md``) is integrated at its rate
up to the clock's present each time the robot is read or commanded, so it advances with the wall
clock in a live run and with a fake clock in a test (deterministic). Three prismatic joints are
the wrist's world x, y, z (a Cartesian gantry).

Assumptions: the plant models the wrist's position only, so the orientation of ``measured_cp``
is the orientation last commanded (ideal orientation tracking; identity at start). No
measurement noise unless ``noise_m`` and ``rng`` are given.
"""

from __future__ import annotations

import math

import numpy as np

from trocar.geometry import check_positive, check_vector
from trocar.sim._wrist import WristInputs, WristPDPlant
from trocar.system._robot import Robot
from trocar.system._robot_values import JointState, StampedPose

__all__ = ["SimulatedWristRobot"]


class SimulatedWristRobot(Robot):
    """The PD wrist plant behind the CRTK interface.

    Parameters
    ----------
    p_wrist_initial_world : array-like, shape (3,), m
    clock, sleep : see :class:`~trocar.system.Robot` (a fake clock makes a run deterministic)
    rate_hz : float
        Integration rate of the plant (default 1000 Hz, as the flexion bench's inner loop).
    natural_frequency_hz, damping_ratio, max_speed_m_s : float
        The plant's PD loop (defaults of :class:`~trocar.sim._wrist.WristPDPlant`: 8 Hz, 1, 0.2 m/s).
    noise_m : float
        Measurement noise per axis, rms (default 0; needs ``rng``).
    rng : numpy.random.Generator, optional
    max_catch_up_s : float
        Longest interval integrated at once (default 1 s): after a longer gap (a debugger, a
        stalled host) the plant jumps the rest, so a read never takes unbounded time.
    """

    joint_names = ("x", "y", "z")
    joint_units = ("m", "m", "m")

    def __init__(
        self,
        p_wrist_initial_world=(0.0, 0.0, 0.0),
        *,
        clock=None,
        sleep=None,
        rate_hz: float = 1000.0,
        natural_frequency_hz: float = 8.0,
        damping_ratio: float = 1.0,
        max_speed_m_s: float = 0.2,
        noise_m: float = 0.0,
        rng: np.random.Generator | None = None,
        max_catch_up_s: float = 1.0,
        **kwargs,
    ):
        super().__init__("sim", clock=clock, sleep=sleep, **kwargs)
        p0 = check_vector(p_wrist_initial_world, "p_wrist_initial_world").copy()
        self.rate_hz = check_positive(rate_hz, "rate_hz")
        self.plant = WristPDPlant(
            p0,
            natural_frequency_hz=natural_frequency_hz,
            damping_ratio=damping_ratio,
            max_speed_m_s=max_speed_m_s,
            rate_hz=self.rate_hz,
        )
        self.noise_m = check_positive(noise_m, "noise_m", allow_zero=True)
        if self.noise_m > 0 and rng is None:
            from trocar.errors import ValidationError

            raise ValidationError("Expected rng (a numpy.random.Generator) with noise_m > 0, got None")
        self.rng = rng
        self.max_catch_up_s = check_positive(max_catch_up_s, "max_catch_up_s")
        self._target = p0.copy()
        self._R = np.eye(3)
        self._t_plant = self._t_origin = float(self._clock())
        self._n_steps = 0
        self._measured = self._sample()

    def _sample(self) -> tuple[float, np.ndarray, np.ndarray]:
        p = self.plant.p.copy()
        if self.noise_m > 0:
            p = p + self.rng.normal(0.0, self.noise_m, 3)
        return self._t_plant, p, self.plant.v.copy()

    def _refresh(self) -> None:
        # steps counted from an origin (not by accumulating dt), so rounding never loses a step
        now = float(self._clock())
        if now - self._t_plant > self.max_catch_up_s:  # integrate the last max_catch_up_s only
            self._t_origin, self._n_steps = now - self.max_catch_up_s, 0
        due = int(math.floor((now - self._t_origin) * self.rate_hz + 1e-6))
        n = due - self._n_steps
        if n <= 0:
            return
        u = WristInputs(self._target)
        for _ in range(n):
            self.plant.step(self._t_plant, u)
        self._n_steps = due
        self._t_plant = self._t_origin + due / self.rate_hz
        self._measured = self._sample()

    def _pose(self, p: np.ndarray) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self._R
        T[:3, 3] = p
        return T

    def _measured_cp(self) -> StampedPose:
        t, p, _ = self._measured
        return StampedPose(t, self._pose(p))

    def _measured_js(self) -> JointState:
        t, p, v = self._measured
        return JointState(t, p, v, np.full(3, np.nan))

    def _send_cp(self, T: np.ndarray) -> None:
        self._target = T[:3, 3].copy()
        self._R = T[:3, :3].copy()

    def _send_jp(self, q: np.ndarray) -> None:
        self._target = q.copy()
        self._setpoint_cp = StampedPose(self._clock(), self._pose(q))

    def _reached_jp(self, q_goal: np.ndarray) -> bool:
        t, p, _ = self._measured
        return float(np.max(np.abs(p - q_goal))) <= self.position_tolerance_m

    def _enable(self) -> None:
        self._hold("enable")

    def _hold(self, kind: str) -> None:
        """Hold where the wrist is now: the PD setpoint becomes the present position (the plant
        stops, critically damped, within its braking distance)."""
        self._refresh()
        self._target = self.plant.p.copy()
        self._setpoint_cp = StampedPose(self._clock(), self._pose(self._target))
        nan = np.full(3, np.nan)
        self._setpoint_js = JointState(self._setpoint_cp.t_s, self._target.copy(), nan, nan)

    @property
    def p_wrist_true_world(self) -> np.ndarray:
        """The plant's true position (m; for tests and evaluation, not a measurement)."""
        return self.plant.p.copy()
