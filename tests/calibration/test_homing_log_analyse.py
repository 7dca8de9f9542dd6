"""``analyse_log`` on logs from the independent generator (``_sweep_logs``), and on trocar's own logs."""

import importlib
import math
from dataclasses import replace

import numpy as np
import pytest

from trocar.calibration.homing import (
    ContactBeforeMovementError,
    HomingConfig,
    HomingError,
    HomingSample,
    analyse_log,
    replay,
)

_G = importlib.import_module("trocar_test_sweep_logs")
SweepLogSpec, generate, home_error_deg, random_spec = _G.SweepLogSpec, _G.generate, _G.home_error_deg, _G.random_spec


def _cols(log):
    return {k: v for k, v in log.items() if k != "truth"}


def _analyse(spec, seed=0, **kw):
    rng = np.random.default_rng(seed)
    log = generate(spec, rng)
    units = "si" if spec.register == "si" else "raw"
    res = analyse_log(_cols(log), units=units, **kw)
    return res, log


BASE = SweepLogSpec(
    home_deg=12.0,
    half_width_deg=50.0,
    level_a=(0.62, 0.71),
    stiffness_nm_per_rad=(3.0, 2.6),
    speed_deg_s=12.0,
    rate_hz=100.0,
    noise_a=0.02,
    sweeps=2,
    start_deg=0.0,
    stop_rise_a=0.6,
    offset_ticks=2048,
)


def _samples_from(log):
    """HomingSample list decoded from raw registers (what trocar's replay takes)."""
    from trocar.hardware.homing_run import samples_from_log

    rows = list(
        zip(
            log["time_s"],
            log["present_position"].astype(int),
            log["present_current"].astype(int),
            log["present_position"].astype(int),
        )
    )
    return samples_from_log(rows)


# ------------------------------------------------------------------ the two logs of the issue
def test_log_with_a_half_second_rest_lead_in():
    """The state machine refuses it (the motor does not move in its first sweep); the analyser does not."""
    spec = replace(BASE, lead_in_s=0.5, rest_current_a=0.14, rate_hz=200.0, sweeps=6, stop_rise_a=0.45)
    res, log = _analyse(spec, seed=1)
    assert abs(home_error_deg(res.home_deg, log["truth"])) <= 0.3
    assert len(res.contacts) == 6 and res.sweeps[0].start >= 90  # the rest is not a sweep
    with pytest.raises(ContactBeforeMovementError, match="at the start of sweep 0"):
        replay(_samples_from(log), HomingConfig())


def test_one_sweep_per_wall_at_8_to_12_deg_s_stopped_0_9_A_above_free_motion():
    spec = replace(BASE, sweeps=2, speeds_deg_s=(8.0, 12.0), stop_rise_a=0.9, rate_hz=200.0, start_deg=12.0)
    res, log = _analyse(spec, seed=2)
    assert abs(home_error_deg(res.home_deg, log["truth"])) <= 0.3
    assert len(res.contacts) == 2 and {c.direction for c in res.contacts} == {1, -1}
    with pytest.raises(HomingError):  # the state machine cannot follow a procedure it did not command
        replay(_samples_from(log), HomingConfig())


# ------------------------------------------------------------------ the generator's ranges
@pytest.mark.parametrize("speed, rate", [(5.0, 50.0), (5.0, 200.0), (30.0, 50.0), (30.0, 200.0), (17.0, 120.0)])
def test_speeds_5_to_30_deg_s_and_rates_50_to_200_hz(speed, rate):
    res, log = _analyse(replace(BASE, speed_deg_s=speed, rate_hz=rate, sweeps=4), seed=3)
    err = home_error_deg(res.home_deg, log["truth"])
    assert abs(err) <= 0.3 and abs(err) <= res.home_uncertainty_deg
    assert all(abs(c.speed_deg_s - speed) < 0.15 * speed for c in res.contacts)


