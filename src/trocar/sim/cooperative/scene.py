"""The tasks and phantoms of the eye testbed (Hager et al. V-B): surfaces, initial conditions, the goal over time."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trocar._validation import check_positive
from trocar.control.fixtures import PlaneSurface, SphereSurface, alignment_error
from trocar.errors import ValidationError
from trocar.geometry import Plane, matrix_from_rotation_vector
from trocar.system import LeafSystem, Record, check_finite

__all__ = ["TASKS", "SURFACES", "TaskScene", "make_surface", "make_scene", "GoalInputs", "GoalOutputs", "TaskGoal"]

TASKS = ("surface_following", "alignment", "targeting")
SURFACES = ("plane", "concave")


def make_surface(kind: str):
    """The two phantoms of V-B: a slanted plane and a concave cap (15 cm across).

    - ``"plane"``: through the origin, slanted 30 deg about world x (assumption; the paper
      gives no angle), normal toward the camera above.
    - ``"concave"``: the inside of a sphere of radius 75 mm (15 cm diameter) with its lowest
      point at the origin, open upward; domain the lower hemisphere.
    """
    if kind == "plane":
        a = np.radians(30.0)
        return PlaneSurface(Plane(np.array([0.0, -np.sin(a), np.cos(a)]), 0.0))
    if kind == "concave":
        R = 0.075
        return SphereSurface(
            np.array([0.0, 0.0, R]), R, concave=True, axis=np.array([0.0, 0.0, -1.0]), max_angle_rad=np.pi / 2
        )
    raise ValidationError(f"Expected surface kind in {SURFACES}, got {kind!r}")


@dataclass
class TaskScene:
    """A task on a surface: the operator's goal over time and the initial tool pose."""

    task: str
    surface: object
    duration_s: float
    p0: np.ndarray
    R0: np.ndarray
    offset_m: float
    target_m: np.ndarray | None = None
    path: tuple[np.ndarray, np.ndarray, float, float] | None = None  # (start point, tangent, speed, length)

    def goal(self, t: float, p_tip: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Operator's goal position and target axis at time ``t``."""
        if self.task == "surface_following":
            start, tangent, speed, length = self.path
            s = min(speed * t, length)
            q, n = self.surface.closest_point_and_normal(start + s * tangent)
            return q + self.offset_m * n, None
        if self.task == "targeting":
            return self.target_m, None
        q, n = self.surface.closest_point_and_normal(p_tip)
        q0, n0 = self.surface.closest_point_and_normal(self.p0)
        return q0 + self.offset_m * n0, -n  # alignment: tip to the offset surface, tool into the surface

    def error(self, p: np.ndarray, z: np.ndarray) -> tuple[float, float]:
        """True task error and true distance to the surface (both m; alignment: rad, m)."""
        q, n = self.surface.closest_point_and_normal(p)
        dist = float(n @ (p - q))
        if self.task == "surface_following":
            return abs(dist - self.offset_m), dist
        if self.task == "targeting":
            return float(np.linalg.norm(p - self.target_m)), dist
        return alignment_error(z, -n), dist


def _tool_rotation(z: np.ndarray) -> np.ndarray:
    """A tool orientation whose third column is ``z``."""
    e = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = e - (e @ z) * z
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def make_scene(task: str, surface_kind: str, rng: np.random.Generator, offset_m: float = 3e-3) -> TaskScene:
    """Random initial conditions of one trial (all draws from ``rng``).

    - surface following: start 8-12 mm above the surface, goal moving 60 mm along the
      surface at 5 mm/s (a line on the plane, a meridian of the cap), 15 s;
    - alignment: tip on the offset surface + 0-2 mm, tool tilted 20-30 deg from the surface
      normal in a random azimuth, 8 s;
    - targeting: target on the offset surface 10 mm from the surface's middle, tip 15-25 mm
      from it above the surface, 8 s.
    """
    if task not in TASKS:
        raise ValidationError(f"Expected task in {TASKS}, got {task!r}")
    surface = make_surface(surface_kind)
    q0, n0 = surface.closest_point_and_normal(np.array([0.0, 0.0, 0.01]))
    e1 = np.array([1.0, 0.0, 0.0])
    tangent = e1 - (e1 @ n0) * n0
    tangent /= np.linalg.norm(tangent)
    down = _tool_rotation(-n0)
    if task == "surface_following":
        length, speed = 0.06, 0.005
        start, ns = surface.closest_point_and_normal(q0 - 0.5 * length * tangent + 0.01 * n0)
        h0 = rng.uniform(0.008, 0.012)
        lateral = rng.normal(0.0, 1e-3, 3)
        lateral -= (lateral @ ns) * ns
        p0 = start + h0 * ns + lateral
        return TaskScene(task, surface, 15.0, p0, down, offset_m, path=(start, tangent, speed, length))
    if task == "alignment":
        p0 = q0 + (offset_m + rng.uniform(0.0, 0.002)) * n0
        tilt = np.radians(rng.uniform(20.0, 30.0))
        az = rng.uniform(0.0, 2 * np.pi)
        axis = np.cos(az) * tangent + np.sin(az) * np.cross(n0, tangent)
        z0 = matrix_from_rotation_vector(tilt * axis) @ (-n0)
        return TaskScene(task, surface, 8.0, p0, _tool_rotation(z0), offset_m)
    # targeting
    qt, nt = surface.closest_point_and_normal(q0 + 0.01 * tangent + 0.01 * n0)
    target = qt + offset_m * nt
    r = rng.uniform(0.015, 0.025)
    d = rng.normal(0.0, 1.0, 3)
    d /= np.linalg.norm(d)
    if d @ nt < 0.3:  # keep the start above the surface
        d = d - (d @ nt - 0.3) * nt
        d /= np.linalg.norm(d)
    p0 = target + r * d
    return TaskScene(task, surface, 8.0, p0, down, offset_m, target_m=target)


@dataclass(frozen=True)
class GoalInputs(Record):
    """The true tool tip (m, world): the alignment task's goal axis depends on it."""

    p_tip_world: np.ndarray


@dataclass(frozen=True)
class GoalOutputs(Record):
    """The operator's goal: position (m, world) and target tool axis (``None``: no axis)."""

    p_goal_world: np.ndarray
    a_goal_world: np.ndarray | None = None


class TaskGoal(LeafSystem):
    """The task's goal at each tick (:meth:`TaskScene.goal`): what the operator aims at.

    Deterministic, no state; at ``rate_hz`` (the robot rate). A non-finite tip is refused with a
    ``ValidationError`` naming it.
    """

    Inputs = GoalInputs
    Outputs = GoalOutputs
    on_nan = "raise"

    def __init__(self, scene: TaskScene, rate_hz: float = 100.0):
        self.scene = scene
        self.rate_hz = check_positive(rate_hz, "rate_hz")

    def reset(self) -> None:
        pass

    def initial_output(self) -> GoalOutputs:
        return GoalOutputs(*self.scene.goal(0.0, self.scene.p0))

    def step(self, t: float, inputs: GoalInputs) -> GoalOutputs:
        check_finite(inputs, "p_tip_world")
        return GoalOutputs(*self.scene.goal(t, inputs.p_tip_world))
