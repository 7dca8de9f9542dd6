"""The sensorless-homing example runs headless, stays under 100 lines, and finds the home."""

import re
import subprocess
import sys
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "sensorless_homing.py"
NUM = r"([-+]?[0-9.]+)"


def test_example_is_short_and_finds_the_home():
    assert len(EXAMPLE.read_text().splitlines()) < 100
    res = subprocess.run(
        [sys.executable, str(EXAMPLE)],
        capture_output=True,
        text=True,
        timeout=120,
        env={"MPLBACKEND": "Agg", "PATH": ""},
    )
    assert res.returncode == 0, res.stderr
    out = res.stdout
    m = re.search(rf"home found {NUM} deg, true home {NUM} deg, error {NUM} deg", out)
    assert m is not None, out
    found, true, err = map(float, m.groups())
    assert abs(err - (found - true)) < 2e-3  # the printed error is found - true
    assert abs(err) < 0.3  # the state machine's home within Yi's target accuracy
    m = re.search(rf"home {NUM} deg \+/- {NUM} deg \(k = 3", out)
    assert m is not None, out
    home_log, u = map(float, m.groups())
    assert 0.0 < u < 1.0  # a finite, useful expanded uncertainty
    assert abs(home_log - true) <= u  # the log's home agrees with the truth within its uncertainty
    assert abs(home_log - found) < 0.3  # and with the state machine's home from the same samples
