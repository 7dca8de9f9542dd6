"""Every LeafSystem of the modules put on the contract in this slice is registered in the conformance
suite (``tests/conformance/registry.py``), so none escapes its checks."""

import importlib
import importlib.util
import sys
from pathlib import Path

import numpy as np

from trocar.system import LeafSystem

MODULES = (
    "trocar.control._tip_system",
    "trocar.control.flexion",
    "trocar.control._region_systems",
    "trocar.control.safety",
    "trocar.perception.kalman",
    "trocar.perception._tracker_system",
    "trocar.calibration.homing",
    "trocar.sim.homing.bench",
    "trocar.sim.cooperative.operator",
    "trocar.sim.cooperative.vision",
    "trocar.sim.cooperative.robot",
    "trocar.sim.cooperative.scene",
    "trocar.sim.cooperative.controller",
)


def test_every_leaf_system_of_the_migrated_modules_is_registered():
    spec = importlib.util.spec_from_file_location(
        "trocar_conformance_registry_cov", Path(__file__).parents[1] / "conformance" / "registry.py"
    )
    R = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = R
    spec.loader.exec_module(R)
    registered = {type(e.make(np.random.default_rng(0))) for e in R.REGISTRY}
    missing = []
    for name in MODULES:
        module = importlib.import_module(name)
        for value in vars(module).values():
            if isinstance(value, type) and issubclass(value, LeafSystem) and value.__module__ == module.__name__:
                if value not in registered and not any(issubclass(r, value) for r in registered):
                    missing.append(f"{name}.{value.__name__}")
    assert not missing, f"LeafSystems not in tests/conformance/registry.py: {missing}"
