"""Study discovery through the ``trocar.studies`` entry-point group (no runner -> studies import)."""

import pkgutil
import subprocess
import sys
from importlib.metadata import EntryPoint

import pytest

import trocar.studies
from trocar.errors import ValidationError
from trocar.runner import _registry, get_study
from trocar.runner._registry import available_studies


def test_every_builtin_study_module_is_registered():
    modules = {i.name for i in pkgutil.iter_modules(trocar.studies.__path__) if not i.name.startswith("_")}
    registered = available_studies()
    assert {n.replace("-", "_") for n in registered} >= modules
    for name in modules:
        assert registered[name.replace("_", "-")] == f"trocar.studies.{name}:STUDY"
        assert get_study(name.replace("_", "-")).name == name.replace("_", "-")


def test_listing_the_studies_imports_none_of_them():
    code = (
        "import sys, trocar.runner as r; names = r.available_studies(); "
        "assert names and not [m for m in sys.modules if m.startswith('trocar.studies')], sorted(sys.modules)"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def _fake(monkeypatch, eps):
    monkeypatch.setattr(_registry, "entry_points", lambda group: [e for e in eps if e.group == group])


def test_a_users_package_registers_a_study_the_same_way(monkeypatch):
    eps = [
        EntryPoint("flexion", "trocar.studies.flexion:STUDY", "trocar.studies"),
        EntryPoint("my-study", "trocar.studies.homing:STUDY", "trocar.studies"),
        EntryPoint("other", "x:y", "some.other.group"),
    ]
    _fake(monkeypatch, eps)
    assert available_studies() == {"flexion": "trocar.studies.flexion:STUDY", "my-study": "trocar.studies.homing:STUDY"}
    assert get_study("my-study").name == "homing"


def test_two_targets_for_one_name_are_refused(monkeypatch):
    _fake(
        monkeypatch,
        [EntryPoint("flexion", "a.b:STUDY", "trocar.studies"), EntryPoint("flexion", "c.d:STUDY", "trocar.studies")],
    )
    with pytest.raises(ValidationError, match="'a.b:STUDY' and 'c.d:STUDY'"):
        available_studies()


def test_an_unknown_name_lists_what_is_registered(monkeypatch):
    _fake(monkeypatch, [])
    with pytest.raises(ValidationError, match="is trocar installed"):
        get_study("flexion")
