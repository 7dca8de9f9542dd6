"""``check_study``: the study contract checked on a finished run directory.

- the run finished with every quick trial ok;
- ``summarize`` over the stored records (``records.parquet``) equals ``summary.json`` exactly;
- ``trocar report`` (``rebuild_report``) rebuilds ``report.html`` and the same ``summary.json``
  from the records alone, without running a trial (the study's trial function is replaced by one
  that fails the check if called) or any other simulation (``SimulatedClock.run`` likewise).

Used by ``tests/golden/test_golden.py`` on the run it makes for the snapshot (so each quick grid
runs once) and by ``test_check_study.py`` here.
"""

from __future__ import annotations

import json
from pathlib import Path


def _jsonable(value):
    from trocar.runner import to_jsonable

    return json.loads(json.dumps(to_jsonable(value), allow_nan=True))


def check_study(study: str, out) -> None:
    from trocar.runner import get_study, load_rows, read_json, rebuild_report

    out = Path(out)
    st = get_study(study)
    summary = read_json(out / "summary.json")
    rows, failed = load_rows(out)
    assert not failed, f"{study}: {len(failed)} quick trial(s) failed: {[r.get('error') for r in failed][:3]}"
    assert summary["trials"] == {"total": len(rows), "failed": 0}
    again = dict(st.summarize(rows))
    again["trials"] = {"total": len(rows), "failed": 0}
    assert _jsonable(again) == summary, f"{study}: summarize(records.parquet) differs from summary.json"

    report = out / "report.html"
    report.unlink()

    def no_trial(params, rng):
        raise AssertionError(f"{study}: rebuilding the report ran a trial")

    def no_simulation(self, *args, **kwargs):
        raise AssertionError(f"{study}: rebuilding the report ran a simulation (SimulatedClock.run)")

    from trocar.system import SimulatedClock

    original, original_run = st.trial, SimulatedClock.run
    object.__setattr__(st, "trial", no_trial)  # Study is frozen; restored below
    SimulatedClock.run = no_simulation  # a report that re-runs a bench outside st.trial is caught too
    try:
        path, _ = rebuild_report(out)
    finally:
        object.__setattr__(st, "trial", original)
        SimulatedClock.run = original_run
    assert Path(path) == report and report.stat().st_size > 0
    assert read_json(out / "summary.json") == summary