@pytest.mark.parametrize("first", [1, -1])
@pytest.mark.parametrize("sweeps", [2, 3, 6])
def test_either_wall_first_and_one_or_several_pairs(first, sweeps):
    res, log = _analyse(replace(BASE, first_direction=first, sweeps=sweeps), seed=4)
    assert res.contacts[0].direction == first and len(res.contacts) == sweeps
    assert abs(home_error_deg(res.home_deg, log["truth"])) <= 0.3
    assert len(res.pair_homes_deg) == sweeps - 1


@pytest.mark.parametrize("trail", ["rest", "home"])
def test_lead_in_rests_between_and_trailing_motion(trail):
    spec = replace(BASE, lead_in_s=0.8, rest_between_s=0.4, trail=trail, sweeps=4)
    res, log = _analyse(spec, seed=5)
    assert len(res.contacts) == 4
    assert abs(home_error_deg(res.home_deg, log["truth"])) <= 0.3
    if trail == "home":  # the move back to the home is a sweep without contact, not an error
        assert res.sweeps[-1].status == "free"


def test_a_stall_at_the_current_limit_is_cut_off():
    """Current-based position mode: the motor stops where the current reaches the limit and holds there."""
    spec = replace(BASE, current_limit_a=1.2, stall_s=0.6, stop_rise_a=2.0, sweeps=4)
    res, log = _analyse(spec, seed=15)
    assert all(c.rise_samples >= 0.9 * r for c, r in zip(res.contacts, log["truth"]["rise_samples"]))
    err = home_error_deg(res.home_deg, log["truth"])
    assert abs(err) <= 0.3 and abs(err) <= res.home_uncertainty_deg
    # the held samples (60 per stall) are not in the fit
    for c in res.contacts:
        sw = res.sweeps[c.sweep]
        assert c.fit_end <= sw.end


@pytest.mark.parametrize("noise", [0.02, 0.04, 0.06])
def test_current_noise_20_to_60_mA(noise):
    res, log = _analyse(replace(BASE, noise_a=noise, sweeps=6), seed=6)
    err = home_error_deg(res.home_deg, log["truth"])
    assert abs(err) <= 0.3 and abs(err) <= res.home_uncertainty_deg
    # the fit's residual is the noise (plus the 3.36 mA quantisation)
    assert all(abs(c.residual_a - noise) < 0.3 * noise for c in res.contacts)


@pytest.mark.parametrize("wall_ratio", [20.0, 100.0])
def test_asymmetric_friction_needs_the_lag_correction(wall_ratio):
    spec = replace(BASE, level_a=(0.85, 0.5), stiffness_nm_per_rad=(2.5, 3.4), sweeps=6, wall_ratio=wall_ratio)
    res, log = _analyse(spec, seed=7)
    err = home_error_deg(res.home_deg, log["truth"])
    # the rise slope is tendon and wall in series, so the lag (L - I0)/s is overestimated by k/k_wall:
    # a bias of about (k/k_wall) (lag+ - lag-) / 2 = 0.27 deg at k_wall = 20 k here, 0.05 deg at 100 k
    # (docs/homing.md); it is inside the reported uncertainty
    assert abs(err) <= res.home_uncertainty_deg
    assert abs(err) <= (0.4 if wall_ratio == 20.0 else 0.15)
    off = log["truth"]["home_frame_offset_deg"]
    on_plus, on_minus = log["truth"]["onsets_deg"]
    # without the correction the midpoint of the onsets is off by (lag+ - lag-) / 2, several degrees here
    raw_mid = 0.5 * (on_plus + on_minus) - spec.home_deg
    assert abs(raw_mid) > 2.0
    assert res.lag_deg is not None and res.lag_deg[0] > res.lag_deg[1]
    unc, _ = _analyse(spec, seed=7, no_load_current_a=None)
    assert unc.lag_deg is None and "no no-load current" in unc.lag_note
    assert abs(home_error_deg(unc.home_deg, log["truth"]) - raw_mid) < 0.3
    assert off == pytest.approx(2048 * 360 / 4096)


