"""The synthetic operator of the cooperative bench and its wrench record.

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

from dataclasses import dataclass

import numpy as np

from trocar._validation import check_positive
from trocar.geometry import matrix_from_rotation_vector
from trocar.system import GeneratorSnapshot, LeafSystem, Record, check_finite

__all__ = ["OperatorParams", "OperatorView", "HandWrench", "SyntheticOperator"]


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
class OperatorView(Record):
    """What the operator sees: the true tool pose and the task goal.

    ``a_goal_world`` is the target tool axis (alignment); ``None`` means no torque intent.
    """

    p_tip_world: np.ndarray
    z_tool_world: np.ndarray
    p_goal_world: np.ndarray
    a_goal_world: np.ndarray | None = None


@dataclass(frozen=True)
class HandWrench(Record):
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

    Inputs = OperatorView
    Outputs = HandWrench
    on_nan = "raise"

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

    def initial_output(self) -> HandWrench:
        return HandWrench(np.zeros(3), np.zeros(3))

    def step(self, t: float, inputs: OperatorView) -> HandWrench:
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
        return HandWrench(F, tau)
