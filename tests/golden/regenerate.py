"""Golden snapshots of the studies' ``--quick`` ``summary.json`` (behaviour preserved across refactors).

Each study listed in :data:`STUDIES` is run with ``--quick``, seed 0, in this process (the same
trials, generators and summary as ``trocar reproduce STUDY --quick --seed 0 --in-process``); its
``summary.json``, with the timing fields left out (:func:`strip_timing`), is compared with the
committed snapshot ``tests/golden/STUDY.json`` by ``test_golden.py``.

Cross-machine tolerance (the one ``docs/runner.md`` states): continuous metrics agree to
``rel 1e-6`` or ``abs 1e-9``; counts, booleans, strings and discrete choices exactly. A metric that
legitimately differs across BLAS kernels by more gets a wider tolerance of its own in
:data:`WIDER`, with the reason beside it.

Regenerate a snapshot after an *intended* change (and say in the commit which number moved and why)::

    .venv/bin/python tests/golden/regenerate.py fixtures          # one study
    .venv/bin/python tests/golden/regenerate.py --all             # every study in STUDIES

Adding a study: add its name to :data:`STUDIES`, and its timing keys to :data:`TIMING_KEYS` if it
reports any, then regenerate its snapshot. The closed-loop studies (``flexion``, ``image-guided``) have
a wider tolerance of their own (:data:`STUDY_TOL`, measured).
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent

#: Studies with a committed snapshot.
STUDIES = ("fixtures", "vision-surface", "vision-tool", "homing", "haptic", "flexion", "image-guided")

#: Seed of every snapshot run.
SEED = 0

#: Summary keys that measure the machine, not the model (wall time, frame rates): left out.
TIMING_KEYS = frozenset({"fps", "time_s", "wall_time_s", "run_time_s", "duration_s", "init_s", "seconds_per_frame"})

#: Default tolerances (docs/runner.md): relative and absolute, for continuous metrics.
REL_TOL = 1e-6
ABS_TOL = 1e-9

#: Per-metric wider tolerances: ``{(study, dotted.key.path): (rel, abs, reason)}``.
WIDER: dict[tuple[str, str], tuple[float, float, str]] = {}

#: Per-study tolerances for the closed loops, which amplify rounding: ``{study: (rel, abs, reason)}``.
STUDY_TOL: dict[str, tuple[float, float, str]] = {
    "flexion": (
        1e-4,
        1e-6,
        "closed loop through the rod solver: its quick summary differed by up to 2.7e-6 relative "
        "(3.5e-8 mm) between OpenBLAS Haswell with host numba code and OpenBLAS Prescott with generic numba code",
    ),
    "image-guided": (
        1e-4,
        1e-6,
        "closed loop through the rod solver, the surface tracker and the rendered tool tracker: "
        "up to 1.4e-5 relative (2.2e-7 mm) between the same two arithmetic set-ups",
    ),
}


def is_timing_key(key: str) -> bool:
    """True for a key that reports a duration or a rate of this machine."""
    k = key.lower()
    return (
        k in TIMING_KEYS
        or k.endswith("_fps")
        or k.startswith("fps_")
        or "wall" in k
        or k.endswith("_time_ms_per_frame")
    )


def strip_timing(value):
    """``value`` with every timing key (at any depth) removed."""
    if isinstance(value, dict):
        return {k: strip_timing(v) for k, v in value.items() if not is_timing_key(str(k))}
    if isinstance(value, list):
        return [strip_timing(v) for v in value]
    return value


def run_quick_into(study: str, out: Path, seed: int = SEED) -> dict:
    """Run the study's ``--quick`` grid into the run directory ``out``; its summary without timing keys."""
    from trocar.runner import read_json, run_study

    run_study(study, Path(out), quick=True, seed=seed, executor="inprocess", command=f"golden {study}")
    return strip_timing(read_json(Path(out) / "summary.json"))


def run_quick(study: str, seed: int = SEED) -> dict:
    """The study's ``--quick`` summary, timing keys removed (JSON round-tripped, as on disk)."""
    with tempfile.TemporaryDirectory(prefix=f"golden-{study}-") as tmp:
        return run_quick_into(study, Path(tmp) / "run", seed)


def snapshot_path(study: str) -> Path:
    return HERE / f"{study}.json"


def load_snapshot(study: str) -> dict:
    return json.loads(snapshot_path(study).read_text())


def compare(study: str, expected, actual, path: str = "") -> list[str]:
    """Differences between a snapshot and a fresh summary, one line each (empty: they agree)."""
    where = path or "<summary>"
    if isinstance(expected, dict):
        if not isinstance(actual, dict):
            return [f"{where}: expected an object, got {type(actual).__name__}"]
        out = []
        for k in sorted(set(expected) | set(actual), key=str):
            sub = f"{path}.{k}" if path else str(k)
            if k not in actual:
                out.append(f"{sub}: missing (snapshot {expected[k]!r})")
            elif k not in expected:
                out.append(f"{sub}: new key (value {actual[k]!r}); regenerate the snapshot if intended")
            else:
                out += compare(study, expected[k], actual[k], sub)
        return out
    if isinstance(expected, list):
        if not isinstance(actual, list) or len(actual) != len(expected):
            return [f"{where}: expected a list of {len(expected)}, got {actual!r:.200}"]
        out = []
        for i, (e, a) in enumerate(zip(expected, actual)):
            out += compare(study, e, a, f"{path}[{i}]")
        return out
    # counts, booleans, strings, None: exact
    if isinstance(expected, (bool, int, str, type(None))) and not isinstance(expected, float):
        return (
            []
            if expected == actual and type(expected) is type(actual)
            else [f"{where}: expected {expected!r}, got {actual!r}"]
        )
    if isinstance(expected, (int, float)) and isinstance(actual, (int, float)) and not isinstance(actual, bool):
        e, a = float(expected), float(actual)
        if math.isnan(e) or math.isnan(a):
            return [] if math.isnan(e) and math.isnan(a) else [f"{where}: expected {e!r}, got {a!r}"]
        default = STUDY_TOL.get(study, (REL_TOL, ABS_TOL, ""))
        rel, abs_, _ = WIDER.get((study, path), default)
        if math.isclose(a, e, rel_tol=rel, abs_tol=abs_):
            return []
        return [
            f"{where}: expected {e!r}, got {a!r} (rel {abs(a - e) / max(abs(e), 1e-300):.2e}; tolerance rel {rel:g} / abs {abs_:g})"
        ]
    return [f"{where}: expected {expected!r}, got {actual!r}"]


def regenerate(study: str) -> Path:
    """Run the study and write its snapshot; return the path."""
    if study not in STUDIES:
        raise SystemExit(
            f"regenerate.py: expected a study in {', '.join(STUDIES)} (or add it to STUDIES), got {study!r}"
        )
    path = snapshot_path(study)
    path.write_text(json.dumps(run_quick(study), indent=1, sort_keys=True, allow_nan=True) + "\n")
    return path


def main(argv: list[str]) -> int:
    names = list(STUDIES) if argv == ["--all"] else argv
    if not names:
        print(f"usage: regenerate.py STUDY [STUDY ...] | --all   (studies: {', '.join(STUDIES)})", file=sys.stderr)
        return 2
    for name in names:
        print(f"wrote {regenerate(name)}")
    return 0


if __name__ == "__main__":
    import os

    os.environ.setdefault("MPLBACKEND", "Agg")
    sys.exit(main(sys.argv[1:]))
