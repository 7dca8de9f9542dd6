"""The haptic study's virtual-wall loop built once, its plant side a parameter.

One builder, two clocks (as :func:`trocar.sim.flexion.loop.build_flexion_loop` for flexion)::

    plant side: sensing -> renderer (VirtualWallRenderer, K * penetration) [-> passivity observer]
        -> plant side: actuation and record

- in simulated time (:class:`SimulatedWallSide`, the study's :func:`~trocar.sim.haptic.wall.build_wall_diagram`):
  the sensing is the hand's reference, the actuation the 5-DOF interface's joints with the hand on the tip
  (:class:`~trocar.sim.haptic.wall.HandDevicePlant`: inertia, friction, cable backlash, encoder resolution) and
  the recorders, the renderer periodic at 1 kHz reading the encoders the period starts from;
- on the wall clock (``trocar live --scenario haptic``, :mod:`trocar.bench._haptic_live`): the sensing is the
  device's ``measured_js`` as it arrives, the actuation its ``servo_jf``; the renderer event-driven (once per
  received sample, so the wall is one network round trip from the device).

Stepping order within a sample: the plant side's sensing, ``renderer``, ``passivity`` (with ``observer=True``),
then the plant side's actuation and record. The simulated side adds exactly the blocks and wires the study's
diagram had, in its order, so the study's records are unchanged (bitwise).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from trocar.sim.haptic.passivity import PassivityObserver
from trocar.system import Diagram, DiagramBuilder, LeafSystem, Recorder

__all__ = ["WallPlantSide", "SimulatedWallSide", "build_wall_loop"]


class WallPlantSide(Protocol):
    """What closes the wall loop around the renderer: the simulated device and hand, or a device's boundary
    blocks."""

    #: ``"system.port"`` of the encoder readings (rad, pitch, yaw, insertion pinion) the renderer reads.
    encoder_source: str

    def add_sensing(self, b: DiagramBuilder) -> None:
        """Add the blocks that step before the renderer."""

    def add_actuation(self, b: DiagramBuilder, command: str) -> None:
        """Add what follows the renderer (its :class:`~trocar.sim.haptic.wall.WallCommand` is the output of
        system ``command``): the device's torque input, and the sinks."""


class SimulatedWallSide:
    """The study's plant side: the hand's reference, the device with the hand on the tip, the recorders.

    Parameters
    ----------
    reference : HandReferenceSource
    plant : HandDevicePlant
    rate_hz : float
        The rendering rate (the recorders' rate).

    Blocks: ``reference`` (before the renderer); ``log`` (the link angles the period starts from, the commanded
    force, saturation), ``plant`` (the device and hand over the period), ``energy`` (the hand's work and the wall's
    energy into the device after the period).
    """

    encoder_source = "plant.q_encoder_rad"

    def __init__(self, reference: LeafSystem, plant: LeafSystem, rate_hz: float) -> None:
        self.reference, self.plant, self.rate_hz = reference, plant, rate_hz

    def add_sensing(self, b: DiagramBuilder) -> None:
        b.add("reference", self.reference)

    def add_actuation(self, b: DiagramBuilder, command: str) -> None:
        rate = self.rate_hz
        b.add("log", Recorder({"x_link_rad": np.ndarray, "force_n": float, "saturated": bool}, rate_hz=rate))
        b.add("plant", self.plant)
        b.add("energy", Recorder({"work_hand_j": float, "wall_energy_out_j": float}, rate_hz=rate))
        b.connect("reference", "plant")
        b.connect(f"{command}.tau_nm", "plant.tau_nm")
        b.connect("plant", "log")
        b.connect(command, "log")
        b.connect("plant", "energy")


def build_wall_loop(renderer: LeafSystem, plant: WallPlantSide, *, observer: bool = False) -> Diagram:
    """The virtual-wall loop: ``plant``'s sensing, ``renderer``, the observer, ``plant``'s actuation and record.

    Parameters
    ----------
    renderer : VirtualWallRenderer
        ``K * penetration`` on the encoders (periodic in simulated time, event-driven live).
    plant : WallPlantSide
    observer : bool
        Add ``passivity`` (:class:`~trocar.sim.haptic.passivity.PassivityObserver` at the renderer's rate), fed
        the encoders and the rendered torques; its :class:`~trocar.sim.haptic.passivity.PassivityEnergy` is
        there for the plant side's record. Default False (the study's diagram, unchanged).

    Returns
    -------
    Diagram
        Blocks in stepping order: the sensing, ``renderer``, ``passivity``, the actuation and the record.
    """
    b = DiagramBuilder()
    plant.add_sensing(b)
    b.add("renderer", renderer)
    if observer:
        b.add("passivity", PassivityObserver(rate_hz=renderer.rate_hz))
    plant.add_actuation(b, "renderer")
    b.connect(plant.encoder_source, "renderer.q_encoder_rad")
    if observer:
        b.connect(plant.encoder_source, "passivity.q_encoder_rad")
        b.connect("renderer.tau_nm", "passivity.tau_nm")
    return b.build()
