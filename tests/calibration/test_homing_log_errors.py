"""Every way ``analyse_log`` refuses a log: a named HomingError (or ValidationError for bad arguments)."""

import importlib
from dataclasses import replace

import numpy as np
import pytest

from trocar.calibration.homing import (
    ContactBeforeMovementError,
    HomingError,
    InconsistentSweepsError,
    NoContactError,
    PositionJumpError,
    SingleWallError,
    TimestampError,
    TooFewSamplesError,
    analyse_log,
)
from trocar.errors import ValidationError

_G = importlib.import_module("trocar_test_sweep_logs")
BASE = _G.SweepLogSpec(
    home_deg=0.0,
    half_width_deg=45.0,
    speed_deg_s=12.0,
    rate_hz=100.0,
    noise_a=0.02,
    sweeps=2,
    start_deg=0.0,
    stop_rise_a=0.6,
    register="si",
    level_a=(0.6, 0.65),
)


def _log(spec=BASE, seed=0):
    log = _G.generate(spec, np.random.default_rng(seed))
    return {k: v for k, v in log.items() if k != "truth"}, log["truth"]


def _cut(cols, keep):
    return {k: (None if v is None else np.asarray(v)[keep]) for k, v in cols.items()}


def test_every_error_is_a_homing_error():
    for e in (
        ContactBeforeMovementError,
        InconsistentSweepsError,
        NoContactError,
        PositionJumpError,
        SingleWallError,
        TimestampError,
        TooFewSamplesError,
    ):
        assert issubclass(e, HomingError) and issubclass(e, RuntimeError)
    assert issubclass(SingleWallError, NoContactError)


def test_no_contact_in_one_direction():
    cols, truth = _log()
    on_minus = truth["onsets_deg"][1]
    q = cols["present_position"]
    # cut the sweep toward - 10 deg before its contact: it moved, but the current never rose
    turn = int(np.argmax(q))
    stop = turn + int(np.nonzero(q[turn:] < on_minus + 10.0)[0][0])
    with pytest.raises(
        NoContactError, match=r"no contact toward -: in sweep\(s\) 1 .* never rose above the free-motion band"
    ):
        analyse_log(_cut(cols, slice(0, stop)), units="si")


def test_only_one_wall_reached():
    cols, truth = _log()
    turn = int(np.argmax(cols["present_position"]))
    with pytest.raises(SingleWallError, match="only one wall reached: the log has no sweep toward -"):
        analyse_log(_cut(cols, slice(0, turn + 3)), units="si")


def test_too_few_samples_in_the_rise():
    # a stiff tendon at 30 deg/s and 50 Hz, stopped 0.25 A above free motion: the rise spans 2 samples
    spec = replace(BASE, stiffness_nm_per_rad=(12.0, 12.0), speed_deg_s=30.0, rate_hz=50.0, stop_rise_a=0.25)
    cols, truth = _log(spec)
    assert max(truth["rise_samples"]) <= 2
    with pytest.raises(
        TooFewSamplesError,
        match=r"no usable contact toward [+-]: sweep \d has \d samples in the contact "
        r"rise \(at least 3 needed\)",
    ):
        analyse_log(cols, units="si")
    with pytest.raises(TooFewSamplesError, match=r"at least 5 needed"):
        analyse_log(_log(replace(spec, stop_rise_a=0.35))[0], units="si", min_rise_samples=5)


def test_too_few_samples_in_a_sweep_and_in_the_log():
    cols, _ = _log(replace(BASE, rate_hz=1.0, speed_deg_s=20.0, lead_in_s=10.0, trail="rest", trail_s=20.0))
    with pytest.raises(
        TooFewSamplesError, match=r"no usable contact toward \+: sweep 0 has \d samples \(at least 12 needed\)"
    ):
        analyse_log(cols, units="si")
    with pytest.raises(TooFewSamplesError, match="log has 5 samples"):
        analyse_log(np.zeros((5, 3)) + np.arange(5)[:, None], units="si")


def test_timestamps_not_increasing():
    cols, _ = _log()
    t = cols["time_s"].copy()
    t[200], t[201] = t[201], t[200]
    cols["time_s"] = t
    with pytest.raises(TimestampError, match="timestamps do not increase at sample 201"):
        analyse_log(cols, units="si")


