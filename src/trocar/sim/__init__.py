"""Simulation (time and randomness): the wrist inner loop and the scenarios, each a :mod:`trocar.system` diagram."""

from trocar.sim._wrist import WristInputs, WristOutputs, WristPDPlant, WristSensor, WristSensorOutputs

__all__ = [
    "WristInputs",
    "WristOutputs",
    "WristPDPlant",
    "WristSensor",
    "WristSensorOutputs",
]
