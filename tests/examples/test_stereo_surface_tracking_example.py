"""The stereo surface-tracking example runs headless, stays under 100 lines, and tracks the surface."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "stereo_surface_tracking.py"
NUM = r"([-+]?[0-9.]+)"


def test_example_is_short_and_tracks_the_deforming_surface():
    pytest.importorskip("cv2")  # the tracker's filters and pyramids (the vision extra)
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
    rows = re.findall(rf"^\| (\d+) \| {NUM} \| {NUM} \| {NUM} \| {NUM} \| {NUM} \| {NUM} \| {NUM} \|$", out, flags=re.M)
    assert len(rows) == 30, out  # 1 s at 30 frames/s, one fit per frame
    for _, _, _, rms, mx, dz_mm, zncc, _held in (map(float, r) for r in rows):
        assert rms < 0.02  # sub-pixel on a clean smooth synthetic scene (docs/stereo.md: <= 0.1 px)
        assert mx < 0.2
        assert abs(dz_mm) < 0.05  # centre depth within 50 um of the truth at 0.12 m
        assert zncc > 0.9
    m = re.search(rf"frames 30, lost 0; .* worst frame {NUM} px", out)
    assert m is not None, out
    m = re.search(rf"would give up to {NUM} px", out)
    assert m is not None and float(m.group(1)) > 0.2, out  # the surface really moves: a stopped tracker fails
