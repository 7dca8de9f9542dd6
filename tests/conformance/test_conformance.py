"""The component contract, checked by ``trocar.system.testing`` over every component of the package.

Each entry of ``registry.py`` is run through every check of :data:`trocar.system.testing.CHECKS`
(typed records, rate, initial output, frozen outputs, inputs never mutated, seeded runs, the
declared NaN and stale behaviour, reset after a drive through the hold and fallback branches,
no clock read, a run in a diagram). The components are discovered, not listed: a component of
the package without a registry entry fails ``test_every_discovered_component_is_registered``.
"""

import functools

import numpy as np
import pytest
from tests.conformance import registry as R

from trocar.system.testing import discover_leaf_systems, parametrize_with_checks


@pytest.fixture(autouse=True)
def _proposed_declarations(monkeypatch):
    """The declarations proposed for classes in files owned by work in progress (see ``R.PROPOSED``)."""
    for cls, attrs in R.proposed_classes().items():
        for attr, value in attrs.items():
            monkeypatch.setattr(cls, attr, value)


@parametrize_with_checks([e.case() for e in R.REGISTRY])
def test_component_keeps_the_contract(system, check):
    check(system)


@pytest.mark.parametrize(
    "name, scenario", [(e.name, s) for e in R.REGISTRY for s in e.scenarios], ids=lambda v: getattr(v, "__name__", v)
)
def test_documented_behaviour(name, scenario):
    scenario(np.random.default_rng(2))


@functools.cache
def _registered() -> frozenset:
    return frozenset(type(e.make(np.random.default_rng(0))) for e in R.REGISTRY)


def test_every_discovered_component_is_registered():
    discovered = discover_leaf_systems()
    assert len(discovered) >= 50, [c.__qualname__ for c in discovered]
    missing = [f"{c.__module__}.{c.__qualname__}" for c in discovered if c not in _registered()]
    assert not missing, f"LeafSystems with no entry (representative inputs) in tests/conformance/registry.py: {missing}"


def test_every_registered_component_is_discovered():
    """No entry checks a class from outside the package under the package's name (the test
    systems of the registry itself excepted)."""
    outside = {c for c in _registered() if not c.__module__.startswith("trocar.")}
    assert not outside, outside
