"""The image-guided example runs headless, quickly, stays under 100 lines, and is a diagram (no closure
components, no whole-bus input functions)."""

import re
import subprocess
import sys
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "image_guided_loop.py"


def test_example_is_short_and_a_diagram():
    text = EXAMPLE.read_text()
    assert len(text.splitlines()) < 100
    assert "DiagramBuilder()" in text and "Recorder(" in text and "SimulatedClock(" in text
    assert "lambda" not in text and "class " not in text and "MultiRateLoop" not in text


def test_example_runs():
    res = subprocess.run(
        [sys.executable, str(EXAMPLE)],
        capture_output=True,
        text=True,
        timeout=120,
        env={"MPLBACKEND": "Agg", "PATH": ""},
    )
    assert res.returncode == 0, res.stderr
    m = re.search(r"max depth beyond the moving wall ([0-9.]+) mm", res.stdout)
    assert m is not None, res.stdout
    assert 0.0 <= float(m.group(1)) < 10.0  # the fixture holds the tip within the dish
    assert "recorded 576 EM updates" in res.stdout  # 4 s at the EM tracker's 144 Hz
    # every EM update fused; the 1 kHz kinematics all but the last instant's (taken after the estimator's last step)
    assert "'em': 576" in res.stdout and "'kinematics': 3999" in res.stdout
    vision = int(re.search(r"'vision': (\d+)", res.stdout).group(1))
    assert 90 <= vision <= 120  # 30 Hz frames one frame late, less the tracker's rejections and the gate's
