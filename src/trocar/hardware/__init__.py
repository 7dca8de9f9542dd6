"""Hardware (I/O): the dynamixel-sdk driver, the Protocol 2.0 emulator, the homing runner and the MX-106 chain.

The MX-106 register map and codec are pure (``trocar.devices.dynamixel``, re-exported here, so the simulator uses
them without this package); the driver (``trocar.hardware.driver``), the emulator (``trocar.hardware.emulator``)
and the homing runner (``trocar.hardware.homing_run``) are imported on use, so importing ``trocar.hardware`` opens
nothing and needs no serial library.
"""

from trocar.devices import dynamixel
from trocar.devices.dynamixel import MX106, RegisterItem

__all__ = ["dynamixel", "MX106", "RegisterItem"]
