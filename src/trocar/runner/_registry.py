"""Finding studies by name: the ``trocar.studies`` entry-point group, or ``module:attribute`` references.

A study registers itself in its package's metadata, so the runner never imports the studies it
runs (no cycle: every study imports :mod:`trocar.runner`). trocar's own are declared in its
``pyproject.toml``; a package of your own adds its studies the same way::

    [project.entry-points."trocar.studies"]
    my-study = "my_package.my_study:STUDY"

and ``trocar reproduce --list`` shows them beside the built-in ones once it is installed.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points

from trocar.errors import ValidationError
from trocar.runner._study import Study

#: The entry-point group studies register under.
ENTRY_POINT_GROUP = "trocar.studies"


def available_studies() -> dict[str, str]:
    """``{cli_name: "module:attribute"}`` of the registered studies, sorted by name.

    Raises
    ------
    ValidationError
        Two distributions register one name with different targets.
    """
    out: dict[str, str] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in out and out[ep.name] != ep.value:
            raise ValidationError(
                f"Expected one study named {ep.name!r}, got two registered: {out[ep.name]!r} and {ep.value!r}"
            )
        out[ep.name] = ep.value
    return dict(sorted(out.items()))


def study_reference(name: str) -> str:
    """The ``module:attribute`` reference of a study given by CLI name or by reference."""
    if ":" in name:
        return name
    studies = available_studies()
    if name not in studies:
        listing = ", ".join(studies) if studies else "(none: is trocar installed? pip install -e .)"
        raise ValidationError(f"Unknown study {name!r}; available studies: {listing}")
    return studies[name]


def get_study(name: str) -> Study:
    """Import and return the study named ``name`` (a CLI name or ``module:attribute``)."""
    ref = study_reference(name)
    module_name, _, attr = ref.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        raise ValidationError(f"Expected an importable study module, got {module_name!r} ({exc})") from exc
    study = getattr(module, attr or "STUDY", None)
    if not isinstance(study, Study):
        raise ValidationError(f"Expected {ref!r} to be a trocar.runner.Study, got {type(study).__name__}")
    return study
