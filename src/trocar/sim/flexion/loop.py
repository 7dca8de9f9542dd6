"""Beasley & Howe's flexion loop (Fig. 3) built once, its plant side a parameter.

One builder, two clocks (Drake's hardware/simulator swap behind the same ports)::

    plant side: sensing -> tip-control chain (trocar.sim.tip_chain) -> plant side: actuation; record

- in simulated time (:func:`trocar.sim.flexion.bench.build_flexion_diagram`): the sensing is the rod with its
  EM sensors and the synthetic subject, the actuation the wrist's PD plant (1 kHz), the chain periodic at the
  tracker's 144 Hz;
- on the wall clock (``trocar live``, :mod:`trocar.bench._live_diagram`): the sensing is a tracker's frames and
  the robot's measured wrist, the actuation the robot's ``servo_cp``, the chain event-driven (once per tracker
  update).

:class:`FlexionLoopSpec` is what the chain is made of (the controller variant and its parameters, the wall, the
safety monitor's limits); :class:`FlexionPlantSide` is what a plant side provides.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from trocar.control import ForbiddenRegionSystem
from trocar.control.flexion import controller_for_variant
from trocar.control.forbidden_region import ForbiddenRegionFixture
from trocar.control.safety import SafetyMonitor
from trocar.sim.tip_chain import TipChainSources, add_tip_chain
from trocar.system import Diagram, DiagramBuilder, LeafSystem

__all__ = ["FlexionLoopSpec", "FlexionPlantSide", "build_flexion_loop", "known_wall"]


@dataclass(frozen=True)
class FlexionLoopSpec:
    """The tip-control chain of the flexion loop (m, world frame; s; Hz).

    Attributes
    ----------
    variant : str
        The controller (``trocar.control.flexion.VARIANTS``).
    rod_length_m, EI_n_m2
        The rod's length and bending stiffness (the flexed model's).
    p_port_world, p_wrist_initial_world
        The port, and where the safety monitor's setpoint starts (the robot's wrist).
    surface_center_world, normal_out_world, wall_depth_m
        The known surface and the forbidden region's wall ``wall_depth_m`` beneath it (the default fixture).
    rate_hz
        The chain's rate: the tracker's (periodic, in simulated time) or ``None`` (event-driven: once per
        tracker update, on the wall clock).
    controller_kwargs
        More :func:`~trocar.control.flexion.controller_for_variant` arguments (gain, step limit, watchdog, ...).
    safety_kwargs
        More :class:`~trocar.control.safety.SafetyMonitor` arguments (speed bound, watchdog, tracking-error
        limit).
    """

    variant: str
    rod_length_m: float
    EI_n_m2: float
    p_port_world: np.ndarray
    p_wrist_initial_world: np.ndarray
    surface_center_world: np.ndarray
    normal_out_world: np.ndarray
    wall_depth_m: float
    rate_hz: float | None
    controller_kwargs: dict = field(default_factory=dict)
    safety_kwargs: dict = field(default_factory=dict)


class FlexionPlantSide(Protocol):
    """What closes the flexion loop around the chain: a simulated bench or the boundary blocks of real devices."""

    def add_sensing(self, b: DiagramBuilder) -> TipChainSources:
        """Add the blocks the chain reads (before it); return where each of its inputs comes from."""

    def add_actuation(self, b: DiagramBuilder, setpoint: str) -> None:
        """Add what follows the safety monitor's ``setpoint`` port (the wrist's servo, or the robot's)."""

    def add_record(self, b: DiagramBuilder, sources: TipChainSources) -> None:
        """Add the sinks (the trial's recorder, the live run's table and its supervision tick)."""


def known_wall(spec: FlexionLoopSpec) -> ForbiddenRegionFixture:
    """The forbidden region ``spec.wall_depth_m`` beneath the known surface (Hager et al.'s fixture)."""
    return ForbiddenRegionFixture.below_surface(spec.surface_center_world, spec.normal_out_world, spec.wall_depth_m)


def build_flexion_loop(
    spec: FlexionLoopSpec,
    plant: FlexionPlantSide,
    *,
    fixture: LeafSystem | None = None,
    fixture_inputs: dict[str, str] | None = None,
) -> Diagram:
    """The flexion loop: ``plant``'s sensing, the tip-control chain of ``spec``, ``plant``'s actuation and sinks.

    Parameters
    ----------
    spec : FlexionLoopSpec
    plant : FlexionPlantSide
    fixture : LeafSystem, optional
        The chain's fixture (default: :class:`~trocar.control.ForbiddenRegionSystem` over :func:`known_wall`
        at the chain's rate); e.g. a :class:`~trocar.control.TrackedSurfaceSystem` for the wall beneath a
        tracked surface.
    fixture_inputs : dict, optional
        ``{fixture input: "system.port"}``: the fixture's inputs other than the desired tip (e.g.
        ``{"surface": "surface"}``), from blocks the plant side added; sampled (read with each desired tip, never
        stepping the chain on their own).

    Returns
    -------
    Diagram
        Blocks in stepping order: the sensing, ``fixture``, ``controller``, ``request``, ``safety``, the
        actuation, the sinks.
    """
    b = DiagramBuilder()
    sources = plant.add_sensing(b)
    if fixture is None:
        fixture = ForbiddenRegionSystem(known_wall(spec), rate_hz=spec.rate_hz)
    controller = controller_for_variant(
        spec.variant, spec.rod_length_m, spec.EI_n_m2, rate_hz=spec.rate_hz, **spec.controller_kwargs
    )
    safety = SafetyMonitor(spec.p_wrist_initial_world, rate_hz=spec.rate_hz, **spec.safety_kwargs)
    add_tip_chain(
        b, fixture=fixture, controller=controller, safety=safety, p_port_world=spec.p_port_world, sources=sources
    )
    for port, src in (fixture_inputs or {}).items():
        b.connect(src, f"fixture.{port}", triggers=False)
    plant.add_actuation(b, "safety.p_wrist_setpoint_world")
    plant.add_record(b, sources)
    return b.build()
