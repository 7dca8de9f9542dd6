"""A core install (``pip install trocar``, no extras): every verb either works or says, in one line, which
extra to install, and exits 2. Simulated with an import hook that blocks the optional modules
(``_blocked_imports.py``), in a subprocess per verb."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from trocar._optional import EXTRAS

HOOK = Path(__file__).with_name("_blocked_imports.py")
OPTIONAL = sorted(EXTRAS)  # every optional module trocar knows of


def _trocar(args, blocked=OPTIONAL, timeout=240):
    proc = subprocess.run(
        [sys.executable, str(HOOK), ",".join(blocked), "--", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "MPLBACKEND": "Agg"},
    )
    return proc.returncode, proc.stdout, proc.stderr


def _one_line_naming(stderr: str, extra: str) -> bool:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    return len(lines) == 1 and lines[0].startswith("trocar: error: ") and f"pip install 'trocar[{extra}]'" in lines[0]


def test_list_names_every_study_and_marks_the_missing_extras():
    code, out, err = _trocar(["reproduce", "--list"])
    assert code == 0, err
    lines = dict(line.split("\t", 1) for line in out.splitlines())
    from trocar.runner import available_studies

    assert set(lines) == set(available_studies())
    for name in ("vision-tool", "vision-surface", "image-guided"):
        assert "not installed" in lines[name] and "trocar[vision]" in lines[name], lines[name]
    for name in ("fixtures", "flexion", "haptic", "homing"):
        assert "not installed" not in lines[name], lines[name]


@pytest.mark.parametrize(
    "args,extra",
    [
        (["reproduce", "vision-tool", "--quick"], "vision"),
        (["reproduce", "vision-surface", "--quick"], "vision"),
        (["reproduce", "image-guided", "--quick"], "vision"),
        (["reproduce", "fixtures", "--quick", "--cluster", "local"], "cluster"),
        (["home", "--emulate"], "hardware"),
    ],
)
def test_a_verb_that_needs_a_missing_extra_says_which_in_one_line(args, extra, tmp_path):
    code, out, err = _trocar([*args, "--out", str(tmp_path / "run")])
    assert code == 2, (out, err)
    assert _one_line_naming(err, extra), err


def test_the_core_verbs_work_without_any_extra(tmp_path):
    code, out, err = _trocar(["demo", "--out", str(tmp_path / "demo")])
    assert code == 0, err
    assert (tmp_path / "demo" / "summary.json").exists()
    code, out, err = _trocar(["--help"])
    assert code == 0 and "reproduce" in out


def test_only_the_missing_module_is_blocked():
    """Blocking one extra leaves the others: with only dynamixel_sdk missing, the vision studies are listed as
    available."""
    code, out, err = _trocar(["reproduce", "--list"], blocked=["dynamixel_sdk"])
    assert code == 0, err
    assert "not installed" not in out
