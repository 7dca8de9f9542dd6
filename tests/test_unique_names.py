"""One meaning per class name: no two different classes defined in trocar share a name.

Every module of the package is imported (``pkgutil.walk_packages``; a module whose optional dependency is
missing is skipped, ``__main__`` is not run); a class counts for the module that defines it (its
``__module__``), so a re-export is not a second class.
"""

import importlib
import inspect
import pkgutil
from collections import defaultdict

import pytest

import trocar


def _modules():
    for info in pkgutil.walk_packages(trocar.__path__, "trocar."):
        if info.name.rsplit(".", 1)[-1] == "__main__":
            continue  # runs the CLI
        try:
            yield importlib.import_module(info.name)
        except ImportError as exc:  # an optional extra (pyigtl, mcap, cv2, dask, ...) not installed
            if getattr(exc, "name", None) and not str(exc.name).startswith("trocar"):
                continue
            raise


def classes_by_name() -> dict[str, set[str]]:
    """``{class name: {"module.QualifiedName", ...}}`` of every class defined in the package."""
    out: dict[str, set[str]] = defaultdict(set)
    for module in _modules():
        for obj in vars(module).values():
            if inspect.isclass(obj) and obj.__module__ == module.__name__:
                out[obj.__name__].add(f"{obj.__module__}.{obj.__qualname__}")
    return out


def duplicates(names: dict[str, set[str]]) -> dict[str, list[str]]:
    return {k: sorted(v) for k, v in sorted(names.items()) if len(v) > 1}


def test_every_class_name_has_one_meaning():
    found = classes_by_name()
    assert len(found) > 300  # the walk reached the whole package
    dups = duplicates(found)
    assert not dups, "class names defined more than once:\n" + "\n".join(
        f"  {k}: {', '.join(v)}" for k, v in dups.items()
    )


def test_the_check_reports_a_name_defined_twice():
    names = {
        "WristState": {"trocar.sim.demo.WristState", "trocar.bench.x.WristState"},
        "Plane": {"trocar.geometry.Plane"},
    }
    assert duplicates(names) == {"WristState": ["trocar.bench.x.WristState", "trocar.sim.demo.WristState"]}


@pytest.mark.parametrize(
    "name", ["WristPlantSystem", "WristState", "TrackerSample", "OperatorInputs", "OperatorOutputs"]
)
def test_the_names_issue_28_found_twice_are_defined_at_most_once(name):
    assert len(classes_by_name().get(name, ())) <= 1