def test_free_motion_slope_along_the_position_is_estimated():
    spec = replace(BASE, level_slope_a_per_deg=(0.002, -0.0015), sweeps=4, noise_a=0.02)
    res, log = _analyse(spec, seed=8)
    for c in res.contacts:
        # along the sweep direction u = d q: d(L)/du = d * dL/dq
        expected = c.direction * (0.002 if c.direction > 0 else -0.0015)
        assert c.baseline_slope_a_per_deg == pytest.approx(expected, abs=0.001)
    assert abs(home_error_deg(res.home_deg, log["truth"])) <= 0.3


@pytest.mark.parametrize(
    "register, offset", [("multi", -3 * 4096 - 100), ("multi", 2**20), ("single", 4000), ("single", 100), ("si", 0)]
)
def test_position_registers_negative_multi_turn_and_wrapping_single_turn(register, offset):
    """Single-turn registers wrap at 4096 ticks in the middle of a sweep; multi-turn ones go negative (u32)."""
    spec = replace(BASE, register=register, offset_ticks=offset, sweeps=4)
    res, log = _analyse(spec, seed=9)
    if register == "single":
        p = log["present_position"]
        assert p.max() - p.min() > 4000  # the register did wrap
    assert abs(home_error_deg(res.home_deg, log["truth"])) <= 0.3


def test_inverted_current_sign_is_found_or_given():
    spec = replace(BASE, current_sign=-1, sweeps=4)
    res, log = _analyse(spec, seed=10)
    assert res.current_sign == -1
    given, _ = _analyse(spec, seed=10, current_sign=-1)
    assert given.home_deg == pytest.approx(res.home_deg, abs=1e-12)
    assert abs(home_error_deg(res.home_deg, log["truth"])) <= 0.3


def test_without_time_the_sample_period_is_used_and_goal_is_optional():
    spec = replace(BASE, sweeps=4, goal=False)
    rng = np.random.default_rng(11)
    log = generate(spec, rng)
    with_t = analyse_log(_cols(log), units="raw")
    cols = _cols(log)
    cols["time_s"] = None
    no_t = analyse_log(cols, units="raw", sample_period_s=1.0 / spec.rate_hz)
    assert no_t.home_deg == pytest.approx(with_t.home_deg, abs=0.02)
    arr = np.column_stack([log["present_position"], log["present_current"]])
    assert analyse_log(arr, units="raw", sample_period_s=0.01).home_deg == pytest.approx(no_t.home_deg, abs=1e-12)


def test_goal_position_ends_a_sweep_at_the_commanded_reversal():
    spec = replace(BASE, sweeps=4)
    rng = np.random.default_rng(12)
    log = generate(spec, rng)
    with_goal = analyse_log(_cols(log), units="raw")
    cols = _cols(log)
    cols["goal_position"] = None
    without = analyse_log(cols, units="raw")
    assert with_goal.home_deg == pytest.approx(without.home_deg, abs=0.05)


def test_homing_samples_in_radians_are_accepted():
    spec = replace(BASE, register="si", sweeps=4)
    rng = np.random.default_rng(13)
    log = generate(spec, rng)
    samples = [
        HomingSample(t, math.radians(q), i)
        for t, q, i in zip(log["time_s"], log["present_position"], log["present_current"])
    ]
    a = analyse_log(samples)
    b = analyse_log(_cols(log), units="si")
    assert a.home_deg == pytest.approx(b.home_deg, abs=1e-4)


