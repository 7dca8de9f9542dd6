"""``--robot sim | igtl://HOST:PORT | dxl:/dev/ttyUSB0`` -> a robot backend."""

from __future__ import annotations

from trocar.errors import ValidationError


def open_robot(spec: str, **options):
    """The backend named by ``spec``; ``options`` go to its constructor.

    - ``sim``: :class:`~trocar.bench.SimulatedWristRobot` (options: ``p_wrist_initial_world``, ...);
    - ``igtl://HOST:PORT``: :class:`~trocar.bench.IgtlRobot` (``measured_device``, ``servo_device``, ...);
    - ``dxl:PORT`` (``dxl:/dev/ttyUSB0``): :class:`~trocar.bench.DynamixelRobot` (``ids``, ``kinematics``, ...).
    """
    text = str(spec).strip()
    if text == "sim":
        from trocar.sim.robot import SimulatedWristRobot

        return SimulatedWristRobot(**options)
    if text.startswith("igtl://"):
        from trocar.io.igtl import IgtlRobot

        return IgtlRobot(text, **options)
    if text.startswith("dxl:") and len(text) > 4:
        from trocar.hardware.dxl_robot import DynamixelRobot

        return DynamixelRobot(text[4:], **options)
    raise ValidationError(f"Expected --robot sim, igtl://HOST:PORT or dxl:PORT (e.g. dxl:/dev/ttyUSB0), got {spec!r}")
