"""The fusion estimator component: the tool-tip Kalman filter as a leaf system (Hager et al., sec. IV-C).

:class:`FusionEstimator` fuses the latest sample of each tip source (registered tracker, stereo tool
tracker, kinematics), each at its own time, with the :class:`~trocar.perception.kalman.ToolKalmanFilter`
of ``_filter``; the models and the update rule are described in :mod:`trocar.perception.kalman`.
"""

from __future__ import annotations

import copy
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from trocar._contract import EVENT, LeafSystem, Record, check_rate, freeze_array
from trocar._validation import check_positive
from trocar.errors import ValidationError
from trocar.perception.kalman._filter import (
    ToolKalmanFilter,
    UpdateResult,
    _check_cov,
)

# ----------------------------------------------------------------------------- the estimator component
_SOURCES = ("em", "vision", "kinematics")


@dataclass(frozen=True)
class FusionEstimatorInputs(Record):
    """The latest sample of each tip source, each with its own time (``None``: none yet / not wired).

    All positions in the filter's frame (``world``: the frame every source is registered into; the
    camera frame when the filter runs in it). A sample-and-hold bus may present one sample several
    times: it is fused once, when its time is newer than the last one of its source.

    Attributes
    ----------
    p_em_world, t_em_s : ndarray (3,), m / float, s
        Registered tracker (EM) tip, unbiased (``update_tracker``).
    p_vision_world, t_vision_capture_s, R_vision_m2 : ndarray (3,), m / float, s / ndarray (3, 3), m^2
        Stereo tool tracker's tip at its *capture* time (``None`` position: the tracker rejected the
        frame), with its covariance (``None``: the estimator's default).
    p_kinematics_world, t_kinematics_s : ndarray (3,), m / float, s
        Kinematic tip report ``z = p + b + n`` (biased).
    """

    p_em_world: np.ndarray | None = None
    t_em_s: float | None = None
    p_vision_world: np.ndarray | None = None
    t_vision_capture_s: float | None = None
    R_vision_m2: np.ndarray | None = None
    p_kinematics_world: np.ndarray | None = None
    t_kinematics_s: float | None = None


@dataclass(frozen=True)
class FusionEstimatorOutputs(Record):
    """The fused tip at the step time ``t``: position (m), velocity (m/s), kinematic offset ``b`` (m),
    the filter's own time (its last measurement, s), whether this step fused a vision measurement
    (``None``: none delivered) and how many vision measurements are in flight (captured, not yet
    delivered)."""

    p_tip_world: np.ndarray
    v_tip_world: np.ndarray
    offset_world: np.ndarray
    t_filter_s: float
    vision_accepted: bool | None
    vision_in_flight: int


