"""The run directory's journal ``trials.jsonl``: how a run is resumed.

A header line (study, seed, quick, options, number of trials), then one line per finished trial, appended
and flushed as each arrives, so an interrupted run loses nothing finished. A rerun with the same header
takes the trials whose status is ``ok`` from it and runs the others; a different header is refused.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from trocar.errors import ValidationError
from trocar.runner._grid import Trial
from trocar.runner._rundir import to_jsonable

JOURNAL = "trials.jsonl"


def journal_header(ref: str, seed: int, quick: bool, options: Mapping[str, Any], n: int) -> dict:
    """The journal's first line: what a resumed run must have in common with this one."""
    return {
        "kind": "header",
        "study": ref,
        "seed": int(seed),
        "quick": bool(quick),
        "options": to_jsonable(dict(options)),
        "trials": n,
    }


def write_journal(path: Path, header: dict, entries: list[dict]) -> None:
    """Write the journal afresh (atomically): the header line, then one line per entry."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    with tmp.open("w") as fh:
        fh.write(json.dumps(header) + "\n")
        for e in entries:
            fh.write(json.dumps(to_jsonable(e)) + "\n")
    os.replace(tmp, path)


def read_journal(path: Path, header: dict) -> dict[str, dict]:
    """Finished trials of a previous run with the same header (``trial_id -> entry``).

    Raises
    ------
    ValidationError
        The journal is of another study or other arguments (each differing key named).
    """
    if not path.exists():
        return {}
    done: dict[str, dict] = {}
    with path.open() as fh:
        lines = fh.read().splitlines()
    if not lines:
        return {}
    old = json.loads(lines[0])
    keys = ("study", "seed", "quick", "options", "trials")
    if any(old.get(k) != header[k] for k in keys):
        diff = ", ".join(f"{k}: {old.get(k)!r} on disk vs {header[k]!r} now" for k in keys if old.get(k) != header[k])
        raise ValidationError(
            "Expected --out to hold a run of the same study and arguments to resume it, got a different one "
            f"({diff}); use another --out"
        )
    for line in lines[1:]:
        try:
            entry = json.loads(line)
        except json.JSONDecodeError:  # a line cut short by an interruption
            continue
        if entry.get("kind") == "trial":
            done[entry["trial_id"]] = entry
    return done


def journal_entry(trial: Trial, result: dict) -> dict:
    """The journal line of a trial's result (an executor's ``TrialResult`` without its trace)."""
    return {
        "kind": "trial",
        "trial_id": trial.trial_id,
        "status": "ok" if result["ok"] else "failed",
        "record": result.get("record"),
        "error": result.get("error"),
        "traceback": result.get("traceback"),
        "attempts": result.get("attempts", 1),
        "duration_s": result.get("duration_s"),
    }
