"""Hannaford & Ryu's passivity observer at the port of the rendered virtual wall.

The wall is a one-port: the device's joints move it (``q``, rad) and it pushes back with the joint torques it
renders (``tau``, N*m). Over the sample from ``k - 1`` to ``k`` the torque held at the port is the one computed at
``k - 1`` (zero-order hold), so the work the wall does on the device is ``tau(k-1) . (q(k) - q(k-1))`` and the
energy *into* the wall, Hannaford & Ryu's ``E_obs(n) = dT sum_k f(k) v(k)`` in joint space with
``v(k) = (q(k) - q(k-1)) / dT``, is::

    E(n) = - sum_{k=1..n} tau(k-1) . (q(k) - q(k-1))        (J)

A passive wall never returns more than it received: ``E(n) >= 0`` for all ``n``. A sampled spring, a delay
between the encoders and the torques, or a stiff wall against little friction make it active (``E`` falls below
zero): the observer says so, in simulated time and live, from what is seen at the port alone (Hannaford, B. and
Ryu, J.-H., "Time-domain passivity control of haptic interfaces", IEEE Trans. Robotics and Automation 18(1),
2002, eq. (4)). In simulated time ``E`` is ``-wall_energy_out_j`` of the plant sampled at the encoders; live, the
port is ``trocar live``'s end of the wire, one network round trip from the device.

:func:`observed_energy` is the series form (a logged run); :class:`PassivityObserver` the block, once per sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trocar.errors import ValidationError
from trocar.system import LeafSystem, Record, check_rate

__all__ = ["PassivityInputs", "PassivityEnergy", "PassivityObserver", "observed_energy"]


def observed_energy(q_rad, tau_nm) -> np.ndarray:
    """``E(n)`` (J) of every sample of a logged run: ``q_rad`` and ``tau_nm`` of shape (n, 3), ``tau[k]`` the
    torque computed from ``q[k]``; ``E[0] = 0``. A non-finite row contributes nothing (its interval and the next)."""
    q = np.asarray(q_rad, dtype=float)
    tau = np.asarray(tau_nm, dtype=float)
    if q.ndim != 2 or q.shape != tau.shape or q.shape[0] < 1:
        raise ValidationError(f"Expected q_rad and tau_nm of one shape (n >= 1, joints), got {q.shape} and {tau.shape}")
    dW = -np.einsum("ij,ij->i", tau[:-1], q[1:] - q[:-1])
    dW = np.where(np.isfinite(dW), dW, 0.0)
    return np.concatenate([[0.0], np.cumsum(dW)])


@dataclass(frozen=True)
class PassivityInputs(Record):
    """The port's variables at one sample: the encoder readings (rad) and the torques rendered from them (N*m)."""

    q_encoder_rad: np.ndarray
    tau_nm: np.ndarray


@dataclass(frozen=True)
class PassivityEnergy(Record):
    """``energy_in_j``: ``E(n)``, the energy into the wall since the start (J; below zero: the wall was active);
    ``energy_step_j``: this sample's part, ``E(n) - E(n-1)``; ``energy_min_j``: the least ``E`` so far."""

    energy_in_j: float
    energy_step_j: float
    energy_min_j: float


class PassivityObserver(LeafSystem):
    """The observer as a block: each step adds ``-tau(k-1) . (q(k) - q(k-1))`` to ``E`` (module docstring).

    Parameters
    ----------
    rate_hz : float or None
        The renderer's rate (periodic, simulated time) or None (event-driven: once per rendered sample, live).

    A non-finite reading adds nothing and is not kept (the next finite one pairs with the last finite one).
    ``reset()`` returns to ``E = 0`` with no previous sample.
    """

    Inputs = PassivityInputs
    Outputs = PassivityEnergy
    on_nan = "fallback"  # a non-finite reading: no energy added

    def __init__(self, rate_hz: float | None = None) -> None:
        self.rate_hz = check_rate(rate_hz)
        self.reset()

    def initial_output(self) -> PassivityEnergy:
        return PassivityEnergy(0.0, 0.0, 0.0)

    def reset(self) -> None:
        self._q_prev: list[float] | None = None
        self._tau_prev: list[float] | None = None
        self._energy_j = 0.0
        self._min_j = 0.0

    def step(self, t: float, inputs: PassivityInputs) -> PassivityEnergy:
        q = inputs.q_encoder_rad.tolist()  # three joints: Python floats beat numpy's per-call cost
        tau = inputs.tau_nm.tolist()
        if not all(x == x and abs(x) != float("inf") for x in q + tau):
            return PassivityEnergy(self._energy_j, 0.0, self._min_j)
        d = 0.0
        if self._q_prev is not None:
            for a, b, f in zip(q, self._q_prev, self._tau_prev):
                d -= f * (a - b)
        self._q_prev, self._tau_prev = q, tau
        self._energy_j += d
        self._min_j = min(self._min_j, self._energy_j)
        return PassivityEnergy(self._energy_j, d, self._min_j)
