"""The blocks of ``trocar live``'s diagram and its wiring: Beasley & Howe's in-process flexion bench (Fig. 3)
without the bench.

- :class:`LiveSample`: one outer-loop input (the tip, the wrist, the master, the truth, the surface), injected
  into the diagram's ``sample`` source by the loop's I/O edge;
- the sinks (``command``: the safety monitor's setpoint to the robot; ``record``: one row per update) and the
  ``heartbeat`` (the executor's periodic tick, at which the watchdogs run); the sinks call back into the loop;
- :func:`build_live_diagram`: the fixture (the known wall, or the wall beneath the tracked surface), the tip
  controller of the chosen variant and the safety monitor, wired as the module docstring of
  :mod:`trocar.bench.live` draws them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from trocar.bench._live_geometry import LiveGeometry
from trocar.bench._live_options import LiveOptions
from trocar.bench._live_surface import empty_patch
from trocar.system import EVENT, ExternalSource, LeafSystem, NoOutputs, Record

__all__ = ["NAN3", "LiveSample", "build_live_diagram"]

#: No point (m, world): a missing tip, wrist or truth; read-only, shared.
NAN3 = np.full(3, np.nan)
NAN3.flags.writeable = False


@dataclass(frozen=True)
class LiveSample(Record):
    """One outer-loop input (m, world; times s on the executor's clock; ``-inf``: never).

    ``p_tip_world`` / ``tip_direction_world`` are None for an invalid tip sample (the controller then
    falls back); ``p_wrist_world`` is the robot's last valid ``measured_cp`` with its time
    ``t_wrist_s`` (its age is the watchdog's business); ``p_master_world`` the last valid master (the
    desired tip); ``t_rx_s`` when the tip message arrived.
    """

    t_rx_s: float
    p_tip_world: np.ndarray | None
    tip_direction_world: np.ndarray | None
    t_tip_s: float
    tip_status: str
    p_wrist_world: np.ndarray
    t_wrist_s: float
    wrist_direction_world: np.ndarray | None
    p_master_world: np.ndarray
    p_tip_true_world: np.ndarray
    sample_times_s: tuple = ()
    surface: Any = None  # --wall tracked: the latest tracked SurfacePatch near the desired tip

    @classmethod
    def none(cls, p_wrist_world, p_master_world) -> LiveSample:
        return cls(
            -math.inf,
            None,
            None,
            -math.inf,
            "NONE",
            np.asarray(p_wrist_world, float),
            -math.inf,
            None,
            np.asarray(p_master_world, float),
            NAN3,
            (-math.inf,),
            empty_patch(),
        )


@dataclass(frozen=True)
class _CommandInputs(Record):
    state: Any
    p_wrist_setpoint_world: np.ndarray
    event: str
    message: str


@dataclass(frozen=True)
class _RecordInputs(Record):
    sample: LiveSample
    region: Any
    control: Any
    safety: Any


@dataclass(frozen=True)
class _Beat(Record):
    n: int


class _Heartbeat(LeafSystem):
    """The executor's periodic tick (the watchdogs and the status line run after each)."""

    Inputs = None
    Outputs = _Beat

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


class _CommandSink(LeafSystem):
    """Sends the safety monitor's setpoint to the robot (``servo_cp``, by the loop's ``on_command``); a FAULT
    goes to the loop."""

    Inputs = _CommandInputs
    Outputs = NoOutputs
    rate_hz = EVENT

    def __init__(self, on_command: Callable[[float, _CommandInputs], None]):
        self.on_command = on_command

    def reset(self) -> None:
        pass

    def initial_output(self):
        return NoOutputs()

    def step(self, t: float, inputs: _CommandInputs):
        self.on_command(t, inputs)
        return NoOutputs()


class _RecordSink(LeafSystem):
    """Appends one row per outer-loop update to the loop's table (by the loop's ``on_record``)."""

    Inputs = _RecordInputs
    Outputs = NoOutputs
    rate_hz = EVENT

    def __init__(self, on_record: Callable[[float, _RecordInputs], None]):
        self.on_record = on_record

    def reset(self) -> None:
        pass

    def initial_output(self):
        return NoOutputs()

    def step(self, t: float, inputs: _RecordInputs):
        self.on_record(t, inputs)
        return NoOutputs()


def build_live_diagram(
    geometry: LiveGeometry,
    options: LiveOptions,
    on_command: Callable[[float, _CommandInputs], None],
    on_record: Callable[[float, _RecordInputs], None],
):
    """The live diagram: sample -> fixture -> controller -> safety -> command, everything -> record, heartbeat.

    Parameters
    ----------
    geometry : LiveGeometry
        The port, the wall and the rod (world frame).
    options : LiveOptions
        The controller variant, its gain and step limit, the watchdog, the wall (``known`` / ``tracked``).
    on_command, on_record : callable ``(t, inputs) -> None``
        The loop's handlers of the ``command`` and ``record`` sinks.

    Returns
    -------
    diagram : trocar.system.Diagram
    fixture : trocar.control.forbidden_region.ForbiddenRegionFixture
        The wall below the known surface (with ``wall="tracked"``: the nominal wall, not in the diagram).
    """
    from trocar.control.forbidden_region import ForbiddenRegionFixture
    from trocar.system import DiagramBuilder

    p_w0 = geometry.p_wrist_initial_world if geometry.p_wrist_initial_world is not None else geometry.p_port_world
    fixture = ForbiddenRegionFixture.below_surface(
        geometry.surface_center_world, geometry.normal_out_world, geometry.wall_depth_m
    )
    b = DiagramBuilder()
    b.add("sample", ExternalSource(LiveSample.none(p_w0, geometry.surface_center_world)))
    _add_fixture(b, geometry, options, fixture)
    _add_controller_and_safety(b, geometry, options, p_w0)
    b.add("command", _CommandSink(on_command))
    b.add("record", _RecordSink(on_record))
    b.add("heartbeat", _Heartbeat(options.heartbeat_hz))
    _connect(b, geometry)
    return b.build(), fixture


def _add_fixture(b, geometry: LiveGeometry, options: LiveOptions, fixture) -> None:
    """``fixture``: the known wall (Hager et al.'s forbidden region), or with ``wall="tracked"`` the wall beneath
    the tracked surface (conservative while the surface is lost or old), fed by ``sample.surface``."""
    from trocar.control import ForbiddenRegionSystem

    if options.wall == "tracked":
        from trocar.control import TrackedSurfaceSystem
        from trocar.control.tracked_surface import TrackedSurfaceFixture

        tracked = TrackedSurfaceFixture(
            geometry.surface_center_world,
            geometry.normal_out_world,
            depth_m=geometry.wall_depth_m,
            conservative_margin_m=options.conservative_margin_m,
            max_age_s=options.max_surface_age_s,
        )
        b.add("fixture", TrackedSurfaceSystem(tracked))
        b.connect("sample.surface", "fixture.surface")
    else:
        b.add("fixture", ForbiddenRegionSystem(fixture))


def _add_controller_and_safety(b, geometry: LiveGeometry, options: LiveOptions, p_w0) -> None:
    """``controller`` (the tip controller of ``options.controller``) and ``safety`` (the monitor, starting at
    ``p_w0``; its speed limit 1.5 times the controller's step limit at the tracker's rate)."""
    from trocar.control.flexion import controller_for_variant
    from trocar.control.safety import SafetyMonitor

    b.add(
        "controller",
        controller_for_variant(
            options.controller,
            geometry.rod_length_m,
            geometry.EI_n_m2,
            gain=options.gain,
            max_wrist_step_m=options.max_wrist_step_m,
            max_sample_age_s=options.watchdog_s,
        ),
    )
    b.add(
        "safety",
        SafetyMonitor(
            p_w0,
            max_sample_age_s=options.watchdog_s,
            tracking_error_limit_m=options.tracking_error_limit_m,
            max_speed_m_s=options.max_wrist_step_m * geometry.tracker_rate_hz * 1.5,
        ),
    )


def _connect(b, geometry: LiveGeometry) -> None:
    """The links of the module docstring's diagram (the port fixed at the geometry's)."""
    b.connect("sample.p_master_world", "fixture.p_tip_desired_world")
    b.connect("fixture.p_tip_adjusted_world", "controller.p_tip_desired_world")
    b.connect("sample.p_wrist_world", "controller.p_wrist_world")
    b.connect("sample.wrist_direction_world", "controller.wrist_direction_world")
    b.fix_input("controller.p_port_world", geometry.p_port_world)
    b.connect("sample.p_tip_world", "controller.p_tip_measured_world")
    b.connect("sample.tip_direction_world", "controller.tip_direction_world")
    b.connect("sample.t_wrist_s", "controller.t_wrist_sample_s")
    b.connect("sample.t_tip_s", "controller.t_tip_sample_s")
    b.connect("controller.p_wrist_desired_world", "safety.p_wrist_requested_world")
    b.connect("sample.p_wrist_world", "safety.p_wrist_measured_world")
    b.connect("sample.sample_times_s", "safety.sample_times_s")
    b.connect("safety", "command")
    b.connect("sample", "record.sample")
    b.connect("fixture", "record.region")
    b.connect("controller", "record.control")
    b.connect("safety", "record.safety")
