"""Desired workspace (Table 1) and isotropy maps (Fig. 7) of the haptic interface."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trocar._validation import check_positive
from trocar.devices.haptic._kinematics import (
    HapticInterface,
    rotation_condition_number,
    rotation_jacobian_det,
    tool_axis,
)
from trocar.errors import ValidationError


@dataclass(frozen=True)
class DesiredWorkspace:
    """The desired range of motion and handle loads of Table 1.

    Angles are total ranges centred on the home pose (pitch 120 deg means q1 in +-60 deg).
    Loads are the maxima the interface must render at the handle.

    Attributes
    ----------
    pitch_range_deg, yaw_range_deg, roll_range_deg, grasp_range_deg : float
    insertion_stroke_m : float
    pitch_moment_nm, yaw_moment_nm, roll_moment_nm : float
        Required handle moments (Table 1: 5, 5, 1 N*m).
    insertion_force_n, grasp_force_n : float
        Required insertion and grasping forces (Table 1: 30 N, 15 N).
    shape : {"square", "cone"}
        How pitch and yaw combine: ``"square"`` is the joint-space square
        ``|q1|, |q2| <= range / 2`` (the paper's Fig. 7 axes); ``"cone"`` limits the tool's
        tilt from the home axis to ``range / 2``.
    """

    pitch_range_deg: float = 120.0
    yaw_range_deg: float = 120.0
    insertion_stroke_m: float = 0.200
    roll_range_deg: float = 280.0
    grasp_range_deg: float = 20.0
    pitch_moment_nm: float = 5.0
    yaw_moment_nm: float = 5.0
    insertion_force_n: float = 30.0
    roll_moment_nm: float = 1.0
    grasp_force_n: float = 15.0
    shape: str = "square"

    def __post_init__(self):
        for name in ("pitch_range_deg", "yaw_range_deg", "insertion_stroke_m", "roll_range_deg", "grasp_range_deg"):
            check_positive(getattr(self, name), name)
        if self.pitch_range_deg >= 180.0 or self.yaw_range_deg >= 180.0:
            raise ValidationError(
                "Expected pitch/yaw ranges < 180 deg (the gimbal is singular at +-90 deg), got "
                f"{self.pitch_range_deg}, {self.yaw_range_deg}"
            )
        if self.shape not in ("square", "cone"):
            raise ValidationError(f"Expected shape in {{'square', 'cone'}}, got {self.shape!r}")

    @property
    def q1_limit_rad(self) -> float:
        return np.deg2rad(self.pitch_range_deg / 2.0)

    @property
    def q2_limit_rad(self) -> float:
        return np.deg2rad(self.yaw_range_deg / 2.0)

    @property
    def handle_moments_nm(self) -> np.ndarray:
        """``(m_x, m_y, m_z)`` of the tool frame: pitch, yaw and roll moments (Table 1)."""
        return np.array([self.pitch_moment_nm, self.yaw_moment_nm, self.roll_moment_nm])

    def grid(self, step_deg: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Pitch/yaw grid ``(Q1, Q2)`` in rad, ``indexing="ij"``, at ``step_deg`` (ends included).

        For ``shape="cone"`` points outside the cone are kept in the grid; use :meth:`contains`.
        """
        check_positive(step_deg, "step_deg")
        n1 = int(np.floor(self.pitch_range_deg / 2.0 / step_deg + 1e-9))
        n2 = int(np.floor(self.yaw_range_deg / 2.0 / step_deg + 1e-9))
        g1 = np.deg2rad(np.arange(-n1, n1 + 1) * step_deg)
        g2 = np.deg2rad(np.arange(-n2, n2 + 1) * step_deg)
        return np.meshgrid(g1, g2, indexing="ij")

    def contains(self, q1, q2) -> np.ndarray:
        """Mask of pitch/yaw pairs (rad) inside the desired workspace."""
        q1 = np.asarray(q1, float)
        q2 = np.asarray(q2, float)
        tol = 1e-12
        if self.shape == "square":
            return (np.abs(q1) <= self.q1_limit_rad + tol) & (np.abs(q2) <= self.q2_limit_rad + tol)
        tilt = np.arccos(np.clip(tool_axis(q1, q2)[..., 2], -1.0, 1.0))
        return tilt <= min(self.q1_limit_rad, self.q2_limit_rad) + tol

    def device(self, **kwargs) -> HapticInterface:
        """A :class:`HapticInterface` whose joint limits are this workspace's ranges."""
        from trocar.devices.haptic._kinematics import JointLimits

        r3 = np.deg2rad(self.roll_range_deg / 2.0)
        limits = JointLimits(
            (-self.q1_limit_rad, self.q1_limit_rad), (-self.q2_limit_rad, self.q2_limit_rad), (-r3, r3)
        )
        return HapticInterface(joint_limits=limits, **kwargs)


#: Table 1 of the paper.
TABLE1_WORKSPACE = DesiredWorkspace()


@dataclass(frozen=True)
class ConditionMap:
    """Condition number over a pitch/yaw grid (Fig. 7).

    Attributes
    ----------
    q1_deg, q2_deg : ndarray, shape (n1,), (n2,)
    kappa : ndarray, shape (n1, n2)
        Eq. (17) of the rotational block (inf at singular points, NaN outside a cone workspace).
    det : ndarray, shape (n1, n2)
        ``det J3`` (eq. (16) / r).
    """

    q1_deg: np.ndarray
    q2_deg: np.ndarray
    kappa: np.ndarray
    det: np.ndarray

    @property
    def n_poses(self) -> int:
        return int(np.isfinite(self.kappa).sum() + np.isinf(self.kappa).sum())

    @property
    def max_kappa(self) -> float:
        return float(np.nanmax(self.kappa))

    @property
    def argmax_deg(self) -> tuple[float, float]:
        """(q1, q2) in deg of the first grid point where kappa is largest."""
        i, j = np.unravel_index(np.nanargmax(self.kappa), self.kappa.shape)
        return float(self.q1_deg[i]), float(self.q2_deg[j])


def condition_number_map(workspace: DesiredWorkspace = TABLE1_WORKSPACE, step_deg: float = 1.0) -> ConditionMap:
    """Condition-number map over the workspace at ``step_deg`` (Fig. 7).

    Roll does not enter (the rotational block factors as an orthogonal matrix of ``q3`` times
    ``K(q1, q2)``), so the paper's "q3 = 0" map is the map for every roll.
    """
    Q1, Q2 = workspace.grid(step_deg)
    kappa = rotation_condition_number(Q1, Q2)
    det = rotation_jacobian_det(Q1, Q2)
    if workspace.shape == "cone":
        inside = workspace.contains(Q1, Q2)
        kappa = np.where(inside, kappa, np.nan)
        det = np.where(inside, det, np.nan)
    return ConditionMap(np.rad2deg(Q1[:, 0]), np.rad2deg(Q2[0, :]), kappa, det)


def singular_points_inside(
    workspace: DesiredWorkspace = TABLE1_WORKSPACE, step_deg: float = 1.0, tol: float = 1e-9
) -> int:
    """Number of grid poses inside the workspace where ``|det J3| <= tol`` (eq. (16)).

    The singular set is ``q1 = +-90 deg`` or ``q2 = +-90 deg``; a workspace with ranges below
    180 deg holds none. The grid is checked, not assumed.
    """
    Q1, Q2 = workspace.grid(step_deg)
    inside = workspace.contains(Q1, Q2)
    det = rotation_jacobian_det(Q1, Q2)
    return int(np.count_nonzero(inside & (np.abs(det) <= tol)))


def max_condition_by_shape(half_ranges_deg=(45.0, 60.0), step_deg: float = 1.0) -> list[dict]:
    """Largest condition number over several workspace shapes, to set beside the paper's "about 2".

    Returns
    -------
    list of dict
        One row per (shape, half range): ``shape``, ``half_range_deg``, ``max_kappa``,
        ``at_q1_deg``, ``at_q2_deg``, ``kappa_at_corner`` (square only, else NaN),
        ``kappa_pitch_edge`` (q1 = +-half, q2 = 0) and ``kappa_yaw_edge`` (q1 = 0, q2 = +-half).
    """
    rows = []
    for half in half_ranges_deg:
        for shape in ("square", "cone"):
            ws = DesiredWorkspace(pitch_range_deg=2 * half, yaw_range_deg=2 * half, shape=shape)
            cm = condition_number_map(ws, step_deg)
            a = np.deg2rad(half)
            rows.append(
                {
                    "shape": shape,
                    "half_range_deg": float(half),
                    "max_kappa": cm.max_kappa,
                    "at_q1_deg": cm.argmax_deg[0],
                    "at_q2_deg": cm.argmax_deg[1],
                    "kappa_at_corner": float(rotation_condition_number(a, a)) if shape == "square" else float("nan"),
                    "kappa_pitch_edge": float(rotation_condition_number(a, 0.0)),
                    "kappa_yaw_edge": float(rotation_condition_number(0.0, a)),
                }
            )
    return rows