def test_position_jump_of_a_corrupted_register():
    spec = replace(BASE, register="multi", offset_ticks=100_000)
    cols, _ = _log(spec)
    p = cols["present_position"].copy()
    p[300] += 700  # 61.5 deg in one 10 ms sample, and not a whole turn
    cols["present_position"] = p
    with pytest.raises(PositionJumpError, match="between samples 299 and 300 .* corrupted position register"):
        analyse_log(cols, units="raw")
    # a whole turn (a single-turn register wrapping) is not a jump
    p = cols["present_position"].copy()
    p[300] -= 700
    p[300:] = np.mod(p[300:] - 4096, 2**32)
    cols["present_position"] = p
    analyse_log(cols, units="raw")


def test_current_at_the_limit_from_the_first_sample():
    n = 400
    t = np.arange(n) * 0.01
    rng = np.random.default_rng(1)
    q = np.full(n, 33.0) + rng.integers(-1, 2, n) * 0.088  # standing still, one tick of jitter
    i = 1.2 + rng.normal(0.0, 0.02, n)
    with pytest.raises(
        ContactBeforeMovementError,
        match=r"current 1\.\d+ A .* from the first sample while the motor stood at "
        r"33\.\d+ deg .*blocked before moving",
    ):
        analyse_log(np.column_stack([t, q, i]), units="si")


def test_blocked_then_moving_away_is_still_refused():
    cols, _ = _log(replace(BASE, lead_in_s=1.0, rest_current_a=1.3))
    with pytest.raises(ContactBeforeMovementError, match="blocked before moving"):
        analyse_log(cols, units="si")


def test_sweeps_to_the_same_wall_disagreeing():
    a, _ = _log(replace(BASE, sweeps=2, trail="none"), seed=2)
    end_q = float(a["present_position"][-1])
    b, _ = _log(replace(BASE, sweeps=2, home_deg=3.0, start_deg=end_q, first_direction=1, trail="none"), seed=3)
    t = np.concatenate([a["time_s"], a["time_s"][-1] + 0.01 + b["time_s"]])
    q = np.concatenate([a["present_position"], b["present_position"]])
    i = np.concatenate([a["present_current"], b["present_current"]])
    with pytest.raises(
        InconsistentSweepsError, match=r"sweeps toward \+ disagree by [23]\.\d\d deg \(tolerance 1\.0 deg\)"
    ):
        analyse_log({"time_s": t, "position": q, "current": i}, units="si")
    # a wider tolerance accepts them (the home is then between the two setups)
    res = analyse_log({"time_s": t, "position": q, "current": i}, units="si", spread_tolerance_deg=5.0)
    assert 0.5 < res.home_deg < 2.5


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"units": "volts"}, "units in"),
        ({"current_sign": 2}, "current_sign"),
        ({"coverage_factor": -1.0}, "coverage_factor"),
        ({"min_rise_samples": 1}, "min_rise_samples"),
        ({"no_load_current_a": 5.0}, "no_load_current_a"),
    ],
)
def test_bad_arguments_are_validation_errors(kwargs, match):
    cols, _ = _log()
    with pytest.raises(ValidationError, match=match):
        analyse_log(cols, **{"units": "si", **kwargs})


def test_missing_time_needs_a_sample_period_and_shapes_are_checked():
    cols, _ = _log()
    cols["time_s"] = None
    with pytest.raises(ValidationError, match="sample_period_s"):
        analyse_log(cols, units="si")
    with pytest.raises(ValidationError, match=r"shape \(n, 2\|3\|4\)"):
        analyse_log(np.zeros((100, 5)), units="si")
    with pytest.raises(ValidationError, match="position and current"):
        analyse_log({"time_s": [0, 1]}, units="si")
    with pytest.raises(ValidationError, match="32-bit register"):
        analyse_log(np.column_stack([np.arange(50) * 0.01, np.full(50, 0.5), np.zeros(50)]), units="raw")
    with pytest.raises(ValidationError, match="finite"):
        analyse_log(np.column_stack([np.arange(50) * 0.01, np.full(50, np.nan), np.zeros(50)]), units="si")
