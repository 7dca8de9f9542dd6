"""``trocar live``'s diagram: the flexion loop of the in-process bench (Beasley & Howe's Fig. 3, one builder:
:func:`trocar.sim.flexion.loop.build_flexion_loop`) with its plant side swapped for the boundary blocks of real
devices (:class:`LiveFlexionBench`)::

    tracker (TrackerFrameSource: one injected TrackerFrame per tip) --t_rx_s, t_tip_s--> robot (RobotStateSource)
    [surface (the tracked patch near the master, injected with each frame; --wall tracked)]
    tracker --p_master_world--> fixture -> controller -> request -> safety     (trocar.sim.tip_chain)
    tracker --tip, tangents--> controller <--wrist at the tip's sample time, the measured wrist's time-- robot
    safety --state, setpoint--> command (RobotCommandSink: servo_cp)
    tracker, robot, fixture, controller, safety, command --> record (LiveRecordSink: the per-tick table)
    heartbeat (periodic): the executor's tick, after which the loop's watchdogs and status line run

In simulated time the same builder takes :class:`~trocar.sim.flexion.bench.SimulatedFlexionBench` (the rod, its
EM sensors, the subject, the wrist's PD plant and a recorder) and runs the chain at the tracker's 144 Hz; here
the chain is event-driven (once per tracker update).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from trocar.bench._live_config import LiveGeometry, LiveOptions
from trocar.bench._live_results import STAGE_COLUMNS, table_row
from trocar.control import RegionOutputs, TipControllerOutputs
from trocar.control.safety import SafetyOutputs
from trocar.io.igtl import TrackerFrame, TrackerFrameSource
from trocar.sim.flexion.loop import FlexionLoopSpec, build_flexion_loop
from trocar.sim.tip_chain import TipChainSources
from trocar.system import (
    EVENT,
    DiagramBuilder,
    ExternalSource,
    LeafSystem,
    NoOutputs,
    Record,
    RobotCommandSink,
    RobotStateOutputs,
    RobotStateSource,
    ServoReport,
    all_finite,
)


@dataclass(frozen=True)
class LiveRecordInputs(Record):
    """What one row of the live table is made of: the blocks' outputs of this update."""

    tracker: TrackerFrame
    robot: RobotStateOutputs
    region: RegionOutputs
    control: TipControllerOutputs
    safety: SafetyOutputs
    command: ServoReport


@dataclass(frozen=True)
class _Beat(Record):
    n: int


class _Heartbeat(LeafSystem):
    """The executor's periodic tick (the loop's watchdogs and status line run after each)."""

    Inputs = None
    Outputs = _Beat
    on_nan = "none"

    def __init__(self, rate_hz: float):
        self.rate_hz = float(rate_hz)
        self.n = 0

    def reset(self) -> None:
        self.n = 0

    def initial_output(self) -> _Beat:
        return _Beat(0)

    def step(self, t: float, inputs=None) -> _Beat:
        self.n += 1
        return _Beat(self.n)


