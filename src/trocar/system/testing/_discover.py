"""Find every LeafSystem of a package by importing all of its modules."""

from __future__ import annotations

import importlib
import pkgutil
import warnings

from trocar._contract._leaf import LeafSystem
from trocar.errors import MissingExtraError


class DiscoveryWarning(UserWarning):
    """A module skipped by :func:`discover_leaf_systems` (an optional dependency is missing)."""


def is_abstract(cls: type) -> bool:
    """True for a base meant to be subclassed: ``_abstract = True`` in the class's own body."""
    return bool(cls.__dict__.get("_abstract", False))


def discover_leaf_systems(package: str = "trocar") -> list[type]:
    """Every concrete :class:`~trocar.system.LeafSystem` subclass defined in ``package``.

    Imports each module of the package (``pkgutil.walk_packages``; ``__main__`` modules are not
    run), and returns the ``LeafSystem`` subclasses whose ``__module__`` is in the package,
    without the base class, classes defined inside functions, and bases marked
    ``_abstract = True`` in their own body, sorted by ``module.qualname``. A module that cannot be
    imported because an optional dependency is missing (:class:`~trocar.errors.MissingExtraError`,
    ``ModuleNotFoundError`` for a module outside the package) is skipped with a
    :class:`DiscoveryWarning` naming the module and the missing dependency; any other import
    error is raised.

    Parameters
    ----------
    package : str
        The package to walk (default the whole of ``trocar``).

    Returns
    -------
    list of type
    """
    root = importlib.import_module(package)
    for info in pkgutil.walk_packages(root.__path__, f"{package}.", onerror=_skip_unimportable):
        if info.name.rsplit(".", 1)[-1] == "__main__":
            continue
        try:
            importlib.import_module(info.name)
        except MissingExtraError as e:
            warnings.warn(f"skipped {info.name}: {e}", DiscoveryWarning, stacklevel=2)
        except ModuleNotFoundError as e:
            if e.name and (e.name == package or e.name.startswith(f"{package}.")):
                raise
            warnings.warn(
                f"skipped {info.name}: optional dependency {e.name!r} is not installed", DiscoveryWarning, stacklevel=2
            )
    found = {}
    stack = list(LeafSystem.__subclasses__())
    while stack:
        cls = stack.pop()
        stack.extend(cls.__subclasses__())
        in_package = cls.__module__ == package or cls.__module__.startswith(f"{package}.")
        if in_package and "<locals>" not in cls.__qualname__ and not is_abstract(cls):
            found[f"{cls.__module__}.{cls.__qualname__}"] = cls
    return [found[k] for k in sorted(found)]


def _skip_unimportable(name: str) -> None:
    # walk_packages yields a package before importing it to list its children, so a package that
    # fails here has already failed (and been skipped with its reason, or raised) in the loop.
    return None
