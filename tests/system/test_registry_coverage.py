"""``discover_leaf_systems`` finds every component of the package (the conformance suite checks each one
it finds: ``tests/conformance/test_conformance.py``), skips abstract bases, and says which module it
skipped for a missing optional dependency."""

import sys
import textwrap
import warnings

import pytest

from trocar.system import LeafSystem
from trocar.system.testing import DiscoveryWarning, discover_leaf_systems, is_abstract


def test_every_module_that_defines_a_leaf_system_is_walked():
    found = discover_leaf_systems()
    modules = {c.__module__ for c in found}
    names = {c.__qualname__ for c in found}
    assert LeafSystem not in found
    assert len(found) >= 50 and len(modules) >= 25, (len(found), sorted(modules))
    # the bench process and the live loop (registered nowhere before), the contract's own sources, a pure layer
    assert {"EndoscopeSystem", "_Publisher", "_FramePublisher", "_Heartbeat"} <= names
    assert {"Recorder", "ConstantSource", "FunctionSource", "ExternalSource", "TipController", "SafetyMonitor"} <= names
    assert all(issubclass(c, LeafSystem) and not is_abstract(c) for c in found)
    assert found == sorted(found, key=lambda c: f"{c.__module__}.{c.__qualname__}")


def test_abstract_bases_are_skipped_and_missing_extras_are_named(tmp_path, monkeypatch):
    pkg = tmp_path / "toypkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "blocks.py").write_text(
        textwrap.dedent(
            """
            from dataclasses import dataclass
            from trocar.system import LeafSystem, Record

            @dataclass(frozen=True)
            class Out(Record):
                n: int

            class Base(LeafSystem):
                _abstract = True
                Outputs = Out

            class Concrete(Base):
                pass

            def factory():
                class Local(Base):
                    pass
                return Local
            """
        )
    )
    (pkg / "needs_extra.py").write_text("import a_dependency_that_is_not_installed\n")
    (pkg / "__main__.py").write_text("raise SystemExit('a __main__ module must not be run')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        found = discover_leaf_systems("toypkg")
    sys.modules["toypkg.blocks"].factory()  # a class made in a function is not a component of the package
    assert [c.__qualname__ for c in found] == ["Concrete"]
    messages = [str(w.message) for w in caught if issubclass(w.category, DiscoveryWarning)]
    assert messages == [
        "skipped toypkg.needs_extra: optional dependency 'a_dependency_that_is_not_installed' is not installed"
    ]


def test_an_import_error_inside_the_package_is_raised(tmp_path, monkeypatch):
    pkg = tmp_path / "brokenpkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "bad.py").write_text("import brokenpkg.missing_module\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ModuleNotFoundError, match="brokenpkg.missing_module"):
        discover_leaf_systems("brokenpkg")
