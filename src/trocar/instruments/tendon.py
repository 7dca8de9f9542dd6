"""Tendon-sheath transmission (pure): capstan friction, Hooke compliance, backlash, hysteresis.

Yi, *Home position tuning for endoscopic surgical robots*, section 2.2.1:

- capstan equation ``T2 = T1 exp(mu phi)`` (the tension on the pulled side of a tendon sliding
  over a curved sheath with total bend angle ``phi``);
- Hooke's law ``F = k delta`` for the tendon/sheath elongation;
- hysteresis and backlash from friction and slack.

The transmission is lumped into the motor-angle coordinate (pulley ratio 1): a drive pulley at
``q_motor`` connected to the distal pulley ``q_distal`` through a dead zone (backlash, half
width ``b``) in series with a spring whose stiffness depends on which tendon of the antagonistic
pair carries the load (``k_plus`` when the motor pulls toward +, ``k_minus`` toward -). The
distal pulley is massless (7 g, bearing torque 8e-7 N*m, Yi 4.1.2) and held back by the sheath
friction, a Coulomb element whose breakaway torque is direction dependent (``tau_f_plus``,
``tau_f_minus``). In free sliding the motor therefore leads the distal pulley by
``b + tau_f / k`` in the direction of motion: a rate-independent hysteresis loop whose width
grows with the capstan friction, as measured on tendon-sheath drives (Do, Tjahjowidodo, Lau and
Phee, Mechatronics 2014). Everything here is pure and scalar (called once per physics sub-step).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from trocar.errors import ValidationError

__all__ = [
    "SHEATH_SHAPES",
    "capstan_ratio",
    "capstan_output_tension",
    "sheath_bend_angle",
    "free_sliding_torque",
    "TendonSheath",
    "elastic_torque",
    "distal_equilibrium",
]

SHEATH_SHAPES = ("straight", "half-sine", "sine")


def capstan_ratio(mu: float, phi_rad: float) -> float:
    """``T2 / T1 = exp(mu phi)`` (Yi 2.2.1, capstan equation)."""
    if mu < 0 or phi_rad < 0 or not (math.isfinite(mu) and math.isfinite(phi_rad)):
        raise ValidationError(f"Expected mu >= 0 and phi_rad >= 0, got mu={mu}, phi_rad={phi_rad}")
    return math.exp(mu * phi_rad)


def capstan_output_tension(tension_in_n: float, mu: float, phi_rad: float) -> float:
    """Tension at the far end of a tendon pulled with ``tension_in_n`` (``T1 = T2 exp(-mu phi)``)."""
    return float(tension_in_n) / capstan_ratio(mu, phi_rad)


def sheath_bend_angle(shape: str, samples: int = 20001) -> float:
    """Accumulated bend angle (rad) of the report's sheath shapes (Yi 3.3, Fig. 3.4-3.6).

    The sheath follows ``y = sin(x / 2)`` (half-sine) or ``y = sin(x)`` (sine) for
    ``x in [0, 2 pi]`` scaled isotropically to its 1 m length; ``straight`` is ``y = 0``. The
    accumulated bend angle is the total variation of the tangent angle
    ``theta(x) = atan(y'(x))``, which is scale invariant: 0, ``2 atan(1/2)`` = 53.13 deg and
    ``pi`` = 180 deg. The residual bends of a "straight" sheath (holders, entry) are a
    separate parameter of the test bed.
    """
    if shape not in SHEATH_SHAPES:
        raise ValidationError(f"Expected shape in {SHEATH_SHAPES}, got {shape!r}")
    if shape == "straight":
        return 0.0
    total = 0.0
    prev = None
    for i in range(samples):
        x = 2.0 * math.pi * i / (samples - 1)
        slope = 0.5 * math.cos(0.5 * x) if shape == "half-sine" else math.cos(x)
        th = math.atan(slope)
        if prev is not None:
            total += abs(th - prev)
        prev = th
    return total


def free_sliding_torque(pretension_n: float, radius_m: float, mu: float, phi_rad: float) -> float:
    """Motor torque to slide an unloaded antagonistic tendon pair, ``2 r T0 tanh(mu phi)``.

    Derivation (capstan on both tendons): the pulling tendon has ``T_a`` at the motor and
    ``T_a exp(-mu phi)`` at the free distal pulley, which must equal the distal tension of the
    returning tendon, whose motor-side tension is ``T_a exp(-2 mu phi)``. With the mean motor-side
    tension held at the pretension ``T0``, ``T_a = 2 T0 / (1 + exp(-2 mu phi))`` and the torque
    ``r (T_a - T_a exp(-2 mu phi)) = 2 r T0 tanh(mu phi)``.
    """
    if pretension_n < 0 or radius_m <= 0:
        raise ValidationError(f"Expected pretension_n >= 0 and radius_m > 0, got {pretension_n}, {radius_m}")
    capstan_ratio(mu, phi_rad)
    return 2.0 * radius_m * pretension_n * math.tanh(mu * phi_rad)


@dataclass(frozen=True)
class TendonSheath:
    """Lumped tendon-sheath transmission in motor-angle coordinates.

    Attributes
    ----------
    k_plus_nm_per_rad, k_minus_nm_per_rad : float
        Torsional stiffness seen at the motor when the + (resp. -) tendon carries the load
        (Hooke, ``k = 2 r^2 EA_eff / L`` split by tendon).
    backlash_rad : float
        Half width ``b`` of the dead zone (slack and coupling play).
    tau_f_plus_nm, tau_f_minus_nm : float
        Sheath friction (breakaway = sliding) torque when the distal pulley moves toward + / -.
    """

    k_plus_nm_per_rad: float
    k_minus_nm_per_rad: float
    backlash_rad: float
    tau_f_plus_nm: float
    tau_f_minus_nm: float

    def __post_init__(self) -> None:
        for name in ("k_plus_nm_per_rad", "k_minus_nm_per_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValidationError(f"Expected {name} > 0, got {v}")
        for name in ("backlash_rad", "tau_f_plus_nm", "tau_f_minus_nm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValidationError(f"Expected {name} >= 0, got {v}")

    def lag_rad(self, direction: int) -> float:
        """Steady lead of the motor over the distal pulley in free sliding, ``b + tau_f / k``."""
        if direction > 0:
            return self.backlash_rad + self.tau_f_plus_nm / self.k_plus_nm_per_rad
        return self.backlash_rad + self.tau_f_minus_nm / self.k_minus_nm_per_rad


def elastic_torque(ts: TendonSheath, deflection_rad: float) -> float:
    """Torque transmitted for a deflection ``q_motor - q_distal`` (backlash then Hooke)."""
    b = ts.backlash_rad
    if deflection_rad > b:
        return ts.k_plus_nm_per_rad * (deflection_rad - b)
    if deflection_rad < -b:
        return ts.k_minus_nm_per_rad * (deflection_rad + b)
    return 0.0


def _wall_torque(q: float, lo: float, hi: float, kw: float) -> float:
    if q > hi:
        return kw * (q - hi)
    if q < lo:
        return kw * (q - lo)
    return 0.0


def distal_equilibrium(
    ts: TendonSheath,
    q_motor: float,
    q_distal: float,
    wall_lo: float = -math.inf,
    wall_hi: float = math.inf,
    wall_stiffness: float = 0.0,
) -> tuple[float, float]:
    """Quasi-static update of the distal pulley for a new motor angle.

    The distal pulley sticks while the net torque on it (transmitted minus wall reaction) lies
    within the friction band ``[-tau_f_minus, tau_f_plus]``; otherwise it slides to the angle
    where the net torque equals the band edge (an elasto-plastic, rate-independent model; the
    walls are linear springs of stiffness ``wall_stiffness`` beyond ``wall_lo``/``wall_hi``).

    Returns
    -------
    q_distal : float
        New distal angle (rad).
    torque_motor_nm : float
        Torque the transmission loads the motor with (positive resists + motion).
    """
    b = ts.backlash_rad
    net = elastic_torque(ts, q_motor - q_distal) - _wall_torque(q_distal, wall_lo, wall_hi, wall_stiffness)
    if net > ts.tau_f_plus_nm:
        k = ts.k_plus_nm_per_rad
        tf = ts.tau_f_plus_nm
        q = q_motor - b - tf / k
        if q > wall_hi:
            q = (k * (q_motor - b) - tf + wall_stiffness * wall_hi) / (k + wall_stiffness)
        elif q < wall_lo:
            q = (k * (q_motor - b) - tf + wall_stiffness * wall_lo) / (k + wall_stiffness)
        q_distal = q
    elif net < -ts.tau_f_minus_nm:
        k = ts.k_minus_nm_per_rad
        tf = ts.tau_f_minus_nm
        q = q_motor + b + tf / k
        if q > wall_hi:
            q = (k * (q_motor + b) + tf + wall_stiffness * wall_hi) / (k + wall_stiffness)
        elif q < wall_lo:
            q = (k * (q_motor + b) + tf + wall_stiffness * wall_lo) / (k + wall_stiffness)
        q_distal = q
    return q_distal, elastic_torque(ts, q_motor - q_distal)
