"""The tip-control chain of Beasley & Howe's Fig. 3 as one sub-diagram: fixture -> controller -> setpoint
request -> safety monitor, built in one place for every loop that closes it (the flexion bench, the
image-guided bench, ``trocar live`` and the examples)::

    <desired tip> --p_tip_desired_world--> fixture --p_tip_adjusted_world--> controller
    <wrist, tip, tangents, sample times> --------------------------------> controller
    controller --p_wrist_desired_world, hold--> request <--p_wrist_setpoint_world (held)-- safety
    request --p_wrist_requested_world--> safety <--measured wrist, sample times-- <plant side>
    safety --p_wrist_setpoint_world--> <plant side: the wrist's servo, or the robot's servo_cp>

The chain does not know its plant side: :func:`add_tip_chain` takes the output ports that feed it
(:class:`TipChainSources`, ``"system.port"`` names of blocks the caller added before it: a simulated rod and its
EM sensors, or the boundary blocks of a tracker and a robot) and leaves ``safety.p_wrist_setpoint_world`` for
the caller to connect to whatever moves the wrist. The four blocks are added consecutively, so within one
instant they step in the chain's order, after the sensing blocks added before them and before the actuation
added after them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trocar._contract import NAN3
from trocar.errors import ValidationError
from trocar.system import DiagramBuilder, LeafSystem, Record, all_finite, check_rate

__all__ = ["TipChainSources", "add_tip_chain", "SetpointRequest", "RequestInputs", "RequestOutputs"]

#: No setpoint (m, world): read-only, shared.


@dataclass(frozen=True)
class RequestInputs(Record):
    """The controller's new setpoint and hold flag, and the safety monitor's setpoint in force (m, world)."""

    p_wrist_desired_world: np.ndarray
    hold: bool
    p_wrist_setpoint_world: np.ndarray


@dataclass(frozen=True)
class RequestOutputs(Record):
    """The setpoint requested from the safety monitor (m, world)."""

    p_wrist_requested_world: np.ndarray


class SetpointRequest(LeafSystem):
    """What the controller asks the safety monitor for: its new setpoint, or -- when it holds without
    one (a hold before its first good update: NaN) -- the monitor's own setpoint in force, so that a
    controller with nothing to say keeps the robot where it is instead of tripping the monitor's
    non-finite watchdog (the rule of :func:`trocar.sim.flexion.bench.supervised_wrist_command`).

    Stateless (``reset()`` does nothing). NaN: a non-finite setpoint of a controller that does not hold
    is passed on (the monitor holds on it); a non-finite monitor setpoint is passed on the same way.
    """

    Inputs = RequestInputs
    Outputs = RequestOutputs
    on_nan = {
        "*": "propagate",
        "p_wrist_setpoint_world": "ignore",
    }  # read only when the controller holds without a setpoint

    def __init__(self, rate_hz: float | None = None):
        self.rate_hz = check_rate(rate_hz)

    def reset(self) -> None:
        pass

    def initial_output(self) -> RequestOutputs:
        return RequestOutputs(NAN3)

    def step(self, t: float, inputs: RequestInputs) -> RequestOutputs:
        p = inputs.p_wrist_desired_world
        if not inputs.hold or all_finite(p):
            return RequestOutputs(p)
        return RequestOutputs(inputs.p_wrist_setpoint_world)


@dataclass(frozen=True)
class TipChainSources:
    """The output ports (``"system.port"``) that feed the chain; ``None`` holds that input at ``None``.

    Attributes
    ----------
    p_tip_desired_world
        The desired tip before the fixture (the master, or the subject's hand).
    p_wrist_world, wrist_direction_world, t_wrist_sample_s
        The wrist the controller uses (EM sensor, encoders, the robot's ``measured_cp``), its tangent toward the
        tip (``None``: not measured) and the wrist sample's time.
    p_tip_measured_world, tip_direction_world, t_tip_sample_s
        The tracked (or fused) tip, its tangent (``None``: not measured) and the tip sample's time.
    p_wrist_measured_world
        The wrist the safety monitor checks its setpoint against (the robot's encoders or ``measured_cp``).
    sample_times_s
        The sample times the safety monitor's watchdog checks (a tuple port).
    """

    p_tip_desired_world: str
    p_wrist_world: str
    wrist_direction_world: str | None
    t_wrist_sample_s: str
    p_tip_measured_world: str
    tip_direction_world: str | None
    t_tip_sample_s: str
    p_wrist_measured_world: str
    sample_times_s: str


def add_tip_chain(
    b: DiagramBuilder,
    *,
    fixture: LeafSystem,
    controller: LeafSystem,
    safety: LeafSystem,
    p_port_world: np.ndarray,
    sources: TipChainSources,
) -> None:
    """Add and wire ``fixture``, ``controller``, ``request`` and ``safety`` (in that order) to ``b``.

    Parameters
    ----------
    b : DiagramBuilder
        Holds the blocks named in ``sources`` already.
    fixture : LeafSystem
        Input ``p_tip_desired_world``, output ``p_tip_adjusted_world`` (a forbidden-region or tracked-surface
        fixture; its other inputs, e.g. ``surface``, are the caller's to connect).
    controller : LeafSystem
        A :class:`~trocar.control.TipController` (its rate is the chain's: the request steps at it too).
    safety : LeafSystem
        A :class:`~trocar.control.safety.SafetyMonitor`.
    p_port_world : ndarray, shape (3,), m
        The port, fixed at the controller's ``p_port_world``.
    sources : TipChainSources
        Where the chain's inputs come from.

    Notes
    -----
    Not connected here: the fixture's inputs other than the desired tip, and ``safety.p_wrist_setpoint_world``
    (to the plant side's actuation).
    """
    if not isinstance(sources, TipChainSources):
        raise ValidationError(f"Expected sources a TipChainSources, got {type(sources).__name__}")
    b.add("fixture", fixture)
    b.add("controller", controller)
    b.add("request", SetpointRequest(rate_hz=controller.rate_hz))
    b.add("safety", safety)
    s = sources
    b.connect(s.p_tip_desired_world, "fixture.p_tip_desired_world")
    b.connect("fixture.p_tip_adjusted_world", "controller.p_tip_desired_world")
    b.connect(s.p_wrist_world, "controller.p_wrist_world")
    _connect_or_none(b, s.wrist_direction_world, "controller.wrist_direction_world")
    b.fix_input("controller.p_port_world", np.asarray(p_port_world, dtype=float))
    b.connect(s.p_tip_measured_world, "controller.p_tip_measured_world")
    _connect_or_none(b, s.tip_direction_world, "controller.tip_direction_world")
    b.connect(s.t_wrist_sample_s, "controller.t_wrist_sample_s")
    b.connect(s.t_tip_sample_s, "controller.t_tip_sample_s")
    b.connect("controller", "request")  # p_wrist_desired_world, hold
    # the setpoint in force, sampled: for event-driven blocks, a trigger here would step the chain again
    b.connect("safety.p_wrist_setpoint_world", "request.p_wrist_setpoint_world", triggers=False)
    b.connect("request", "safety")  # p_wrist_requested_world
    b.connect(s.p_wrist_measured_world, "safety.p_wrist_measured_world")
    b.connect(s.sample_times_s, "safety.sample_times_s")


def _connect_or_none(b: DiagramBuilder, src: str | None, dst: str) -> None:
    if src is None:
        b.fix_input(dst, None)
    else:
        b.connect(src, dst)
