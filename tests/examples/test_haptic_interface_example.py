"""The haptic-interface example runs headless, stays under 100 lines, and prints the right numbers."""

import math
import re
import subprocess
import sys
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "haptic_interface.py"
NUM = r"([-+]?[0-9.]+(?:e[-+]?[0-9]+)?)"


def test_example_is_short_and_prints_the_kinematics_isotropy_and_torques():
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

    m = re.search(rf"max \|inverse\(forward\(q\)\) - q\| = {NUM} rad", out)
    assert m is not None, out
    assert float(m.group(1)) < 1e-9
    m = re.search(rf"max \|Jp - central differences\| = {NUM} m/rad", out)
    assert m is not None, out
    assert float(m.group(1)) < 1e-6  # h = 1e-6: truncation ~ l h^2, rounding ~ eps l / h

    for half, expected in ((45, 1 + math.sqrt(2)), (60, 2 + math.sqrt(3))):  # (1 + sin q2) / cos q2 at q2 = half
        m = re.search(
            rf"square \+-{half} deg: max kappa {NUM} at \(q1, q2\) = \({NUM}, {NUM}\) deg; SVD there {NUM}, closed form {NUM}; corner {NUM}",
            out,
        )
        assert m is not None, out
        kappa, q1, q2, svd, _, corner = map(float, m.groups())
        assert abs(kappa - expected) < 0.01  # DESIGN.md errata: 2.414 (+-45), 3.732 (+-60)
        assert q1 == 0.0 and abs(q2) == half  # at the yaw-edge midpoints, not the corners
        assert abs(svd - kappa) < 1e-6  # a second algorithm agrees
        assert corner < kappa

    m = re.search(rf"max \|tau\| pitch {NUM} N m, yaw {NUM} N m, insertion {NUM} N m \(axial {NUM} N\)", out)
    assert m is not None, out
    pitch, yaw, _, axial = map(float, m.groups())
    # At q2 = 0 the tip height is l cos q1, so holding m g needs m g l sin q1: 9.81 * 0.25 * sin 60 deg.
    assert abs(pitch - 9.81 * 0.250 * math.sin(math.radians(60))) < 2e-3
    assert abs(yaw - pitch) < 1e-9  # the square and the gravity direction are symmetric in q1, q2
    assert abs(axial - 9.81) < 1e-6  # the axial force along the hanging tool is at most m g
    m = re.search(rf"J\^T F vs -m g dz_tip/dq by central differences: max diff {NUM} N m", out)
    assert m is not None and float(m.group(1)) < 1e-6, out
    m = re.search(
        r"The 1 kg is the test's external payload, inside Table 1's 5 N m moments \(([0-9]+)% of the pitch sizing\)",
        out,
    )
    assert m is not None and int(m.group(1)) == round(100 * pitch / 9.196), out  # docs/haptic.md, "The 1 kg load case"
    m = re.search(rf"pitch +ours {NUM} N m", out)
    assert m is not None and abs(float(m.group(1)) - 9.196) < 0.01, out  # docs/haptic.md torque table

    assert (
        "4. Tracking test as a diagram: reference (1000 Hz), tracker (20 Hz), tracker_log (on each sample), controller (1000 Hz), log (1000 Hz), plant (1000 Hz)"
        in out
    )
    m = re.search(rf"{NUM} tracker samples; tracker tip vs desired after the ramp: rms {NUM} mm, max {NUM} mm", out)
    assert m is not None, out
    n_samples, rms, mx = map(float, m.groups())
    assert n_samples == 101  # (1 s ramp + one 4 s lap) at 20 Hz, both ends
    # tracker noise 0.25 mm rms, registration 0.2 mm + 0.1 deg at ~0.2 m, payload sag: a broken loop would be off by cm
    assert 0.1 < rms < 2.0 and rms <= mx < 4.0
