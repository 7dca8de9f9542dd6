"""The 100 Hz fixture controller of the eye testbed (Hager et al. V-B): the guidance fixture run on
the held vision estimate, across the robot-camera calibration."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from trocar._validation import check_positive
from trocar.control.fixtures import (
    FixtureGains,
    FreeMotion,
    SurfaceFollowing,
    Targeting,
    TaskFixture,
    ToolAlignment,
    TransformedSurface,
)
from trocar.sim.cooperative.operator import HandWrench
from trocar.sim.cooperative.scene import TaskScene
from trocar.sim.cooperative.vision import VisionOutputs
from trocar.system import LeafSystem, Record, all_finite

__all__ = ["ControllerInputs", "ControllerOutputs", "FixtureController"]


def _fixture_for(scene: TaskScene, gains: FixtureGains) -> TaskFixture:
    if scene.task == "surface_following":
        return SurfaceFollowing(scene.surface, offset_m=scene.offset_m, gains=gains)
    if scene.task == "alignment":
        return ToolAlignment(surface=scene.surface, offset_m=scene.offset_m, gains=gains)
    return Targeting(target_m=scene.target_m, gains=gains)


@dataclass(frozen=True)
class ControllerInputs(Record):
    """Handle wrench (robot frame), latest vision estimate, and the robot's own tip position and tool axis
    (``z_robot_world``: read by ``pose_source="kinematics"`` only)."""

    wrench: HandWrench
    vision: VisionOutputs | None
    p_robot_world: np.ndarray
    z_robot_world: np.ndarray | None = None


@dataclass(frozen=True)
class ControllerOutputs(Record):
    """Commanded twist (robot frame) and whether the gain switch attenuated it."""

    v_world: np.ndarray
    omega_world: np.ndarray
    switched: bool


def _finite(*arrays) -> bool:
    return all(all_finite(a) for a in arrays)


class FixtureController(LeafSystem):
    """The 100 Hz fixture controller of the testbed (``fixture=None``: free motion ``v = c f``).

    With a fixture, the surface/target estimate is refreshed at each new vision frame and held
    in between; the rule runs in the camera frame on the estimated tool pose, and the handle
    wrench and the commanded twist cross the robot-camera calibration ``R_cal`` (robot-from-
    camera rotation as calibrated; the true one is the identity).

    Documented input behaviour (checked by ``tests/conformance``):

    - a vision estimate is used until a newer one arrives (held: stale by up to a frame period
      plus the latency, as on the testbed);
    - a frame captured before the one in use (out of order) or with a non-finite pose or
      surface is ignored, the estimate in use is kept;
    - a non-finite handle wrench or robot position gives a zero twist (the robot holds still).

    ``pose_source="kinematics"`` (the live bench's: no camera in the loop): the rule runs on the robot's own tip
    and tool axis (``p_robot_world``, ``z_robot_world``) against the known surface or target, in the robot's frame
    (``R_cal`` unused); a non-finite or missing tool axis gives a zero twist.
    """

    Inputs = ControllerInputs
    Outputs = ControllerOutputs
    on_nan = "fallback"  # a non-finite wrench gives a zero twist; a non-finite frame is ignored

    def __init__(
        self,
        scene: TaskScene,
        gains: FixtureGains,
        fixture: bool,
        R_cal: np.ndarray,
        pose_source: str,
        *,
        rate_hz: float = 100.0,
    ):
        self.scene = scene
        self.R_cal = R_cal
        self.pose_source = pose_source
        self.rate_hz = check_positive(rate_hz, "rate_hz")
        self._base = _fixture_for(scene, gains) if fixture else None
        self._free = FreeMotion(gains=gains)
        self.reset()

    def reset(self) -> None:
        self._fx = self._base
        self._est: VisionOutputs | None = None  # the estimate in use
        self._history: deque = deque(maxlen=64)  # (t, p_robot) for the kinematic propagation

    def initial_output(self) -> ControllerOutputs:
        return ControllerOutputs(np.zeros(3), np.zeros(3), False)

    def _accept(self, est: VisionOutputs | None) -> bool:
        if est is None or not _finite(est.p_tip_world, est.z_tool_world, est.R_surface, est.t_surface_m):
            return False
        return self._est is None or est.t_capture_s >= self._est.t_capture_s

    def step(self, t: float, inputs: ControllerInputs) -> ControllerOutputs:
        w = inputs.wrench
        if not _finite(w.force_world, w.torque_world, inputs.p_robot_world):
            return ControllerOutputs(np.zeros(3), np.zeros(3), False)
        if self._base is None:
            cmd = self._free.command_unchecked(
                inputs.p_robot_world, np.array([0.0, 0.0, -1.0]), w.force_world, w.torque_world
            )
            return ControllerOutputs(cmd.v_world, cmd.omega_world, False)
        if self.pose_source == "kinematics":
            z = inputs.z_robot_world
            if z is None or not all_finite(z):
                return ControllerOutputs(np.zeros(3), np.zeros(3), False)
            cmd = self._fx.command_unchecked(inputs.p_robot_world, z, w.force_world, w.torque_world)
            return ControllerOutputs(cmd.v_world, cmd.omega_world, cmd.switched)
        self._history.append((t, inputs.p_robot_world))
        est = inputs.vision
        if self._accept(est):
            if est.new:
                if self.scene.task == "targeting":
                    self._fx = self._base.with_target(target_m=est.R_surface @ self.scene.target_m + est.t_surface_m)
                else:
                    self._fx = self._base.with_target(
                        surface=TransformedSurface(self.scene.surface, est.R_surface, est.t_surface_m)
                    )
            self._est = est
        est = self._est
        if est is None:  # no usable estimate yet: hold still
            return ControllerOutputs(np.zeros(3), np.zeros(3), False)
        p_est = est.p_tip_world
        if self.pose_source == "vision+kinematics" and np.isfinite(est.t_capture_s):
            for th, ph in self._history:
                if th >= est.t_capture_s - 1e-12:
                    p_est = p_est + (inputs.p_robot_world - ph)
                    break
        cmd = self._fx.command_unchecked(
            p_est, est.z_tool_world, self.R_cal.T @ w.force_world, self.R_cal.T @ w.torque_world
        )
        return ControllerOutputs(self.R_cal @ cmd.v_world, self.R_cal @ cmd.omega_world, cmd.switched)