class LiveRecordSink(LeafSystem):
    """One row of the live table per update (:func:`~trocar.bench._live_results.table_row`), appended as it is
    made, and the run's counts (fallbacks, safety events, receipt-to-command latency, conservative updates); the
    row and the scene go to the watchers.

    Parameters
    ----------
    append : callable ``(row) -> None``
        Where each row goes (a list's ``append``, or a :class:`~trocar.runner.TableStream`'s).
    watch : object with ``update(t, row, p_tip_world, tip_direction_world, p_wrist_world, wrist_direction_world,
        region, control, safety, wall)``
        The watchers (:class:`~trocar.bench.LiveWatch` or its process).
    stages : list of float, optional
        The update's stage stamps up to the safety monitor (the first six of
        :data:`~trocar.bench._live_results.STAGE_COLUMNS`, executor time, s), written by the loop as the update
        passes each stage and read here when its row is made; ``t_sent_s`` is the command's. Default: NaN.
    """

    Inputs = LiveRecordInputs
    Outputs = NoOutputs
    rate_hz = EVENT  # on_nan: the default (a NaN is logged as it is in its row, never raised on)

    def __init__(self, append: Callable[[tuple], None], watch, stages: list[float] | None = None):
        self.append, self.watch = append, watch
        self.stages = stages if stages is not None else [math.nan] * (len(STAGE_COLUMNS) - 1)
        self.reset()

    def reset(self) -> None:
        self.fallbacks: dict[str, int] = {}
        self.safety_events: dict[str, int] = {}
        self.latency_ms: list[float] = []
        self.conservative_updates = 0
        self.conservative_exits = 0
        self.was_conservative: bool | None = None
        self._sent = 0

    def initial_output(self) -> NoOutputs:
        return NoOutputs()

    def step(self, t: float, r: LiveRecordInputs) -> NoOutputs:
        from trocar.geometry import Plane

        tr, reg, c, so, cmd = r.tracker, r.region, r.control, r.safety, r.command
        if c.fallback:
            self.fallbacks[c.fallback] = self.fallbacks.get(c.fallback, 0) + 1
        if so.event:
            self.safety_events[so.event] = self.safety_events.get(so.event, 0) + 1
        sent = cmd.sent > self._sent
        if sent and math.isfinite(tr.t_rx_s):
            self.latency_ms.append(1e3 * (cmd.t_sent_s - tr.t_rx_s))
        self._sent = cmd.sent
        wall = Plane(reg.wall_normal_world, reg.wall_offset_m) if _finite_plane(reg) else None
        stages = (*self.stages, cmd.t_sent_s if sent else math.nan)
        row = table_row(t, r, self.latency_ms, wall, _true_wall(tr), stages)
        self.append(row)
        tip_ok = all_finite(tr.p_tip_world)
        self.watch.update(
            t,
            row,
            tr.p_tip_world if tip_ok else None,
            tr.tip_direction_world if tip_ok else None,
            r.robot.p_wrist_world,
            tr.wrist_direction_world,
            reg,
            c,
            so,
            wall,
        )
        self.conservative_updates += int(reg.conservative)
        if self.was_conservative and not reg.conservative:
            self.conservative_exits += 1
        self.was_conservative = bool(reg.conservative)
        return NoOutputs()


def _finite_plane(reg: RegionOutputs) -> bool:
    """The fixture's wall is a plane (a fixture always gives one; a record with a NaN is logged without it)."""
    return math.isfinite(reg.wall_offset_m) and all_finite(reg.wall_normal_world)


def _true_wall(tr: TrackerFrame):
    """The bench's true wall (``WallTrueToTracker``, evaluation only) as a Plane, or None when not streamed."""
    from trocar.geometry import Plane

    if not (all_finite(tr.p_true_wall_world) and all_finite(tr.n_true_wall_world)):
        return None
    return Plane.from_point_normal(tr.p_true_wall_world, tr.n_true_wall_world)


