"""examples/guidance_fixtures.py runs headless: the fixture holds the 3 mm offset, the testbed diagram
wired in the example gives exactly run_cooperative_task's trials."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "guidance_fixtures.py"


@pytest.mark.slow
def test_guidance_fixtures_example_runs_headless():
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, str(EXAMPLE)], capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    end = float(re.search(r"end ([0-9.]+) mm \(offset 3 mm\)", out).group(1))
    assert abs(end - 3.0) < 0.05  # the hard fixture's closed-loop term puts the tip on the offset plane
    slid, free = map(
        float, re.search(r"slid along x: ([0-9.]+) mm \(free sliding would give c F_x T = ([0-9.]+) mm\)", out).groups()
    )
    assert free == 15.0 and abs(slid - free) < 1.5  # along the surface the fixture is free motion, v = c F
    rows = [l for l in out.splitlines() if l.startswith("| ") and ("fixture |" in l or "free |" in l)]
    assert len(rows) == 6
    assert all(l.rstrip().endswith("| True |") for l in rows), rows
