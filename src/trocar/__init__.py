"""trocar: accurate, safe control of minimally invasive surgical instruments.

Subpackages follow the layers of the design (imports point down only):

- :mod:`trocar.geometry` -- rotations, rigid transforms, projection operators, planes (pure).
- :mod:`trocar.instruments` -- rigid and flexible shafts (pure).
- :mod:`trocar.control` -- Jacobian tip controllers (pure).
- :mod:`trocar.sim` -- plants and the multi-rate loop (time, randomness).
- :mod:`trocar.runner` -- run directories (I/O).
- :mod:`trocar.cli` -- the ``trocar`` command.
"""

from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _version

try:
    __version__ = _version("trocar")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
