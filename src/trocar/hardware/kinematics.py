"""Kinematics objects for :class:`~trocar.bench.DynamixelRobot`, and the documented example.

A kinematics object maps joint positions to the tool pose and back; any object with these members
works (``--kinematics module:attribute`` names one, :func:`load_kinematics` loads it):

- ``joint_names`` : tuple of str (its length is the number of joints);
- ``joint_limits_rad`` : array (n, 2) of [low, high] per joint, or None;
- ``forward(q_rad) -> T_world_tool`` : (n,) -> (4, 4), m;
- ``inverse(T_world_tool, q_seed_rad) -> q_rad`` : the joint positions reaching the pose's position
  (and orientation, for a 6-joint arm), the solution nearest ``q_seed_rad``; raises
  :class:`~trocar.errors.ValidationError` for an unreachable pose.

The example, :data:`EXAMPLE_ARM` (``trocar.hardware.kinematics:EXAMPLE_ARM``), is the classic
yaw-pitch-pitch (anthropomorphic) arm of three MX-106: a base yaw ``q1`` about world z, a
shoulder pitch ``q2`` and an elbow pitch ``q3``, links ``l1``, ``l2`` from a shoulder at height
``h``. With ``r = l1 cos q2 + l2 cos(q2 + q3)``:

    p = [r cos q1, r sin q1, h + l1 sin q2 + l2 sin(q2 + q3)]

and the tool frame's x axis along the forearm: ``R = Rz(q1) Ry(-(q2 + q3))``. Three joints
position the tool point; its orientation follows from them, so :meth:`ElbowArm.inverse` uses the
pose's position only (a 3-DOF arm cannot honour an arbitrary orientation). Inverse (law of
cosines): ``q1 = atan2(y, x)``, ``D = (r^2 + z'^2 - l1^2 - l2^2) / (2 l1 l2)``, ``q3 = +-acos D``,
``q2 = atan2(z', r) - atan2(l2 sin q3, l1 + l2 cos q3)`` with ``z' = z - h``; the elbow branch
nearer the seed is taken. Lengths (assumption): 0.10 m and 0.08 m, shoulder 0.05 m above the base;
joint limits +-50 deg (inside the +-52.7 deg channel walls of the sensorless-homing test bed, Yi
Fig. 3.7, that each joint of the emulated chain has).
"""

from __future__ import annotations

import importlib
import math

import numpy as np

from trocar.errors import ValidationError
from trocar.geometry import check_array, check_positive

__all__ = ["EXAMPLE_ARM", "ElbowArm", "check_kinematics", "load_kinematics"]


class ElbowArm:
    """Yaw-pitch-pitch arm (see the module docstring for the equations).

    Parameters
    ----------
    l1_m, l2_m : float
        Upper-arm and forearm lengths, m.
    shoulder_height_m : float
        Height of the shoulder axis above the world origin, m.
    joint_limit_deg : float
        Symmetric limit of every joint, deg.
    """

    joint_names = ("yaw", "shoulder", "elbow")

    def __init__(
        self, l1_m: float = 0.10, l2_m: float = 0.08, shoulder_height_m: float = 0.05, joint_limit_deg: float = 50.0
    ):
        self.l1 = check_positive(l1_m, "l1_m")
        self.l2 = check_positive(l2_m, "l2_m")
        self.h = float(shoulder_height_m)
        lim = math.radians(check_positive(joint_limit_deg, "joint_limit_deg"))
        self.joint_limits_rad = np.array([[-lim, lim]] * 3)

    def forward(self, q_rad) -> np.ndarray:
        q1, q2, q3 = check_array(q_rad, "q_rad", (3,))
        r = self.l1 * math.cos(q2) + self.l2 * math.cos(q2 + q3)
        z = self.h + self.l1 * math.sin(q2) + self.l2 * math.sin(q2 + q3)
        c1, s1 = math.cos(q1), math.sin(q1)
        a = -(q2 + q3)
        ca, sa = math.cos(a), math.sin(a)
        Rz = np.array([[c1, -s1, 0.0], [s1, c1, 0.0], [0.0, 0.0, 1.0]])
        Ry = np.array([[ca, 0.0, sa], [0.0, 1.0, 0.0], [-sa, 0.0, ca]])
        T = np.eye(4)
        T[:3, :3] = Rz @ Ry
        T[:3, 3] = [r * c1, r * s1, z]
        return T

    def inverse(self, T_world_tool, q_seed_rad=None) -> np.ndarray:
        T = check_array(T_world_tool, "T_world_tool", (4, 4))
        seed = np.zeros(3) if q_seed_rad is None else check_array(q_seed_rad, "q_seed_rad", (3,))
        x, y, z = T[:3, 3]
        r = math.hypot(x, y)
        if r < 1e-9:
            raise ValidationError(
                f"Expected a tool position off the yaw axis (|(x, y)| > 1e-9 m), got {T[:3, 3].tolist()}"
            )
        zp = z - self.h
        D = (r * r + zp * zp - self.l1**2 - self.l2**2) / (2.0 * self.l1 * self.l2)
        if not -1.0 <= D <= 1.0:
            reach = (abs(self.l1 - self.l2), self.l1 + self.l2)
            raise ValidationError(
                f"Expected a tool position within the arm's reach ({reach[0]:.3f}-{reach[1]:.3f} m from the "
                f"shoulder), got {T[:3, 3].tolist()} at {math.hypot(r, zp):.4f} m"
            )
        q1 = math.atan2(y, x)
        best = None
        for sign in (1.0, -1.0):
            q3 = sign * math.acos(D)
            q2 = math.atan2(zp, r) - math.atan2(self.l2 * math.sin(q3), self.l1 + self.l2 * math.cos(q3))
            q = np.array([q1, q2, q3])
            d = float(np.max(np.abs(q - seed)))
            if best is None or d < best[0]:
                best = (d, q)
        return best[1]


#: The example kinematics: ``--kinematics trocar.hardware.kinematics:EXAMPLE_ARM``.
EXAMPLE_ARM = ElbowArm()


def check_kinematics(kin, what: str = "kinematics") -> object:
    """``kin`` if it has ``joint_names``, ``forward`` and ``inverse``; else a ValidationError naming what is missing."""
    missing = [m for m in ("joint_names", "forward", "inverse") if not hasattr(kin, m)]
    if missing:
        raise ValidationError(
            f"Expected {what} to have joint_names, forward(q) and inverse(T, q_seed), got {kin!r} without "
            f"{', '.join(missing)}"
        )
    return kin


def load_kinematics(spec: str) -> object:
    """The kinematics object named ``module:attribute`` (a class is instantiated without arguments)."""
    text = str(spec)
    mod, sep, attr = text.partition(":")
    if not sep or not mod or not attr:
        raise ValidationError(
            f"Expected --kinematics as module:attribute (e.g. trocar.hardware.kinematics:EXAMPLE_ARM), got {spec!r}"
        )
    try:
        obj = importlib.import_module(mod)
    except ImportError as exc:
        raise ValidationError(f"Expected --kinematics module {mod!r} to be importable, got {exc}") from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValidationError(f"Expected --kinematics attribute {attr!r} in module {mod!r}, got none")
        obj = getattr(obj, part)
    if isinstance(obj, type):
        obj = obj()
    return check_kinematics(obj, f"--kinematics {spec}")