class FusionEstimator(LeafSystem):
    """The tip-fusion estimator of Hager et al. (Fig. 9, 10) as one component over a :class:`ToolKalmanFilter`.

    Each step (time ``t``, s, non-decreasing):

    1. a new vision sample (capture time newer than the last) is queued for delivery at
       ``t_capture + vision_latency_s`` (the stereo tracker's processing latency);
    2. every queued vision sample due at or before ``t`` is fused *at its capture time* (exactly, out of
       sequence, when the filter keeps a history ``history_s`` covering the latency; otherwise the
       filter rejects it as ``"stale"``);
    3. a new EM sample, then a new kinematic sample (each: time newer than its source's last) are fused
       at their own times (earlier first; EM first on a tie);
    4. the output is the filter's position predicted to ``t`` without changing the filter
       (:meth:`ToolKalmanFilter.position_at`): the filter's state depends only on the measurements.

    Switched-off sources are ignored (counted in :attr:`ignored`). Per source, :attr:`accepted` and
    :attr:`rejected` count the filter's verdicts (the filter's gate, staleness and horizon rules).

    Contract: a non-finite sample is rejected by the filter (counted; the estimate holds); a sample
    not newer than its source's last is not fused again (sample-and-hold); an out-of-order vision
    sample is fused at its capture time (history) or rejected as stale; ``reset()`` restores the filter
    as constructed and forgets the queue and counters.

    Parameters
    ----------
    kf : ToolKalmanFilter
        The filter (its state at construction is what ``reset()`` restores).
    vision_latency_s : float
        Delay between a frame's capture and its tip reaching the filter (0: immediately).
    R_em_m2 : ndarray (3, 3), optional
        EM tracker covariance (required when EM samples are fused).
    R_vision_m2 : ndarray (3, 3), optional
        Default vision covariance (``None``: the filter's ``r_vision``), used when a sample has none.
    em, vision, kinematics : bool
        Which sources are switched on.
    rate_hz : float or None
        Declared rate (default event-driven: stepped after any source produced a sample).
    """

    Inputs = FusionEstimatorInputs
    Outputs = FusionEstimatorOutputs
    on_nan = "fallback"  # a non-finite sample is rejected: the estimate goes on without it

    def __init__(
        self,
        kf: ToolKalmanFilter,
        *,
        vision_latency_s: float = 0.0,
        R_em_m2=None,
        R_vision_m2=None,
        em: bool = True,
        vision: bool = True,
        kinematics: bool = True,
        rate_hz: float | None = EVENT,
    ):
        if not isinstance(kf, ToolKalmanFilter):
            raise ValidationError(f"Expected kf a ToolKalmanFilter, got {type(kf).__name__}")
        self.kf = kf
        self._kf0 = copy.deepcopy(kf)
        self.vision_latency_s = check_positive(vision_latency_s, "vision_latency_s", allow_zero=True)
        self.R_em_m2 = None if R_em_m2 is None else _check_cov(R_em_m2, "R_em_m2")
        self.R_vision_m2 = None if R_vision_m2 is None else _check_cov(R_vision_m2, "R_vision_m2")
        self.enabled = {"em": bool(em), "vision": bool(vision), "kinematics": bool(kinematics)}
        self.rate_hz = check_rate(rate_hz)
        self.reset()

    def reset(self) -> None:
        """The filter as constructed; no vision in flight; counters zero."""
        self.kf = copy.deepcopy(self._kf0)
        self._pending: deque = deque()  # (t_due, t_capture, z, R)
        self._t_last = {"em": -math.inf, "vision": -math.inf, "kinematics": -math.inf}
        self.accepted = dict.fromkeys(_SOURCES, 0)
        self.rejected = dict.fromkeys(_SOURCES, 0)
        self.ignored = dict.fromkeys(_SOURCES, 0)

    @property
    def vision_in_flight(self) -> int:
        """Vision measurements captured but not yet delivered to the filter."""
        return len(self._pending)

    def _count(self, name: str, res: UpdateResult) -> bool:
        (self.accepted if res.accepted else self.rejected)[name] += 1
        return res.accepted

    def _new(self, name: str, p, t_s) -> bool:
        """True if ``(p, t_s)`` is a new sample of source ``name`` (and remember its time)."""
        if p is None or t_s is None:
            return False
        t = float(t_s)
        if not t > self._t_last[name]:
            return False
        self._t_last[name] = t
        return True

    def _deliver(self, t: float):
        accepted = None
        while self._pending and self._pending[0][0] <= t:
            _, t_cap, z, R = self._pending.popleft()
            accepted = self._count("vision", self.kf.update_vision(t_cap, z, R))
        return accepted

    # the three per-source updates (the fusion front-ends of the loops call them one at a time)
    def queue_vision(self, t_capture_s: float, p_world, R_m2=None) -> bool:
        """Queue a vision sample captured at ``t_capture_s`` for delivery ``vision_latency_s`` later
        (``p_world`` None: the tracker rejected the frame; ignored). Whether it was queued."""
        if not self.enabled["vision"] or p_world is None:
            self.ignored["vision"] += 1
            return False
        self._pending.append(
            (
                t_capture_s + self.vision_latency_s,
                t_capture_s,
                np.array(p_world, dtype=np.float64),
                self.R_vision_m2 if R_m2 is None else R_m2,
            )
        )
        return True

    def fuse_em(self, t_s: float, p_world) -> bool:
        """Fuse an EM sample at ``t_s`` now (no queue); whether the filter accepted it."""
        if not self.enabled["em"]:
            self.ignored["em"] += 1
            return False
        if self.R_em_m2 is None:
            raise ValidationError("Expected R_em_m2 (the EM covariance) for an estimator fusing EM samples, got None")
        return self._count("em", self.kf.update_tracker(t_s, p_world, self.R_em_m2, "em"))

    def fuse_kinematics(self, t_s: float, p_world) -> bool:
        """Fuse a kinematic report at ``t_s`` now; whether the filter accepted it."""
        if not self.enabled["kinematics"]:
            self.ignored["kinematics"] += 1
            return False
        return self._count("kinematics", self.kf.update_kinematics(t_s, p_world))

    def deliver(self, t: float) -> bool | None:
        """Fuse every queued vision sample due at or before ``t`` (at its capture time); whether the last was
        accepted."""
        return self._deliver(float(t))

    def initial_output(self) -> FusionEstimatorOutputs:
        kf = self.kf
        return FusionEstimatorOutputs(
            freeze_array(kf.p_m, copy=False),
            freeze_array(kf.v_m_s, copy=False),
            freeze_array(kf.b_m, copy=False),
            kf.t_s,
            None,
            0,
        )

    def estimate(self, t: float) -> FusionEstimatorOutputs:
        """The output record at ``t`` (no measurement fused)."""
        kf = self.kf
        return FusionEstimatorOutputs(
            freeze_array(kf.position_at(t), copy=False),
            freeze_array(kf.v_m_s, copy=False),
            freeze_array(kf.b_m, copy=False),
            kf.t_s,
            None,
            len(self._pending),
        )

    def step(self, t: float, inputs: FusionEstimatorInputs) -> FusionEstimatorOutputs:
        t = float(t)
        tv = inputs.t_vision_capture_s
        if tv is not None and float(tv) > self._t_last["vision"]:
            self._t_last["vision"] = float(tv)
            self.queue_vision(
                float(tv), inputs.p_vision_world, inputs.R_vision_m2
            )  # a rejected frame (None) is counted as ignored
        accepted = self._deliver(t)
        todo = []
        if self._new("em", inputs.p_em_world, inputs.t_em_s):
            todo.append((self._t_last["em"], 0, inputs.p_em_world))
        if self._new("kinematics", inputs.p_kinematics_world, inputs.t_kinematics_s):
            todo.append((self._t_last["kinematics"], 1, inputs.p_kinematics_world))
        for tm, kind, z in sorted(todo, key=lambda e: (e[0], e[1])):
            if kind == 0:
                self.fuse_em(tm, z)
            else:
                self.fuse_kinematics(tm, z)
        kf = self.kf
        return FusionEstimatorOutputs(
            freeze_array(kf.position_at(t), copy=False),
            freeze_array(kf.v_m_s, copy=False),
            freeze_array(kf.b_m, copy=False),
            kf.t_s,
            accepted,
            len(self._pending),
        )