class LiveFlexionBench:
    """The plant side of the flexion loop on real devices (:class:`~trocar.sim.flexion.loop.FlexionPlantSide`).

    - sensing: ``tracker`` (:class:`~trocar.io.igtl.TrackerFrameSource`) and ``robot``
      (:class:`~trocar.system.RobotStateSource`, read at each frame), and with ``wall="tracked"`` ``surface``
      (the tracked patch, injected with each frame);
    - actuation: ``command`` (:class:`~trocar.system.RobotCommandSink`: ``servo_cp``);
    - record: ``record`` (:class:`LiveRecordSink`) and ``heartbeat`` (the executor's tick).

    Parameters
    ----------
    robot : trocar.system.Robot
    geometry : LiveGeometry
    options : LiveOptions
    to_time_s, now_s : callables
        The robot's time stamps on the executor's clock, and the executor's time now.
    append, watch
        The record sink's (:class:`LiveRecordSink`).
    stages : list of float, optional
        The record sink's: the update's stage stamps, written by the loop (:class:`~trocar.bench.LiveLoop`).
    max_wrist_extrapolation_s : float
        The controller's wrist ``p_w`` is ``robot.p_wrist_aligned_world``: the measured wrist moved to the tip
        sample's time (:class:`~trocar.system.RobotStateSource`'s rule, extrapolated at most this far; 0: the
        newest measured wrist as it is). The safety monitor keeps the measured wrist.
    """

    def __init__(
        self,
        robot,
        geometry: LiveGeometry,
        options: LiveOptions,
        to_time_s,
        now_s,
        append,
        watch,
        *,
        stages: list[float] | None = None,
        max_wrist_extrapolation_s: float = 0.020,
    ):
        self.stages = stages
        self.max_wrist_extrapolation_s = float(max_wrist_extrapolation_s)
        self.robot, self.geo, self.options = robot, geometry, options
        self.to_time_s, self.now_s, self.append, self.watch = to_time_s, now_s, append, watch

    def add_sensing(self, b: DiagramBuilder) -> TipChainSources:
        from trocar.bench._live_surface import empty_patch

        b.add("tracker", TrackerFrameSource(self.geo.surface_center_world))
        b.add("robot", RobotStateSource(self.robot, self.to_time_s, max_extrapolation_s=self.max_wrist_extrapolation_s))
        b.connect("tracker.t_rx_s", "robot.t_request_s")
        b.connect("tracker.t_tip_s", "robot.t_align_s")  # the wrist at the tip's sample time (docs/live.md)
        if self.options.wall == "tracked":
            b.add("surface", ExternalSource(empty_patch()))
        return TipChainSources(
            p_tip_desired_world="tracker.p_master_world",
            p_wrist_world="robot.p_wrist_aligned_world",
            wrist_direction_world="tracker.wrist_direction_world",
            t_wrist_sample_s="robot.t_wrist_s",
            p_tip_measured_world="tracker.p_tip_world",
            tip_direction_world="tracker.tip_direction_world",
            t_tip_sample_s="tracker.t_tip_s",
            p_wrist_measured_world="robot.p_wrist_world",
            sample_times_s="robot.sample_times_s",
        )

    def add_actuation(self, b: DiagramBuilder, setpoint: str) -> None:
        b.add("command", RobotCommandSink(self.robot, self.now_s))
        b.connect("safety", "command")  # state, p_wrist_setpoint_world, event, message

    def add_record(self, b: DiagramBuilder, sources: TipChainSources) -> None:
        b.add("record", LiveRecordSink(self.append, self.watch, self.stages))
        for port, src in (
            ("tracker", "tracker"),
            ("robot", "robot"),
            ("region", "fixture"),
            ("control", "controller"),
            ("safety", "safety"),
            ("command", "command"),
        ):
            b.connect(src, f"record.{port}")
        b.add("heartbeat", _Heartbeat(self.options.heartbeat_hz))


def live_spec(geometry: LiveGeometry, options: LiveOptions) -> FlexionLoopSpec:
    """The live chain: the controller of ``options`` (its gain, step limit and watchdog), the bench's wall, the
    safety monitor's watchdog, tracking-error limit and speed bound (1.5 times the step limit at the tracker's
    rate); event-driven."""
    p_w0 = geometry.p_wrist_initial_world if geometry.p_wrist_initial_world is not None else geometry.p_port_world
    return FlexionLoopSpec(
        options.controller,
        geometry.rod_length_m,
        geometry.EI_n_m2,
        geometry.p_port_world,
        np.asarray(p_w0, float),
        geometry.surface_center_world,
        geometry.normal_out_world,
        geometry.wall_depth_m,
        None,
        controller_kwargs=dict(
            gain=options.gain, max_wrist_step_m=options.max_wrist_step_m, max_sample_age_s=options.watchdog_s
        ),
        safety_kwargs=dict(
            max_sample_age_s=options.watchdog_s,
            tracking_error_limit_m=options.tracking_error_limit_m,
            max_speed_m_s=options.max_wrist_step_m * geometry.tracker_rate_hz * 1.5,
        ),
    )


def build_live_diagram(bench: LiveFlexionBench):
    """The live diagram of ``bench`` (the module docstring draws it): the flexion loop's one builder with the
    live plant side; with ``wall="tracked"`` the fixture is the wall beneath the tracked surface
    (:class:`~trocar.control.TrackedSurfaceSystem`, conservative while the surface is lost or old)."""
    geometry, options = bench.geo, bench.options
    spec = live_spec(geometry, options)
    if options.wall != "tracked":
        return build_flexion_loop(spec, bench)
    from trocar.control import TrackedSurfaceSystem

    tracked = TrackedSurfaceSystem(
        geometry.surface_center_world,
        geometry.normal_out_world,
        depth_m=geometry.wall_depth_m,
        conservative_margin_m=options.conservative_margin_m,
        max_age_s=options.max_surface_age_s,
    )
    return build_flexion_loop(spec, bench, fixture=tracked, fixture_inputs={"surface": "surface"})
