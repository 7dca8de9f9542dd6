"""``analyse_log`` says whether a log determines the home to the target accuracy (``identified``).

The noise part of the home's variance (``home_sd_noise_deg``) is the Cramer-Rao bound of the hinge
model for Gaussian current noise, evaluated at the fit; the Monte-Carlo tests check that the
estimator's scatter over noise realisations attains it (so it is neither a loose bound nor optimistic),
on a log that does not identify the home to 0.3 deg and on one that does.
"""

import contextlib
import importlib
import io
import json
from dataclasses import replace

import numpy as np
import pytest

from trocar.calibration.homing import analyse_log
from trocar.errors import ValidationError

G = importlib.import_module("trocar_test_sweep_logs")

# soft tendons (lags of 9-14 deg), 50 mA noise, one pair, 0.5 A rises at 25 deg/s and 80 Hz: the lag
# correction extrapolates a short noisy rise far back; a very stiff wall, so the compliance bias is small
SOFT = G.SweepLogSpec(
    home_deg=12.0,
    half_width_deg=50.0,
    level_a=(0.82, 0.74),
    stiffness_nm_per_rad=(2.2, 2.5),
    speed_deg_s=25.0,
    rate_hz=80.0,
    noise_a=0.05,
    sweeps=2,
    start_deg=0.0,
    stop_rise_a=0.5,
    wall_ratio=100.0,
    register="si",
)
# stiff tendons (lags of 1-2 deg), 20 mA, three pairs, 0.8 A rises at 10 deg/s and 150 Hz
STIFF = replace(
    SOFT,
    level_a=(0.62, 0.66),
    stiffness_nm_per_rad=(9.0, 8.0),
    speed_deg_s=10.0,
    rate_hz=150.0,
    noise_a=0.02,
    sweeps=6,
    stop_rise_a=0.8,
    wall_ratio=40.0,
)


def _analyse(spec, seed, **kw):
    log = G.generate(spec, np.random.default_rng(seed))
    res = analyse_log({k: v for k, v in log.items() if k != "truth"}, units="si", **kw)
    return res, G.home_error_deg(res.home_deg, log["truth"])


def _monte_carlo(spec, n):
    runs = [_analyse(spec, 100 + r) for r in range(n)]
    err = np.array([e for _, e in runs])
    return runs, err


def test_a_soft_noisy_single_pair_log_is_flagged_and_its_bound_is_attained():
    runs, err = _monte_carlo(SOFT, 40)
    sd_noise = np.array([r.home_sd_noise_deg for r, _ in runs])
    assert not any(r.identified for r, _ in runs)
    # the bound says about +-0.7 deg (1 sd); the estimator scatters by as much: the log cannot give 0.3 deg
    ratio = float(np.std(err, ddof=1) / np.median(sd_noise))
    assert 0.7 <= ratio <= 1.4, ratio
    assert 3 * np.median(sd_noise) > 0.3
    res = runs[0][0]
    assert res.home_sd_noise_deg <= res.home_sd_deg and res.home_uncertainty_deg > res.target_accuracy_deg
    assert "does not determine the home to 0.3 deg" in res.identified_note
    assert "Cramer-Rao" in res.identified_note and "back to I0" in res.identified_note
    d = res.to_dict()
    assert d["identified"] is False and d["target_accuracy_deg"] == 0.3


def test_a_stiff_three_pair_log_is_identified_and_within_the_target():
    runs, err = _monte_carlo(STIFF, 25)
    sd_noise = np.array([r.home_sd_noise_deg for r, _ in runs])
    assert all(r.identified for r, _ in runs)
    assert np.abs(err).max() <= 0.3
    ratio = float(np.std(err, ddof=1) / np.median(sd_noise))
    assert 0.6 <= ratio <= 1.5, ratio
    assert runs[0][0].identified_note.startswith("the log determines the home to 0.3 deg")


def test_the_target_is_a_parameter():
    res, _ = _analyse(STIFF, 1)
    loose, _ = _analyse(SOFT, 1, target_accuracy_deg=10.0)
    tight, _ = _analyse(STIFF, 1, target_accuracy_deg=0.01)
    assert res.identified and loose.identified and not tight.identified
    assert tight.identified == (tight.home_uncertainty_deg <= 0.01)
    for bad in (0.0, -0.3, float("nan")):
        with pytest.raises(ValidationError, match="target_accuracy_deg"):
            _analyse(STIFF, 1, target_accuracy_deg=bad)


def test_home_log_prints_whether_the_log_identifies_the_home(tmp_path):
    from trocar.cli import main

    log = G.generate(SOFT, np.random.default_rng(5))
    keys = ("time_s", "present_position", "present_current", "goal_position")
    lines = [",".join(keys)] + [",".join(repr(float(v)) for v in row) for row in zip(*(log[k] for k in keys))]
    p = tmp_path / "soft.csv"
    p.write_text("\n".join(lines) + "\n")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["home", "--log", str(p), "--units", "si", "--out", str(tmp_path / "run")]) == 0
    printed = [ln for ln in buf.getvalue().splitlines() if ln.startswith("NOT IDENTIFIED: the log does not determine")]
    assert len(printed) == 1, buf.getvalue()
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["identified"] is False and summary["identified_note"] in printed[0]
