"""A tracker's frame as a block of a diagram: the tools of one tracker update (the tip sensor, the wrist
sensor, the master, and the bench's truth where a simulated bench streams it), in trocar's frames and units.

:class:`TrackerFrameSource` is the tracker side of a loop on the wall clock: the loop's I/O edge reads the
OpenIGTLink messages (:class:`~trocar.io.igtl.IgtlTrackerSource` per tool: PLUS's millimetres to metres, its
``TransformStatus``, the sender's clock onto trocar's) and, for each new tip sample, injects one
:class:`TrackerFrame` holding it and the latest sample of every other tool (a PLUS ``TRACKEDFRAME`` carries
all tools of one acquisition the same way). The frame's ports have the names of the simulated rod's
(:class:`~trocar.sim.flexion.rod_sensors.RodSensorOutputs`), so the tip-control chain reads either.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from trocar._contract import EVENT, NAN3, LeafSystem, Record
from trocar.io.igtl._tracker import TrackerSample


@dataclass(frozen=True)
class TrackerFrame(Record):
    """One tracker update (m, world frame; unit tangents; times s on the executor's clock; ``-inf``: never).

    Attributes
    ----------
    t_rx_s
        When the tip's message arrived.
    p_tip_world, tip_direction_world, t_tip_s, tip_status
        The tip: position and tangent (the tool frame's z axis, out of the tip), NaN for an invalid sample
        (status other than OK), its capture time and PLUS's status.
    wrist_direction_world
        The wrist sensor's tangent toward the tip (its z axis); None before its first sample.
    p_master_world
        The master's latest valid position (the desired tip).
    p_tip_true_world
        The bench's true tip (a simulated bench streams it; evaluation only, never a controller's input): NaN
        when not streamed.
    p_true_wall_world, n_true_wall_world
        The bench's true wall (``WallTrueToTracker``: a point and its allowed-side normal; evaluation only): NaN
        when not streamed.
    """

    t_rx_s: float
    p_tip_world: np.ndarray
    tip_direction_world: np.ndarray
    t_tip_s: float
    tip_status: str
    wrist_direction_world: np.ndarray | None
    p_master_world: np.ndarray
    p_tip_true_world: np.ndarray
    p_true_wall_world: np.ndarray
    n_true_wall_world: np.ndarray

    @classmethod
    def none(cls, p_master_world) -> TrackerFrame:
        """No update yet (every time ``-inf``, the tip NaN) with the master at ``p_master_world``."""
        return cls(-math.inf, NAN3, NAN3, -math.inf, "NONE", None, np.asarray(p_master_world, float), NAN3, NAN3, NAN3)

    @classmethod
    def from_samples(
        cls,
        t_rx_s: float,
        tip: TrackerSample | None,
        wrist_sensor: TrackerSample | None,
        master: TrackerSample,
        truth: TrackerSample | None,
        truth_wall: TrackerSample | None,
        to_time_s: Callable[[float], float],
    ) -> TrackerFrame:
        """The frame of the newest ``tip`` with the latest of the other tools (``None``: none yet; the true wall
        only when valid); ``to_time_s`` maps the samples' times (trocar's monotonic clock) onto the executor's."""
        ok = tip is not None and tip.valid
        wall = truth_wall is not None and truth_wall.valid
        return cls(
            t_rx_s,
            tip.p_m if ok else NAN3,
            tip.T_world_tool[:3, 2] if ok else NAN3,
            to_time_s(tip.t_s) if tip is not None else -math.inf,
            tip.status if tip is not None else "NONE",
            wrist_sensor.T_world_tool[:3, 2] if wrist_sensor is not None else None,
            master.p_m,
            truth.p_m if truth is not None else NAN3,
            truth_wall.p_m if wall else NAN3,
            truth_wall.T_world_tool[:3, 2] if wall else NAN3,
        )


class TrackerFrameSource(LeafSystem):
    """The tracker's frames as a source (event-driven, no inputs): each frame arrives by injection
    (:meth:`~trocar.system.RealTimeExecutor.inject`), and the blocks reading it step once for it.

    Parameters
    ----------
    p_master_initial_world : array-like, shape (3,), m
        The master's position in the initial output (before the first frame; no block steps on it).

    Notes
    -----
    Contract: never stepped (its frames are injected; stepping it returns the initial output). A NaN in an
    injected frame is the tool's invalid sample and reaches the readers as it is (the tip controller falls back
    on an invalid tip); stale frames carry their capture times, which the readers' watchdogs check.
    """

    Inputs = None
    Outputs = TrackerFrame
    rate_hz = EVENT

    def __init__(self, p_master_initial_world):
        self._initial = TrackerFrame.none(p_master_initial_world)

    def reset(self) -> None:
        pass

    def initial_output(self) -> TrackerFrame:
        return self._initial

    def step(self, t: float, inputs=None) -> TrackerFrame:
        return self._initial
