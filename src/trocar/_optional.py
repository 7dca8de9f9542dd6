"""Optional dependencies: imported where they are used, and a one-line error naming the extra when missing.

trocar's core install (``pip install trocar``) needs only numpy, scipy, numba, pyarrow, matplotlib,
pydantic, typer and rich. Everything else sits in an extra (``pyproject.toml``); code that needs one
calls :func:`require` at the point of use, never at module top, so that importing a module, listing
the studies or reading the help never fails on a missing extra.
"""

from __future__ import annotations

import importlib
import importlib.util
from types import ModuleType

from trocar.errors import MissingExtraError

EXTRAS: dict[str, tuple[str, str]] = {
    # import name: (extra, distribution name)
    "cv2": ("vision", "opencv-python-headless"),
    "skimage": ("vision", "scikit-image"),
    "dynamixel_sdk": ("hardware", "dynamixel-sdk"),
    "serial": ("hardware", "pyserial"),
    "dask": ("cluster", "dask[distributed]"),
    "distributed": ("cluster", "dask[distributed]"),
    "statsmodels": ("stats", "statsmodels"),
    "pyigtl": ("igtl", "pyigtl"),
    "mcap": ("mcap", "mcap"),
    "foxglove": ("mcap", "foxglove-sdk"),
}


def _top(module: str) -> str:
    return module.split(".", 1)[0]


def missing_extra(module: str, purpose: str | None = None) -> MissingExtraError:
    """The error for a missing optional module: one line naming the extra to install."""
    top = _top(module)
    extra, dist = EXTRAS.get(top, (None, top))
    what = f" for {purpose}" if purpose else ""
    if extra is None:
        return MissingExtraError(f"{dist} is not installed{what}: pip install {dist}")
    return MissingExtraError(f"{dist} is not installed{what}: pip install 'trocar[{extra}]'", extra=extra)


def require(module: str, purpose: str | None = None) -> ModuleType:
    """Import ``module`` or raise :class:`~trocar.errors.MissingExtraError` naming its extra.

    Parameters
    ----------
    module : str
        Import name, e.g. ``"cv2"`` or ``"dask.distributed"``.
    purpose : str, optional
        What needs it, for the message (``"the vision-tool study"``).
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        # only a missing module is "not installed"; a broken install re-raises
        name = getattr(exc, "name", None) or ""
        if name and _top(name) != _top(module) and not module.startswith(name):
            raise
        raise missing_extra(module, purpose) from exc


def available(module: str) -> bool:
    """Whether ``module`` can be imported (without importing it)."""
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False
