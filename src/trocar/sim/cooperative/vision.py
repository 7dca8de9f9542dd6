"""Stereo vision of the eye testbed (Hager et al. V-B): tool pose and surface at 10-15 Hz with
noise, per-trial bias and latency, held between frames (the update-rate mismatch of Fig. 19)."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from trocar._validation import check_positive
from trocar.geometry import matrix_from_rotation_vector
from trocar.sim.cooperative.operator import _rotate_toward
from trocar.system import GeneratorSnapshot, LeafSystem, Record, check_finite

__all__ = ["VisionParams", "VisionInputs", "VisionOutputs", "VisionSystem"]


@dataclass(frozen=True)
class VisionParams:
    """Stereo vision of the eye testbed (paper: 10-15 Hz, ~3 mm per pixel of disparity).

    Attributes
    ----------
    rate_hz : float
        Frame rate, 12 Hz (inside the paper's 10-15 Hz).
    latency_s : float
        Capture-to-estimate latency, 0.08 s (one frame of processing; assumption).
    tip_noise_m : tuple of 3 floats
        Per-frame tool-tip noise (x, y lateral; z depth): 0.4, 0.4, 0.9 mm. The depth value is
        the quantisation of a 3 mm disparity step, ``3 / sqrt(12)``; lateral about one pixel.
    tip_bias_m : tuple of 3 floats
        Per-trial tool-tip bias (segmentation, calibration), same size as the noise.
    axis_noise_rad, axis_bias_rad : float
        Tool-axis noise per frame and bias per trial, 1 deg each (assumption).
    surface_noise_m : float
        Per-frame surface depth noise (many pixels averaged), 0.3 mm.
    surface_bias_m : float
        Per-trial surface depth bias (reconstruction), 1 mm.
    surface_tilt_rad : float
        Per-trial surface orientation error, 1 deg.
    calibration_rot_rad : float
        Robot-camera rotation error per trial, 1 deg (the paper's 2.5 mm transformation error
        mostly cancels because tool and surface are measured in the same camera frame).
    """

    rate_hz: float = 12.0
    latency_s: float = 0.08
    tip_noise_m: tuple[float, float, float] = (0.4e-3, 0.4e-3, 0.9e-3)
    tip_bias_m: tuple[float, float, float] = (0.4e-3, 0.4e-3, 0.9e-3)
    axis_noise_rad: float = float(np.radians(1.0))
    axis_bias_rad: float = float(np.radians(1.0))
    surface_noise_m: float = 0.3e-3
    surface_bias_m: float = 1e-3
    surface_tilt_rad: float = float(np.radians(1.0))
    calibration_rot_rad: float = float(np.radians(1.0))


@dataclass(frozen=True)
class VisionInputs(Record):
    """True tool pose at the current tick (the camera samples it)."""

    p_tip_world: np.ndarray
    z_tool_world: np.ndarray


@dataclass(frozen=True)
class VisionOutputs(Record):
    """Latest vision estimate available at the current tick.

    Attributes
    ----------
    t_capture_s : float
        Capture time of the frame the estimate comes from (``-inf`` before the first).
    p_tip_world, z_tool_world : ndarray, shape (3,)
        Estimated tool tip and axis.
    R_surface, t_surface_m : ndarray
        Rigid error of the reconstructed surface (estimate = ``R true + t``).
    new : bool
        A new frame arrived at this tick.
    """

    t_capture_s: float
    p_tip_world: np.ndarray
    z_tool_world: np.ndarray
    R_surface: np.ndarray
    t_surface_m: np.ndarray
    new: bool


class VisionSystem(LeafSystem):
    """Camera + tool tracker + surface tracker at ``rate_hz`` with latency, noise and bias.

    Stepped at the robot rate (``step_rate_hz``, 100 Hz): it captures a frame at the first step
    at or after each frame instant ``k / rate_hz`` and delivers it ``latency_s`` later; between
    deliveries the last estimate is held, with ``new = False``. The per-trial biases are drawn
    in the constructor (kept by ``reset()``); per-frame noise at each capture. Until the first
    frame arrives, the estimate is the true initial pose (an initial registration before the
    task starts), with ``t_capture_s = -inf``. A non-finite true pose is refused with a
    ``ValidationError`` naming it (the camera sees the true tool, which is always finite).
    """

    Inputs = VisionInputs
    Outputs = VisionOutputs
    on_nan = "raise"

    def __init__(
        self,
        params: VisionParams,
        rng: np.random.Generator,
        p0: np.ndarray,
        z0: np.ndarray,
        *,
        step_rate_hz: float = 100.0,
    ):
        self.params = params
        self.rng = rng
        self.rate_hz = check_positive(step_rate_hz, "step_rate_hz")
        v = params
        self._tip_bias = rng.normal(0.0, 1.0, 3) * np.asarray(v.tip_bias_m)
        self._axis_bias = rng.normal(0.0, v.axis_bias_rad, 3)
        self._surf_bias = np.array([0.0, 0.0, rng.normal(0.0, v.surface_bias_m)])
        self._surf_tilt = rng.normal(0.0, v.surface_tilt_rad, 3)
        self._surf_tilt[2] = 0.0  # a tilt, not a spin about the viewing axis
        self._period = 1.0 / check_positive(v.rate_hz, "rate_hz")
        self._first = VisionOutputs(
            -np.inf, np.array(p0, dtype=float), np.array(z0, dtype=float), np.eye(3), np.zeros(3), False
        )
        self._rng0 = GeneratorSnapshot(rng)
        self.reset()

    def reset(self) -> None:
        self._rng0.restore()
        self._next_capture = 0.0
        self._queue: deque = deque()
        self._last = self._first

    def initial_output(self) -> VisionOutputs:
        return self._first

    def step(self, t: float, inputs: VisionInputs) -> VisionOutputs:
        check_finite(inputs, "p_tip_world", "z_tool_world")
        v, rng = self.params, self.rng
        if t + 1e-12 >= self._next_capture:
            self._next_capture += self._period
            p = inputs.p_tip_world + self._tip_bias + rng.normal(0.0, 1.0, 3) * np.asarray(v.tip_noise_m)
            z = _rotate_toward(inputs.z_tool_world, self._axis_bias + rng.normal(0.0, v.axis_noise_rad, 3))
            R = matrix_from_rotation_vector(self._surf_tilt)
            ts = self._surf_bias + np.array([0.0, 0.0, rng.normal(0.0, v.surface_noise_m)])
            self._queue.append((t + v.latency_s, VisionOutputs(t, p, z, R, ts, True)))
        new = False
        while self._queue and self._queue[0][0] <= t + 1e-12:
            self._last = self._queue.popleft()[1]
            new = True
        out = self._last
        return VisionOutputs(out.t_capture_s, out.p_tip_world, out.z_tool_world, out.R_surface, out.t_surface_m, new)
