"""Golden snapshots: every snapshotted study's ``--quick`` summary equals its committed snapshot,
and the same run passes ``check_study`` (``tests/conformance/check_study.py``).

The tolerance is the cross-machine one (``regenerate.py``: rel 1e-6 / abs 1e-9 for continuous
metrics, rel 1e-4 / abs 1e-6 for the closed-loop flexion and image-guided studies, counts and choices
exact). Regenerate after an intended change with
``.venv/bin/python tests/golden/regenerate.py STUDY`` and say in the commit what moved and why.

``fixtures``, ``vision-surface``, ``vision-tool``, ``flexion`` and ``image-guided`` take over a few
seconds each and their quick grids also run in ``tests/studies/``: marked ``slow``. ``homing`` (its quick grid runs only here in
full) and ``haptic`` (a few seconds) stay unmarked.
"""

import importlib.util
import math
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location("trocar_golden_regenerate", Path(__file__).with_name("regenerate.py"))
G = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(G)
_spec = importlib.util.spec_from_file_location(
    "trocar_check_study", Path(__file__).parents[1] / "conformance" / "check_study.py"
)
CS = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(CS)

SLOW = {"fixtures", "vision-surface", "vision-tool", "flexion", "image-guided"}


@pytest.mark.parametrize("study", [pytest.param(s, marks=[pytest.mark.slow] if s in SLOW else []) for s in G.STUDIES])
def test_quick_summary_matches_snapshot(study, tmp_path):
    expected = G.load_snapshot(study)
    actual = G.run_quick_into(study, tmp_path / "run")
    diffs = G.compare(study, expected, actual)
    assert not diffs, f"{study}: {len(diffs)} difference(s) from tests/golden/{study}.json:\n" + "\n".join(diffs[:20])
    CS.check_study(study, tmp_path / "run")  # the same run: records -> summary, report without a trial


def test_every_study_has_a_snapshot_file():
    for study in G.STUDIES:
        assert G.snapshot_path(study).is_file(), f"missing snapshot for {study}; run regenerate.py {study}"


def test_compare_reports_each_kind_of_difference():
    snap = {"a": 1.0, "n": 3, "ok": True, "name": "x", "nested": {"b": [1.0, 2.0]}, "gone": 1.0}
    same = {"a": 1.0 + 5e-7, "n": 3, "ok": True, "name": "x", "nested": {"b": [1.0, 2.0 + 1e-12]}, "gone": 1.0}
    assert G.compare("s", snap, same) == []
    moved = {"a": 1.0 + 2e-6, "n": 4, "ok": False, "name": "y", "nested": {"b": [1.0]}, "new": 0.0}
    diffs = G.compare("s", snap, moved)
    text = "\n".join(diffs)
    assert "a: expected 1.0" in text and "n: expected 3, got 4" in text and "ok: expected True, got False" in text
    assert "name: expected 'x', got 'y'" in text and "nested.b: expected a list of 2" in text
    assert "gone: missing" in text and "new: new key" in text
    assert len(diffs) == 7
    # a count is exact (an int is not a float), NaN equals NaN only
    assert G.compare("s", {"n": 3}, {"n": 3.0}) != []
    assert G.compare("s", {"v": math.nan}, {"v": math.nan}) == []
    assert G.compare("s", {"v": math.nan}, {"v": 0.0}) != []


def test_strip_timing_removes_rates_and_durations_at_any_depth():
    s = {
        "fps": {"trocar": 30.0},
        "rmse_px": {"trocar": {"a": 0.1}},
        "wall_time_s": 3.0,
        "rows": [{"duration_s": 1.0, "error_mm": 2.0}],
    }
    assert G.strip_timing(s) == {"rmse_px": {"trocar": {"a": 0.1}}, "rows": [{"error_mm": 2.0}]}