def test_result_is_frozen_and_reports_diagnostics():
    res, log = _analyse(replace(BASE, sweeps=4), seed=14)
    with pytest.raises(AttributeError):
        res.home_deg = 0.0
    with pytest.raises(ValueError):
        res.current_a[0] = 1.0
    row = res.table()[0]
    assert set(row) >= {"onset_deg", "baseline_a", "rise_slope_a_per_deg", "residual_a", "free_samples", "rise_samples"}
    assert res.home_uncertainty_deg == pytest.approx(3.0 * res.home_sd_deg)
    d = res.to_dict()
    assert d["walls_deg"][0] > d["home_deg"] > d["walls_deg"][1]
    assert all(c.free_samples >= 8 and c.rise_samples >= 5 for c in res.contacts)


def test_trocars_own_logs_agree_with_the_replay_within_0_1_deg():
    """Logs the state machine wrote on its bench (improved method, the study's setups): analyser and replay agree."""
    from trocar.hardware.homing_run import run_homing
    from trocar.sim.homing.bench import (
        CONTACT_ANGLES_DEG,
        REPORT_CONTACT_CURRENT_A,
        BenchServo,
        TendonBench,
        setup_seeded,
    )

    diffs, err_a, err_r, unc = [], [], [], []
    for k, (sheath, contact) in enumerate(
        (s, c) for s in ("straight", "half-sine", "sine") for c in CONTACT_ANGLES_DEG
    ):
        cfg = setup_seeded(sheath, contact, 2024)
        rng = np.random.default_rng(100 + k)
        hc = HomingConfig(contact_current_a=REPORT_CONTACT_CURRENT_A[sheath])
        bench = TendonBench.at_start(cfg, float(rng.uniform(-0.8, 0.8) * contact))
        bench.goal_current_a = hc.contact_current_a
        run = run_homing(BenchServo(bench, rng, hc.sample_period_s), hc)
        rows = np.asarray(run.rows, dtype=float)
        res = analyse_log(
            {"time_s": rows[:, 0], "position": rows[:, 1], "current": rows[:, 2], "goal_position": rows[:, 3]},
            units="raw",
        )
        assert abs(res.home_deg - run.result.home_deg) <= 0.1, (sheath, contact)
        assert abs(res.home_deg - cfg.home_motor_deg) <= res.home_uncertainty_deg
        diffs.append(res.home_deg - run.result.home_deg)
        err_a.append(res.home_deg - cfg.home_motor_deg)
        err_r.append(run.result.home_deg - cfg.home_motor_deg)
        unc.append(res.home_uncertainty_deg)
    print(
        f"\nanalyser - replay: max |diff| {np.max(np.abs(diffs)):.3f} deg, mean {np.mean(np.abs(diffs)):.3f}; mean |err| "
        f"analyser {np.mean(np.abs(err_a)):.3f}, replay {np.mean(np.abs(err_r)):.3f} deg; expanded uncertainty "
        f"{min(unc):.2f}-{max(unc):.2f} deg"
    )


def test_random_logs_smoke():
    for seed in range(20):
        rng = np.random.default_rng(1000 + seed)
        spec = random_spec(rng)
        log = generate(spec, rng)
        res = analyse_log(_cols(log), units="si" if spec.register == "si" else "raw")
        assert len(res.contacts) == spec.sweeps


@pytest.mark.parametrize("register", ["si", "multi"])
def test_a_noise_free_log_quantised_only_is_analysed(register):
    """No current noise, only the 3.36 mA register quantisation: most residuals are equal, their MAD is zero
    (the robust pass once dropped most samples of a sweep after a reversal and found no contact)."""
    # a rigid wall: no compliance bias (about (k/k_wall) (lag+ - lag-) / 2, 0.09 deg at BASE's k_wall = 20 k)
    spec = replace(BASE, noise_a=0.0, sweeps=4, register=register, level_slope_a_per_deg=(4e-5, -6e-4), wall_ratio=1e4)
    res, log = _analyse(spec, seed=8)
    assert len(res.contacts) == 4
    assert abs(home_error_deg(res.home_deg, log["truth"])) <= 0.05 and res.home_sd_noise_deg < 0.02
