"""Frozen copy of the two fusion front-ends as they were before the fusion estimator (the reference of
the equality tests): ``ToolFusion`` (src/trocar/perception/kalman.py) and ``TipFusion``
(src/trocar/sim/image_guided/tips.py) exactly as committed in 6808b32. Do not edit."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from trocar.errors import ValidationError
from trocar.perception import ToolKalmanFilter
from trocar.sim.image_guided.tips import TipSourceConfig


# ----------------------------------------------------------------------------- loop component
@dataclass(frozen=True)
class FusionInputs:
    """Inputs of :class:`ToolFusion` (each measurement with its own timestamp, or ``None``).

    ``t_kinematics_s`` / ``t_vision_s`` let a sample-and-hold bus (``trocar.sim.MultiRateLoop``)
    present the same measurement several times: it is fused once, when its timestamp is new.
    """

    p_kinematics_m: np.ndarray | None = None
    t_kinematics_s: float | None = None
    p_vision_m: np.ndarray | None = None
    t_vision_s: float | None = None
    R_vision_m2: np.ndarray | None = None


@dataclass(frozen=True)
class FusionOutputs:
    """Fused tip ``p_tip_m`` (m), velocity (m/s), kinematic offset ``offset_m`` (m), and whether
    this step's vision measurement was accepted (``None``: no new one)."""

    p_tip_m: np.ndarray
    v_tip_m_s: np.ndarray
    offset_m: np.ndarray
    vision_accepted: bool | None
    t_s: float


class ToolFusion:
    """The filter as a loop component: ``step(t, FusionInputs) -> FusionOutputs``.

    Fuses each new kinematic and vision measurement at its own timestamp (in time order), then
    predicts to ``t``.  A measurement older than the filter time is fused out of sequence
    (exactly, by rolling back) when the filter keeps a history (``history_s``), otherwise rejected
    by the filter (``"stale"``); it is never applied at the wrong time.
    """

    def __init__(self, kf: ToolKalmanFilter):
        if not isinstance(kf, ToolKalmanFilter):
            raise ValidationError(f"Expected a ToolKalmanFilter, got {type(kf).__name__}")
        self.kf = kf
        self._t_kin = -math.inf
        self._t_vis = -math.inf

    def step(self, t: float, inputs: FusionInputs) -> FusionOutputs:
        todo = []
        if (
            inputs.p_kinematics_m is not None
            and inputs.t_kinematics_s is not None
            and inputs.t_kinematics_s > self._t_kin
        ):
            todo.append((float(inputs.t_kinematics_s), 0))
        if inputs.p_vision_m is not None and inputs.t_vision_s is not None and inputs.t_vision_s > self._t_vis:
            todo.append((float(inputs.t_vision_s), 1))
        accepted = None
        for tm, kind in sorted(todo):
            if kind == 0:
                self._t_kin = tm
                self.kf.update_kinematics(tm, inputs.p_kinematics_m)
            else:
                self._t_vis = tm
                accepted = self.kf.update_vision(tm, inputs.p_vision_m, inputs.R_vision_m2).accepted
        if t > self.kf.t_s:
            self.kf.predict(t)
        return FusionOutputs(self.kf.p_m, self.kf.v_m_s, self.kf.b_m, accepted, self.kf.t_s)


class TipFusion:
    """Fuse the switched-on sources in a :class:`~trocar.perception.ToolKalmanFilter` (world frame).

    Calls for a switched-off source are ignored (counted in :attr:`ignored`), so a loop can call all three.
    Time must run forward across calls. A vision measurement passed to :meth:`vision` at its capture time
    is held until ``vision_latency_s`` later (the first call of any method at or after that time), then
    fused at its capture time (out of sequence, exactly: the filter keeps ``history_s = 0.2`` s).
    """

    def __init__(self, cfg: TipSourceConfig, p0_m, t0_s: float = 0.0):
        self.cfg = cfg
        self.kf = ToolKalmanFilter(
            p0_m,
            t0_s=t0_s,
            sigma_p0_m=0.01,
            sigma_b0_m=0.02,
            q_acc=cfg.q_acc,
            q_bias=cfg.q_bias,
            r_kinematics=cfg.kinematics_noise_m,
            r_vision=cfg.vision_rms_m / math.sqrt(3.0),
            history_s=max(0.2, 3.0 * cfg.vision_latency_s),
        )
        self._pending: deque = deque()  # (t_due, t_capture, z, R) of vision measurements in flight
        self.R_em = np.eye(3) * (cfg.em_rms_m**2 / 3.0)
        self.R_vis = np.eye(3) * (cfg.vision_rms_m**2 / 3.0)
        self.accepted = {"em": 0, "vision": 0, "kinematics": 0}
        self.rejected = {"em": 0, "vision": 0, "kinematics": 0}
        self.ignored = {"em": 0, "vision": 0, "kinematics": 0}

    def _count(self, name, res):
        (self.accepted if res.accepted else self.rejected)[name] += 1
        return res.accepted

    def _deliver(self, t_s: float) -> None:
        while self._pending and self._pending[0][0] <= t_s:
            _, t_cap, z, R = self._pending.popleft()
            self._count("vision", self.kf.update_vision(t_cap, z, R))

    def em(self, t_s: float, p_m) -> bool:
        self._deliver(t_s)
        if not self.cfg.em:
            self.ignored["em"] += 1
            return False
        return self._count("em", self.kf.update_tracker(t_s, p_m, self.R_em, "em"))

    def vision(self, t_s: float, p_m, R_m2=None) -> None:
        """A stereo tool measurement captured at ``t_s`` (None: the tracker rejected the frame); fused
        ``vision_latency_s`` later at ``t_s``. ``R_m2``: its covariance (default the model's)."""
        if not self.cfg.vision or p_m is None:
            self.ignored["vision"] += 1
            return
        self._pending.append(
            (
                t_s + self.cfg.vision_latency_s,
                t_s,
                np.array(p_m, dtype=np.float64),
                self.R_vis if R_m2 is None else R_m2,
            )
        )
        self._deliver(t_s)

    @property
    def vision_in_flight(self) -> int:
        """Vision measurements captured but not yet delivered to the filter."""
        return len(self._pending)

    def kinematics(self, t_s: float, p_m) -> bool:
        self._deliver(t_s)
        if not self.cfg.kinematics:
            self.ignored["kinematics"] += 1
            return False
        return self._count("kinematics", self.kf.update_kinematics(t_s, p_m))

    def estimate(self, t_s: float) -> np.ndarray:
        """Fused tip at ``t_s`` (predicted forward without changing the filter)."""
        self._deliver(t_s)
        return self.kf.position_at(t_s)
